"""The MAVLink parameter protocol on the SITL's links: PARAM_REQUEST_LIST / _READ / PARAM_SET.

Owns: answering those messages with PARAM_VALUE from the :class:`sitl.params.ParamTable`, sending a
requested list in bursts (``PARAM_BURST`` per control period and link, so a list never floods the
loop), the per-link integer encoding (a C cast, as ArduPilot; or bytewise, PX4 style, once a
link's client sets an integer that way), and telling every link the value a PARAM_SET left.
Must not touch: which parameters exist or what setting one does (:mod:`sitl.params` and the
``on_set`` hooks), sockets (:mod:`sitl.links`), routing, pacing.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Any

from companion.mavlink.dialect import mavftc
from sitl.links import Link
from sitl.modes import SEV_WARNING
from sitl.params import REAL32, ParamError, ParamTable, decode_param_id
from sitl.telemetry import STATUSTEXT_LEN

#: PARAM_VALUEs of a PARAM_REQUEST_LIST sent per control period (per link)
PARAM_BURST = 8
#: the smallest normal float32: an int32's bit pattern below 2^23 reads as a denormal
FLOAT32_MIN_NORMAL = 1.1754943508222875e-38


#: MAV_PARAM_TYPE_UINT8 .. MAV_PARAM_TYPE_INT64: the integer encodings a client may use
INTEGER_PARAM_TYPES = range(mavftc.MAV_PARAM_TYPE_UINT8, mavftc.MAV_PARAM_TYPE_INT64 + 1)


def type_fits(is_int: bool, param_type: int) -> bool:
    """Whether a PARAM_SET's ``param_type`` fits a parameter: a float one takes REAL32 only; an
    integer one REAL32 (a C cast, ArduPilot style) or an integer type (bytewise, PX4 style)."""
    return param_type == REAL32 or (is_int and param_type in INTEGER_PARAM_TYPES)


def bytewise_int(value: float) -> int | None:
    """The int32 whose bytes this float carries, if it is plainly not a C-cast integer.

    A C cast always gives an integral float; a small int's bit pattern (|i| < 2^23) is a
    denormal float, so only denormals are read bytewise (0.5 stays a refused fraction).
    """
    if not math.isfinite(value) or value == round(value) or abs(value) >= FLOAT32_MIN_NORMAL:
        return None
    return int(struct.unpack("<i", struct.pack("<f", value))[0])


class ParamProtocol:
    """The parameter protocol of one autopilot over its links.

    ``count_error()`` counts a refused message in the link health; ``statustext(severity, text)``
    tells the operators why a set was refused or changed.
    """

    def __init__(self, params: ParamTable, links: list[Link], count_error: Callable[[], None],
                 statustext: Callable[[int, str], None]) -> None:
        self.params = params
        self.links = links
        self._count_error = count_error
        self._statustext = statustext

    def value_msg(self, name: str, link: Link) -> Any:
        v = self.params.value_msg(name)
        value = v.value
        if link.param_bytewise and v.param_type != REAL32:
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return mavftc.MAVLink_param_value_message(v.param_id.encode("ascii"), value, v.param_type,
                                                  v.count, v.index)

    def on_request_list(self, link: Link, msg: Any) -> None:
        if not link.param_queue:  # a repeated request while sending the list does not restart it
            link.param_queue = [s.name for s in self.params]

    def on_request_read(self, link: Link, msg: Any) -> None:
        try:
            v = self.params.read(msg.param_id, msg.param_index)
        except ParamError:
            return  # the protocol has no negative answer; the client times out
        link.send(self.value_msg(v.param_id, link))

    def on_set(self, link: Link, msg: Any) -> int:
        """Set a value; returns the PARAM_VALUEs sent (one per link; 0 when the set is refused)."""
        value = float(msg.param_value)
        name = decode_param_id(msg.param_id)
        if name in self.params and not type_fits(self.params.spec(name).is_int, msg.param_type):
            self._count_error()
            misfit = f"{name}: param_type {msg.param_type} does not fit"
            self._statustext(SEV_WARNING, misfit[:STATUSTEXT_LEN])
            link.send(self.value_msg(name, link))  # the protocol's refusal: the value unchanged
            return 1
        if name in self.params and self.params.spec(name).is_int and msg.param_type != REAL32:
            spec = self.params.spec(name)
            as_int = bytewise_int(value)
            if as_int is not None and spec.lo <= as_int <= spec.hi:
                # PX4-style (bytewise) integer encoding, as MAVSDK uses for non-ArduPilot
                # autopilots: answer this link the same way from now on
                link.param_bytewise = True
                value = float(as_int)
        try:
            v, why = self.params.handle_set(name, value)
        except ParamError as e:
            self._count_error()
            self._statustext(SEV_WARNING, str(e)[:STATUSTEXT_LEN])
            return 0
        if why is not None:
            self._count_error()
            self._statustext(SEV_WARNING, why[:STATUSTEXT_LEN])
        # the new (or unchanged) value goes to every link: all clients keep their caches right
        for other in self.links:
            other.send(self.value_msg(v.param_id, other))
        return len(self.links)

    def send_burst(self, link: Link) -> None:
        """The next PARAM_BURST values of a requested list, if one is being sent on ``link``."""
        if link.param_queue:
            burst, link.param_queue = link.param_queue[:PARAM_BURST], link.param_queue[PARAM_BURST:]
            for name in burst:
                link.send(self.value_msg(name, link))


__all__ = ["INTEGER_PARAM_TYPES", "PARAM_BURST", "ParamProtocol", "bytewise_int", "type_fits"]
