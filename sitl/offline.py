"""The offline runner: a scenario from start to end as fast as the CPU allows, no network.

Owns: :func:`run` (scenario → :class:`sitl.trace.Trace`, recorded at the output rate).
Must not touch: sockets, wall-clock pacing, files (saving is the caller's choice).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sitl.scenario import Scenario
from sitl.sim import Simulator
from sitl.trace import Trace, TraceRecorder


def run(
    scenario: Scenario,
    rng: np.random.Generator | None = None,
    on_output: Callable[[Simulator], None] | None = None,
    stop_on_crash: bool = False,
) -> Trace:
    """Run ``scenario`` for its duration; ``on_output`` is called at each output sample (after
    recording), e.g. to command the simulator as a test or a supervisor would. ``stop_on_crash``
    ends the run at the first output sample after a crash."""
    sim = Simulator(scenario, rng, per_tick_kernels=False)
    rec = TraceRecorder(scenario.name)
    every = scenario.rates.physics_hz // scenario.rates.output_hz
    n = scenario.n_ticks
    rec.record(sim)
    # the companion's rotor-loss command in a run without a companion (Scenario.rotor_loss), on
    # the first output sample at or after its time
    rl_cmd_s = scenario.rotor_loss_command_s
    rl_cmd_tick = None
    if rl_cmd_s is not None:
        rl_cmd_tick = -(-round(rl_cmd_s * scenario.rates.physics_hz) // every) * every
    if on_output is None:
        # nothing looks between the output samples: the whole run in one call (two around the
        # rotor-loss command)
        if rl_cmd_tick is not None and rl_cmd_tick < n:
            sim.advance(rl_cmd_tick - sim.tick, rec, every, stop_on_crash)
            if not (stop_on_crash and sim.crashed):
                sim.start_rotor_loss(scenario.rotor_loss.command_rotor)
        if not (stop_on_crash and sim.crashed):
            sim.advance(n - sim.tick, rec, every, stop_on_crash)
    else:
        done = 0
        while done < n:
            if rl_cmd_tick is not None and sim.tick >= rl_cmd_tick:
                sim.start_rotor_loss(scenario.rotor_loss.command_rotor)
                rl_cmd_tick = None
            done += sim.advance(min(every, n - done), rec, every)
            rec.add_events(sim)
            on_output(sim)
            if stop_on_crash and sim.crashed:
                break
    rec.add_events(sim)
    return rec.finish()
