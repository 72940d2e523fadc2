"""``python -m tools.bench_zenoh``: what the telemetry plane costs the FTC loop, and its latency.

Owns: three measurements, printed as a small table (``--json`` for a machine-readable line):
1. publish cost per sample of :meth:`companion.telemetry.Telemetry.publish_estimate` (JSON
   encoding + zenoh put with DROP congestion control), with a subscriber matched so that the
   sample really goes out; also the amortized cost with the default decimation (estimates at
   ``--sample-hz`` vehicle time, 50 Hz published). Target: ≤ 10 µs per published sample.
2. latency from put to subscriber callback through a router (``tools.router`` started as a
   subprocess on a free loopback port; publisher and subscriber are clients in this process,
   so one clock stamps both ends): median and p99 over ``--latency-samples`` at ``--rate-hz``.
3. the SITL's truth hook (:class:`sitl.serve.TruthPublisher`) in a stepping Simulator: cost per
   published truth sample and amortized per control period.
Must not touch: vehicles, fixed ports, anything outside the sessions it opens (the router
subprocess it starts is always stopped).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from companion.telemetry.publish import Telemetry, ZenohOptions, open_session


class BenchError(RuntimeError):
    """The benchmark could not run (router did not start, no sample came back)."""


def _percentile(values: Sequence[float], q: float) -> float:
    s = sorted(values)
    if not s:
        return float("nan")
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


def bench_publish(n_samples: int, sample_hz: float) -> dict[str, float]:
    """Per-call cost of publish_estimate, every sample published and with default decimation."""
    tel = Telemetry("bench", ZenohOptions(estimate_period_ms=0))
    sub_session, _ = open_session(ZenohOptions(connect=tel.locators))
    received = [0]

    def on_sample(_s: Any) -> None:
        received[0] += 1

    sub = sub_session.declare_subscriber("mavftc/bench/estimate", on_sample)
    try:
        time.sleep(0.3)  # let the subscription reach the publisher
        f_hat = [0.01, -0.02, 0.003, 0.0004]
        rotor = [12.5, -3.25, 0.0, 1.0e-3]
        dt_ms = 1000.0 / sample_hz
        # Batches of 100 calls: perf_counter per call would dominate what it measures.
        batch = 100
        per_call_us: list[float] = []
        for b in range(n_samples // batch):
            t0 = time.perf_counter()
            for i in range(batch):
                tel.publish_estimate(int((b * batch + i) * dt_ms), f_hat, rotor, 0.125)
            per_call_us.append((time.perf_counter() - t0) / batch * 1e6)
        tel_dec = Telemetry("bench", ZenohOptions(), session=tel.session)
        t0 = time.perf_counter()
        for i in range(n_samples):
            tel_dec.publish_estimate(int(i * dt_ms), f_hat, rotor, 0.125)
        amortized_us = (time.perf_counter() - t0) / n_samples * 1e6
        published_dec = tel_dec.stats.published.get("estimate", 0)
        tel_dec.close()
        time.sleep(0.3)
        return {
            "publish_us_median": statistics.median(per_call_us),
            "publish_us_p99": _percentile(per_call_us, 0.99),
            "publish_us_mean": statistics.fmean(per_call_us),
            "decimated_us_per_call": amortized_us,
            "decimated_published": float(published_dec),
            "calls": float(n_samples),
            "received": float(received[0]),
        }
    finally:
        sub.undeclare()
        sub_session.close()
        tel.close()


def bench_truth(sim_s: float) -> dict[str, float]:
    """The SITL's truth hook (``sitl.serve.TruthPublisher``) inside a stepping Simulator.

    Steps ``scenario1_f1`` for ``sim_s`` of sim time, calling the hook once per control period
    as the endpoint loop does (default 20 ms period → 50 Hz published), with a subscriber
    matched. Per published sample: wall median/p99 (caches cold from the physics in between,
    as in the loop) and loop-thread CPU; amortized per control period.
    """
    from sitl.scenario import load_scenario
    from sitl.serve import TruthPublisher
    from sitl.sim import Simulator

    sim = Simulator(load_scenario("scenario1_f1"))
    tel = Telemetry("bench", ZenohOptions())
    sub_session, _ = open_session(ZenohOptions(connect=tel.locators))
    received = [0]

    def on_sample(_s: Any) -> None:
        received[0] += 1

    sub = sub_session.declare_subscriber("sim/bench/truth", on_sample)
    hook = TruthPublisher(sim, tel, tel.options.truth_period_ms)
    rates = sim.scenario.rates
    every = rates.physics_hz // rates.control_hz
    per_sample_us: list[float] = []
    try:
        time.sleep(0.3)
        for _ in range(int(sim_s * rates.physics_hz)):
            k = sim.tick
            sim.step()
            if k % every == 0:
                n0, t0 = hook.published, time.perf_counter()
                hook(k * 1_000_000 // rates.physics_hz)
                if hook.published != n0:
                    per_sample_us.append(1e6 * (time.perf_counter() - t0))
        time.sleep(0.3)
        s = hook.summary()
        return {
            "truth_us_median": statistics.median(per_sample_us),
            "truth_us_p99": _percentile(per_sample_us, 0.99),
            "truth_cpu_us_per_sample": s["zenoh_truth_cpu_us_per_sample"],
            # CPU, not wall: on a shared machine the wall mean is dominated by preemption
            "truth_cpu_us_per_control_period": 1e6 * hook.cpu_s / max(hook.calls, 1),
            "truth_published": float(hook.published),
            "truth_received": float(received[0]),
        }
    finally:
        sub.undeclare()
        sub_session.close()
        tel.close()


def start_router() -> tuple[subprocess.Popen[str], str]:
    """Start ``python -m tools.router`` on a free loopback port; return it and its endpoint."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.router", "--listen", "tcp/127.0.0.1:0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline().split()
    if len(line) < 2 or line[0] != "listening":
        proc.kill()
        proc.wait()
        raise BenchError(f"router did not start (said {line!r})")
    return proc, line[1]


