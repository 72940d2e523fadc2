"""Pacing of the SITL's loop against the wall clock (``--speedup``), and the loop's statistics.

Owns: where the loop should be in wall time (``anchor_wall + (sim_s - anchor_sim) / speedup``),
deadline misses (a control period finished later than its wall deadline plus a slack: counted and
reported, never hidden), re-anchoring after a large lag instead of bursting to catch up, and the
wait: one ``select`` on the link sockets until a wake-up time or input, whichever comes first
(no polling). Must not touch: the simulator, messages, links beyond their file descriptors.
"""

from __future__ import annotations

import dataclasses
import select
import time
from collections.abc import Callable
from dataclasses import dataclass

#: a control period finished this much later than its wall deadline is a miss
DEADLINE_SLACK_S = 0.005
#: behind by more than this: count a resync and re-anchor pacing instead of bursting to catch up
RESYNC_LAG_S = 0.5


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

    def account(self, now: float, sim_s: float, st: LoopStats) -> float:
        """A control period that ended at wall time ``now`` with the simulation at ``sim_s``:
        count a miss, re-anchor when far behind. Returns the lag [s] (negative: ahead)."""
        lag = now - self.target(sim_s)
        if lag > DEADLINE_SLACK_S:
            st.deadline_misses += 1
        if lag > st.max_lag_s:
            st.max_lag_s = lag
        self.resync_if_far_behind(now, sim_s, st)
        return lag

    def resync_if_far_behind(self, now: float, sim_s: float, st: LoopStats) -> None:
        """Re-anchor at ``now`` if the simulation at ``sim_s`` is more than RESYNC_LAG_S behind,
        so the loop goes on from here instead of bursting through the lost time."""
        if now - self.target(sim_s) > RESYNC_LAG_S:
            st.resyncs += 1
            self.anchor(now, sim_s)

    def sleep(self, wake_s: float, fds: list[int]) -> bool:
        """Block until wall time ``wake_s`` or until a socket of ``fds`` is readable: True if one is.

        One ``select`` (no polling); the time blocked counts into :attr:`slept_s`.
        """
        now = self.clock()
        left = wake_s - now
        if left <= 0.0:
            return False
        ready = False
        if fds:
            try:
                ready = bool(select.select(fds, [], [], left)[0])
            except (OSError, ValueError):
                time.sleep(left)
        else:
            time.sleep(left)
        self.slept_s += self.clock() - now
        return ready


__all__ = ["DEADLINE_SLACK_S", "RESYNC_LAG_S", "LoopStats", "Pacer"]
