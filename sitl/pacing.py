"""Pacing of the SITL's loop against the wall clock (``--speedup``), and the loop's statistics.

Owns: where the loop should be in wall time (``anchor_wall + (sim_s - anchor_sim) / speedup``),
deadline misses (a control period finished later than its wall deadline plus a slack: counted and
reported, never hidden), re-anchoring after a large lag instead of bursting to catch up, and the
wait until the target in ``select`` on the link sockets, so input arriving meanwhile is handled
at once. Must not touch: the simulator, messages, links beyond their file descriptors.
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
    """Keeps sim time at ``speedup`` × wall time; ``on_input(deadline)`` handles input while it
    waits, and must return by that wall time (the pacing target).

    ``slept_s`` is the total time spent blocked (for the load figure in SYS_STATUS).
    """

    def __init__(self, clock: Callable[[], float], speedup: float,
                 on_input: Callable[[float], None]) -> None:
        self.clock = clock
        self.speedup = speedup
        self.on_input = on_input
        self.slept_s = 0.0
        self._anchor_wall = 0.0
        self._anchor_sim = 0.0

    def anchor(self, wall_s: float, sim_s: float) -> None:
        self._anchor_wall, self._anchor_sim = wall_s, sim_s

    def pace(self, now: float, sim_s: float, fds: list[int], st: LoopStats) -> None:
        """After a control period that ended at wall time ``now``: count a miss, resync, or wait."""
        target = self._anchor_wall + (sim_s - self._anchor_sim) / self.speedup
        lag = now - target
        if lag > DEADLINE_SLACK_S:
            st.deadline_misses += 1
        st.max_lag_s = max(st.max_lag_s, lag)
        if lag > RESYNC_LAG_S:
            st.resyncs += 1
            self.anchor(now, sim_s)
        elif lag < 0.0:
            self.slept_s += self.wait_until(target, fds)

    def wait_until(self, target: float, fds: list[int]) -> float:
        """Sleep until the pacing target; input arriving meanwhile is handled at once, until the target.

        Returns the time spent blocked. Handling input here, instead of returning early, keeps a
        flood from pulling sim time ahead of the wall clock.
        """
        blocked = 0.0
        while True:
            now = self.clock()
            left = target - now
            if left <= 0.0:
                return blocked
            if not fds:
                time.sleep(left)
                return blocked + left
            try:
                ready, _, _ = select.select(fds, [], [], left)
            except (OSError, ValueError):
                time.sleep(left)
                return blocked + left
            blocked += self.clock() - now
            if ready:
                self.on_input(target)


__all__ = ["DEADLINE_SLACK_S", "RESYNC_LAG_S", "LoopStats", "Pacer"]
