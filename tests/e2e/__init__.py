"""End-to-end tier: real bridges, MAVLink clients and processes."""
