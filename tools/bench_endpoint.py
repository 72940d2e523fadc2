"""Benchmark of the SITL MAVLink endpoint: real-time factor, CPU, messages/s, deadline misses.

Owns: nothing but the measurement. Runs an Endpoint in-process (no subprocess, so the numbers
are the endpoint's own) flying a hover at 10 m, with all 100 Hz streams (ATTITUDE,
LOCAL_POSITION_NED, SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS) at the requested rate, to one
UDP link whose receiver is a plain socket in another process that drains and counts datagrams.

    python -m tools.bench_endpoint [--rates 100 500] [--sim-s 20] [--speedup 0 20 10]

speedup 0 is unpaced (the loop's ceiling); a paced run reports deadline misses at that speedup.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from typing import Any

from companion.mavlink.dialect import mavftc as C
from companion.model.vehicle import load_profile
from sitl.endpoint import Endpoint, EndpointConfig
from sitl.links import Link
from sitl.scenario import InitialState, Scenario
from sitl.sim import Simulator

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
    s.recv(4096)
    n += 1
"""


def run_once(rate_hz: float, sim_s: float, speedup: float) -> dict[str, Any]:
    # The receiver is its own process: a thread here would take the GIL every time sendto
    # releases it and the benchmark would measure GIL hand-offs, not the endpoint.
    drain = subprocess.Popen([sys.executable, "-c", _DRAIN], stdout=subprocess.PIPE, text=True)
    try:
        assert drain.stdout is not None
        port = int(drain.stdout.readline())
        row = _run(rate_hz, sim_s, speedup, port)
        time.sleep(0.3)
    finally:
        drain.terminate()
        try:
            out, _ = drain.communicate(timeout=5.0)
        except subprocess.TimeoutExpired:
            drain.kill()
            out, _ = drain.communicate()
    row["datagrams_received"] = int(out.strip() or 0)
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench_endpoint", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0])
    ap.add_argument("--sim-s", type=float, default=20.0)
    ap.add_argument("--speedup", type=float, nargs="+", default=None,
                    help="speedups to try per rate (default: 0, and 20 at 100 Hz / 10 at 500 Hz)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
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
                      f"(max lag {r['max_lag_ms']} ms), received {r['datagrams_received']}/{r['msgs_sent']}")
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
