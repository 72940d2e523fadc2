"""MAVLink as both sides speak it: the project's dialect (:mod:`.dialect`).

Owns: the dialect XML and its generated module. Shared with ``sitl``; must not touch the
companion's flight stack (observers, decisions) or any simulator code.
"""
