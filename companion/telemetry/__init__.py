"""The zenoh telemetry plane both sides publish on: key space and payloads (:mod:`.schema`),
sessions and publishers (:mod:`.publish`).

Shared with ``sitl`` (which publishes the simulator's truth); must not touch MAVLink, the
observers or decisions.
"""
