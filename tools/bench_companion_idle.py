"""``python -m tools.bench_companion_idle``: what the companion costs at real time, in % of a core.

Owns: one measurement of the companion as it flies: a real-time SITL (``python -m sitl serve
--speedup 1``, 100 Hz telemetry, the fault-free rectangle) and a companion writing its events,
trace and tlog and publishing on zenoh through one in-process router, as a fleet's pair does;
the companion's CPU (user + system, from ``/proc``) over a steady window after start-up, as a
share of one core, with the samples it received in that window.

``--no-sitl``: no autopilot at all, what a companion waiting for one costs. ``--no-zenoh``,
``--no-files``: without the router, or without the trace and the tlog.

``--baseline DIR`` (a checkout with its own ``.venv``, e.g. ``/work/baseline``): DIR's companion
and this tree's fly side by side at the same time (two SITLs of this tree, one per companion, on
distinct system ids and names), so load from other processes hits both alike; read the ratio.
One round's ratio is not enough to judge a ~10 % change: two copies of one tree side by side
(``--current`` the same checkout as ``--baseline``, an A/A) have read 0.83 here. ``--rounds N``
swaps the two slots (start order, system id) every other round and prints the median ratio.
Must not touch: the processes' flight code (only their command lines). Every process started
here is stopped here (SIGTERM, then SIGKILL), also on an error or Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from tools.fleet import proc_cpu_s
from tools.pair_processes import ChildProcess, free_udp_port
from tools.router import open_router

REPO = Path(__file__).resolve().parents[1]
#: sim seconds a flight lasts unless told (the window below plus start-up, with room to spare)
DEFAULT_DURATION_S = 60.0
#: CPU before this long after the SITL started is start-up (imports, kernels from the cache) [wall s]
DEFAULT_WARMUP_S = 12.0
#: the steady window the CPU is measured over [wall s]
DEFAULT_WINDOW_S = 40.0
SCENARIO = "rectangle_fault_free"
VEHICLE = "pelican"
#: the telemetry rate the companion asks for (its --stream-rate default) [Hz]
STREAM_HZ = 100.0
#: how long a companion may take to write its start event [wall s]
START_TIMEOUT_S = 120.0
POLL_S = 0.1
#: the companion's events file holds its ``start`` event once it listens
START_EVENT = '"start"'


class BenchError(RuntimeError):
    """A process of the benchmark failed to start or ended early."""


def start(name: str, cmd: list[str], cwd: Path, out: Path) -> ChildProcess:
    return ChildProcess(name, cmd, out, repo=cwd)


@dataclass
class Variant:
    """One companion under test: which checkout and interpreter, its pair's ids and files."""

    label: str
    repo: Path
    python: str
    sysid: int
    out: Path
    port: int = 0
    companion: ChildProcess | None = None
    sitl: ChildProcess | None = None
    cpu0_s: float = 0.0
    cpu1_s: float = 0.0
    samples0: int = 0
    samples1: int = 0
    wakes0: int = 0
    wakes1: int = 0
    #: the steady share of a core over the window (set by :func:`measure`)
    share: float = 0.0

    @property
    def events(self) -> Path:
        return self.out / "events.jsonl"

    def companion_cmd(self, router: str | None, files: bool = True) -> list[str]:
        cmd = [self.python, "-m", "companion", "--master", f"udpin:127.0.0.1:{self.port}",
               "--vehicle", VEHICLE, "--sysid", str(self.sysid), "--name", f"v{self.sysid}",
               "--events", str(self.events), "--stream-rate", f"{STREAM_HZ:g}"]
        if files:
            cmd += ["--trace", str(self.out / "trace.csv"), "--tlog", str(self.out / "companion.tlog")]
        cmd += ["--zenoh-connect", router] if router is not None else ["--no-zenoh"]
        return cmd

    def sitl_cmd(self, duration_s: float, router: str | None) -> list[str]:
        cmd = [sys.executable, "-m", "sitl", "serve", "--scenario", SCENARIO, "--vehicle", VEHICLE,
               "--out", f"udpout:127.0.0.1:{self.port}", "--speedup", "1", "--truth",
               "--sysid", str(self.sysid), "--name", f"v{self.sysid}", "--duration", f"{duration_s:g}"]
        if router is not None:
            cmd += ["--zenoh-connect", router, "--zenoh-truth"]
        return cmd

    def trace_rows(self) -> int:
        """Samples the companion processed so far (its trace's rows; the header line excluded)."""
        try:
            with open(self.out / "trace.csv", "rb") as f:
                return max(0, sum(1 for _ in f) - 1)
        except OSError:
            return 0


