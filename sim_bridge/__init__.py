"""Kestrel's simulated vehicle: JSBSim F450 dynamics, a PX4-style controller, an obstacle world
with a walking person, a depth + RGB camera, and a PX4-flavoured MAVLink endpoint.

Nothing here imports :mod:`agent`; everything that leaves this package leaves it as MAVLink.
"""
