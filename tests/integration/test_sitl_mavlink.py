"""The SITL autopilot over real UDP MAVLink 2, driven by a pymavlink client (ephemeral ports)."""

from __future__ import annotations

import math
import socket
import struct
import subprocess
import time
from collections.abc import Iterator

import pytest

from sitl.pacing import LOCKSTEP_STALL_S
from tests.integration.sitl_harness import REPO, C, Client, sitl_cmd, sitl_process

pytestmark = pytest.mark.integration

MODE_DISARMED = 0x01040000
MODE_TAKEOFF = 0x02040000
MODE_HOLD = 0x03040000
MODE_LAND = 0x06040000
ARMED = C.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.fixture
def client() -> Iterator[Client]:
    c = Client()
    try:
        yield c
    finally:
        c.close()


def _start(c: Client, *extra: str, speedup: float = 20.0, quiet: bool = True):  # type: ignore[no-untyped-def]
    ctx = sitl_process([c.url], speedup=speedup, extra=extra)
    proc = ctx.__enter__()
    try:
        c.heartbeat()
        if quiet:
            c.quiet()
    except BaseException:
        ctx.__exit__(None, None, None)
        raise
    return ctx, proc


@pytest.fixture
def sitl(client: Client) -> Iterator[Client]:
    ctx, _ = _start(client)
    try:
        yield client
    finally:
        ctx.__exit__(None, None, None)


@pytest.fixture
def sitl_truth(client: Client) -> Iterator[Client]:
    ctx, _ = _start(client, "--truth")
    try:
        yield client
    finally:
        ctx.__exit__(None, None, None)


