"""The companion's zenoh publishing off its loop: a bounded queue and one publishing thread.

Owns: handing what the FTC loop publishes (estimates, severity, events, status) to a thread
that calls the publisher (:mod:`companion.telemetry.publish`: encoding, decimation, the puts),
so that the loop never waits on zenoh; the queue's bound and what is dropped when it is full
(counted in :attr:`QueuedTelemetry.dropped`, never blocking). Must not touch: the link, the FTC
decisions, the payloads (the publisher's).

The thread wakes at :data:`PUBLISH_PERIOD_S` to publish the estimates queued since (the loop
only appends: one deque append per sample, no lock, no wake-up), and at once for the rare
messages a monitor should see without delay (severity, events, status). Order is kept: one
queue, one thread. The values handed over are immutable (tuples, numbers, an event dict that
the caller does not change after writing it), so the thread reads them without a lock.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from companion.telemetry.publish import StatusProvider, TelemetryPublisher

log = logging.getLogger(__name__)

#: How often the thread publishes what the loop queued (estimates: 50 Hz of vehicle time by
#: default, so five per wake-up) [s]
PUBLISH_PERIOD_S = 0.1
#: The queue's bound: a few seconds of estimates at 100 Hz; beyond it new items are dropped
#: (zenoh itself stalled or the thread starved), never waited for.
QUEUE_CAPACITY = 512
#: How long close() waits for the thread to publish what is left [s]
CLOSE_TIMEOUT_S = 2.0


class QueuedTelemetry:
    """A :class:`~companion.telemetry.publish.TelemetryPublisher` that publishes on its own thread.

    ``publish_*`` return True when the item was queued (not whether zenoh sent it: the
    publisher's own counters say that); ``close`` publishes what is queued, then closes the
    publisher.
    """

    def __init__(self, inner: TelemetryPublisher, *, period_s: float = PUBLISH_PERIOD_S,
                 capacity: int = QUEUE_CAPACITY) -> None:
        self._inner = inner
        self._period_s = period_s
        self._capacity = capacity
        self._queue: deque[tuple[Callable[..., Any], tuple[Any, ...]]] = deque()
        self._wake = threading.Condition()
        self._urgent = False
        self._closing = False
        #: items not queued because the queue was full
        self.dropped = 0
        #: items whose publishing raised (the publisher counts zenoh's own failures)
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="zenoh-publish", daemon=True)
        self._thread.start()

    # -- the publisher's interface -------------------------------------------------------
    @property
    def enabled(self) -> bool:
        return self._inner.enabled and not self._closing

    @property
    def vehicle(self) -> str:
        return self._inner.vehicle

    @property
    def locators(self) -> tuple[str, ...]:
        return self._inner.locators

    @property
    def inner(self) -> TelemetryPublisher:
        return self._inner

    def publish_estimate(self, t_boot_ms: int, f_hat: Iterable[float], rotor_f_hat: Iterable[float],
                         residual_norm: float) -> bool:
        return self._put(self._inner.publish_estimate, (t_boot_ms, tuple(f_hat), tuple(rotor_f_hat),
                                                        residual_norm), urgent=False)

    def publish_severity(self, t_boot_ms: int, level: Any, channel: Any, strategy: Any, *,
                         force: bool = False) -> bool:
        return self._put(self._severity, (t_boot_ms, level, channel, strategy, force), urgent=True)

    def publish_event(self, event: Mapping[str, Any] | Any) -> bool:
        return self._put(self._inner.publish_event, (event,), urgent=True)

    def publish_status(self, status: Mapping[str, Any] | Any | None = None) -> bool:
        return self._put(self._inner.publish_status, (status,), urgent=True)

    def publish_truth(self, t_boot_ms: int, u_fault: Iterable[float],
                      rotor_omega_sq_offset: Iterable[float], rotor_effectiveness: Iterable[float],
                      pos_m: Iterable[float], euler_rad: Iterable[float],
                      vel_m_s: Iterable[float] | None = None) -> bool:
        args = (t_boot_ms, tuple(u_fault), tuple(rotor_omega_sq_offset), tuple(rotor_effectiveness),
                tuple(pos_m), tuple(euler_rad), None if vel_m_s is None else tuple(vel_m_s))
        return self._put(self._inner.publish_truth, args, urgent=False)

    def set_status_provider(self, provider: StatusProvider | None) -> None:
        self._inner.set_status_provider(provider)  # called on zenoh's own thread, as before

    def close(self) -> None:
        """Publish what is queued, stop the thread, close the publisher. Idempotent."""
        with self._wake:
            if self._closing:
                return
            self._closing = True
            self._wake.notify()
        self._thread.join(CLOSE_TIMEOUT_S)
        self._inner.close()

    # -- the queue -----------------------------------------------------------------------
    def _severity(self, t_boot_ms: int, level: Any, channel: Any, strategy: Any, force: bool) -> None:
        self._inner.publish_severity(t_boot_ms, level, channel, strategy, force=force)

    def _put(self, fn: Callable[..., Any], args: tuple[Any, ...], *, urgent: bool) -> bool:
        if self._closing:
            return False
        if len(self._queue) >= self._capacity:
            self.dropped += 1
            return False
        self._queue.append((fn, args))
        if urgent:
            with self._wake:
                self._urgent = True
                self._wake.notify()
        return True

    def _run(self) -> None:
        queue = self._queue
        while True:
            with self._wake:
                if not self._urgent and not self._closing:
                    self._wake.wait(self._period_s)
                self._urgent = False
                closing = self._closing
            while queue:
                fn, args = queue.popleft()
                try:
                    fn(*args)
                except Exception as exc:  # a bad payload must cost its item, not the thread
                    self.errors += 1
                    if self.errors == 1:
                        log.warning("zenoh telemetry: publishing failed (%s); further failures are only "
                                    "counted", exc)
            if closing:
                return


__all__ = ["PUBLISH_PERIOD_S", "QUEUE_CAPACITY", "QueuedTelemetry"]
