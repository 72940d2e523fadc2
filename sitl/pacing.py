"""Pacing of the SITL's loop against the wall clock (``--speedup``), and the loop's statistics.

Owns: where the loop should be in wall time (``anchor_wall + (sim_s - anchor_sim) / speedup``),
deadline misses (a control period finished later than its wall deadline plus a slack: counted and
reported, never hidden), re-anchoring after a large lag instead of bursting to catch up, and the
wait: one ``select`` on the link sockets until a wake-up time or input, whichever comes first
(no polling); the lockstep with the companion (:class:`Lockstep`: how far the simulation may run
ahead of what the companion has shown it processed). Must not touch: the simulator, messages,
links beyond their file descriptors.
"""

from __future__ import annotations

import dataclasses
import math
import select
import time
from collections.abc import Callable
from dataclasses import dataclass

#: a control period finished this much later than its wall deadline is a miss
DEADLINE_SLACK_S = 0.005
#: behind by more than this: count a resync and re-anchor pacing instead of bursting to catch up
RESYNC_LAG_S = 0.5
#: a companion that has shown no progress for this long [s wall] is not waited for until it
#: shows some again: it may be gone, and the companion-loss failsafe needs sim time to pass
LOCKSTEP_STALL_S = 1.0


@dataclass
class LoopStats:
    ticks: int = 0
    control_periods: int = 0
    deadline_misses: int = 0
    resyncs: int = 0
    max_lag_s: float = 0.0
    frames: int = 0
    msgs_out: int = 0
    msgs_in: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    cpu_s: float = 0.0
    busy_s: float = 0.0
    #: SETUP_SIGNING received on a link not marked secure (ignored)
    setup_signing_refused: int = 0

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0

    def summary(self) -> dict[str, float]:
        d: dict[str, float] = dataclasses.asdict(self)
        d["realtime_factor"] = self.realtime_factor
        d["cpu_fraction"] = self.cpu_s / self.wall_s if self.wall_s > 0 else 0.0
        d["msgs_out_per_s"] = self.msgs_out / self.wall_s if self.wall_s > 0 else 0.0
        return d


class Pacer:
    """Keeps sim time at ``speedup`` × wall time.

    ``slept_s`` is the total time spent blocked (for the load figure in SYS_STATUS).
    """

    def __init__(self, clock: Callable[[], float], speedup: float) -> None:
        self.clock = clock
        self.speedup = speedup
        self.slept_s = 0.0
        self._anchor_wall = 0.0
        self._anchor_sim = 0.0

    def anchor(self, wall_s: float, sim_s: float) -> None:
        self._anchor_wall, self._anchor_sim = wall_s, sim_s

    def target(self, sim_s: float) -> float:
        """The wall time at which the loop should be at ``sim_s``."""
        return self._anchor_wall + (sim_s - self._anchor_sim) / self.speedup

    def last_due_tick(self, now: float, from_tick: int, hz: int) -> int:
        """The last tick whose sim instant (``tick / hz``) is due at wall time ``now``, by
        :meth:`target` itself (so exactly as a loop asking tick by tick decides); ``from_tick - 1``
        if not even ``from_tick`` is. ``target`` is monotone in the tick (every operation in it
        rounds monotonically), so the inverse is a first guess and a few steps from it."""
        guess = math.floor((self._anchor_sim + (now - self._anchor_wall) * self.speedup) * hz)
        t = max(from_tick - 1, int(guess))
        while t >= from_tick and self.target(t / hz) > now:
            t -= 1
        while self.target((t + 1) / hz) <= now:
            t += 1
        return t

    def account(self, now: float, sim_s: float, st: LoopStats) -> float:
        """A control period that ended at wall time ``now`` with the simulation at ``sim_s``:
        count a miss, re-anchor when far behind. Returns the lag [s] (negative: ahead)."""
        lag = now - self.target(sim_s)
        if lag > DEADLINE_SLACK_S:
            st.deadline_misses += 1
        if lag > st.max_lag_s:
            st.max_lag_s = lag
        self._resync_if(lag, now, sim_s, st)
        return lag

    def resync_if_far_behind(self, now: float, sim_s: float, st: LoopStats) -> None:
        """Re-anchor at ``now`` if the simulation at ``sim_s`` is more than RESYNC_LAG_S behind,
        so the loop goes on from here instead of bursting through the lost time."""
        self._resync_if(now - self.target(sim_s), now, sim_s, st)

    def _resync_if(self, lag_s: float, now: float, sim_s: float, st: LoopStats) -> None:
        if lag_s > RESYNC_LAG_S:
            st.resyncs += 1
            self.anchor(now, sim_s)

    def sleep(self, wake_s: float, fds: list[int]) -> bool:
        """Block until wall time ``wake_s`` or until a socket of ``fds`` is readable: True if one is.

        One ``select`` (no polling); the time blocked counts into :attr:`slept_s`. A wake-up
        time already passed still looks at the sockets (without blocking): a loop that is
        always due must not stop reading its input.
        """
        now = self.clock()
        left = max(0.0, wake_s - now)
        ready = False
        if fds:
            try:
                ready = bool(select.select(fds, [], [], left)[0])
            except (OSError, ValueError):
                time.sleep(left)
        elif left > 0.0:
            time.sleep(left)
        self.slept_s += self.clock() - now
        return ready


