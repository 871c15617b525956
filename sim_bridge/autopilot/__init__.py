"""The autopilot side of the bridge: PX4 flight modes, parameters, setpoint decoding and the
commander state machine (arming, takeoff, land, hold, offboard, failsafes)."""
