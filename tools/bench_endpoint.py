"""Benchmark of the SITL MAVLink endpoint: real-time factor, CPU, messages/s, deadline misses.

Owns: nothing but the measurement. Runs an Endpoint in-process (no subprocess, so the numbers
are the endpoint's own) flying a hover at 10 m, with all 100 Hz streams (ATTITUDE,
LOCAL_POSITION_NED, SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS) at the requested rate, to one
UDP link whose receiver is a plain socket in another process that drains its datagrams and counts
the MAVLink packets in them (a frame goes out as one datagram).

    python -m tools.bench_endpoint [--rates 100 500] [--sim-s 20] [--speedup 0 20 10]
    python -m tools.bench_endpoint --realtime-cpu [--baseline DIR] [--rounds 3] [--wall-s 20]
    python -m tools.bench_endpoint --packer [--n 20000]
    python -m tools.bench_endpoint --frame [--n 20000]
    python -m tools.bench_endpoint --profile-wake [--wall-s 10]

speedup 0 is unpaced (the loop's ceiling); a paced run reports deadline misses at that speedup.

``--realtime-cpu``: the CPU of one ``python -m sitl serve`` at real time (``--speedup 1``), the
300 s rectangle at its 100 Hz telemetry to one UDP receiver, in % of a core: the loop's own
process time over its wall time (``cpu_fraction`` of ``--stats-json``, start-up excluded).
With ``--baseline DIR`` (another checkout, run by its own ``.venv/bin/python`` if it has one)
each round runs one SITL of each tree side by side, so both see the same load (every other round
the other one starts first); the median of the rounds of each and their ratio are printed.
``--baseline`` this very tree is an A/A: how far apart two copies of one loop read here.

``--packer``: µs per packet of :mod:`sitl.packer` against pymavlink's ``msg.pack`` for each hot
message (the same message objects, best of ``--repeats`` runs of ``--n``), unsigned and signed.

``--frame``: µs per telemetry frame (ESC_STATUS, ATTITUDE, LOCAL_POSITION_NED, SERVO_OUTPUT_RAW,
ACTUATOR_OUTPUT_STATUS; with GLOBAL_POSITION_INT and FTC_SIM_TRUTH as a second row), built and
packed in Python (:class:`sitl.telemetry.TelemetryBuilder` and :mod:`sitl.packer`) against one
compiled call (:mod:`sitl.frame_kernel`), the same bytes checked; a hot loop, so the figures are
the floor (a process woken from ``select`` pays several times each).

``--profile-wake``: where the CPU of one paced loop goes (the 300 s rectangle at ``--speedup 1``
in-process for ``--wall-s``): each part of a wake wrapped in a timer of the thread's CPU time, µs
per wake (the wrappers cost a little each; the parts nest, so they do not add up).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.mavlink.dialect import mavftc as C
from companion.model.vehicle import load_profile
from sitl.endpoint import Endpoint, EndpointConfig
from sitl.links import Link
from sitl.packer import HOT_PACKERS, Packed
from sitl.scenario import InitialState, Scenario
from sitl.sim import Simulator
from sitl.telemetry import LinkHealth, TelemetryBuilder
from tools.children import stop_piped

STREAMS = (C.MAVLINK_MSG_ID_ATTITUDE, C.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
           C.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, C.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS)


_DRAIN = """
import socket, sys, signal
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
n = 0
signal.signal(signal.SIGTERM, lambda *a: (print(n, flush=True), sys.exit(0)))
while True:
    d = s.recv(65536)
    i = 0
    while i + 1 < len(d):  # MAVLink 2 packets: header 10, checksum 2, signature 13 if flagged
        i += d[i + 1] + 12 + (13 if d[i + 2] & 1 else 0)
        n += 1
