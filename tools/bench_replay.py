"""``python -m tools.bench_replay``: how fast a recorded ``.tlog`` replays through the companion.

Owns: timing the whole command ``python -m companion --master LOG --vehicle PROFILE --dry-run
--events … --trace …`` (start-up included, as a user runs it) on the recorded real-autopilot logs
(``tests/data/**/*.tlog`` by default, ``--data DIR`` for others). The speed is the log's
span of record stamps (its recording's wall time, so the flight time it covers; a trimmed log's
cut is inside the span) over the wall time of the replay.

``--baseline DIR`` (a checkout with its own ``.venv``): DIR's companion and this tree's replay the
same logs in alternation, ``--repeat`` times each, so load from other processes hits both alike;
the medians and their ratio are printed. Beside the wall time, the replay's own CPU time (user +
system, of the child process): on a shared machine the wall time includes waiting for a core,
the CPU time does not.

Start-up: the same command on a log of the first record only (imports, the compiled kernel, the
outputs opened and closed: what every replay pays whatever its length), so the table's last
column is the speed after start-up (span over the time beyond it). ``--floor``: what parts of
it cost alone here: the interpreter, ``import numba`` (what a process without the ahead-of-time
kernels pays), the observer kernel with its imports, and all of the companion's imports. Must
not touch: the companion's code (only its command line).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from companion.mavlink.framer import iter_tlog
from tools.behaviour_check import PROFILE_BY_FOLDER, log_files

REPO = Path(__file__).resolve().parents[1]
US_PER_S = 1e6
DEFAULT_REPEAT = 3


def span_s(log: Path) -> float:
    """First to last record stamp of a tlog [s]."""
    recs = list(iter_tlog(log.read_bytes()))
    return (recs[-1].t_usec - recs[0].t_usec) / US_PER_S if len(recs) > 1 else 0.0


def run_s(cmd: list[str], repo: Path, env: dict[str, str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system) of one command [s]."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=repo, env=env, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def replay_s(repo: Path, python: str, log: Path, out: Path, env: dict[str, str],
             profile: str | None = None) -> tuple[float, float]:
    """Wall time and CPU time of one replay command [s]."""
    cmd = [python, "-m", "companion", "--master", str(log),
           "--vehicle", profile or PROFILE_BY_FOLDER[log.parent.name],
           "--dry-run", "--events", str(out / "events.jsonl"), "--trace", str(out / "trace.csv")]
    return run_s(cmd, repo, env)


def first_record_log(log: Path, out: Path) -> Path:
    """A copy of ``log`` cut after its first record (a replay of it is the command's start-up)."""
    data = log.read_bytes()
    first = next(iter_tlog(data))
    cut = out / f"startup_{log.parent.name}_{log.name}"
    cut.write_bytes(data[:first.packet.end])
    return cut


#: ``--floor``'s commands: what any process that runs the compiled observer pays on this machine
FLOOR_COMMANDS = (
    ("the interpreter (python -c pass)", "pass"),
    ("import numba", "import numba"),
    ("the observer kernel (ahead of time where built) and its imports",
     "from companion.observers import compile_kernel; compile_kernel()"),
    ("the companion's imports (companion.app)", "import companion.app"),
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench_replay", description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", type=Path, default=None, help="an older checkout with its own .venv")
    ap.add_argument("--data", type=Path, default=None,
                    help="folder of <autopilot>/*.tlog (default tests/data)")
    ap.add_argument("--repeat", type=int, default=DEFAULT_REPEAT)
    ap.add_argument("--floor", action="store_true", help="also time the start-up floor's commands")
    args = ap.parse_args(argv)
    logs = log_files(REPO, args.data or REPO / "tests" / "data")
    if not logs:
        print("bench_replay: no logs found", file=sys.stderr)
        return 1
    variants = [("current", REPO, sys.executable)]
    if args.baseline is not None:
        base = args.baseline.resolve()
        variants.insert(0, ("baseline", base, str(base / ".venv" / "bin" / "python")))
    with tempfile.TemporaryDirectory(prefix="bench_replay_") as tmp:
        out = Path(tmp)
        times: dict[tuple[str, Path], list[tuple[float, float]]] = {}
        startup: dict[tuple[str, Path], list[tuple[float, float]]] = {}
        cuts = {log: first_record_log(log, out) for log in logs}
        for _ in range(args.repeat):
            for log in logs:
                for label, repo, python in variants:
                    env = dict(os.environ, PYTHONPATH=str(repo))
                    times.setdefault((label, log), []).append(replay_s(repo, python, log, out, env))
                    startup.setdefault((label, log), []).append(
                        replay_s(repo, python, cuts[log], out, env, PROFILE_BY_FOLDER[log.parent.name]))
        for what, k in (("wall", 0), ("CPU", 1)):
            print(f"{what + ' time, median of ' + str(args.repeat):34s} {'span':>7s}  "
                  + "  ".join(f"{label + ': whole, start-up, after it':>40s}" for label, _, _ in variants)
                  + ("   ratio" if len(variants) == 2 else ""))
            totals = {label: 0.0 for label, _, _ in variants}
            span_total = 0.0
            for log in logs:
                span = span_s(log)
                span_total += span
                cells, meds = [], []
                for label, _, _ in variants:
                    med = statistics.median(t[k] for t in times[(label, log)])
                    up = statistics.median(t[k] for t in startup[(label, log)])
                    totals[label] += med
                    meds.append(med)
                    after = f"{span / (med - up):7.0f}×" if med > up else f"{'—':>8s}"  # within the noise
                    cells.append(f"{med:6.2f} s {span / med:6.1f}×  {up:5.2f} s  {after}")
                ratio = f"   {meds[0] / meds[-1]:5.2f}" if len(variants) == 2 else ""
                print(f"{log.parent.name + '/' + log.name:34s} {span:6.1f}s  "
                      + "  ".join(f"{c:>40s}" for c in cells) + ratio)
            cells = [f"{totals[label]:6.2f} s {span_total / totals[label]:6.1f}×" for label, _, _ in variants]
            first, last = variants[0][0], variants[-1][0]
            ratio = f"   {totals[first] / totals[last]:5.2f}" if len(variants) == 2 else ""
            print(f"{'all (medians summed)':34s} {span_total:6.1f}s  " + "  ".join(f"{c:<40s}" for c in cells)
                  + ratio)
        if args.floor:
            print(f"start-up floor, median of {args.repeat} (wall s, CPU s)")
            for what, code in FLOOR_COMMANDS:
                cells = []
                for label, repo, python in variants:
                    env = dict(os.environ, PYTHONPATH=str(repo))
                    runs = [run_s([python, "-c", code], repo, env) for _ in range(args.repeat)]
                    cells.append(f"{label} {statistics.median(r[0] for r in runs):5.2f} "
                                 f"{statistics.median(r[1] for r in runs):5.2f}")
                print(f"  {what:62s} " + "   ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
