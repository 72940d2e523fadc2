"""``python -m companion`` as a process: argument errors, tlog replay, a live UDP link with a
fake autopilot (announce, FTC_STATUS, tlog output, clean stop on SIGTERM), dry run."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from companion.mavlink.dialect import mavftc
from companion.outputs import EVENT_FIELDS, SEVERITY_LEVELS

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))
from companion_pair import read_tlog  # noqa: E402
from link_fakes import FakeAutopilot, flight, parse_all, write_tlog  # noqa: E402

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONPATH=str(REPO))


def run_cli(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion", *args], cwd=REPO, env=ENV,
                          capture_output=True, text=True, timeout=timeout_s)


@pytest.mark.parametrize(("args", "names"), [
    (["--vehicle", "pelican"], "--master"),
    (["--master", "x.tlog"], "--vehicle"),
    (["--master", "nope.tlog", "--vehicle", "pelican"], "nope.tlog"),
    (["--master", "udpin:127.0.0.1:0", "--vehicle", "no_such_profile"], "no_such_profile"),
    (["--master", "udpin:127.0.0.1:0", "--vehicle", "pelican", "--sysid", "300"], "--sysid"),
    (["--master", "udpin:127.0.0.1:0", "--vehicle", "pelican", "--events", "/no/such/dir/e.jsonl"],
     "--events"),
    (["--master", "udpin:127.0.0.1:0", "--vehicle", "pelican", "--bounds", "missing.toml"], "--bounds"),
    (["--master", "udpin:127.0.0.1:0", "--vehicle", "pelican", "--duration", "-1"], "--duration"),
    (["--master", "udpin:999.1.1.1:5", "--vehicle", "pelican"], "udpin:999.1.1.1:5"),
    (["--master", "udpin:127.0.0.1:0", "--vehicle", "pelican", "--signing-key", "/no/such.key"],
     "/no/such.key"),
])
def test_bad_arguments_exit_2_naming_the_problem(args: list[str], names: str) -> None:
    r = run_cli(*args)
    assert r.returncode == 2, r.stderr
    assert names in r.stderr


def check_event_schema(events: list[dict[str, object]]) -> None:
    for e in events:
        assert isinstance(e["t_boot_ms"], int) and isinstance(e["type"], str), e
        for k in EVENT_FIELDS[e["type"]]:
            assert k in e, (k, e)
        if e["type"] == "severity":
            assert e["level"] in SEVERITY_LEVELS


def test_replay_tlog_writes_events_and_trace(tmp_path: Path) -> None:
    ap = FakeAutopilot()
    tlog = write_tlog(tmp_path / "in.tlog", flight(ap, 0, 3000, period_ms=10))
    ev, tr = tmp_path / "ev.jsonl", tmp_path / "tr.csv"
    r = run_cli("--master", str(tlog), "--vehicle", "pelican", "--events", str(ev), "--trace", str(tr))
    assert r.returncode == 0, r.stderr
    events = [json.loads(x) for x in ev.read_text().splitlines()]
    check_event_schema(events)
    kinds = [e["type"] for e in events]
    assert kinds[0] == "start" and kinds[-1] == "stop" and "link" in kinds
    assert events[-1]["reason"] == "eof" and events[-1]["samples"] == 300
    assert events[-1]["messages_out"] == 0  # a replay is never sent to
    assert len(tr.read_text().splitlines()) == 301  # header + one row per sample


@pytest.fixture
def autopilot_socket() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.05)
    try:
        yield s
    finally:
        s.close()


def start_companion(port: int, tmp_path: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "companion", "--master", f"udpout:127.0.0.1:{port}", "--vehicle", "pelican",
         "--events", str(tmp_path / "ev.jsonl"), "--tlog", str(tmp_path / "out.tlog"), *extra],
        cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_started(path: Path, proc: subprocess.Popen[str], timeout_s: float = 30.0) -> None:
    """The companion writes its ``start`` event once it is up (imports take seconds on a busy VM)."""
    end = time.monotonic() + timeout_s
    while not (path.exists() and path.stat().st_size > 0):
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < end, "companion did not start"
        time.sleep(0.05)


def serve_fake_autopilot(sock: socket.socket, seconds: float) -> list[object]:
    """Answer as the project's SITL: heartbeats and 100 Hz frames to whoever talks to us; ack
    commands; AUTOPILOT_VERSION (with the SITL's signature) when asked for it."""
    ap = FakeAutopilot()
    got: list[object] = []
    peer = None
    t_ms = 0
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        try:
            data, peer = sock.recvfrom(65536)
            for m in parse_all(data):
                got.append(m)
                if m.get_type() == "COMMAND_LONG":
                    sock.sendto(ap.ack(m.command), peer)
                    if (m.command == mavftc.MAV_CMD_REQUEST_MESSAGE
                            and int(m.param1) == mavftc.MAVLINK_MSG_ID_AUTOPILOT_VERSION):
                        sock.sendto(ap.autopilot_version(), peer)
        except TimeoutError:
            pass
        if peer is not None:
            now_ms = int((time.monotonic() - start) * 1000) // 10 * 10
            while t_ms <= now_ms:
                pkt = b"".join(ap.frame(t_ms))
                if t_ms % 1000 == 0:
                    pkt = ap.heartbeat() + pkt
                sock.sendto(pkt, peer)
                t_ms += 10
    return got


def drain(sock: socket.socket) -> list[object]:
    """The messages of the datagrams waiting in ``sock`` (no wait)."""
    got: list[object] = []
    timeout_s = sock.gettimeout()
    sock.setblocking(False)
    try:
        while True:
            try:
                data = sock.recv(65536)
            except BlockingIOError:
                return got
            got.extend(parse_all(data))
    finally:
        sock.settimeout(timeout_s)


def stop(proc: subprocess.Popen[str]) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate(timeout=5)
    return proc.returncode, err


def test_live_link_announces_reports_and_stops_cleanly(autopilot_socket: socket.socket,
                                                       tmp_path: Path) -> None:
    port = autopilot_socket.getsockname()[1]
    proc = start_companion(port, tmp_path)
    try:
        wait_started(tmp_path / "ev.jsonl", proc)
        got = serve_fake_autopilot(autopilot_socket, 4.0)
    finally:
        rc, err = stop(proc)
    assert rc == 0, err
    # what it sent between our last read and its stop is in our socket (and in its tlog)
    got += drain(autopilot_socket)
    hb = [m for m in got if m.get_type() == "HEARTBEAT"]  # type: ignore[attr-defined]
    assert len(hb) >= 3
    assert all(m.type == mavftc.MAV_TYPE_ONBOARD_CONTROLLER  # type: ignore[attr-defined]
               and m.autopilot == mavftc.MAV_AUTOPILOT_INVALID  # type: ignore[attr-defined]
               and m.get_srcComponent() == mavftc.MAV_COMP_ID_ONBOARD_COMPUTER for m in hb)  # type: ignore[attr-defined]
    status = [m for m in got if m.get_type() == "FTC_STATUS"]  # type: ignore[attr-defined]
    assert len(status) >= 5  # 5 Hz for ~3 s after the autopilot was found
    assert status[-1].severity == mavftc.MAVFTC_SEVERITY_NA  # type: ignore[attr-defined]
    assert status[-1].capabilities & mavftc.MAVFTC_CAPABILITY_COMPENSATION  # type: ignore[attr-defined]
    events = [json.loads(x) for x in (tmp_path / "ev.jsonl").read_text().splitlines()]
    check_event_schema(events)
    assert events[-1]["type"] == "stop" and events[-1]["samples"] > 200
    assert [e["adapter"] for e in events if e["type"] == "capabilities"] == ["sitl"]
    # the tlog has both directions (8-byte big-endian µs stamps), readable by pymavlink
    _, counts = read_tlog(tmp_path / "out.tlog")
    assert counts["ATTITUDE"] > 200 and counts["FTC_STATUS"] == len(status)
    assert counts["HEARTBEAT"] >= len(hb) + 3  # ours and the autopilot's


def test_dry_run_sends_nothing(autopilot_socket: socket.socket, tmp_path: Path) -> None:
    port = autopilot_socket.getsockname()[1]
    proc = start_companion(port, tmp_path, "--dry-run")
    try:
        wait_started(tmp_path / "ev.jsonl", proc)
        time.sleep(2.5)
        with pytest.raises(TimeoutError):
            autopilot_socket.recvfrom(65536)
    finally:
        rc, err = stop(proc)
    assert rc == 0, err


def test_killed_companion_loses_at_most_about_a_second(autopilot_socket: socket.socket,
                                                       tmp_path: Path) -> None:
    port = autopilot_socket.getsockname()[1]
    proc = start_companion(port, tmp_path, "--trace", str(tmp_path / "tr.csv"))
    try:
        wait_started(tmp_path / "ev.jsonl", proc)
        serve_fake_autopilot(autopilot_socket, 3.0)
        proc.kill()  # SIGKILL: no chance to flush
        proc.wait(timeout=10)
    finally:
        stop(proc)
    rows = (tmp_path / "tr.csv").read_text().splitlines()
    last_t_ms = int(rows[-1].split(",")[0])
    # frames were sent up to ~3000 ms of fake autopilot time (it starts when the companion speaks)
    assert last_t_ms >= 1500, rows[-1]
    events = [json.loads(x) for x in (tmp_path / "ev.jsonl").read_text().splitlines()]
    assert any(e["type"] == "link" and e["state"] == "connected" for e in events)
    assert (tmp_path / "out.tlog").stat().st_size > 10_000


def zenoh_peer() -> tuple[Any, str]:
    """A zenoh peer session listening on an ephemeral loopback port, and that endpoint."""
    pytest.importorskip("zenoh")
    from companion.telemetry.publish import ZenohOptions, open_session

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    session, _ = open_session(ZenohOptions(listen=(endpoint,), mode="peer"))
    return session, endpoint


def test_publishes_on_zenoh(autopilot_socket: socket.socket, tmp_path: Path) -> None:
    """With --zenoh-connect the companion publishes estimates, events and status (docs/zenoh.md)."""
    session, endpoint = zenoh_peer()
    keys: list[str] = []
    sub = session.declare_subscriber("mavftc/**", lambda sample: keys.append(str(sample.key_expr)))
    port = autopilot_socket.getsockname()[1]
    proc = start_companion(port, tmp_path, "--zenoh-connect", endpoint, "--zenoh-mode", "peer",
                           "--name", "cmp1")
    try:
        wait_started(tmp_path / "ev.jsonl", proc)
        serve_fake_autopilot(autopilot_socket, 4.0)
    finally:
        rc, err = stop(proc)
        sub.undeclare()
        session.close()
    assert rc == 0, err
    kinds = {k.split("/")[-1] for k in keys if k.startswith("mavftc/cmp1/")}
    assert {"estimate", "event", "status"} <= kinds, sorted(set(keys))


def test_status_query_answers_json(autopilot_socket: socket.socket, tmp_path: Path) -> None:
    """A running companion answers ``get mavftc/<vehicle>/status`` with its current status (JSON)."""
    import threading

    from companion.telemetry import schema

    session, endpoint = zenoh_peer()
    port = autopilot_socket.getsockname()[1]
    proc = start_companion(port, tmp_path, "--zenoh-connect", endpoint, "--zenoh-mode", "peer",
                           "--name", "cmp2")
    server = threading.Thread(target=serve_fake_autopilot, args=(autopilot_socket, 6.0), daemon=True)
    statuses: list[dict[str, object]] = []
    try:
        wait_started(tmp_path / "ev.jsonl", proc)
        server.start()
        end = time.monotonic() + 5.0
        while time.monotonic() < end and not any(
                isinstance(st.get("link"), dict) and st["link"].get("state") == "connected"  # type: ignore[union-attr]
                for st in statuses):
            time.sleep(0.5)
            for reply in session.get("mavftc/cmp2/status", timeout=2.0):
                if reply.ok is not None:
                    raw = reply.ok.payload.to_bytes()
                    statuses.append(json.loads(raw))
                    schema.decode(raw, schema.STATUS)  # and valid by the schema
    finally:
        server.join(timeout=10)
        rc, err = stop(proc)
        session.close()
    assert rc == 0, err
    assert statuses, "no status reply"
    last = statuses[-1]
    assert last["link"]["state"] == "connected"  # type: ignore[index]
    assert last["severity"] == "NA" and last["strategy"] == "NONE"
    assert "DETECTION" in last["capabilities"]  # type: ignore[operator]
    assert last["config"]["vehicle"] == "pelican" and last["config"]["thrust_scale"] == 1.0  # type: ignore[index]


def test_duration_of_a_replay_counts_from_its_first_record(tmp_path: Path) -> None:
    # --duration on a tlog: the link's clock is the records' stamps, so the duration runs from
    # the first record. (It used to start at 0 s, before any record was read, so the first
    # record's wall-clock stamp, ~1.7e9 s, ended the run after one poll.)
    ap = FakeAutopilot()
    tlog = write_tlog(tmp_path / "f.tlog", flight(ap, 0, 8000, period_ms=10))  # 8 s at 100 Hz
    ev = tmp_path / "ev.jsonl"
    r = run_cli("--master", str(tlog), "--vehicle", "pelican", "--events", str(ev), "--duration", "4",
                "--no-zenoh")
    assert r.returncode == 0, r.stderr
    stop = json.loads(ev.read_text().splitlines()[-1])
    assert stop["type"] == "stop" and stop["reason"] == "duration"
    # ~4 s of 100 Hz frames; a poll reads up to 500 messages (~1.6 s here), so the stop comes
    # at the end of the poll that crosses 4 s
    assert 400 <= stop["samples"] <= 600, stop


#: The issue's bound: a killed SITL is reported lost within this much wall time
LINK_LOST_BOUND_S = 2.0


def test_sigkilled_sitl_is_reported_lost_within_2_s(tmp_path: Path) -> None:
    """A real SITL (``python -m sitl serve``) killed with SIGKILL: the companion (with
    ``--on-link-lost exit``) writes the loss, closes its files and exits 1; the loss is declared
    within 2 s of the kill (its own ``silent_s``), the exit follows at once."""
    from tools.pair import ChildProcess, free_udp_port

    port = free_udp_port()
    events = tmp_path / "events.jsonl"
    cmd = [sys.executable, "-m", "companion", "--master", f"udpin:127.0.0.1:{port}", "--vehicle", "pelican",
           "--events", str(events), "--no-zenoh", "--tlog", str(tmp_path / "c.tlog"),
           "--on-link-lost", "exit"]
    comp = ChildProcess("companion", cmd, tmp_path)
    sitl = None
    try:
        wait_started(events, comp.popen)  # type: ignore[arg-type]
        sitl = ChildProcess("sitl", [sys.executable, "-m", "sitl", "serve", "--scenario", "takeoff_land",
                                     "--out", f"udpout:127.0.0.1:{port}", "--speedup", "1"], tmp_path)
        end = time.monotonic() + 60.0
        while '"connected"' not in events.read_text() and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(1.0)
        sitl.popen.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        rc = comp.popen.wait(timeout=30)
        exited_after_s = time.monotonic() - killed
    finally:
        if sitl is not None:
            sitl.stop()
        comp.stop()
    assert rc == 1
    ev = [json.loads(x) for x in events.read_text().splitlines()]
    lost = [e for e in ev if e["type"] == "link" and e["state"] == "lost"]
    assert len(lost) == 1 and lost[0]["rule"] == "silence"
    assert lost[0]["silent_s"] <= LINK_LOST_BOUND_S
    assert ev[-1]["type"] == "stop" and ev[-1]["reason"] == "link_lost"
    assert exited_after_s <= LINK_LOST_BOUND_S + 3.0, exited_after_s  # + teardown on a loaded VM
    print(f"link lost after {lost[0]['silent_s']} s of silence; "
          f"companion exited {exited_after_s:.2f} s after the kill")
