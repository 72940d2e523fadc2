"""``python -m tools.soak``: issue 12 §6, the pair flown for a long time at 500 Hz telemetry.

Owns: the soak's scenario (a fault-free hover with ``output_hz`` = :data:`TELEMETRY_HZ`, written
into the run's directory), sampling both processes' resident memory while they fly, and the
figures: RSS growth per process, samples received and dropped on the clean link, and whether two
runs with the same seed recorded the same thing (the companion's trace and events, byte for byte
after taking out what is wall time by nature). Must not touch: the pair runner, the processes or
the proxy (it only calls :func:`tools.pair.run_pair`).

Usage::

    python -m tools.soak --duration S [--out DIR] [--speedup X] [--seed N] [--runs 1|2]
                         [--json FILE] [--keep]

RSS growth is the last sample minus the first sample taken after :data:`WARMUP_FRACTION` of the
flight and :data:`WARMUP_MIN_S` (imports, buffers and the observers' windows filling are start-up,
not growth). The companion's ``stop`` event gives the samples it used and dropped (by reason). The records are
compared with their hashes; on a difference the first differing line is printed. The SITL's
flight is deterministic, the pair is not: when the companion's first sample arrives and when its
commands are ACKed (in sim time) depends on the wall clock, so two runs' traces and ACK events can
differ; their decisions (detections, severities, strategies) must not. The trace and
tlog are deleted after the comparison unless ``--keep`` (an hour at 500 Hz is ~0.8 GB per run).

Exit code 0 when every target holds (RSS growth ≤ :data:`RSS_GROWTH_MAX_MB` per process, no
sample dropped, and with two runs identical records), 1 otherwise, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from tools.lockstep_check import status_rate_hz
from tools.pair import PairConfig, PairConfigError, run_pair

#: §6's telemetry rate [Hz]
TELEMETRY_HZ = 500
#: the physics and control rates the soak's scenario flies (as the shipped scenarios)
PHYSICS_HZ = 1000
CONTROL_HZ = 500
HOVER_ALTITUDE_M = 10.0
#: sim seconds per wall second: what this 2-core machine keeps at 500 Hz without dropping
DEFAULT_SPEEDUP = 8.0
DEFAULT_SEED = 1
#: the SITL runs at most this far ahead of the companion [ms sim time] (sitl serve --lockstep-companion)
LOCKSTEP_MS = 100
#: the target [MB]
RSS_GROWTH_MAX_MB = 10.0
#: share of the flight before the first RSS sample that counts, and at least this long [wall s]
#: (a process's start-up, loading its compiled kernels, lasts a few seconds)
WARMUP_FRACTION = 0.1
WARMUP_MIN_S = 5.0
#: how often RSS is sampled [wall s]
RSS_PERIOD_S = 1.0
KB_PER_MB = 1024.0
#: characters of each differing line shown
DIFF_TEXT_CHARS = 160
#: event fields that are wall time by nature (left out of the comparison of two runs)
WALL_FIELDS = ("wall_s", "wall_time", "unix_s", "rtt_ms", "wall_ms")
#: events timed by the wall clock, stamped with the newest autopilot time when they happen: the
#: stream-rate check (wall-time windows) and the plugin's capabilities (when the answer to the
#: companion's request arrived): left out of the comparison
WALL_TIMED_EVENTS = ("stream", "capabilities")
#: events stamped with the newest autopilot time when an answer arrived (a command's ACK, and
#: what the companion sends or says on it): at start-up, before the companion's first sample,
#: the SITL is not yet in lockstep with it and that time follows the wall clock. Compared without
#: their stamp: what was asked, answered and said must agree.
ANSWER_TIMED_EVENTS = ("ack", "command", "adapter")
#: counts in the companion's ``stop`` event that follow wall-timed traffic (its heartbeat and stream
#: checks, the SITL's answers to them): left out of the comparison
WALL_TIMED_COUNTS = ("messages_in", "messages_out")
#: the companion's drop counter that is no dropped sample: a part that came after its sample was
#: emitted with the held value (the sample was used)
NOT_A_DROP = ("late",)


class SoakError(RuntimeError):
    """A soak run failed (a process crashed or hung); names it."""


def soak_scenario(path: Path, duration_s: float, seed: int) -> Path:
    """A fault-free hover at :data:`TELEMETRY_HZ` telemetry, written to ``path``."""
    doc = {"name": "soak_hover", "description": f"fault-free hover, {TELEMETRY_HZ} Hz telemetry (tools.soak)",
           "duration_s": duration_s, "seed": seed, "controller": "normal", "vehicle": {"profile": "pelican"},
           "rates": {"physics_hz": PHYSICS_HZ, "control_hz": CONTROL_HZ, "output_hz": TELEMETRY_HZ},
           "initial": {"pos_m": [0.0, 0.0, HOVER_ALTITUDE_M]},
           "trajectory": {"kind": "hover", "pos_m": [0.0, 0.0, HOVER_ALTITUDE_M]}}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(doc))
    return path


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


class RssSampler:
    """Samples VmRSS of each named pid every :data:`RSS_PERIOD_S` in a thread (wall time, kB)."""

    def __init__(self) -> None:
        self.samples: dict[str, list[tuple[float, int]]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, pids: dict[str, int]) -> None:
        self.samples = {name: [] for name in pids}
        t0 = time.monotonic()

        def loop() -> None:
            while not self._stop.is_set():
                for name, pid in pids.items():
                    kb = rss_kb(pid)
                    if kb is not None:
                        self.samples[name].append((time.monotonic() - t0, kb))
                self._stop.wait(RSS_PERIOD_S)

        self._thread = threading.Thread(target=loop, name="rss-sampler", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2 * RSS_PERIOD_S)

    def growth_mb(self, name: str) -> tuple[float, float, float] | None:
        """(first after warm-up, last, growth) in MB, or None without two samples."""
        s = self.samples.get(name, [])
        if len(s) < 2:
            return None
        t_end = s[-1][0]
        after = [kb for t, kb in s if t >= max(WARMUP_FRACTION * t_end, WARMUP_MIN_S)]
        first, last = (after[0], after[-1]) if len(after) >= 2 else (s[0][1], s[-1][1])
        return first / KB_PER_MB, last / KB_PER_MB, (last - first) / KB_PER_MB


@dataclass
class SoakRun:
    out: str
    wall_s: float
    samples: int
    expected_samples: int
    dropped: dict[str, int]
    rss_mb: dict[str, tuple[float, float, float] | None]
    hashes: dict[str, str]
    #: the first line of each record that differs from the first run's (filled by compare)
    differs: dict[str, str] = field(default_factory=dict)


def _stop_event(events: Path) -> dict[str, Any]:
    for line in reversed(events.read_text().splitlines()):
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            continue
        if ev.get("type") == "stop":
            return dict(ev)
    raise SoakError(f"{events}: no stop event (the companion did not end cleanly)")


def _comparable_events(events: Path) -> list[str]:
    rows = []
    for line in events.read_text().splitlines():
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            rows.append(line)
            continue
        for k in WALL_FIELDS:
            ev.pop(k, None)
        if ev.get("type") in WALL_TIMED_EVENTS:
            continue
        if ev.get("type") in ANSWER_TIMED_EVENTS:
            ev.pop("t_boot_ms", None)
        if ev.get("type") == "stop":
            for k in WALL_TIMED_COUNTS:
                ev.pop(k, None)
        if ev.get("type") == "start":
            ev.pop("master", None)  # names the run's ephemeral port
        rows.append(json.dumps(ev, sort_keys=True))
    return rows


def _sha(lines: list[str]) -> str:
    h = hashlib.sha256()
    for line in lines:
        h.update(line.encode())
        h.update(b"\n")
    return h.hexdigest()


def _file_sha(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def first_difference(a: list[str], b: list[str]) -> str:
    """Where two records part: the first differing line (1-based) and both texts, shortened."""
    for i, (x, y) in enumerate(zip(a, b, strict=False), 1):
        if x != y:
            return f"line {i}: {x[:DIFF_TEXT_CHARS]!r} vs {y[:DIFF_TEXT_CHARS]!r}"
    return f"one is a prefix of the other ({len(a)} vs {len(b)} lines)"


def compare(first: SoakRun, second: SoakRun) -> dict[str, bool]:
    """Which records of two runs are identical; the first difference of each that is not goes
    into ``second.differs``."""
    same = {k: first.hashes[k] == second.hashes[k] for k in first.hashes}
    readers = {"trace": lambda d: (Path(d) / "trace.csv").read_text().splitlines(),
               "events": lambda d: _comparable_events(Path(d) / "events.jsonl")}
    for k, equal in same.items():
        if not equal:
            second.differs[k] = first_difference(readers[k](first.out), readers[k](second.out))
    return same


def fly_soak(out: Path, duration_s: float, speedup: float, seed: int) -> SoakRun:
    scenario = soak_scenario(out / "soak_hover.toml", duration_s, seed)
    sampler = RssSampler()
    # in lockstep: the companion, not this machine's speed, sets how fast the flight goes
    cfg = PairConfig(str(scenario), out, speedup=speedup, duration_s=duration_s,
                     companion_args=("--stream-rate", f"{TELEMETRY_HZ}",
                                     "--status-rate", f"{status_rate_hz(speedup, LOCKSTEP_MS):g}"),
                     sitl_args=("--lockstep-companion", str(LOCKSTEP_MS)))
    try:
        run = run_pair(cfg, on_started=sampler.start)
    finally:
        sampler.stop()
    if run.error is not None:
        raise SoakError(f"{out}: {run.error}")
    stop = _stop_event(out / "events.jsonl")
    hashes = {"trace": _file_sha(out / "trace.csv"), "events": _sha(_comparable_events(out / "events.jsonl"))}
    return SoakRun(str(out), round(run.wall_s, 1), int(stop.get("samples", 0)),
                   round(duration_s * TELEMETRY_HZ), dict(stop.get("dropped", {})),
                   {name: sampler.growth_mb(name) for name in ("sitl", "companion")}, hashes)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.soak", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, required=True, help="sim seconds per run (§6: 3600)")
    ap.add_argument("--out", type=Path, default=Path("out/soak"), help="run directories (default out/soak)")
    ap.add_argument("--speedup", type=float, default=DEFAULT_SPEEDUP,
                    help=f"sim seconds per wall second (default {DEFAULT_SPEEDUP:g})")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"scenario seed (default {DEFAULT_SEED})")
    ap.add_argument("--runs", type=int, choices=(1, 2), default=2, help="2: compare two runs (default)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--keep", action="store_true", help="keep the trace and tlog")
    args = ap.parse_args(argv)
    if args.duration <= 0 or args.speedup <= 0:
        ap.error("--duration and --speedup must be > 0")
    runs: list[SoakRun] = []
    try:
        for i in range(args.runs):
            runs.append(fly_soak(args.out / f"run{i + 1}", args.duration, args.speedup, args.seed))
    except PairConfigError as e:
        print(f"tools.soak: {e}", file=sys.stderr)
        return 2
    except SoakError as e:
        print(f"tools.soak: FAILED: {e}", file=sys.stderr)
        return 1
    ok = True
    print(f"soak: {args.duration:g} s of sim time at {TELEMETRY_HZ} Hz telemetry, speedup {args.speedup:g}, "
          f"seed {args.seed}, clean link")
    for i, r in enumerate(runs, 1):
        dropped = sum(n for k, n in r.dropped.items() if k not in NOT_A_DROP)
        ok &= dropped == 0 and r.samples >= r.expected_samples
        late = {k: r.dropped.get(k, 0) for k in NOT_A_DROP}
        print(f"run {i}: {r.wall_s:.0f} s wall; samples used {r.samples} of {r.expected_samples} sent, "
              f"dropped {dropped} {r.dropped if dropped else ''}; parts after their sample {late}")
        for name, g in r.rss_mb.items():
            if g is None:
                print(f"  {name}: RSS not sampled")
                ok = False
                continue
            ok &= g[2] <= RSS_GROWTH_MAX_MB
            print(f"  {name}: RSS {g[0]:.1f} → {g[1]:.1f} MB, growth {g[2]:+.1f} MB "
                  f"(target ≤ {RSS_GROWTH_MAX_MB:g})")
    if len(runs) == 2:
        same = compare(runs[0], runs[1])
        ok &= all(same.values())
        verdicts = ", ".join(f"{k} {'identical' if v else 'DIFFER'}" for k, v in same.items())
        print(f"two runs, same seed: {verdicts}")
        for k, where in runs[1].differs.items():
            print(f"  {k} first differs at {where}")
    if not args.keep:
        for r in runs:
            for name in ("trace.csv", "companion.tlog"):
                (Path(r.out) / name).unlink(missing_ok=True)
    if args.json is not None:
        doc = {"duration_s": args.duration, "speedup": args.speedup, "seed": args.seed,
               "runs": [asdict(r) for r in runs]}
        args.json.write_text(json.dumps(doc, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
