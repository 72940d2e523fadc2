"""The model both sides share: what a vehicle is and the laws both the simulator and the companion run.

Owns: strict TOML config loading (:mod:`.config`), vehicle profiles (:mod:`.vehicle`, shipped
TOMLs in ``profiles/``), control allocation (:mod:`.mixer`), the one frames conversion
(:mod:`.frames`). Pure math and data: no sockets, clocks or files beyond reading a profile.
``sitl`` may import this package (and :mod:`companion.mavlink`, :mod:`companion.telemetry`) and
nothing else of ``companion``; nothing here imports the companion's flight stack.
"""
