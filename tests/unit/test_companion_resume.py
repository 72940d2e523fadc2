"""A companion (re)started against the project's SITL: every decision waits for what the SITL holds.

Through a fake link into the real companion application: the plant is the SITL still flying a
dead companion's compensation (hovering still on rotors commanded to weight + 7 N, i.e. a −7 N
thrust fault compensated by +7 N), which a companion starting afresh reads as a new fault within
a fraction of a second. Checked: nothing is decided (observers frozen, no detection, severity or
strategy, nothing sent but the FTC_COMPENSATION_STATE request) until the SITL's state arrives,
then its compensation is taken over; without an answer the companion decides afresh after
STATE_WAIT_MS of the autopilot's clock, at once after a refusal, and says so; nothing is decided
before the plugin is chosen either; a dry run holds nothing. The wait itself
(:class:`CompensationStateWait`) on the autopilot's clock.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from link_fakes import DatagramConnection, FakeAutopilot, FakeClock, parse_all
from test_companion_trust import FAULT_N, PROFILE, _compensation_state, _events
from test_link_plugins import the_sitls_autopilot_version

from companion.adapters.base import AutopilotIdentity, CommandChannel, CommandOutcome
from companion.adapters.sitl import STATE_WAIT_MS, CompensationStateWait, SitlAdapter
from companion.app import AppConfig, Companion
from companion.link import Link, LinkConfig
from companion.mavlink.dialect import mavftc

T0_MS = 5000
PERIOD_MS = 10  # 100 Hz telemetry
HEARTBEAT_EVERY = 100  # samples (1 Hz)
STATE_ID = mavftc.MAVLINK_MSG_ID_FTC_COMPENSATION_STATE
#: what the link itself asks for at start (the SITL plugin is chosen by it)
IDENTIFY_ID = mavftc.MAVLINK_MSG_ID_AUTOPILOT_VERSION
#: the compensated plant's rotor command: hovering still on weight - FAULT_N
COMPENSATED_PWM = PROFILE.omega_sq_to_pwm((PROFILE.weight_n - FAULT_N) / (4 * PROFILE.thrust_coeff_n_s2))
DECISIONS = ("detection", "severity", "strategy", "isolation", "parking", "action")
#: a fresh companion decides on the compensated plant within this of its first sample (310 ms here)
FRESH_DECIDES_WITHIN_MS = 600
AP = AutopilotIdentity(1, 1, mavftc.MAV_AUTOPILOT_GENERIC, mavftc.MAV_TYPE_QUADROTOR)


def _companion(tmp_path: Path, dry_run: bool = False) -> tuple[Companion, DatagramConnection,
                                                                FakeAutopilot, FakeClock]:
    """A companion that has heard the SITL's HEARTBEAT (its plugin not chosen yet)."""
    conn, clock = DatagramConnection(), FakeClock()
    link = Link("udpin:fake", PROFILE, LinkConfig(dry_run=dry_run), connection=conn, clock=clock)
    app = Companion(AppConfig(master="udpin:fake", vehicle="pelican", events=tmp_path / "e.jsonl",
                              dry_run=dry_run), PROFILE, link=link)
    ap = FakeAutopilot()
    conn.chunks.append(ap.heartbeat(autopilot=mavftc.MAV_AUTOPILOT_GENERIC))
    app.step(timeout_s=0.0)
    return app, conn, ap, clock


def _identified(app: Companion, conn: DatagramConnection, ap: FakeAutopilot) -> None:
    """The link's AUTOPILOT_VERSION request answered: the SITL plugin chosen."""
    conn.chunks.append(ap.ack(mavftc.MAV_CMD_REQUEST_MESSAGE))
    conn.chunks.append(the_sitls_autopilot_version())
    app.step(timeout_s=0.0)
    assert isinstance(app.adapter, SitlAdapter)


