"""mavftc companion: what flies on a vehicle's companion computer.

Reads a MAVLink link, detects faults (Thau observer), estimates them (adaptive Thau observer),
rates their severity and commands a response. Never imports ``sitl``: it must run on a vehicle
with no simulator. The vehicle model (:mod:`companion.model`), the MAVLink dialect, framer and
connection binding (:mod:`companion.mavlink`) and the telemetry plane live here so that ``sitl``
can share them. Importing this package changes nothing process-wide: each MAVLink connection is
bound to the project dialect on its own (:mod:`companion.mavlink.connection`).
"""
