"""Kestrel's companion-computer side: MAVLink link, perception, gymnasium env and learners.

Nothing here imports :mod:`sim_bridge`; the vehicle is reached over MAVLink only.
"""
