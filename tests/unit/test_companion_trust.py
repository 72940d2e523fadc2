"""The companion application's side of trust: a compensation in force taken over after a
restart (FTC_COMPENSATION_STATE through a fake link), the autopilot's STATUSTEXT rate-limited
into the events file, the input counters in the stop event, and the key never written."""

from __future__ import annotations

import json
from pathlib import Path

from link_fakes import DatagramConnection, FakeAutopilot, FakeClock, parse_all
from test_link_plugins import the_sitls_autopilot_version

from companion.adapters.sitl import SitlAdapter
from companion.app import STATUSTEXT_BURST, AppConfig, Companion
from companion.link import Link, LinkConfig
from companion.mavlink.dialect import mavftc
from companion.mavlink.signing import key_from_passphrase
from companion.model.vehicle import load_profile

PROFILE = load_profile("pelican")
FAULT_N = -7.0  # AFTA on pelican's thrust bounds: the compensation in force is +7 N


def _sitl_companion(tmp_path: Path,
                    **cfg: object) -> tuple[Companion, DatagramConnection, FakeAutopilot, FakeClock]:
    conn, clock = DatagramConnection(), FakeClock()
    link = Link("udpin:fake", PROFILE, LinkConfig(signing_key=cfg.get("signing_key")),  # type: ignore[arg-type]
                connection=conn, clock=clock)
    app = Companion(AppConfig(master="udpin:fake", vehicle="pelican", events=tmp_path / "e.jsonl", **cfg),  # type: ignore[arg-type]
                    PROFILE, link=link)
    ap = FakeAutopilot()
    conn.chunks.append(ap.heartbeat(autopilot=mavftc.MAV_AUTOPILOT_GENERIC))
    app.step(timeout_s=0.0)
    conn.chunks.append(the_sitls_autopilot_version())
    app.step(timeout_s=0.0)
    assert isinstance(app.adapter, SitlAdapter)
    return app, conn, ap, clock


def _events(tmp_path: Path) -> list[dict[str, object]]:
    return [json.loads(x) for x in (tmp_path / "e.jsonl").read_text().splitlines()]


def _compensation_state(ap: FakeAutopilot, t_ms: int) -> bytes:
    return ap.pack(mavftc.MAVLink_ftc_compensation_state_message(
        t_ms, t_ms - 20, mavftc.MAVFTC_STRATEGY_AFTC, 1, 191, [-FAULT_N, 0.0, 0.0, 0.0], 4,
        [1.0] * 4 + [0.0] * 4, 0))


def test_restarted_companion_takes_over_the_compensation_in_force(tmp_path: Path) -> None:
    app, conn, ap, clock = _sitl_companion(tmp_path)
    conn.chunks.append(_compensation_state(ap, 5000))
    # the compensated plant: hovering still on rotors commanded to weight + 7 N
    pwm = PROFILE.omega_sq_to_pwm((PROFILE.weight_n - FAULT_N) / (4 * PROFILE.thrust_coeff_n_s2))
    for k in range(1500):  # 15 s at 100 Hz
        t = 5000 + 10 * k
        conn.chunks.append(b"".join(ap.frame(t, pwm=(pwm,) * 4)))
        if k % 100 == 0:
            conn.chunks.append(ap.heartbeat(autopilot=mavftc.MAV_AUTOPILOT_GENERIC))
        app.step(timeout_s=0.0)
        clock.t += 0.01
    app.close()
    ev = _events(tmp_path)
    kinds = [e["type"] for e in ev]
    assert "resume" in kinds
    assert "detection" not in kinds and "strategy" not in kinds
    sent = [m for m in parse_all(b"".join(conn.written)) if m.get_type() == "FTC_COMPENSATION"]
    assert len(sent) > 1000
    assert all(m.strategy == mavftc.MAVFTC_STRATEGY_AFTC for m in sent)
    assert all(abs(m.u_offset[0] + FAULT_N) < 1.0 for m in sent), min(m.u_offset[0] for m in sent)


def test_an_invalid_compensation_state_is_not_taken_over(tmp_path: Path) -> None:
    app, conn, ap, _ = _sitl_companion(tmp_path)
    bad = ap.pack(mavftc.MAVLink_ftc_compensation_state_message(
        5000, 4980, mavftc.MAVFTC_STRATEGY_AFTC, 1, 191, [float("nan"), 0.0, 0.0, 0.0], 4, [1.0] * 8, 0))
    conn.chunks.append(bad)
    app.step(timeout_s=0.0)
    assert app.link.stats.invalid_field == 1 and app.core.supervisor.strategy.name == "NONE"
    app.close()