"""


def _start_drain() -> tuple[subprocess.Popen[str], int]:
    drain = subprocess.Popen([sys.executable, "-c", _DRAIN], stdout=subprocess.PIPE, text=True)
    assert drain.stdout is not None
    return drain, int(drain.stdout.readline())


def run_once(rate_hz: float, sim_s: float, speedup: float) -> dict[str, Any]:
    # The receiver is its own process: a thread here would take the GIL every time sendto
    # releases it and the benchmark would measure GIL hand-offs, not the endpoint.
    drain, port = _start_drain()
    out = ""
    try:
        row = _run(rate_hz, sim_s, speedup, port)
        time.sleep(0.3)
    finally:
        out = stop_piped(drain)
    row["packets_received"] = int(out.strip() or 0)
    return row


def _run(rate_hz: float, sim_s: float, speedup: float, port: int) -> dict[str, Any]:
    sc = Scenario(vehicle=load_profile("pelican"), name="bench",
                  initial=InitialState(pos_m=(0.0, 0.0, 10.0), armed=True, hover_rotors=True))
    link = Link(f"udpout:127.0.0.1:{port}", 1, 1)
    ep = Endpoint(Simulator(sc), [link], EndpointConfig(speedup=speedup))
    ep.modes.set_mode(ep.modes.mode.HOLD, 0.0)
    for m in STREAMS:
        err = link.streams.set_interval_us(m, 1e6 / rate_hz, 0)
        assert err is None, err
    try:
        st = ep.run(sim_s)
    finally:
        ep.close()
    s = st.summary()
    return {
        "rate_hz": rate_hz, "speedup": speedup, "sim_s": sim_s,
        "realtime_factor": round(s["realtime_factor"], 1),
        "cpu_fraction": round(s["cpu_fraction"], 3),
        # sim seconds per CPU second: the capacity, independent of what else shares the cores
        "sim_s_per_cpu_s": round(st.sim_s / st.cpu_s, 1) if st.cpu_s > 0 else 0.0,
        "msgs_out_per_s": round(s["msgs_out_per_s"]),
        "msgs_sent": st.msgs_out,
        "deadline_misses": st.deadline_misses, "control_periods": st.control_periods,
        "max_lag_ms": round(1000 * st.max_lag_s, 2), "resyncs": st.resyncs,
    }


HERE = Path(__file__).resolve().parents[1]
#: the flight of the real-time CPU figure: airborne from the start, 100 Hz telemetry
REALTIME_SCENARIO = "rectangle_fault_free"
#: the serve's own start-up (imports, kernels from cache) must be over before a round's wall time counts
SERVE_START_TIMEOUT_S = 120.0


def _tree_python(tree: Path) -> str:
    own = tree / ".venv" / "bin" / "python"
    return str(own) if own.exists() else sys.executable


def realtime_cpu_round(trees: dict[str, Path], wall_s: float) -> dict[str, dict[str, float]]:
    """One SITL per tree at ``--speedup 1`` for ``wall_s``, all at once: each one's loop CPU."""
    procs: dict[str, tuple[subprocess.Popen[str], subprocess.Popen[str], Path]] = {}
    out: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_endpoint_") as tmp:
        try:
            for name, tree in trees.items():
                drain, port = _start_drain()
                stats = Path(tmp) / f"{name}.json"
                cmd = [_tree_python(tree), "-m", "sitl", "serve", "--scenario", REALTIME_SCENARIO,
                       "--out", f"udpout:127.0.0.1:{port}", "--speedup", "1", "--duration", str(wall_s),
                       "--stats-json", str(stats)]
                env = dict(os.environ, PYTHONPATH=str(tree))
                serve = subprocess.Popen(cmd, cwd=tree, env=env, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL, text=True)
                procs[name] = (serve, drain, stats)
            deadline = time.monotonic() + wall_s + SERVE_START_TIMEOUT_S
            for name, (serve, _drain, stats) in procs.items():
                serve.wait(timeout=max(1.0, deadline - time.monotonic()))
                s = json.loads(stats.read_text())
                out[name] = {"cpu_pct": 100.0 * float(s["cpu_fraction"]), "sim_s": float(s["sim_s"]),
                             "msgs_out_per_s": float(s["msgs_out_per_s"]),
                             "deadline_misses": float(s["deadline_misses"])}
        finally:
            for name, (serve, drain, _stats) in procs.items():
                if serve.poll() is None:
                    stop_piped(serve)
                received = stop_piped(drain).strip()
                if name in out:
                    out[name]["packets_received"] = float(received or 0)
    return out


