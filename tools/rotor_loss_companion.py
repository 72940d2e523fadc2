"""``python -m tools.rotor_loss_companion``: the companion isolates a lost rotor and commands the
rotor-loss landing, in process, over seeds and rotors; the isolation time it achieves.

Owns: the lock-step run of the offline simulator (:func:`sitl.offline.run`) and the companion's
core (:class:`companion.supervisor.FtcCore`, the Pelican's bounds) at the telemetry rate — each
output sample becomes the :class:`~companion.samples.Sample` the link would build (the sensors'
noisy measurement, the commanded ω², the ESCs' speeds or none), and a RotorLossLand the core
decides starts the SITL's law (``Simulator.start_rotor_loss``) at the next control tick, as the
SITL's command handler does — and the table of the outcome (isolation time = onset → command,
touchdown, crash, disarm). What it leaves out: the link's transport and the MAVLink round trip
(tests/slow/test_rotor_loss_pair.py flies the real pair). Must not touch: the simulator's or the
companion's internals; it never reads the simulator's truth (the samples are what telemetry
carries). Output goes to stdout; nothing is committed.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from companion.bounds import load_bounds
from companion.samples import AckResult, CommandAck, Sample
from companion.supervisor import FtcCore, RotorLossLand
from sitl.offline import run
from sitl.scenario import Scenario
from sitl.sim import EventKind, Simulator
from tools.rotor_loss import HOVER_ONSET_S, scenario

MS_PER_S = 1000.0


@dataclass(frozen=True)
class CompanionLanding:
    rotor: int
    seed: int
    with_esc: bool
    isolation_ms: float  # onset → the command (NaN: never commanded)
    source: str  # the rule that rated the rotor lost
    commanded_rotor: int
    landed: bool
    crashed: bool
    disarmed: bool
    touchdown_speed_m_s: float


class InProcessCompanion:
    """Each output sample → FtcCore → (a RotorLossLand) → the Simulator; see the module docstring."""

    def __init__(self, sc: Scenario, with_esc: bool) -> None:
        self.core = FtcCore(sc.vehicle, load_bounds("pelican", sc.vehicle))
        self.mixer = self.core.observers.mixer
        self.with_esc = with_esc
        self.command_s = math.nan
        self.commanded_rotor = 0

    def __call__(self, sim: Simulator) -> None:
        m = sim.measurement()
        t_ms = round(sim.time_s * MS_PER_S)
        w2 = tuple(float(v) for v in sim.rotor_cmd_omega_sq)
        speeds = (tuple(math.sqrt(v) for v in sim.rotor_omega_sq_effective) if self.with_esc else None)
        s = Sample(t_ms, m.pos_m, m.vel_m_s, m.euler_rad, m.rates_rad_s, w2, self.mixer.forward(w2),
                   bool(sim.on_ground), bool(sim.armed), None, speeds)
        res = self.core.step(s)
        for a in res.actions:
            if isinstance(a, RotorLossLand):
                # what the SITL's command handler does: start the law once, answer ACCEPTED
                if sim.rotor_loss is None and sim.armed:
                    sim.start_rotor_loss(a.rotor, a.speed_m_s)
                    self.command_s = sim.time_s
                    self.commanded_rotor = a.rotor
                self.core.on_ack(CommandAck(a.command_id, AckResult.ACCEPTED, t_ms))


def fly(rotor: int, seed: int, with_esc: bool, height_m: float = 10.0) -> CompanionLanding:
    base = scenario("pelican", rotor, height_m, 0.0, seed, rectangle=False)
    # no offline stand-in: the companion commands
    sc = base.replace(rotor_loss=dataclasses.replace(base.rotor_loss, command_rotor=0))
    comp = InProcessCompanion(sc, with_esc)
    tr = run(sc, on_output=comp, stop_on_crash=True)
    kinds = [e.kind for e in tr.events]
    td = [e for e in tr.events if e.kind == EventKind.TOUCHDOWN]
    crashed = EventKind.CRASH in kinds
    lost = comp.core.rotor_loss
    return CompanionLanding(rotor, seed, with_esc, (comp.command_s - HOVER_ONSET_S) * MS_PER_S, lost.source,
                            comp.commanded_rotor, bool(td) and not crashed, crashed,
                            EventKind.DISARMED in kinds, float(td[0].detail.split()[2]) if td else math.nan)


def table(rows: Sequence[CompanionLanding]) -> str:
    out = ["| rotor | seed | ESC speeds | rated by | isolation [ms] | commanded rotor | landed | crashed "
           "| disarmed | touchdown [m/s] |", "|---|---|---|---|---|---|---|---|---|---|"]
    out += [f"| {r.rotor} | {r.seed} | {'yes' if r.with_esc else 'no'} | {r.source or '-'} | "
            f"{r.isolation_ms:.0f} | {r.commanded_rotor} | {r.landed} | {r.crashed} | {r.disarmed} | "
            f"{r.touchdown_speed_m_s:.2f} |" for r in rows]
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.rotor_loss_companion", description=__doc__)
    p.add_argument("--rotors", default="1,2,3,4")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--no-esc", action="store_true", help="no ESC speeds: the effectiveness rule only")
    a = p.parse_args(argv)
    rows = [fly(int(k), seed, not a.no_esc) for k in a.rotors.split(",") for seed in range(1, a.seeds + 1)]
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