def test_autopilot_statustext_flood_is_rate_limited_and_counted(tmp_path: Path) -> None:
    app, conn, ap, clock = _sitl_companion(tmp_path)
    n = 4000
    for k in range(n):
        text = mavftc.MAVLink_statustext_message(mavftc.MAV_SEVERITY_INFO, b"flood %d" % k)
        conn.chunks.append(ap.pack(text))
        if k % 100 == 0:
            app.step(timeout_s=0.0)
            clock.t += 0.1  # 4000 texts in 4 s
    while conn.chunks:
        app.step(timeout_s=0.0)
    app.close()
    ev = _events(tmp_path)
    texts = [e for e in ev if e["type"] == "statustext" and e["source"] == "autopilot"]
    assert len(texts) <= STATUSTEXT_BURST + 10
    stop = ev[-1]
    assert stop["type"] == "stop"
    assert stop["input"]["statustext_suppressed"] == n - len(texts)  # type: ignore[index]


def test_signing_key_never_in_the_events(tmp_path: Path) -> None:
    key = key_from_passphrase("a secret passphrase")
    conn = DatagramConnection()
    link = Link("udpin:fake", PROFILE, LinkConfig(signing_key=key), connection=conn, clock=FakeClock())
    app = Companion(AppConfig(master="udpin:fake", vehicle="pelican", events=tmp_path / "e.jsonl",
                              signing_key=key), PROFILE, link=link)
    conn.chunks.append(FakeAutopilot().heartbeat())  # unsigned: refused
    app.step(timeout_s=0.0)
    assert link.autopilot is None
    app.close()
    text = (tmp_path / "e.jsonl").read_text()
    assert key.hex() not in text and "a secret passphrase" not in text
    ev = _events(tmp_path)
    assert ev[0]["signing"] is True
    assert ev[-1]["input"]["signing"]["unsigned"] == 1  # type: ignore[index]


def test_missing_signing_key_file_is_exit_2_naming_it(tmp_path: Path, capsys: object) -> None:
    import pytest

    from companion.__main__ import EXIT_USAGE, parse_args
    missing = tmp_path / "no.key"
    with pytest.raises(SystemExit) as exc:
        parse_args(["--master", "udpin:127.0.0.1:0", "--vehicle", "pelican", "--signing-key", str(missing)])
    assert exc.value.code == EXIT_USAGE
    err = capsys.readouterr().err  # type: ignore[attr-defined]
    assert str(missing) in err and "does not exist" in err
    empty = tmp_path / "empty.key"
    empty.write_text("\n")
    with pytest.raises(SystemExit):
        parse_args(["--master", "udpin:127.0.0.1:0", "--vehicle", "pelican", "--signing-key", str(empty)])
    assert "is empty" in capsys.readouterr().err  # type: ignore[attr-defined]
    good = tmp_path / "good.key"
    good.write_text("correct horse battery staple\n")
    args, _ = parse_args(["--master", "udpin:127.0.0.1:0", "--vehicle", "pelican",
                          "--signing-key", str(good)])
    assert "correct horse" not in repr(args)


def test_on_link_lost_exit_stops_with_the_files_complete(tmp_path: Path) -> None:
    from companion.app import LINK_LOST_REASON
    from companion.link.records import DEFAULT_SILENCE_TIMEOUT_S
    conn, clock = DatagramConnection(), FakeClock()
    link = Link("udpin:fake", PROFILE, LinkConfig(), connection=conn, clock=clock)
    app = Companion(AppConfig(master="udpin:fake", vehicle="pelican", events=tmp_path / "e.jsonl",
                              on_link_lost="exit"), PROFILE, link=link)
    ap = FakeAutopilot()
    conn.chunks = [ap.heartbeat(), b"".join(ap.frame(100))]
    steps = 0

    def advance() -> bool:
        nonlocal steps
        steps += 1
        clock.t += 0.1
        return steps > 100  # a backstop: the link must be lost long before

    assert app.run(advance) == LINK_LOST_REASON
    assert steps * 0.1 <= DEFAULT_SILENCE_TIMEOUT_S + 0.3
    ev = _events(tmp_path)
    assert ev[-1]["type"] == "stop" and ev[-1]["reason"] == LINK_LOST_REASON
    assert any(e["type"] == "link" and e["state"] == "lost" for e in ev)