def realtime_cpu(baseline: Path | None, rounds: int, wall_s: float) -> dict[str, Any]:
    trees = {"current": HERE} if baseline is None else {"baseline": baseline, "current": HERE}
    per: dict[str, list[dict[str, float]]] = {n: [] for n in trees}
    for k in range(rounds):
        # every other round the other tree starts first: what the slot costs falls on both alike
        order = trees if k % 2 == 0 else dict(reversed(trees.items()))
        for name, row in realtime_cpu_round(order, wall_s).items():
            per[name].append(row)
    res: dict[str, Any] = {n: {"cpu_pct_rounds": [round(r["cpu_pct"], 2) for r in rows],
                               "cpu_pct_median": round(statistics.median(r["cpu_pct"] for r in rows), 2),
                               "msgs_out_per_s": round(statistics.median(r["msgs_out_per_s"] for r in rows)),
                               "deadline_misses": [int(r["deadline_misses"]) for r in rows]}
                           for n, rows in per.items()}
    if baseline is not None:
        res["ratio"] = round(res["current"]["cpu_pct_median"] / res["baseline"]["cpu_pct_median"], 3)
    return res


def _timed_us(f: Callable[[], object], n: int, repeats: int) -> float:
    """Best-of-``repeats`` µs per call of ``f`` over ``n`` calls."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / n


def _sample_message(cls: Any, rng: Any) -> Any:
    """A message of ``cls`` with nonzero values of its fields' wire types (nothing to truncate)."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))

    def one(t: str) -> Any:
        return rng.uniform(-100.0, 100.0) if t in ("float", "double") else rng.randint(1, 200)

    args: list[Any] = [[one(types[f]) for _ in range(lengths[f])] if lengths[f] else one(types[f])
                       for f in cls.fieldnames]
    return cls(*args)


def packer_cost(n: int, repeats: int = 5) -> list[dict[str, Any]]:
    """Best-of-``repeats`` µs per packet of pymavlink's pack and of the cached packer, per hot message."""
    import random

    from companion.mavlink.signing import Signer
    from sitl.packer import HOT_MESSAGES

    rng = random.Random(1)
    rows = []
    for cls in HOT_MESSAGES:
        msg = _sample_message(cls, rng)
        mav = C.MAVLink(None, srcSystem=1, srcComponent=1)
        pack = functools.partial(HOT_PACKERS[cls].pack, msg, 0, 1, 1)
        sign = Signer(bytes(32), 0).sign

        def pymavlink_signed(m: Any = msg, v: Any = mav, g: Callable[[bytes], bytes] = sign) -> bytes:
            return g(m.pack(v))

        def cached_signed(p: Callable[[], bytes] = pack, g: Callable[[bytes], bytes] = sign) -> bytes:
            return g(p())
        rows.append({
            "message": cls.msgname,
            "pymavlink_us": round(_timed_us(functools.partial(msg.pack, mav), n, repeats), 2),
            "cached_us": round(_timed_us(pack, n, repeats), 2),
            "pymavlink_signed_us": round(_timed_us(pymavlink_signed, n, repeats), 2),
            "cached_signed_us": round(_timed_us(cached_signed, n, repeats), 2),
        })
    return rows


def frame_cost(n: int, repeats: int = 5) -> list[dict[str, Any]]:
    """Best-of-``repeats`` µs per frame, Python builders + cached packer against the compiled frame."""
    from sitl.commands import Home
    from sitl.frame_kernel import FM_TRUTH, FRAME_IDS, FRAME_INDEX, FramePacker, load_kernel

    load_kernel()
    sc = Scenario(vehicle=load_profile("pelican"), name="bench",
                  initial=InitialState(pos_m=(0.0, 0.0, 10.0), armed=True, hover_rotors=True))
    sim = Simulator(sc)
    sim.advance(105)
    tel = TelemetryBuilder(sim, None, Home(), LinkHealth)  # type: ignore[arg-type]
    frame = FramePacker(sim, Home())
    mav = C.MAVLink(None, srcSystem=1, srcComponent=1)
    rows = []
    for label, ids in (("100 Hz frame", FRAME_IDS[:5]), ("+ GLOBAL_POSITION_INT, FTC_SIM_TRUTH", FRAME_IDS)):
        indices = [FRAME_INDEX[m] for m in ids]

        def python_frame(ids: tuple[int, ...] = ids) -> bytes:
            tel.begin_frame(sim.time_usec)
            out = []
            for m in ids:
                wire = tel.build_for_wire(m)
                out.append(wire.packer.packet(wire.payload, 0, 1, 1) if isinstance(wire, Packed)
                           else HOT_PACKERS[type(wire)].pack(wire, 0, 1, 1))
            return b"".join(out)

        def compiled_frame(indices: list[int] = indices) -> bytes | None:
            frame.sample(sim, sim.time_usec)
            if FM_TRUTH in indices:
                frame.sample_truth(sim)
            return frame.pack(indices, 0, 1, 1)

        tel.begin_frame(sim.time_usec)
        reference = b""
        for j, m in enumerate(ids):
            mav.seq = j  # the compiled frame numbers its packets one after another
            reference += bytes(tel.build(m).pack(mav))  # type: ignore[union-attr]
        assert compiled_frame() == reference, "the compiled frame is not pymavlink's bytes"
        rows.append({"frame": label, "python_us": round(_timed_us(python_frame, n, repeats), 2),
                     "compiled_us": round(_timed_us(compiled_frame, n, repeats), 2)})
    return rows