def stop(proc: subprocess.Popen[str]) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def bench_latency(n_samples: int, rate_hz: float, endpoint: str) -> dict[str, float]:
    """Put → callback latency through the router at ``endpoint``, stamped with one clock."""
    pub_tel = Telemetry("latency", ZenohOptions(connect=(endpoint,), estimate_period_ms=0))
    sub_session, _ = open_session(ZenohOptions(connect=(endpoint,)))
    latencies_us: list[float] = []
    done = threading.Event()

    def on_sample(s: Any) -> None:
        t_recv = time.perf_counter_ns()
        sent = json.loads(s.payload.to_bytes())["t_boot_ms"]
        latencies_us.append((t_recv - sent) / 1e3)
        if len(latencies_us) >= n_samples:
            done.set()

    sub = sub_session.declare_subscriber("mavftc/latency/estimate", on_sample)
    try:
        time.sleep(0.5)
        period_s = 1.0 / rate_hz
        t0 = time.monotonic()
        for i in range(n_samples):
            # The send stamp rides in t_boot_ms (ns of perf_counter): the benchmark's own clock.
            pub_tel.publish_estimate(time.perf_counter_ns(), [0.0] * 4, [0.0] * 4, 0.0)
            delay = t0 + (i + 1) * period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        done.wait(2.0)
        if not latencies_us:
            raise BenchError("no sample came back through the router")
        return {
            "latency_us_median": statistics.median(latencies_us),
            "latency_us_p99": _percentile(latencies_us, 0.99),
            "latency_us_max": max(latencies_us),
            "latency_sent": float(n_samples),
            "latency_received": float(len(latencies_us)),
        }
    finally:
        sub.undeclare()
        sub_session.close()
        pub_tel.close()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench_zenoh", description=__doc__.split("\n")[0])
    p.add_argument("--samples", type=int, default=20000, help="publish calls to time (default 20000)")
    p.add_argument(
        "--sample-hz", type=float, default=250.0, help="vehicle-time rate of the samples (default 250)"
    )
    p.add_argument(
        "--latency-samples", type=int, default=1000, help="samples through the router (default 1000)"
    )
    p.add_argument("--rate-hz", type=float, default=200.0, help="rate of the latency samples (default 200)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--truth-sim-s", type=float, default=20.0,
                   help="sim seconds of the SITL truth-hook measurement (default 20)")
    ns = p.parse_args(argv)
    results = bench_publish(ns.samples, ns.sample_hz)
    results.update(bench_truth(ns.truth_sim_s))
    router, endpoint = start_router()
    try:
        results.update(bench_latency(ns.latency_samples, ns.rate_hz, endpoint))
    finally:
        stop(router)
    if ns.json:
        print(json.dumps(results))
        return 0
    print(
        f"publish_estimate, every sample published : median {results['publish_us_median']:.2f} µs, "
        f"p99 {results['publish_us_p99']:.2f} µs per call (batches of 100; target ≤ 10 µs)"
    )
    print(
        f"publish_estimate at {ns.sample_hz:g} Hz, 50 Hz published: "
        f"{results['decimated_us_per_call']:.2f} µs per call "
        f"amortized ({int(results['decimated_published'])} of {int(results['calls'])} published)"
    )
    print(
        f"SITL truth hook (sim.truth + state + encode + put), 50 Hz of sim time: median "
        f"{results['truth_us_median']:.1f} µs, p99 {results['truth_us_p99']:.1f} µs per sample "
        f"(loop-thread CPU {results['truth_cpu_us_per_sample']:.1f} µs); "
        f"{results['truth_cpu_us_per_control_period']:.2f} µs CPU per control period amortized "
        f"({int(results['truth_received'])}/{int(results['truth_published'])} received)"
    )
    print(
        f"latency through tools.router at {ns.rate_hz:g} Hz: median {results['latency_us_median']:.0f} µs, "
        f"p99 {results['latency_us_p99']:.0f} µs, max {results['latency_us_max']:.0f} µs "
        f"({int(results['latency_received'])}/{int(results['latency_sent'])} received)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
