"""In-process tests of the zenoh telemetry plane: schema, publisher, queryable, null fallback.

Sessions are real (tcp on 127.0.0.1, ports picked free at open time); no process is started here
(see test_zenoh_processes.py for those).
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import pytest

from companion.telemetry import schema
from companion.telemetry.publish import (
    NullTelemetry,
    Telemetry,
    TelemetryConfigError,
    ZenohOptions,
    _Decimator,
    add_zenoh_arguments,
    open_session,
    open_telemetry,
    options_from_args,
    resolve_ephemeral,
)

# -- schema (pure) ---------------------------------------------------------------------------------


def test_fast_estimate_encoding_matches_the_generic_one() -> None:
    f_hat = [0.1, -2.5e-7, float("nan"), 3]
    rotor = [1.0, float("inf"), 0.0]
    fast = schema.encode_estimate(schema.estimate_prefix('v"1'), 1234, f_hat, rotor, 0.5)
    slow = schema.encode(schema.estimate_payload('v"1', 1234, f_hat, rotor, 0.5))
    assert json.loads(fast) == json.loads(slow)
    decoded = schema.decode(fast, schema.ESTIMATE)
    assert decoded["f_hat"] == [0.1, -2.5e-7, None, 3.0]
    assert decoded["schema"] == schema.SCHEMA_VERSION


def test_fast_truth_encoding_matches_the_generic_one() -> None:
    args = (1234, [0.5, float("nan"), 0, -1e-9], [100.0, 0.0], [0.9, 1.0], [1, 2, 3], [0.1, 0.2, 0.3])
    for vel in (None, [0.0, -1.5, float("inf")]):
        fast = schema.encode_truth(schema.truth_prefix('s"1'), *args, vel)
        slow = schema.encode(schema.truth_payload('s"1', *args, vel))
        assert json.loads(fast) == json.loads(slow)
        assert schema.decode(fast, schema.TRUTH)["vehicle"] == 's"1'


def test_sitl_truth_publisher_decimates_on_sim_time_in_the_model_frame() -> None:
    from sitl.scenario import load_scenario
    from sitl.serve import TruthPublisher
    from sitl.sim import Simulator

    calls: list[tuple[Any, ...]] = []

    class Recorder:
        def publish_truth(self, *a: Any) -> bool:
            calls.append(a)
            return True

    sim = Simulator(load_scenario("scenario1_f1"))
    pub = TruthPublisher(sim, Recorder(), period_ms=20)
    every = sim.scenario.rates.physics_hz // sim.scenario.rates.control_hz
    for _ in range(1000):  # 1 s of sim time, as the endpoint loop calls it: once per control tick
        k = sim.tick
        sim.step()
        if k % every == 0:
            pub(k * 1_000_000 // sim.scenario.rates.physics_hz)
    assert [c[0] for c in calls] == list(range(0, 1000, 20))  # 50 Hz of sim time, on the grid
    assert pub.calls == 500 and pub.published == 50
    t_ms, u, rotor_off, eff, pos, euler, vel = calls[-1]
    assert pos == sim.state.pos_m and abs(pos[2] - 10.0) < 0.1  # NWU: z up, hovering at 10 m
    assert len(u) == 4 and len(rotor_off) == len(eff) == sim.n_rotors and len(euler) == len(vel) == 3
    assert pub.summary()["zenoh_truth_published"] == 50


def test_sitl_serve_opens_zenoh_only_when_asked() -> None:
    import argparse

    from sitl.serve import add_serve_parser, vehicle_name, zenoh_requested

    p = argparse.ArgumentParser()
    add_serve_parser(p.add_subparsers())

    def ns(*extra: str) -> argparse.Namespace:
        return p.parse_args(["serve", "--out", "udpout:127.0.0.1:1", *extra])

    assert not zenoh_requested(ns())
    assert not zenoh_requested(ns("--truth"))  # the MAVLink FTC_SIM_TRUTH stream, not zenoh
    assert zenoh_requested(ns("--zenoh-truth"))
    assert zenoh_requested(ns("--zenoh-connect", "tcp/127.0.0.1:7447"))
    assert zenoh_requested(ns("--zenoh-truth-period-ms", "10"))
    assert not zenoh_requested(ns("--zenoh-truth", "--no-zenoh"))
    assert vehicle_name(ns("--sysid", "7")) == "v7" and vehicle_name(ns("--name", "alpha")) == "alpha"
    assert options_from_args(ns("--zenoh-truth")).truth_period_ms == 20
    assert options_from_args(ns("--zenoh-truth-period-ms", "0")).truth_period_ms == 0


def test_keys_and_vehicle_names() -> None:
    assert schema.key("v1", schema.ESTIMATE) == "mavftc/v1/estimate"
    assert schema.key("v1", schema.TRUTH) == "sim/v1/truth"
    assert schema.parse_key("mavftc/v1/status") == ("mavftc", "v1", "status")
    for bad in ("", "a/b", "a*", " a", "x?y"):
        with pytest.raises(schema.InvalidVehicleName):
            schema.key(bad, schema.ESTIMATE)
    with pytest.raises(schema.SchemaError):
        schema.parse_key("mavftc/v1/truth")


def test_decode_rejects_other_versions_and_missing_fields() -> None:
    good = schema.severity_payload("v1", 10, "AFTA", 2, "compensate")
    assert schema.decode(schema.encode(good))["level"] == "AFTA"
    with pytest.raises(schema.SchemaError, match="version"):
        schema.decode(json.dumps({**good, "schema": 2}))
    with pytest.raises(schema.SchemaError, match="lacks"):
        schema.decode(json.dumps({k: v for k, v in good.items() if k != "strategy"}))
    with pytest.raises(schema.SchemaError, match="does not match"):
        schema.decode(schema.encode(good), schema.EVENT)
    with pytest.raises(schema.SchemaError, match="not JSON"):
        schema.decode(b"\xff")


def test_decimator_follows_vehicle_time_and_resets_on_reboot() -> None:
    d = _Decimator(20)
    passed = [t for t in range(0, 1000, 4) if d.accept(t)]
    assert passed == list(range(0, 1000, 20))
    assert d.accept(5)  # clock went back (autopilot reboot): start again
    assert not d.accept(6)
    assert _Decimator(0).accept(1) and _Decimator(0).accept(1)


def test_options_from_args() -> None:
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    o = options_from_args(p.parse_args([]))
    assert o == ZenohOptions()
    o = options_from_args(
        p.parse_args(
            [
                "--zenoh-connect",
                "tcp/127.0.0.1:7447",
                "--zenoh-connect",
                "tcp/10.0.0.1:7447",
                "--zenoh-estimate-period-ms",
                "0",
                "--zenoh-gossip",
            ]
        )
    )
    assert o.connect == ("tcp/127.0.0.1:7447", "tcp/10.0.0.1:7447")
    assert o.estimate_period_ms == 0 and o.gossip_scouting and o.listen is None
    assert not options_from_args(p.parse_args(["--no-zenoh"])).enabled
    with pytest.raises(TelemetryConfigError):
        ZenohOptions(mode="mesh")


def test_resolve_ephemeral_picks_a_port() -> None:
    (ep,) = resolve_ephemeral(["tcp/127.0.0.1:0"])
    host, port = ep.removeprefix("tcp/").rsplit(":", 1)
    assert host == "127.0.0.1" and int(port) > 0
    assert resolve_ephemeral(["tcp/127.0.0.1:7447", "udp/127.0.0.1:9"]) == (
        "tcp/127.0.0.1:7447",
        "udp/127.0.0.1:9",
    )


# -- real sessions, one process --------------------------------------------------------------------


class Collector:
    def __init__(self) -> None:
        self.samples: list[tuple[str, dict[str, Any]]] = []
        self.lock = threading.Lock()

    def __call__(self, sample: Any) -> None:
        key = str(sample.key_expr)
        payload = schema.decode(sample.payload.to_bytes(), schema.parse_key(key)[2])
        with self.lock:
            self.samples.append((key, payload))

    def wait(self, n: int, timeout_s: float = 5.0) -> list[tuple[str, dict[str, Any]]]:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            with self.lock:
                if len(self.samples) >= n:
                    return list(self.samples)
            time.sleep(0.01)
        with self.lock:
            return list(self.samples)


@dataclass(frozen=True)
class Status:
    link: dict[str, Any]
    severity: str
    strategy: str
    capabilities: tuple[str, ...]
    config: dict[str, Any]


@pytest.mark.integration
def test_publish_every_kind_and_answer_status() -> None:
    tel = Telemetry("t1", ZenohOptions(estimate_period_ms=20, truth_period_ms=0))
    assert tel.locators and tel.locators[0].startswith("tcp/127.0.0.1:")
    sub_session, _ = open_session(ZenohOptions(connect=tel.locators))
    got = Collector()
    subs = [sub_session.declare_subscriber(k, got) for k in ("mavftc/**", "sim/**")]
    try:
        time.sleep(0.3)
        sent = sum(tel.publish_estimate(t, [0.1, 0, 0, 0], [1, 2, 3, 4], 0.2) for t in range(0, 200, 4))
        assert sent == 10 and tel.stats.decimated == 40
        assert tel.publish_severity(100, "PFTA", 0, "pftc")
        assert not tel.publish_severity(104, "PFTA", 0, "pftc")  # unchanged: not sent again
        assert tel.publish_severity(104, "PFTA", 0, "pftc", force=True)
        assert tel.publish_event({"t_boot_ms": 120, "kind": "fault_detected", "rotor": 1})
        assert tel.publish_truth(
            120, [0, -1.5, 0, 0], [0, -400.0, 0, 0], [1, 0.8, 1, 1], [0, 0, 2], [0, 0, 0]
        )
        samples = got.wait(14)
        kinds = [k for k, _ in samples]
        assert kinds.count("mavftc/t1/estimate") == 10
        assert kinds.count("mavftc/t1/severity") == 2
        event = next(p for k, p in samples if k.endswith("/event"))
        assert event["event"] == {"t_boot_ms": 120, "kind": "fault_detected", "rotor": 1}
        truth = next(p for k, p in samples if k == "sim/t1/truth")
        assert truth["rotor_effectiveness"] == [1.0, 0.8, 1.0, 1.0]

        tel.set_status_provider(
            lambda: Status(
                {"state": "ok", "last_heartbeat_ms": 980}, "PFTA", "pftc", ("compensate", "land"), {"a": 1}
            )
        )
        replies = list(sub_session.get("mavftc/t1/status", timeout=3.0))
        assert len(replies) == 1 and replies[0].ok is not None
        status = schema.decode(replies[0].ok.payload.to_bytes(), schema.STATUS)
        assert status["vehicle"] == "t1" and status["link"]["state"] == "ok"
        assert status["capabilities"] == ["compensate", "land"] and status["strategy"] == "pftc"

        def broken() -> dict[str, Any]:
            raise KeyError("oops")

        tel.set_status_provider(broken)
        replies = list(sub_session.get("mavftc/t1/status", timeout=3.0))
        assert len(replies) == 1 and replies[0].err is not None
        assert "KeyError" in replies[0].err.payload.to_string()
    finally:
        for s in subs:
            s.undeclare()
        sub_session.close()
        tel.close()


@pytest.mark.integration
def test_misconfigured_endpoint_gives_one_warning_and_a_null_publisher(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING)
    # An address this host does not have: zenoh cannot listen there.
    tel = open_telemetry("v1", ZenohOptions(listen=("tcp/10.255.255.1:5",)))
    assert isinstance(tel, NullTelemetry) and not tel.enabled
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "flying on without it" in warnings[0].getMessage()
    assert "10.255.255.1" in warnings[0].getMessage() and ".rs:" not in warnings[0].getMessage()
    # Every call still works and says nothing more.
    for t in range(100):
        assert not tel.publish_estimate(t, [0.0] * 4, [0.0] * 4, 0.0)
    assert not tel.publish_severity(0, "NA", None, "none")
    assert not tel.publish_event({"kind": "x"})
    assert not tel.publish_status({})
    tel.set_status_provider(dict)
    assert not tel.publish_truth(0, [0] * 4, [0] * 4, [1] * 4, [0] * 3, [0] * 3)
    tel.close()
    assert len([r for r in caplog.records if r.levelno == logging.WARNING]) == 1

    caplog.clear()
    for bad in (
        ZenohOptions(config_file="/nonexistent/zenoh.json5"),
        ZenohOptions(listen=("nonsense",)),
        ZenohOptions(mode="client", connect=(resolve_ephemeral(["tcp/127.0.0.1:0"])[0],)),
    ):
        assert isinstance(open_telemetry("v1", bad), NullTelemetry)
    assert len([r for r in caplog.records if r.levelno == logging.WARNING]) == 3
    assert isinstance(open_telemetry("v1", ZenohOptions(enabled=False)), NullTelemetry)


@pytest.mark.integration
def test_publishing_after_close_never_raises(caplog: pytest.LogCaptureFixture) -> None:
    tel = Telemetry("t2", ZenohOptions(estimate_period_ms=0))
    tel.session.close()  # the session dies under the publisher
    caplog.set_level(logging.WARNING)
    for t in range(10):
        tel.publish_estimate(t, [0.0] * 4, [0.0] * 4, 0.0)
    assert tel.stats.published.get("estimate", 0) == 0
    assert len([r for r in caplog.records if r.levelno == logging.WARNING]) <= 1
    tel.close()
    tel.close()
