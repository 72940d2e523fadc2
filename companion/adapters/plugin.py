"""The autopilot plugin seam: one plugin per kind of autopilot, chosen once per link.

Owns: :class:`AutopilotPlugin` (what a plugin module supplies: how it recognises its autopilot,
the adapter that says actions to it, what the link must do with its outputs, its motor-model
parameters) and :class:`ActuatorFilter`. Must not touch: sockets, clocks, decisions; it names
no autopilot (each plugin module names its own: :mod:`companion.adapters.sitl`,
:mod:`~companion.adapters.ardupilot`, :mod:`~companion.adapters.px4`,
:mod:`~companion.adapters.monitor`; :mod:`~companion.adapters.registry` lists them).

How a plugin is chosen: by the autopilot's HEARTBEAT if a plugin recognises it there
(``by_heartbeat``: ArduPilot, PX4 have ids of their own); otherwise by what the autopilot says
about itself in AUTOPILOT_VERSION (``by_version``: the project's SITL); an autopilot nobody
recognises is monitored only. The link applies what the chosen plugin gives it and nothing else.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from companion.adapters.base import Adapter, AutopilotIdentity
from companion.autopilot_params import MotorModel
from companion.model.vehicle import VehicleProfile


class ActuatorFilter(Protocol):
    """Turns an autopilot's motor outputs [µs] into what its allocation commanded (e.g. PX4's
    stopped-motor hold); called once per actuator message with the vehicle's armed state."""

    def __call__(self, pwm_us: Sequence[float], armed: bool) -> Sequence[float]: ...


#: Builds the adapter for an identified autopilot: (identity, link, assume_accepted) → adapter.
#: ``link`` is :class:`companion.link.Link` (typed loosely: adapters see it through small views).
AdapterFactory = Callable[[AutopilotIdentity, Any, bool], Adapter]


@dataclass(frozen=True)
class AutopilotPlugin:
    """Everything autopilot-specific, from one plugin module (see the module docstring)."""

    name: str
    make_adapter: AdapterFactory
    #: Recognises the autopilot by its HEARTBEAT alone (None: never by heartbeat).
    by_heartbeat: Callable[[AutopilotIdentity], bool] | None = None
    #: Recognises the autopilot by its AUTOPILOT_VERSION message (None: never by version).
    by_version: Callable[[Any], bool] | None = None
    #: The autopilot's landed state lags lift-off and touchdown (and may stay IN_AIR after a
    #: flip): the link judges ground contact itself and watches for a vehicle lying flipped.
    judge_contact: bool = False
    #: A filter of the motor outputs, made per link for ``n_rotors`` (None: outputs as they are).
    actuator_filter: Callable[[int], ActuatorFilter] | None = None
    #: Motor-model parameters read at start (PARAM_REQUEST_READ by the adapter; a tlog's
    #: PARAM_VALUEs alike) and how they make a PWM map; () / None: the profile's map stands.
    motor_params: tuple[str, ...] = ()
    motor_model: Callable[[Mapping[str, float], VehicleProfile], MotorModel] | None = None
    #: Integer parameters arrive bytewise (the int's bytes in PARAM_VALUE's float), else C-cast.
    params_bytewise: bool = False


__all__ = ["ActuatorFilter", "AdapterFactory", "AutopilotPlugin"]
