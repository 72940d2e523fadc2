"""MAVLink 2 signing of a real ``sitl serve`` process over real UDP, against a pymavlink ground station.

The ground station sets pymavlink's signing up with the SHA-256 of the same passphrase (as
MAVProxy's ``signing setup`` derives it). N_COMMANDS signed commands are all carried out; as many
unsigned, wrong-key and replayed ones are not one (no COMMAND_ACK, and the SITL's exit summary
counts them dropped); a genuine signed command still works afterwards.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

import pytest

from tests.integration.sitl_harness import C, Client, sitl_process, stop_process

pytestmark = pytest.mark.integration

PASSPHRASE = "mavftc signing test passphrase"
N_COMMANDS = 1000
#: after a phase of refused commands, wait this long [wall s] for an ACK that must not come
STRAGGLER_WAIT_S = 1.0
ACK_TIMEOUT_S = 2.0
FORGED_FUTURE_FRAMES = 5
GENUINE_AFTER = 100
#: a day ahead, in the signing timestamp's 10 µs units
FAR_FUTURE_10US = 24 * 3600 * 100_000


def request_version(enc: Any) -> bytes:
    """One COMMAND_LONG(REQUEST_MESSAGE AUTOPILOT_VERSION) packed (and signed if ``enc`` signs)."""
    msg = C.MAVLink_command_long_message(1, 1, C.MAV_CMD_REQUEST_MESSAGE, 0,
                                         C.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    return bytes(msg.pack(enc))


def signed_encoder(passphrase: str, sysid: int = 255, compid: int = 190) -> Any:
    enc = C.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    enc.signing.secret_key = hashlib.sha256(passphrase.encode()).digest()
    enc.signing.sign_outgoing = True
    enc.signing.link_id = 0
    enc.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
    return enc


def acks(c: Client, window_s: float) -> int:
    """COMMAND_ACKs (for REQUEST_MESSAGE) the client receives within ``window_s`` of wall time."""
    n = 0
    end = time.monotonic() + window_s
    while time.monotonic() < end:
        m = c.recv(0.05)
        if m is not None and m.get_type() == "COMMAND_ACK" and m.command == C.MAV_CMD_REQUEST_MESSAGE:
            n += 1
    return n


def round_trips(c: Client, enc: Any, n: int, sent: list[bytes]) -> int:
    """Send ``n`` commands packed by ``enc`` one at a time (kept in ``sent``); the ACKs received."""
    answered = 0
    for _ in range(n):
        buf = request_version(enc)
        sent.append(buf)
        c.conn.write(buf)
        try:
            c.wait_type("COMMAND_ACK", lambda m: m.command == C.MAV_CMD_REQUEST_MESSAGE,
                        wall_timeout_s=ACK_TIMEOUT_S)
            answered += 1
        except TimeoutError:
            pass
    return answered


def test_signed_sitl_obeys_only_signed_commands(tmp_path: Path) -> None:
    key_file = tmp_path / "key.txt"
    key_file.write_text(PASSPHRASE + "\n")
    stats = tmp_path / "stats.json"
    c = Client()
    c.conn.setup_signing(hashlib.sha256(PASSPHRASE.encode()).digest(), sign_outgoing=True)
    try:
        with sitl_process([c.url], speedup=1.0,
                          extra=("--signing-key", str(key_file), "--stats-json", str(stats))) as proc:
            hb = c.heartbeat()  # pymavlink with the key takes only what the SITL signed
            assert hb._signed
            good = signed_encoder(PASSPHRASE)
            sent_signed: list[bytes] = []
            accepted = round_trips(c, good, N_COMMANDS, sent_signed)
            assert accepted == N_COMMANDS
            refused: dict[str, int] = {}
            unsigned = C.MAVLink(None, srcSystem=255, srcComponent=190)
            wrong = signed_encoder("not the passphrase")
            for name, frames in (("unsigned", (request_version(unsigned) for _ in range(N_COMMANDS))),
                                 ("wrong key", (request_version(wrong) for _ in range(N_COMMANDS))),
                                 ("replayed", iter(sent_signed))):
                n = 0
                for i, buf in enumerate(frames):
                    c.conn.write(buf)
                    if i % 50 == 49:
                        n += acks(c, 0.01)
                refused[name] = n + acks(c, STRAGGLER_WAIT_S)
            assert refused == {"unsigned": 0, "wrong key": 0, "replayed": 0}
            # five forged frames stamped far in the future (pymavlink's own check_signature would
            # record that stamp and lock the genuine stream out) lock nobody out here
            future = signed_encoder("not the passphrase")
            future.signing.timestamp = good.signing.timestamp + FAR_FUTURE_10US
            for _ in range(FORGED_FUTURE_FRAMES):
                c.conn.write(request_version(future))
            assert round_trips(c, good, GENUINE_AFTER, []) == GENUINE_AFTER
            out = stop_process(proc)
    finally:
        c.close()
    assert PASSPHRASE not in out and hashlib.sha256(PASSPHRASE.encode()).hexdigest() not in out
    st = json.loads(stats.read_text())
    assert st["commands_executed"] == N_COMMANDS + GENUINE_AFTER
    assert st["signing_unsigned"] >= N_COMMANDS
    assert st["signing_bad_signature"] >= N_COMMANDS + FORGED_FUTURE_FRAMES
    assert st["signing_replayed"] >= N_COMMANDS
    print(f"signed accepted {accepted}/{N_COMMANDS}; refused {refused}; SITL counters: "
          + ", ".join(f"{k} {v}" for k, v in st.items() if k.startswith("signing_")))


def test_bad_key_file_is_exit_2_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-key"
    with sitl_process(["udpout:127.0.0.1:9"], extra=("--signing-key", str(missing))) as proc:
        proc.wait(30.0)
        out = stop_process(proc)
    assert proc.returncode == 2 and str(missing) in out
