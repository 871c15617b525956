"""MAVLink I/O of the bridge: UDP endpoints, the packet encoder (with optional signing),
telemetry messages built from the vehicle state, and camera frame packing."""
