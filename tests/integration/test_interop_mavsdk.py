"""MAVSDK (PyPI 4.x, the ctypes binding) against the SITL autopilot, as a companion computer would."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from tests.integration.sitl_harness import C, Client, sitl_process
from tools.pair import free_udp_port

pytestmark = pytest.mark.integration

mavsdk = pytest.importorskip("mavsdk")


def _until(pred: Callable[[], Any], timeout_s: float, what: str) -> Any:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise TimeoutError(what)


def test_mavsdk_companion_flies_and_injects_failure() -> None:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.failure import Failure, FailureType, FailureUnit
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    port = free_udp_port()
    truth = Client()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    plugins: list[Any] = []
    try:
        with sitl_process([f"udpout:127.0.0.1:{port}", truth.url], speedup=4.0, extra=("--truth",)):
            sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = sdk.first_autopilot(10.0)
            assert system is not None, "MAVSDK did not see the autopilot"
            tel, act, fail, par = Telemetry(system), Action(system), Failure(system), Param(system)
            plugins += [tel, act, fail, par]
            truth.heartbeat()
            truth.quiet(10.0)
            # stay armed on the ground while the failure is checked (no auto-disarm)
            assert truth.param_set("DISARM_PRFLT", 0.0).param_value == 0.0
            # telemetry MAVSDK decodes from the standard messages
            _until(lambda: tel.health().is_gyrometer_calibration_ok, 10.0, "health")
            att = tel.attitude_euler()
            assert abs(att.roll_deg) < 1.0 and abs(att.pitch_deg) < 1.0
            _until(lambda: abs(tel.position().latitude_deg) > 1.0, 10.0, "position")
            pos = tel.position()
            assert pos.latitude_deg == pytest.approx(47.397742, abs=1e-5)
            assert tel.armed() is False
            _until(lambda: tel.landed_state().name == "ON_GROUND", 10.0, "landed state")
            mode_on_ground = tel.flight_mode().name
            act.set_takeoff_altitude(5.0)
            act.arm()
            _until(lambda: tel.armed(), 5.0, "armed")
            act.takeoff()
            _until(lambda: tel.position().relative_altitude_m > 4.5, 30.0, "climb to 5 m")
            _until(lambda: tel.landed_state().name == "IN_AIR", 10.0, "in air")
            mode_air = tel.flight_mode().name
            act.land()
            _until(lambda: not tel.armed(), 60.0, "land and disarm")
            assert tel.landed_state().name == "ON_GROUND"
            # Failure plugin: SYS_FAILURE_EN first, then rotor 2 off; the truth shows it
            par.set_param_int("SYS_FAILURE_EN", 1)
            act.arm()
            _until(lambda: tel.armed(), 5.0, "armed again")
            # read the truth link continuously from here on: the pure-Python client must not fall
            # behind (the kernel would drop the datagrams that show the fault)
            dead: list[Any] = []
            seen_truth: list[Any] = []
            stop = threading.Event()

            def reader() -> None:
                while not stop.is_set():
                    m = truth.recv(0.2)
                    if m is not None and m.get_type() == "FTC_SIM_TRUTH":
                        seen_truth.append(m)
                        if m.rotor_effectiveness[1] < 0.01:
                            dead.append(m)

            th = threading.Thread(target=reader, daemon=True)
            th.start()
            try:
                time.sleep(0.5)
                fail.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 2)
                _until(lambda: dead, 10.0, f"truth shows rotor 2 off ({len(seen_truth)} truth messages)")
            finally:
                stop.set()
                th.join(2.0)
            assert dead[0].rotor_effectiveness[0] == pytest.approx(1.0, abs=1e-6)
            assert any("Failure injected: motor 2" in t for t in truth.texts), truth.texts
            if tel.armed():
                act.disarm()
            print(f"MAVSDK flight modes: on ground {mode_on_ground}, in air {mode_air}")
            assert mode_air in ("HOLD", "TAKEOFF")
    finally:
        for p in plugins:
            p.destroy()
        sdk.destroy()
        truth.close()
    assert C.MAV_RESULT_ACCEPTED == 0
