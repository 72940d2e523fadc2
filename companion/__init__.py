"""mavftc companion: what flies on a vehicle's companion computer.

Reads a MAVLink link, detects faults (Thau observer), estimates them (adaptive Thau observer),
rates their severity and commands a response. Never imports ``sitl``: it must run on a vehicle
with no simulator. The vehicle profile, the mixer, the frames conversions and the MAVLink
dialect live here so that ``sitl`` can share them.
"""
