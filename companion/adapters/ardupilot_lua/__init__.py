"""Data package: the ArduPilot Lua script ``mavftc_mix.lua`` and its parameter file
``mavftc_mix.parm``, installed with the wheel so that a user can copy them onto a vehicle
(docs/real_autopilots.md). Holds no Python code; nothing imports from it."""
