"""mavftc companion: what flies on a vehicle's companion computer.

Reads a MAVLink link, detects faults (Thau observer), estimates them (adaptive Thau observer),
rates their severity and commands a response. Never imports ``sitl``: it must run on a vehicle
with no simulator. The vehicle profile, the mixer, the frames conversions and the MAVLink
dialect live here so that ``sitl`` can share them.
"""

import os as _os

# MAVLink 2 everywhere. pymavlink reads MAVLINK20 when mavutil is first imported; setting it
# here (every sitl/companion/tools module imports this package first) means it is set before
# pymavlink is imported, instead of relying on pymavlink flipping the environment later.
_os.environ.setdefault("MAVLINK20", "1")
