"""Stream negotiation and the stream check: are the telemetry streams arriving at their rates?

Owns: counting telemetry per message id on the autopilot's clock (:class:`StreamMonitor`) and
the one stream check for every plugin (:class:`StreamCheck`): a first look after a window,
SET_MESSAGE_INTERVAL for what is slow (unless a plugin handed its own table, which is requested
once and judged stream by stream), a second look that reports each stream ok / slow / missing /
refused. Must not touch: sockets, frame assembly, which autopilot this is (a plugin's table
says what it expects).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from companion.adapters.base import AutopilotIdentity, CommandChannel, CommandOutcome
from companion.link.records import MS_PER_S, US_PER_S, LinkEvent
from companion.link.transport import (
    MSG_ACTUATOR_OUTPUT_STATUS,
    MSG_ATTITUDE,
    MSG_LOCAL_POSITION_NED,
    MSG_SERVO_OUTPUT_RAW,
)
from companion.mavlink.dialect import mavftc

#: A command refusal: the stream's status is ``refused`` rather than slow or missing.
_REFUSED = (CommandOutcome.DENIED, CommandOutcome.UNSUPPORTED, CommandOutcome.FAILED)


#: The messages of a frame that make a sample (:meth:`StreamMonitor.note_frame`)
_FRAME_PARTS = (MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_ACTUATOR_OUTPUT_STATUS)


class StreamMonitor:
    """Counts telemetry per message id in autopilot time, to check requested rates."""

    def __init__(self) -> None:
        self.first_ms: dict[int, int] = {}
        self.last_ms: dict[int, int] = {}
        self.count: dict[int, int] = {}

    def note(self, msg_id: int, t_ms: int) -> None:
        if msg_id not in self.first_ms:
            self.first_ms[msg_id] = t_ms
            self.count[msg_id] = 0
        self.count[msg_id] += 1
        self.last_ms[msg_id] = t_ms

    def note_frame(self, t_ms: int) -> None:
        """:meth:`note` of a whole frame's parts (ATTITUDE, LOCAL_POSITION_NED,
        ACTUATOR_OUTPUT_STATUS) at ``t_ms``: the steady path's one call per sample."""
        count, last = self.count, self.last_ms
        for msg_id in _FRAME_PARTS:
            if msg_id in count:
                count[msg_id] += 1
                last[msg_id] = t_ms
            else:
                self.note(msg_id, t_ms)

    def rate_hz(self, msg_id: int) -> float:
        n = self.count.get(msg_id, 0)
        if n < 2:
            return 0.0
        span_ms = self.last_ms[msg_id] - self.first_ms[msg_id]
        return MS_PER_S * (n - 1) / span_ms if span_ms > 0 else 0.0

    def reset(self) -> None:
        self.first_ms.clear()
        self.last_ms.clear()
        self.count.clear()


class StreamCheck:
    """The stream check of one link (see the module docstring); phases: first look, re-check, done."""

    FIRST_LOOK, RECHECK, DONE = 0, 1, 2

    def __init__(self, monitor: StreamMonitor, default_rate_hz: float, ok_fraction: float,
                 window_s: float) -> None:
        self.monitor = monitor
        self.default_rate_hz = default_rate_hz
        self.ok_fraction = ok_fraction
        self.window_s = window_s
        #: False once a plugin has handed its own table (:meth:`request_rates`): then only what
        #: arrives is checked, against it.
        self.request_streams = True
        #: Expected rate per message id (Hz) where a plugin asked for one; the others are judged
        #: against ``default_rate_hz``.
        self.expected_rates_hz: dict[int, float] = {}
        self._outcomes: dict[int, CommandOutcome] = {}
        self.phase = self.FIRST_LOOK
        #: Both looks taken (a plain attribute: the link reads it once per poll)
        self.done = False
        self._check_at_s: float | None = None

    @property
    def due_s(self) -> float:
        """When (link clock) :meth:`check` next has something to do (``math.inf``: never)."""
        if self.done or self._check_at_s is None:
            return math.inf
        return self._check_at_s

    def restart(self, now_s: float) -> None:
        """The autopilot was (re)found: count afresh and look after a window."""
        self.monitor.reset()
        self.phase = self.FIRST_LOOK
        self.done = False
        self._check_at_s = now_s + self.window_s

    def request_rates(self, rates_hz: Mapping[int, float], autopilot: AutopilotIdentity,
                      commands: CommandChannel, now_s: float) -> None:
        """A plugin's stream table: ask for each message at its rate (one queued command each,
        submitted even when nothing can be sent so the log shows them) and judge each stream
        against its own rate from now on."""
        self.request_streams = False
        self.expected_rates_hz = dict(rates_hz)
        for msg_id, rate_hz in rates_hz.items():
            def done(result: CommandOutcome, msg_id: int = msg_id) -> None:
                self._outcomes[msg_id] = result

            commands.submit(mavftc.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, US_PER_S / rate_hz),
                            autopilot.system_id, autopilot.component_id, now_s, on_done=done)

    def check(self, now: float, autopilot: AutopilotIdentity, commands: CommandChannel, can_send: bool,
              t_ms: int, events: list[LinkEvent]) -> None:
        if self._check_at_s is None or now < self._check_at_s or self.phase >= self.DONE:
            return
        monitor = self.monitor
        default_hz = self.default_rate_hz
        table = self.expected_rates_hz
        actuator, other = MSG_ACTUATOR_OUTPUT_STATUS, MSG_SERVO_OUTPUT_RAW
        if actuator not in monitor.count:
            actuator, other = other, actuator
        # The actuator outputs are one stream in either message (PX4 answers a SERVO_OUTPUT_RAW
        # request with ACTUATOR_OUTPUT_STATUS): the one arriving is judged, at either's rate.
        expected = {MSG_ATTITUDE: table.get(MSG_ATTITUDE, default_hz),
                    MSG_LOCAL_POSITION_NED: table.get(MSG_LOCAL_POSITION_NED, default_hz),
                    actuator: table.get(actuator, table.get(other, default_hz))}
        for mid, hz in table.items():
            if mid not in expected and mid != other:
                expected[mid] = hz
        ok_fraction = self.ok_fraction
        if self.phase == self.FIRST_LOOK:
            want = default_hz
            for mid in expected:
                if monitor.rate_hz(mid) < want * ok_fraction and can_send and self.request_streams:
                    commands.submit(mavftc.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, US_PER_S / want),
                                    autopilot.system_id, autopilot.component_id, now)
                    events.append(LinkEvent("stream", t_ms, {
                        "message": mavftc.mavlink_map[mid].msgname, "status": "requested",
                        "rate_hz": round(monitor.rate_hz(mid), 2), "requested_hz": want,
                    }))
            monitor.reset()
            self.phase = self.RECHECK
            self._check_at_s = now + self.window_s
            return
        for mid, want in expected.items():
            r = monitor.rate_hz(mid)
            if r >= want * ok_fraction:
                status = "ok"
            elif self._outcomes.get(mid) in _REFUSED:
                status = "refused"
            else:
                status = "missing" if r == 0.0 else "slow"
            events.append(LinkEvent("stream", t_ms, {
                "message": mavftc.mavlink_map[mid].msgname, "status": status, "rate_hz": round(r, 2),
                "expected_hz": want,
            }))
        self.phase = self.DONE
        self.done = True


__all__ = ["StreamCheck", "StreamMonitor"]