def _wait_started(v: Variant) -> None:
    assert v.companion is not None
    deadline = time.monotonic() + START_TIMEOUT_S
    while True:
        if v.companion.popen.poll() is not None:
            raise BenchError(f"{v.label} companion exited ({v.companion.popen.returncode}) during start-up; "
                             f"see {v.out}/companion.stderr.log")
        try:
            if START_EVENT in v.events.read_text():
                return
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise BenchError(f"{v.label} companion wrote no start event within {START_TIMEOUT_S:g} s")
        time.sleep(POLL_S)


def main_thread_switches(pid: int) -> int:
    """Voluntary context switches of a process's main thread so far: its wake-ups from a wait."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("voluntary_ctxt_switches:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def _cpu(v: Variant) -> float:
    assert v.companion is not None
    cpu = proc_cpu_s(v.companion.popen.pid)
    if cpu is None:
        raise BenchError(f"{v.label} companion ended during the measurement; see {v.out}")
    return cpu


def stop_samples(v: Variant) -> int | None:
    """Samples the companion counted in all (its ``stop`` event), once it has stopped."""
    try:
        for line in v.events.read_text().splitlines():
            ev = json.loads(line)
            if ev.get("type") == "stop":
                return int(ev["samples"])
    except (OSError, ValueError, KeyError):
        return None
    return None


def measure(variants: list[Variant], duration_s: float, warmup_s: float, window_s: float,
            zenoh: bool, files: bool = True, sitl: bool = True) -> None:
    """Fly every variant at once; fills each one's CPU and sample counts over the window."""
    router_session = None
    router: str | None = None
    if zenoh:
        router_session, endpoints = open_router()
        router = endpoints[0]
    try:
        for v in variants:
            v.port = free_udp_port()
            v.companion = start("companion", v.companion_cmd(router, files), v.repo, v.out)
        for v in variants:
            _wait_started(v)
        for v in variants:
            if sitl:
                v.sitl = start("sitl", v.sitl_cmd(duration_s, router), REPO, v.out)
        time.sleep(warmup_s)
        for v in variants:
            v.cpu0_s, v.samples0 = _cpu(v), v.trace_rows()
            v.wakes0 = main_thread_switches(v.companion.popen.pid)  # type: ignore[union-attr]
        t0 = time.monotonic()
        time.sleep(window_s)
        for v in variants:
            v.cpu1_s, v.samples1 = _cpu(v), v.trace_rows()
            v.wakes1 = main_thread_switches(v.companion.popen.pid)  # type: ignore[union-attr]
        wall_s = time.monotonic() - t0
    finally:
        for v in variants:
            for child in (v.sitl, v.companion):
                if child is not None:
                    child.stop()
        if router_session is not None:
            router_session.close()
    for v in variants:
        v.share = (v.cpu1_s - v.cpu0_s) / wall_s
        if not sitl:
            rate = "no autopilot"
        elif files:
            rate = f"{(v.samples1 - v.samples0) / wall_s:6.1f} samples/s in the window"
        else:
            rate = f"{stop_samples(v)} samples in all"
        wakes = (v.wakes1 - v.wakes0) / wall_s
        print(f"{v.label:9s} companion {100 * v.share:5.2f} % of a core   {rate}   "
              f"main thread {wakes:5.0f} wake-ups/s   ({v.cpu1_s - v.cpu0_s:.2f} CPU s in {wall_s:.1f} s)")
        (v.out / "idle.json").write_text(json.dumps({"share_of_core": v.share, "wakeups_per_s": wakes,
                                                      "wall_s": wall_s}))


