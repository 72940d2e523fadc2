"""Zenoh telemetry across processes on loopback: publisher ↔ subscriber, monitor, a fleet via a router.

Every endpoint is a free port picked at start (``tcp/127.0.0.1:0``); every process a test starts
is stopped by that test. The synthetic vehicles are ``python -m companion.telemetry.publish``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from companion.telemetry import schema
from companion.telemetry.publish import ZenohOptions, open_session

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


class Proc:
    """A child process whose stdout/stderr lines are collected by threads."""

    def __init__(self, *args: str) -> None:
        self.popen = subprocess.Popen(
            [sys.executable, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.stdout: list[str] = []
        self.stderr: list[str] = []
        self._threads = [
            threading.Thread(target=self._pump, args=(self.popen.stdout, self.stdout), daemon=True),
            threading.Thread(target=self._pump, args=(self.popen.stderr, self.stderr), daemon=True),
        ]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(stream: Any, lines: list[str]) -> None:
        for line in stream:
            lines.append(line.rstrip("\n"))

    def wait_line(self, stream: list[str], prefix: str, timeout_s: float = 10.0) -> str:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            for line in list(stream):
                if line.startswith(prefix):
                    return line
            if self.popen.poll() is not None and not any(x.startswith(prefix) for x in stream):
                time.sleep(0.1)  # let the pumps finish
                break
            time.sleep(0.02)
        raise AssertionError(
            f"no line starting with {prefix!r}; stdout={self.stdout!r} stderr={self.stderr!r}"
        )

    def wait(self, timeout_s: float) -> int:
        rc = self.popen.wait(timeout=timeout_s)
        for t in self._threads:
            t.join(timeout=2)
        return rc

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.terminate()
            try:
                self.popen.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        for t in self._threads:
            t.join(timeout=2)


@contextmanager
def started(*args: str) -> Iterator[Proc]:
    proc = Proc(*args)
    try:
        yield proc
    finally:
        proc.stop()


@contextmanager
def router() -> Iterator[str]:
    with started("-m", "tools.router", "--listen", "tcp/127.0.0.1:0") as proc:
        line = proc.wait_line(proc.stdout, "listening ")
        yield line.split()[1]


class Counter:
    def __init__(self) -> None:
        self.by_vehicle: dict[str, list[int]] = {}
        self.lock = threading.Lock()

    def __call__(self, sample: Any) -> None:
        _root, vehicle, kind = schema.parse_key(str(sample.key_expr))
        payload = schema.decode(sample.payload.to_bytes(), kind)
        if kind == schema.ESTIMATE:
            with self.lock:
                self.by_vehicle.setdefault(vehicle, []).append(payload["t_boot_ms"])

    def total(self) -> int:
        with self.lock:
            return sum(len(v) for v in self.by_vehicle.values())


def test_two_processes_exchange_messages_and_the_queryable_answers() -> None:
    # The publisher runs the embedded default: a peer listening on a free loopback port.
    n = 50
    args = (
        "-m",
        "companion.telemetry.publish",
        "--vehicle",
        "px",
        "--count",
        str(n),
        "--rate-hz",
        "100",
        "--start-delay",
        "1.0",
        "--linger",
        "1.0",
    )
    with started(*args) as pub:
        endpoint = pub.wait_line(pub.stdout, "tcp/127.0.0.1:").split()[0]
        session, _ = open_session(ZenohOptions(connect=(endpoint,)))
        counter = Counter()
        sub = session.declare_subscriber("mavftc/**", counter)
        try:
            replies = list(session.get("mavftc/px/status", timeout=3.0))
            assert len(replies) == 1 and replies[0].ok is not None
            status = schema.decode(replies[0].ok.payload.to_bytes(), schema.STATUS)
            assert status["vehicle"] == "px" and status["link"] == {"state": "ok"}
            assert pub.wait(15) == 0
            assert counter.by_vehicle["px"] == [i * 10 for i in range(n)]  # none lost, in order
        finally:
            sub.undeclare()
            session.close()


def test_monitor_sees_a_vehicle_and_records_it(tmp_path: Path) -> None:
    record = tmp_path / "telemetry.jsonl"
    with router() as endpoint:
        with started(
            "-m", "tools.monitor", "--connect", endpoint, "--duration", "4", "--record", str(record)
        ) as mon:
            mon.wait_line(mon.stderr, "monitoring ")
            from companion.telemetry.publish import Telemetry

            tel = Telemetry("fake1", ZenohOptions(connect=(endpoint,), estimate_period_ms=20))
            tel.set_status_provider(
                lambda: {
                    "link": {"state": "ok"},
                    "severity": "NA",
                    "strategy": "none",
                    "capabilities": [],
                    "config": {},
                }
            )
            try:
                time.sleep(0.3)
                for i in range(100):  # 1 s of vehicle time at 100 Hz, published at 50 Hz
                    t_ms = i * 10
                    tel.publish_estimate(
                        t_ms, [0.0, 0.3 if i > 50 else 0.0, -0.7 if i > 50 else 0.0, 0.0], [0.0] * 4, 0.1
                    )
                    tel.publish_severity(
                        t_ms,
                        "AFTA" if i > 50 else "NA",
                        2 if i > 50 else None,
                        "compensate" if i > 50 else "none",
                    )
                    time.sleep(0.01)
                tel.publish_event({"t_boot_ms": 990, "kind": "land_commanded"})
                assert mon.wait(15) == 0
            finally:
                tel.close()
    summary = [line for line in mon.stdout if line.startswith("vehicle=fake1 ")]
    assert len(summary) == 1, mon.stdout
    fields = dict(kv.split("=", 1) for kv in summary[0].split())
    assert fields["severity"] == "AFTA" and fields["channel"] == "2" and fields["strategy"] == "compensate"
    assert fields["max_f_hat"] == "0.7" and fields["max_f_hat_index"] == "2"
    assert fields["link"] == "ok"  # from the status query the monitor made on first sight
    assert fields["estimates"] == "50" and fields["events"] == "1"
    assert any(line.startswith("mavftc/fake1/severity ") for line in mon.stdout)
    lines = [json.loads(x) for x in record.read_text().splitlines()]
    kinds = [r["payload"]["kind"] for r in lines]
    assert kinds.count("estimate") == 50 and kinds.count("severity") == 2 and "event" in kinds
    assert all(r["payload"]["schema"] == schema.SCHEMA_VERSION for r in lines)


def test_ten_vehicles_through_one_router_lose_nothing() -> None:
    vehicles = [f"v{i}" for i in range(10)]
    rate_hz, duration_s = 50, 3
    expected = [round(i * 1000 / rate_hz) for i in range(rate_hz * duration_s)]
    with router() as endpoint:
        session, _ = open_session(ZenohOptions(connect=(endpoint,)))
        counter = Counter()
        sub = session.declare_subscriber("mavftc/*/estimate", counter)
        procs = []
        try:
            for v in vehicles:  # one process (one zenoh session) per vehicle
                procs.append(
                    Proc(
                        "-m",
                        "companion.telemetry.publish",
                        "--vehicle",
                        v,
                        "--rate-hz",
                        str(rate_hz),
                        "--duration",
                        str(duration_s),
                        "--start-delay",
                        "1.5",
                        "--zenoh-connect",
                        endpoint,
                    )
                )
            for p in procs:
                assert p.wait(30) == 0, p.stderr
            t_end = time.monotonic() + 3
            while counter.total() < len(vehicles) * len(expected) and time.monotonic() < t_end:
                time.sleep(0.05)
        finally:
            for p in procs:
                p.stop()
            sub.undeclare()
            session.close()
    assert sorted(counter.by_vehicle) == vehicles
    for v in vehicles:
        assert sorted(counter.by_vehicle[v]) == expected, (
            f"{v}: {len(counter.by_vehicle[v])} of {len(expected)}"
        )