#: the parts of a paced loop's wake that --profile-wake times: (label, owner, method)
WAKE_PARTS = (("period (all)", "endpoint", "_period"), ("frame-only period", "endpoint", "_fast_period"),
              ("frame plan", "endpoint", "_frame_plan"), ("sim.advance", "sim", "advance"),
              ("sim.advance_then", "sim", "advance_then"), ("pacer.account", "pacer", "account"),
              ("send packed", "link", "send_packed"),
              ("frame", "endpoint", "_send_frame"), ("frame sample", "frame", "sample"),
              ("frame pack+queue", "link", "send_frame_run"), ("stream schedule", "streams", "due"),
              ("stream advance", "streams", "advance_due"), ("stream advance taken", "streams", "took"),
              ("control period", "endpoint", "_control_period"), ("modes.update", "modes", "update"),
              ("look tick", "endpoint", "_look_tick"), ("last due start", "endpoint", "_last_due_start"),
              ("wake tick", "endpoint", "_wake_tick"), ("sendto (end_batch)", "link", "end_batch"),
              ("select (pacer.sleep)", "pacer", "sleep"))


def profile_wake(wall_s: float) -> dict[str, Any]:
    """The paced loop's CPU per wake and per part (see the module's docstring)."""
    from sitl.scenario import load_scenario

    drain, port = _start_drain()
    try:
        sim = Simulator(load_scenario(REALTIME_SCENARIO))
        link = Link(f"udpout:127.0.0.1:{port}", 1, 1)
        ep = Endpoint(sim, [link], EndpointConfig(speedup=1.0))
        owners = {"endpoint": ep, "sim": sim, "frame": ep.frame_packer, "link": link,
                  "streams": link.streams, "modes": ep.modes, "pacer": ep.pacer}
        spent_ns = dict.fromkeys((label for label, _, _ in WAKE_PARTS), 0)
        clock = time.thread_time_ns

        def timed(label: str, f: Callable[..., Any]) -> Callable[..., Any]:
            def call(*a: Any, **kw: Any) -> Any:
                t0 = clock()
                try:
                    return f(*a, **kw)
                finally:
                    spent_ns[label] += clock() - t0
            return call

        for label, owner, name in WAKE_PARTS:
            obj = owners[owner]
            if obj is not None:
                setattr(obj, name, timed(label, getattr(obj, name)))
        cpu0 = time.process_time()
        st = ep.run(wall_s)
        cpu_s = time.process_time() - cpu0
        link.close()
    finally:
        stop_piped(drain)
    wakes = max(1, st.frames)
    return {"cpu_pct": round(100.0 * cpu_s / st.wall_s, 2), "wakes": st.frames,
            "cpu_us_per_wake": round(cpu_s * 1e6 / wakes, 1), "deadline_misses": st.deadline_misses,
            "parts_us_per_wake": {k: round(v / 1e3 / wakes, 1) for k, v in spent_ns.items()}}