def _sitl_companion(tmp_path: Path, dry_run: bool = False) -> tuple[Companion, DatagramConnection,
                                                                     FakeAutopilot, FakeClock]:
    """A companion that has found the SITL: its identification request answered, the plugin chosen."""
    app, conn, ap, clock = _companion(tmp_path, dry_run)
    _identified(app, conn, ap)
    return app, conn, ap, clock


def _fly(app: Companion, conn: Any, ap: FakeAutopilot, clock: Any, k0: int, n: int) -> list[bool]:
    """``n`` samples of the compensated plant from sample ``k0``; each one's estimate frozen?"""
    frozen = []
    for k in range(k0, k0 + n):
        conn.chunks.append(b"".join(ap.frame(T0_MS + PERIOD_MS * k, pwm=(COMPENSATED_PWM,) * 4)))
        if k % HEARTBEAT_EVERY == 0:
            conn.chunks.append(ap.heartbeat(autopilot=mavftc.MAV_AUTOPILOT_GENERIC))
        app.step(timeout_s=0.0)
        clock.t += PERIOD_MS / 1000.0
        assert app._last_estimate is not None
        frozen.append(app._last_estimate.frozen)
    return frozen


def _sent(conn: Any) -> list[Any]:
    return parse_all(b"".join(conn.written))


def _commands(conn: Any) -> list[tuple[int, float]]:
    return [(m.command, m.param1) for m in _sent(conn) if m.get_type() in ("COMMAND_LONG", "COMMAND_INT")]


def _kinds(tmp_path: Path) -> list[str]:
    return [str(e["type"]) for e in _events(tmp_path)]


def _notes(tmp_path: Path) -> list[tuple[int, str]]:
    """(t_boot_ms, text) of the adapter's notes, without the adapter's name."""
    return [(int(e["t_boot_ms"]), str(e["text"]).removeprefix("sitl adapter: "))  # type: ignore[call-overload]
            for e in _events(tmp_path) if e["type"] == "adapter"]


def _holds(app: Companion) -> bool:
    assert isinstance(app.adapter, SitlAdapter)
    return app.adapter.holds_decisions


def test_decisions_are_held_until_the_state_answer_then_it_is_taken_over(tmp_path: Path) -> None:
    app, conn, ap, clock = _sitl_companion(tmp_path)
    assert (mavftc.MAV_CMD_REQUEST_MESSAGE, STATE_ID) in _commands(conn)  # asked when the plugin was chosen
    held_n = (STATE_WAIT_MS - 300) // PERIOD_MS  # most of the wait
    assert held_n * PERIOD_MS > FRESH_DECIDES_WITHIN_MS  # long enough for a fresh companion to decide
    frozen = _fly(app, conn, ap, clock, 0, held_n)
    app.outputs.flush()
    assert all(frozen) and app.core.supervisor.strategy.name == "NONE"
    assert not set(DECISIONS) & set(_kinds(tmp_path))
    # nothing said to the vehicle but the requests (the link's identification and ours, resent)
    assert set(_commands(conn)) == {(mavftc.MAV_CMD_REQUEST_MESSAGE, IDENTIFY_ID),
                                    (mavftc.MAV_CMD_REQUEST_MESSAGE, STATE_ID)}
    assert not [m for m in _sent(conn) if m.get_type() == "FTC_COMPENSATION"]

    conn.chunks.append(_compensation_state(ap, T0_MS + PERIOD_MS * held_n))
    frozen = _fly(app, conn, ap, clock, held_n, 1000)  # 10 s more
    app.close()
    assert not any(frozen[1:])
    kinds = _kinds(tmp_path)
    assert kinds.count("resume") == 1 and not set(DECISIONS) & set(kinds)
    assert [n for _, n in _notes(tmp_path)] == ["FTC_COMPENSATION_STATE: AFTC in force; deciding"]
    comp = [m for m in _sent(conn) if m.get_type() == "FTC_COMPENSATION"]
    assert len(comp) >= 999 and all(m.strategy == mavftc.MAVFTC_STRATEGY_AFTC for m in comp)
    assert all(abs(m.u_offset[0] + FAULT_N) < 1.0 for m in comp)


