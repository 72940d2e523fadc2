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
    recording), e.g. to command the simulator as a test or a supervisor would."""
    sim = Simulator(scenario, rng)
    rec = TraceRecorder(scenario.name)
    every = scenario.rates.physics_hz // scenario.rates.output_hz
    n = scenario.n_ticks
    step = sim.step
    rec.record(sim)
    done = 0
    # the companion's rotor-loss command in a run without a companion (Scenario.rotor_loss), on
    # the first output sample at or after its time
    rl_cmd_s = scenario.rotor_loss_command_s
    rl_cmd_tick = None if rl_cmd_s is None else round(rl_cmd_s * scenario.rates.physics_hz)
    while done < n:
        if rl_cmd_tick is not None and sim.tick >= rl_cmd_tick:
            sim.start_rotor_loss(scenario.rotor_loss.command_rotor)
            rl_cmd_tick = None
        chunk = min(every, n - done)
        for _ in range(chunk):
            step()
        done += chunk
        if sim.tick % every == 0:
            rec.record(sim)
        rec.add_events(sim)
        if on_output is not None:
            on_output(sim)
        if stop_on_crash and sim.crashed:
            break
    rec.add_events(sim)
    return rec.finish()
