"""``kestrel check``: MAVLink message tests for any vehicle.

Runs named checks (:mod:`mission.check.registry`) against a vehicle reached over MAVLink with
plain pymavlink (:mod:`mission.check.link`) — Kestrel's bridge, PX4 or ArduPilot SITL, a real
vehicle on the bench — and reports a table, JSON and JUnit XML (:mod:`mission.check.report`).
It imports neither ``agent`` nor ``sim_bridge``: all it knows of the vehicle is what comes over
the link.
"""