def test_nothing_is_decided_before_the_plugin_is_chosen(tmp_path: Path) -> None:
    """The identification's round trip (320 ms of sim time in a loaded pair run) is held too."""
    app, conn, ap, clock = _companion(tmp_path)
    late_n = FRESH_DECIDES_WITHIN_MS // PERIOD_MS + 20  # the AUTOPILOT_VERSION answer comes late
    frozen = _fly(app, conn, ap, clock, 0, late_n)
    app.outputs.flush()
    assert app.adapter is None and all(frozen)
    assert not set(DECISIONS) & set(_kinds(tmp_path))
    _identified(app, conn, ap)
    conn.chunks.append(_compensation_state(ap, T0_MS + PERIOD_MS * late_n))
    frozen = _fly(app, conn, ap, clock, late_n, 500)
    app.close()
    assert not any(frozen[1:])
    kinds = _kinds(tmp_path)
    assert kinds.count("resume") == 1 and not set(DECISIONS) & set(kinds)


def test_without_an_answer_it_decides_afresh_after_the_wait(tmp_path: Path) -> None:
    app, conn, ap, clock = _sitl_companion(tmp_path)
    n = 800  # 8 s
    frozen = _fly(app, conn, ap, clock, 0, n)
    app.close()
    released = frozen.index(False)
    assert all(frozen[:released]) and not any(frozen[released:])
    # the wait runs on the autopilot's clock from the first sample: released on the next sample
    assert released == STATE_WAIT_MS // PERIOD_MS + 1
    said = f"no FTC_COMPENSATION_STATE within {STATE_WAIT_MS} ms: deciding afresh"
    assert _notes(tmp_path) == [(T0_MS + STATE_WAIT_MS, said)]
    # what was held: a fresh companion reads the compensated plant as a new fault, soon after the wait
    ev = _events(tmp_path)
    first = next(e for e in ev if e["type"] in DECISIONS)
    assert 0 < int(first["t_boot_ms"]) - (T0_MS + STATE_WAIT_MS) < FRESH_DECIDES_WITHIN_MS  # type: ignore[call-overload]
    assert "resume" not in _kinds(tmp_path)


def test_a_refused_request_decides_afresh_at_once(tmp_path: Path) -> None:
    app, conn, ap, clock = _sitl_companion(tmp_path)
    conn.chunks.append(ap.ack(mavftc.MAV_CMD_REQUEST_MESSAGE, mavftc.MAV_RESULT_DENIED))
    app.step(timeout_s=0.0)
    assert not _holds(app)
    frozen = _fly(app, conn, ap, clock, 0, 50)
    app.close()
    assert not any(frozen[1:])  # the first sample only initialises the observers
    assert [n for _, n in _notes(tmp_path)] == ["FTC_COMPENSATION_STATE request DENIED: deciding afresh"]


def test_an_invalid_answer_keeps_holding_and_a_valid_one_is_taken_over(tmp_path: Path) -> None:
    app, conn, ap, clock = _sitl_companion(tmp_path)
    conn.chunks.append(ap.pack(mavftc.MAVLink_ftc_compensation_state_message(
        T0_MS, T0_MS - 20, mavftc.MAVFTC_STRATEGY_AFTC, 1, 191, [-FAULT_N, 0.0, 0.0, 0.0], 4,
        [1.5] * 4 + [0.0] * 4, 0)))  # effectiveness outside (0, 1]
    assert all(_fly(app, conn, ap, clock, 0, 50))
    conn.chunks.append(_compensation_state(ap, T0_MS + 50 * PERIOD_MS))
    frozen = _fly(app, conn, ap, clock, 50, 300)
    app.close()
    assert not any(frozen[1:])
    assert app.link.stats.invalid_field == 1 and _kinds(tmp_path).count("resume") == 1
    assert not set(DECISIONS) & set(_kinds(tmp_path))


