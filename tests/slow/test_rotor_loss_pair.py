"""The real pair (SITL and companion as processes over loopback UDP) with a rotor switched off in a
10 m hover: the companion rates it ROTOR_LOST from the ESC_STATUS speeds and commands the SITL's
rotor-loss landing, which lands it ≤ 1 m/s and disarms. Also the isolation time, onset → the
command received by the SITL (sim ms), which must stay within the measured survivable 0.056 s
(docs/rotor_loss.md §7).

The speedup is low on purpose: the companion's wall-clock latency is speedup × as much sim time,
and the isolation budget is tens of milliseconds of sim time.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tools.pair import iter_tlog

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "integration"))
from companion_pair import REPO, run_pair  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.integration]

SCENARIO = REPO / "sitl" / "scenarios" / "rotor_loss_hover.toml"
ONSET_MS = 10_000
#: 10 s hover, ~20 s descent at 0.5 m/s, a little after the touchdown
DURATION_S = 33.0
SPEEDUP = 2.0
#: the longest isolation from 10 m that the Pelican survives (docs/rotor_loss.md §7) [ms]
SURVIVABLE_ISOLATION_MS = 56
#: below this altitude the vehicle is taken as down (the touchdown speed is the last one above)
DOWN_M = 0.05


@dataclass
class PairLanding:
    command_ms: int  # the first frame the SITL sent after it took the command (an upper bound)
    rated_ms: int  # the sample the companion rated ROTOR_LOST at
    touchdown_speed_m_s: float
    crashed: bool
    disarmed: bool
    events: list[dict[str, Any]]


def fly_pair(tmp: Path, rotor: int, seed: int) -> PairLanding:
    text = SCENARIO.read_text()
    text = re.sub(r"(\[\[faults\]\][^\[]*?rotor = )1", rf"\g<1>{rotor}", text)
    path = tmp / f"rotor_loss_{rotor}.toml"
    path.write_text(text)
    run = run_pair(tmp / "run", str(path), speedup=SPEEDUP, duration_s=DURATION_S,
                   sitl_args=("--seed", str(seed)))
    command_ms = -1
    said = False
    last_attitude_ms = -1
    touchdown_speed = float("nan")
    crashed = False
    armed = True
    for m, from_ap in iter_tlog(run.out / "companion.tlog", ("ATTITUDE", "STATUSTEXT", "FTC_SIM_TRUTH",
                                                              "HEARTBEAT")):
        if not from_ap:
            continue
        t = m.get_type()
        if t == "STATUSTEXT" and "spinning descent" in m.text:
            said = True
        elif t == "ATTITUDE":
            last_attitude_ms = int(m.time_boot_ms)
            if said and command_ms < 0:
                command_ms = last_attitude_ms
        elif t == "FTC_SIM_TRUTH":
            crashed = crashed or bool(m.crashed)
            if -m.position_ned[2] > DOWN_M:
                touchdown_speed = float(m.velocity_ned[2])
        elif t == "HEARTBEAT" and last_attitude_ms > ONSET_MS:
            armed = bool(m.base_mode & 128)
    rated = [e for e in run.events if e["type"] == "rotor_lost"]
    return PairLanding(command_ms, int(rated[0]["t_boot_ms"]) if rated else -1, touchdown_speed, crashed,
                       not armed, run.events)


@pytest.mark.parametrize(("rotor", "seed"), [(1, 1), (3, 2)])
def test_the_companion_isolates_a_lost_rotor_and_the_sitl_lands_it(tmp_path: Path, rotor: int,
                                                                    seed: int) -> None:
    out = fly_pair(tmp_path, rotor, seed)
    lost = [e for e in out.events if e["type"] == "rotor_lost"]
    assert len(lost) == 1 and lost[0]["rotor"] == rotor and lost[0]["source"] == "esc speed"
    sev = [e for e in out.events if e["type"] == "severity"]
    assert sev[-1]["level"] == "ROTOR_LOST"
    assert not [e for e in out.events if e["type"] == "command_failed"]
    assert out.command_ms > ONSET_MS, "the SITL never took the command"
    isolation_ms = out.command_ms - ONSET_MS
    print(f"rotor {rotor} seed {seed}: rated at +{out.rated_ms - ONSET_MS} ms, "
          f"command taken by +{isolation_ms} ms, touchdown {out.touchdown_speed_m_s:.2f} m/s")
    assert isolation_ms <= SURVIVABLE_ISOLATION_MS
    assert not out.crashed and out.disarmed
    assert 0.0 < out.touchdown_speed_m_s <= 1.0