def round_variants(k: int, labelled: list[tuple[str, Path, str]], root: Path) -> list[Variant]:
    """Round ``k``'s variants: every other round the other one starts first and gets the other
    system id, so what the slot costs (start order, which SITL the router served first, which
    core the scheduler put whom on) falls on each tree alike over the rounds."""
    order = labelled if k % 2 == 0 else labelled[::-1]
    out = [Variant(label, repo, python, i + 1, root / f"round{k}" / label)
           for i, (label, repo, python) in enumerate(order)]
    for v in out:
        v.out.mkdir(parents=True, exist_ok=True)
    return out


def summarise(rounds: list[list[Variant]]) -> None:
    """Each tree's median share over the rounds, and the median of the rounds' ratios."""
    shares: dict[str, list[float]] = {}
    for variants in rounds:
        for v in variants:
            shares.setdefault(v.label, []).append(v.share)
    for label, xs in shares.items():
        print(f"{label:9s} median {100 * statistics.median(xs):5.2f} % of a core over {len(xs)} round(s): "
              + ", ".join(f"{100 * x:.2f}" for x in xs))
    if {"baseline", "current"} <= shares.keys():
        ratios = [c / b for b, c in zip(shares["baseline"], shares["current"], strict=True) if b > 0]
        if ratios:
            print("ratio current / baseline per round: " + ", ".join(f"{r:.2f}" for r in ratios)
                  + f"; median {statistics.median(ratios):.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench_companion_idle",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", type=Path, default=None,
                    help="an older checkout with its own .venv: its companion flies beside this tree's")
    ap.add_argument("--current", type=Path, default=None,
                    help="fly this checkout's companion as 'current' (default: this tree; an A/A check)")
    ap.add_argument("--warmup", type=float, default=DEFAULT_WARMUP_S, metavar="S")
    ap.add_argument("--window", type=float, default=DEFAULT_WINDOW_S, metavar="S")
    ap.add_argument("--no-zenoh", action="store_true", help="no router, no zenoh flags")
    ap.add_argument("--no-files", action="store_true", help="no trace and no tlog (the events file stays)")
    ap.add_argument("--no-sitl", action="store_true",
                    help="no autopilot at all: what a companion waiting for one costs")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the runs' files here")
    ap.add_argument("--rounds", type=int, default=1,
                    help="rounds, the two trees' slots swapped every other round (the median ratio)")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds must be at least 1, got {args.rounds}")
    duration_s = max(DEFAULT_DURATION_S, args.warmup + args.window + DEFAULT_WARMUP_S)
    with tempfile.TemporaryDirectory(prefix="bench_idle_") as tmp:
        root = args.keep or Path(tmp)
        labelled: list[tuple[str, Path, str]] = []
        if args.baseline is not None:
            base = args.baseline.resolve()
            labelled.append(("baseline", base, str(base / ".venv" / "bin" / "python")))
        cur = args.current.resolve() if args.current is not None else REPO
        python = sys.executable if args.current is None else str(cur / ".venv" / "bin" / "python")
        labelled.append(("current", cur, python))
        rounds: list[list[Variant]] = []
        for k in range(args.rounds):
            variants = round_variants(k, labelled, root)
            if args.rounds > 1:
                print(f"round {k + 1} of {args.rounds}: {', '.join(v.label for v in variants)} (start order)")
            try:
                measure(variants, duration_s, args.warmup, args.window, not args.no_zenoh,
                        not args.no_files, not args.no_sitl)
            except BenchError as exc:
                print(f"bench_companion_idle: {exc}", file=sys.stderr)
                return 1
            rounds.append(variants)
        summarise(rounds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