def test_nothing_in_force_releases_without_a_takeover(tmp_path: Path) -> None:
    app, conn, ap, clock = _sitl_companion(tmp_path)
    # as the SITL says it: no effectiveness in force (rotor_count 0)
    conn.chunks.append(ap.pack(mavftc.MAVLink_ftc_compensation_state_message(
        T0_MS, 0, mavftc.MAVFTC_STRATEGY_NONE, 0, 0, [0.0] * 4, 0, [1.0] * 8, 0)))
    frozen = _fly(app, conn, ap, clock, 0, 10)
    app.close()
    assert not any(frozen[1:]) and "resume" not in _kinds(tmp_path)
    assert app.link.stats.invalid_field == 0
    assert [n for _, n in _notes(tmp_path)] == ["FTC_COMPENSATION_STATE: NONE in force; deciding"]


def test_a_dry_run_asks_nothing_and_holds_nothing(tmp_path: Path) -> None:
    app, conn, ap, clock = _sitl_companion(tmp_path, dry_run=True)
    frozen = _fly(app, conn, ap, clock, 0, 10)
    app.close()
    assert not any(frozen[1:]) and not _holds(app)
    assert not _commands(conn)


# -- the wait alone ------------------------------------------------------------------------------
def _wait() -> tuple[CompensationStateWait, list[str], list[Any]]:
    wire: list[Any] = []
    notes: list[str] = []
    ch = CommandChannel(lambda m: wire.append(m) or True)
    return CompensationStateWait(AP, ch, 4, 0.0, notes), notes, wire


def _state(src: tuple[int, int] = (1, 1), strategy: int = mavftc.MAVFTC_STRATEGY_AFTC) -> Any:
    mav = mavftc.MAVLink(None, *src)
    msg = mavftc.MAVLink_ftc_compensation_state_message(1000, 980, strategy, 1, 191, [7.0, 0.0, 0.0, 0.0], 4,
                                                        [1.0] * 8, 0)
    return mav.decode(bytearray(msg.pack(mav)))


def test_the_wait_asks_once_and_times_out_on_the_autopilots_clock() -> None:
    wait, notes, wire = _wait()
    assert [(m.command, m.param1, m.target_system, m.target_component) for m in wire] == [
        (mavftc.MAV_CMD_REQUEST_MESSAGE, STATE_ID, AP.system_id, AP.component_id)]
    wait.tick(60_000)
    wait.tick(60_000 + STATE_WAIT_MS - 1)
    assert wait.holding
    wait.tick(1_000)  # the autopilot rebooted: its clock restarts the wait
    wait.tick(1_000 + STATE_WAIT_MS - 1)
    assert wait.holding and not notes
    wait.tick(1_000 + STATE_WAIT_MS)
    assert not wait.holding and len(notes) == 1
    wait.on_message(_state())
    wait.tick(10_000_000)
    assert len(notes) == 1  # each end is said once


def test_the_wait_ends_only_on_the_autopilots_valid_state_or_a_refusal() -> None:
    wait, notes, _ = _wait()
    wait.on_message(_state(src=(1, 191)))  # another component's: not the autopilot's answer
    assert wait.holding
    wait._answered(CommandOutcome.ACCEPTED)  # accepted: the state itself is still to come
    wait._answered(CommandOutcome.NO_ACK)  # the periodic state may still come within the wait
    assert wait.holding
    wait.on_message(_state())
    assert not wait.holding and notes == ["sitl adapter: FTC_COMPENSATION_STATE: AFTC in force; deciding"]
    refused, notes2, _ = _wait()
    refused._answered(CommandOutcome.UNSUPPORTED)
    assert not refused.holding and notes2 == ["sitl adapter: FTC_COMPENSATION_STATE request UNSUPPORTED: "
                                              "deciding afresh"]


def test_an_adapter_made_without_asking_never_holds() -> None:
    ch = CommandChannel(lambda m: True)
    assert not SitlAdapter(AP, lambda m: True, ch, 4).holds_decisions
    assert not ch.in_flight()