def test_arm_takeoff_hold_land_disarm(sitl: Client) -> None:
    c = sitl
    c.keep = {"HEARTBEAT", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED"}
    hb = c.heartbeat()
    assert hb.type == C.MAV_TYPE_QUADROTOR and hb.custom_mode == MODE_DISARMED
    assert hb.base_mode & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == C.MAV_STATE_STANDBY
    c.takeoff(10.0)
    pos = c.wait_type("LOCAL_POSITION_NED")
    assert abs(pos.z + 10.0) < 0.35
    hb = c.heartbeat()
    assert hb.custom_mode == MODE_HOLD and hb.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == C.MAV_STATE_ACTIVE
    c.wait_sim(3.0)
    pos = c.wait_type("LOCAL_POSITION_NED")
    assert abs(pos.z + 10.0) < 0.2 and math.hypot(pos.x, pos.y) < 0.2, "hold drifts"
    assert c.command(C.MAV_CMD_NAV_LAND).result == C.MAV_RESULT_ACCEPTED
    c.wait_type("LOCAL_POSITION_NED", lambda m: m.z > -8.0)
    p1 = c.wait_type("LOCAL_POSITION_NED")
    p2 = c.wait_type("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= p1.time_boot_ms + 4000)
    speed = (p2.z - p1.z) / ((p2.time_boot_ms - p1.time_boot_ms) / 1000.0)
    assert abs(speed - 0.5) < 0.05, f"land speed {speed:.3f} m/s"
    c.wait_type("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and not m.base_mode & ARMED,
                wall_timeout_s=30.0)
    assert any("Landed" in t for t in c.texts), c.texts
    modes = [m.custom_mode for m in c.seen if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    order = [m for i, m in enumerate(modes) if i == 0 or modes[i - 1] != m]
    assert order == [MODE_DISARMED, MODE_TAKEOFF, MODE_HOLD, MODE_LAND, MODE_DISARMED], list(map(hex, order))
    landed = [m.landed_state for m in c.seen if m.get_type() == "EXTENDED_SYS_STATE"]
    order = [s for i, s in enumerate(landed) if i == 0 or landed[i - 1] != s]
    assert order == [C.MAV_LANDED_STATE_ON_GROUND, C.MAV_LANDED_STATE_TAKEOFF, C.MAV_LANDED_STATE_IN_AIR,
                     C.MAV_LANDED_STATE_LANDING, C.MAV_LANDED_STATE_ON_GROUND], order


def _rate_hz(c: Client, mtype: str, sim_s: float) -> float:
    first = c.wait_type(mtype)
    t0 = getattr(first, "time_boot_ms", None)
    n = 0
    while True:
        m = c.wait_type(mtype)
        t = m.time_boot_ms if t0 is not None else m.time_usec // 1000
        if t0 is None:
            t0 = first.time_usec // 1000
        n += 1
        if t - t0 >= sim_s * 1000:
            return n / ((t - t0) / 1000.0)


def test_stream_rates_in_sim_time(client: Client) -> None:
    ctx, _ = _start(client, quiet=False, speedup=5.0)
    try:
        c = client
        assert abs(_rate_hz(c, "ATTITUDE", 2.0) - 100.0) < 10.0  # default 100 Hz
        for mid in (C.MAVLINK_MSG_ID_LOCAL_POSITION_NED, C.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
                    C.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            assert c.set_interval(mid, 0).result == C.MAV_RESULT_ACCEPTED
        for hz in (50.0, 30.0, 250.0):
            assert c.set_interval(C.MAVLINK_MSG_ID_ATTITUDE, hz).result == C.MAV_RESULT_ACCEPTED
            c.wait_sim(0.2)
            got = _rate_hz(c, "ATTITUDE", 2.0)
            assert abs(got - hz) <= 0.1 * hz, f"asked {hz} Hz, got {got:.1f} Hz"
        # faster than the control rate (500 Hz) is refused, with a reason
        ack = c.set_interval(C.MAVLINK_MSG_ID_ATTITUDE, 1000.0)
        assert ack.result == C.MAV_RESULT_DENIED
        c.wait(lambda m: any("control rate" in t for t in c.texts), 5.0)
        # REQUEST_MESSAGE(MESSAGE_INTERVAL) reports this link's rate; SR_ATTITUDE (all links'
        # default) is not changed by one link's SET_MESSAGE_INTERVAL
        ack = c.command(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_MESSAGE_INTERVAL,
                        C.MAVLINK_MSG_ID_ATTITUDE)
        assert ack.result == C.MAV_RESULT_ACCEPTED
        assert c.wait_type("MESSAGE_INTERVAL", wall_timeout_s=5.0).interval_us == 4000
        assert c.param_get("SR_ATTITUDE").param_value == pytest.approx(100.0)
        # an unknown command is UNSUPPORTED
        assert c.command(31999).result == C.MAV_RESULT_UNSUPPORTED
        # REQUEST_MESSAGE: one AUTOPILOT_VERSION
        assert c.command(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
        av = c.wait_type("AUTOPILOT_VERSION", wall_timeout_s=5.0)
        assert av.capabilities & C.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert av.capabilities & C.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    finally:
        ctx.__exit__(None, None, None)


def test_retransmitted_command_acked_not_executed_twice(sitl: Client) -> None:
    c = sitl
    assert c.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    a1 = c.command(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 8.0, confirmation=0)
    # confirmation > any the first send may have used on its own retries (the harness retries)
    a2 = c.command(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 8.0, confirmation=5)
    assert a1.result == a2.result == C.MAV_RESULT_ACCEPTED
    c.wait_sim(1.0)
    assert sum("Takeoff to" in t for t in c.texts) == 1, c.texts
    # a new command (confirmation 0 again) does run
    c.command(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 8.0, confirmation=0)
    c.wait_sim(0.5)
    assert sum("Takeoff to" in t for t in c.texts) == 2, c.texts


def test_params_get_set_refuse(sitl: Client) -> None:
    c = sitl
    c.mav.param_request_list_send(1, 1)
    first = c.wait_type("PARAM_VALUE")
    names = {first.param_id}
    while len(names) < first.param_count:
        names.add(c.wait_type("PARAM_VALUE", wall_timeout_s=5.0).param_id)
    for n in ("LAND_SPEED", "SYS_FAILURE_EN", "SIM_ENGINE_FAIL", "SIM_ENGINE_MUL", "SR_ATTITUDE", "ATT_WN"):
        assert n in names
    assert c.param_get("LAND_SPEED").param_value == pytest.approx(0.5)
    assert c.param_set("LAND_SPEED", 0.8).param_value == pytest.approx(0.8)
    bad = c.param_set("LAND_SPEED", 99.0)
    assert bad.param_value == pytest.approx(0.8)
    c.wait(lambda m: any("LAND_SPEED" in t and "outside" in t for t in c.texts), 5.0)
    assert c.param_set("LAND_SPEED", math.nan).param_value == pytest.approx(0.8)
    assert c.param_set("SIM_ENGINE_MUL", 1.5).param_value == pytest.approx(1.0)
    assert c.param_set("SYS_FAILURE_EN", 0.5, C.MAV_PARAM_TYPE_INT32).param_value == 0.0
    v = c.param_set("SYS_FAILURE_EN", 1, C.MAV_PARAM_TYPE_INT32)
    assert v.param_value == 1.0 and v.param_type == C.MAV_PARAM_TYPE_INT32


def test_inject_failure_needs_sys_failure_en_and_changes_truth(sitl_truth: Client) -> None:
    c = sitl_truth
    c.takeoff(10.0)
    ack = c.command(C.MAV_CMD_INJECT_FAILURE, 101, 1, 1)
    assert ack.result == C.MAV_RESULT_DENIED
    c.wait(lambda m: any("SYS_FAILURE_EN" in t for t in c.texts), 5.0)
    tr = c.wait_type("FTC_SIM_TRUTH")
    assert tr.rotor_effectiveness[:4] == pytest.approx([1.0] * 4, abs=1e-6)
    c.param_set("SYS_FAILURE_EN", 1, C.MAV_PARAM_TYPE_INT32)
    assert c.command(C.MAV_CMD_INJECT_FAILURE, 101, 1, 2).result == C.MAV_RESULT_ACCEPTED
    tr = c.wait_type("FTC_SIM_TRUTH", lambda m: m.rotor_effectiveness[1] < 0.01)
    assert tr.rotor_effectiveness[0] == pytest.approx(1.0, abs=1e-6)
    assert tr.rotor_omega_sq_offset[1] < 0.0
    assert any("Failure injected" in t for t in c.texts)
    assert c.command(C.MAV_CMD_INJECT_FAILURE, 101, 0, 2).result == C.MAV_RESULT_ACCEPTED
    c.wait_type("FTC_SIM_TRUTH", lambda m: abs(m.rotor_effectiveness[1] - 1.0) < 1e-6)
    # types that are not simulated, and other units, are UNSUPPORTED
    assert c.command(C.MAV_CMD_INJECT_FAILURE, 101, 5, 1).result == C.MAV_RESULT_UNSUPPORTED
    assert c.command(C.MAV_CMD_INJECT_FAILURE, 0, 1, 0).result == C.MAV_RESULT_UNSUPPORTED


def test_sim_engine_mul_raises_that_motors_output(sitl: Client) -> None:
    c = sitl
    c.takeoff(10.0)
    c.wait_sim(2.0)
    before = c.wait_type("SERVO_OUTPUT_RAW")
    assert c.param_set("SIM_ENGINE_FAIL", 1, C.MAV_PARAM_TYPE_INT32).param_value == 1.0
    assert c.param_set("SIM_ENGINE_MUL", 0.8).param_value == pytest.approx(0.8)
    c.wait_sim(8.0)
    after = c.wait_type("SERVO_OUTPUT_RAW")
    pos = c.wait_type("LOCAL_POSITION_NED")
    others = [after.servo2_raw, after.servo3_raw, after.servo4_raw]
    # healthy hover ~1500 on this profile; motor 1 must rise to (1500 - 1000) / 0.8 + 1000 = 1625
    assert abs(before.servo1_raw - 1500) < 15
    assert after.servo1_raw > max(others) + 80, (after.servo1_raw, others)
    assert abs(after.servo1_raw - 1625) < 25
    assert abs(pos.z + 10.0) < 0.3, "altitude held"


def _frame(seq: int, msgid: int, payload: bytes, sysid: int = 255, compid: int = 190) -> bytes:
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16)
    return hdr + payload + b"\x00\x00"  # CRC wrong on purpose (or the id unknown)


def test_bad_input_counted_and_survived(sitl: Client) -> None:
    c = sitl
    c.wait_type("SYS_STATUS")
    assert c.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    addr = next(iter(c.conn.clients))
    sock = c.conn.port
    good = c.mav.heartbeat_encode(C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(c.mav)
    junk = [b"\x00garbage\xff" * 5, _frame(1, 0, b"\x00" * 9), good[:7], _frame(2, 0x12345, b"abc"),
            good[:-1] + bytes([good[-1] ^ 0xFF])]
    for j in junk:
        sock.sendto(j, addr)
    # NaN / inf content and messages for somebody else
    c.mav.param_set_send(1, 1, b"LAND_SPEED", math.inf, C.MAV_PARAM_TYPE_REAL32)
    c.mav.command_long_send(7, 1, C.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    c.mav.set_position_target_local_ned_send(0, 1, 1, C.MAV_FRAME_LOCAL_NED, 0, math.nan, 0, -5, 0, 0, 0,
                                             0, 0, 0, 0, 0)
    # 6 errors: the frame of an unknown id is not one (the framer drops it unread: the link's
    # dropped_unread in the exit summary)
    st = c.wait_type("SYS_STATUS", lambda m: m.errors_comm >= 6, wall_timeout_s=10.0)
    assert st.errors_comm >= 6
    # flood: 10,000 datagrams in about a second while the vehicle flies
    t0_ms = c.wait_type("ATTITUDE").time_boot_ms
    c.keep = {"SYS_STATUS"}
    w0 = time.monotonic()
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for i in range(10_000):
            flood.sendto(junk[i % len(junk)] if i % 2 else good, addr)
            if i % 1000 == 999:
                time.sleep(0.08)
    finally:
        flood.close()
    # physics kept running: sim time advanced at about the requested speedup (drain what queued
    # up in our socket while we were flooding; the newest stamp is the vehicle's time now)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        c.recv(0.1)
    wall = time.monotonic() - w0
    t1_ms = c.time_boot_ms
    assert (t1_ms - t0_ms) / 1000.0 > 0.5 * 20.0 * wall, "physics stalled during the flood"
    # counted: errors_comm, and drop_rate_comm while the flood lasted (datagrams the kernel drops
    # when its buffer overflows never reach the autopilot, so not all 5,000 bad ones are counted)
    st = c.wait_type("SYS_STATUS")
    assert st.errors_comm > 1000, st
    assert max(m.drop_rate_comm for m in c.seen if m.get_type() == "SYS_STATUS") > 1000
    # still alive and obeying
    assert c.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == C.MAV_RESULT_ACCEPTED
    c.heartbeat()


def test_routing_between_links() -> None:
    gcs = Client(255, 190)
    comp = Client(1, 191)
    try:
        with sitl_process([gcs.url, comp.url], speedup=10.0):
            gcs.heartbeat()
            comp.heartbeat()
            gcs.quiet()
            comp.quiet()
            # the companion's heartbeat and STATUSTEXT reach the ground station
            comp.mav.heartbeat_send(C.MAV_TYPE_ONBOARD_CONTROLLER, C.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            comp.mav.statustext_send(C.MAV_SEVERITY_INFO, b"companion says hi")
            gcs.wait_type("HEARTBEAT", lambda m: m.get_srcComponent() == 191, wall_timeout_s=5.0)
            gcs.wait(lambda m: "companion says hi" in gcs.texts, 5.0)
            # a command addressed to the companion is forwarded to it, and not ACKed by the autopilot
            gcs.mav.heartbeat_send(C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            gcs.wait_sim(0.2)
            gcs.command(C.MAV_CMD_REQUEST_MESSAGE, 0, target=(1, 191), wait_ack=False)
            cmd = comp.wait_type("COMMAND_LONG", wall_timeout_s=5.0)
            assert (cmd.target_system, cmd.target_component, cmd.get_srcSystem()) == (1, 191, 255)
            with pytest.raises(TimeoutError):
                gcs.wait_type("COMMAND_ACK", wall_timeout_s=1.0)
            # and both links command the autopilot
            assert comp.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
            gcs.wait_type("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.base_mode & 128)
    finally:
        gcs.close()
        comp.close()


def test_companion_loss_failsafe_lands(client: Client) -> None:
    ctx, _ = _start(client, speedup=10.0)
    try:
        c = client
        c.takeoff(10.0)
        for _ in range(3):
            c.mav.heartbeat_send(C.MAV_TYPE_ONBOARD_CONTROLLER, C.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            c.mav.ftc_compensation_send(c.time_boot_ms, 1, 1, C.MAVFTC_STRATEGY_AFTC, [0.0] * 4, 4,
                                        [1.0] * 4 + [0.0] * 4)
            c.wait_sim(1.0)
        c.wait(lambda m: any("Compensation: AFTC" in t for t in c.texts), 5.0)
        # no more heartbeats: after 3 s (sim and wall) → LAND and say so
        c.wait_type("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.custom_mode == MODE_LAND,
                    wall_timeout_s=10.0)
        assert any("Failsafe" in t for t in c.texts), c.texts
    finally:
        ctx.__exit__(None, None, None)


def _ftc_status(c: Client, time_boot_ms: int) -> None:
    c.mav.ftc_status_send(time_boot_ms, 0, 0, 0, 0, 0, 0, 0, [0.0] * 4, 0.0, 4, [0.0] * 8)


#: how far past its allowance a held SITL may have been when the companion's stamp arrived (the
#: client reads its telemetry late under load) [ms sim time]
HOLD_SLACK_MS = 700


def test_lockstep_holds_the_sim_at_the_companions_progress_and_lets_go_of_a_silent_one() -> None:
    ahead_ms = 300
    # a companion (component 191) that reports the autopilot time of the newest sample it used
    comp = Client(sysid=1, compid=C.MAV_COMP_ID_ONBOARD_COMPUTER)
    ctx, _ = _start(comp, "--lockstep-companion", str(ahead_ms), speedup=10.0)
    try:
        comp.wait_type("ATTITUDE")
        stamp = comp.time_boot_ms
        _ftc_status(comp, stamp)
        # the sim runs to stamp + ahead and stops there: no frame stamped later while we are silent
        t0 = time.monotonic()
        late = []
        while time.monotonic() - t0 < 0.5 * LOCKSTEP_STALL_S:
            m = comp.recv(0.05)
            if m is not None and m.get_type() == "ATTITUDE":
                late.append(m.time_boot_ms)
        # unheld, ×10 would have flown 0.5 × LOCKSTEP_STALL_S × 10 s of sim time by now
        assert late and max(late) <= stamp + ahead_ms + HOLD_SLACK_MS, (stamp, late[-5:])
        # progress releases it by that much again
        _ftc_status(comp, stamp + 1000)
        comp.wait_type("ATTITUDE", lambda m: m.time_boot_ms >= stamp + 1000, wall_timeout_s=5.0)
        # silent for longer than LOCKSTEP_STALL_S: not waited for (a dead companion must not stop the sim)
        comp.wait_type("ATTITUDE", lambda m: m.time_boot_ms >= stamp + 1000 + ahead_ms + 2000,
                       wall_timeout_s=5.0 + 2 * LOCKSTEP_STALL_S)
    finally:
        ctx.__exit__(None, None, None)
        comp.close()


def test_lockstep_needs_a_paced_loop(client: Client) -> None:
    out = subprocess.run(sitl_cmd([client.url], 0.0, ("--lockstep-companion", "100", "--duration", "1")),
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "lockstep" in out.stderr