def _report(rows: list[dict[str, Any]], as_json: bool, line: Callable[[dict[str, Any]], str]) -> int:
    """The rows as JSON, or one line each."""
    if as_json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            print(line(r))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench_endpoint", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0])
    ap.add_argument("--sim-s", type=float, default=20.0)
    ap.add_argument("--speedup", type=float, nargs="+", default=None,
                    help="speedups to try per rate (default: 0, and 20 at 100 Hz / 10 at 500 Hz)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--realtime-cpu", action="store_true",
                    help="CPU of one `sitl serve` at real time, 100 Hz telemetry (see above)")
    ap.add_argument("--baseline", type=Path, default=None, metavar="DIR",
                    help="with --realtime-cpu: another checkout, measured side by side")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--wall-s", type=float, default=20.0, help="with --realtime-cpu: seconds per round")
    ap.add_argument("--packer", action="store_true",
                    help="µs per packet, cached packer against pymavlink (see above)")
    ap.add_argument("--frame", action="store_true",
                    help="µs per frame, Python builders against the compiled frame (see above)")
    ap.add_argument("--n", type=int, default=5000, help="with --packer/--frame: packets/frames per timed run")
    ap.add_argument("--repeats", type=int, default=15, help="with --packer: timed runs, the best kept")
    ap.add_argument("--profile-wake", action="store_true",
                    help="CPU per wake of a paced loop and of each part of it (see above)")
    args = ap.parse_args(argv)
    if args.profile_wake:
        prof = profile_wake(args.wall_s)
        if args.json:
            print(json.dumps(prof, indent=2))
            return 0
        print(f"paced loop, one frame a wake: {prof['cpu_pct']:.2f} % of a core, "
              f"{prof['cpu_us_per_wake']} µs "
              f"per wake ({prof['wakes']} wakes, deadline misses {prof['deadline_misses']})")
        for label, us in prof["parts_us_per_wake"].items():
            print(f"  {label:22s} {us:7.1f} µs")
        return 0
    if args.packer:
        return _report(packer_cost(args.n, args.repeats), args.json, lambda r: (
            f"{r['message']:24s} pymavlink {r['pymavlink_us']:5.2f} µs  "
            f"cached {r['cached_us']:5.2f} µs "
            f"({r['pymavlink_us'] / r['cached_us']:4.1f}x)   signed: pymavlink "
            f"{r['pymavlink_signed_us']:5.2f} µs  cached {r['cached_signed_us']:5.2f} µs"))
    if args.frame:
        return _report(frame_cost(args.n, args.repeats), args.json, lambda r: (
            f"{r['frame']:38s} python {r['python_us']:6.2f} µs  compiled {r['compiled_us']:5.2f} µs "
            f"({r['python_us'] / r['compiled_us']:4.1f}x)"))
    if args.realtime_cpu:
        res = realtime_cpu(args.baseline, args.rounds, args.wall_s)
        if args.json:
            print(json.dumps(res, indent=2))
            return 0
        for name in ("baseline", "current"):
            if name in res:
                r = res[name]
                print(f"sitl serve --speedup 1, 100 Hz telemetry, {name:8s}: "
                      f"CPU {r['cpu_pct_median']:5.2f} % of a core (rounds {r['cpu_pct_rounds']}), "
                      f"{r['msgs_out_per_s']} msgs/s, "
                      f"deadline misses {r['deadline_misses']}")
        if "ratio" in res:
            print(f"ratio current / baseline: {res['ratio']:.3f}")
        return 0
    rows = []
    for hz in args.rates:
        speedups = args.speedup if args.speedup is not None else [0.0, 20.0 if hz <= 100 else 10.0]
        for sp in speedups:
            rows.append(run_once(hz, args.sim_s, sp))
            r = rows[-1]
            if not args.json:
                pace = "unpaced" if sp == 0 else f"paced {sp:g}x"
                print(f"{hz:5.0f} Hz, {pace:11s}: {r['realtime_factor']:6.1f}x real time "
                      f"({r['sim_s_per_cpu_s']:5.1f} sim s per CPU s), "
                      f"CPU {100 * r['cpu_fraction']:5.1f} %, {r['msgs_out_per_s']:6d} msgs/s, "
                      f"deadline misses {r['deadline_misses']}/{r['control_periods']} "
                      f"(max lag {r['max_lag_ms']} ms), received {r['packets_received']}/{r['msgs_sent']}")
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