class Lockstep:
    """``--lockstep-companion MS``: the simulation runs at most ``ahead_ms`` of sim time ahead of
    the newest autopilot time the companion has shown it processed (:meth:`seen`), the way
    ArduPilot's lockstep keeps physics and controller together: what the companion decides
    acts at the same flight time however fast the machine is. Off (``ahead_ms`` None) or before
    the companion's first stamp nothing is held. A companion silent for LOCKSTEP_STALL_S of wall
    time is not waited for until it shows progress again (``released``).

    Also without a hold, ``max_lag_ms`` is the largest lag seen between our clock and the
    companion's stamp at its arrival [ms sim time].
    """

    def __init__(self, ahead_ms: int | None) -> None:
        self.ahead_ms = ahead_ms
        #: the newest autopilot time [ms] the companion has shown it processed (None: none yet)
        self.companion_ms: int | None = None
        self.max_lag_ms = 0
        self.holds = 0
        self.held_s = 0.0
        self.released = 0
        self._progress_wall_s = 0.0
        self._holding_since_s: float | None = None
        self._released_at_ms: int | None = None

    def seen(self, stamp_ms: int, sim_ms: int, wall_s: float) -> bool:
        """The companion's message stamped ``stamp_ms`` arrived at our ``sim_ms``. False: a stamp
        ahead of our clock (no sample of ours), ignored."""
        if stamp_ms > sim_ms:
            return False
        self.max_lag_ms = max(self.max_lag_ms, sim_ms - stamp_ms)
        if self.companion_ms is None or stamp_ms > self.companion_ms:
            self.companion_ms = stamp_ms
            self._progress_wall_s = wall_s
        return True

    def hold(self, sim_ms: int, wall_s: float) -> bool:
        """Whether the simulation at ``sim_ms`` must wait for the companion now."""
        if self.ahead_ms is None or self.companion_ms is None or sim_ms < self.companion_ms + self.ahead_ms:
            self._end_hold(wall_s)
            return False
        if wall_s - self._progress_wall_s > LOCKSTEP_STALL_S:
            if self._released_at_ms != self.companion_ms:
                self._released_at_ms = self.companion_ms
                self.released += 1
            self._end_hold(wall_s)
            return False
        if self._holding_since_s is None:
            self._holding_since_s = wall_s
            self.holds += 1
        return True

    def hold_from_ms(self, wall_s: float) -> int | None:
        """The sim time [ms] from which :meth:`hold` holds at wall time ``wall_s`` (None: nothing
        is held, at any sim time)."""
        stalled = wall_s - self._progress_wall_s > LOCKSTEP_STALL_S
        if self.ahead_ms is None or self.companion_ms is None or stalled:
            return None
        return self.companion_ms + self.ahead_ms

    def release_at_s(self) -> float:
        """The wall time at which a hold ends if the companion shows nothing new."""
        return self._progress_wall_s + LOCKSTEP_STALL_S

    def _end_hold(self, wall_s: float) -> None:
        if self._holding_since_s is not None:
            self.held_s += wall_s - self._holding_since_s
            self._holding_since_s = None

    def summary(self) -> dict[str, float]:
        return {"companion_lag_max_ms": self.max_lag_ms, "lockstep_holds": self.holds,
                "lockstep_held_s": self.held_s, "lockstep_released": self.released}


__all__ = ["DEADLINE_SLACK_S", "LOCKSTEP_STALL_S", "RESYNC_LAG_S", "Lockstep", "LoopStats", "Pacer"]
