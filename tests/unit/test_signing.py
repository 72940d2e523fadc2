"""companion.mavlink.signing against pymavlink's signing (the reference for the wire bytes) and
MAVProxy's key derivation, plus the replay rules and the lock-out pymavlink's verifier has."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.mavlink import framer
from companion.mavlink import signing as sg
from companion.mavlink.dialect import mavftc

PASSPHRASE = "correct-horse-battery-staple"
KEY = sg.key_from_passphrase(PASSPHRASE)
WRONG_KEY = sg.key_from_passphrase("not-the-passphrase")
#: a signing timestamp in 2026 (10 µs units since 2015-01-01)
T0_10US = 11 * 365 * 86_400 * sg.TIMESTAMP_UNITS_PER_S
GCS_SYSID, GCS_COMPID = 255, 190


def unix_ns(ts_10us: int) -> int:
    """The Unix time in ns at which :func:`sg.timestamp_10us` reads ``ts_10us``."""
    return (sg.SIGNING_EPOCH_UNIX_S * sg.TIMESTAMP_UNITS_PER_S + ts_10us) * sg.NS_PER_TIMESTAMP_UNIT


class Clock:
    """A settable clock in signing units, handed to the signer/verifier as Unix ns."""

    def __init__(self, ts_10us: int = T0_10US) -> None:
        self.ts_10us = ts_10us

    def __call__(self) -> int:
        return unix_ns(self.ts_10us)


def _mav(sysid: int = GCS_SYSID, compid: int = GCS_COMPID, key: bytes | None = None, link_id: int = 0,
         ts_10us: int = 0) -> mavftc.MAVLink:
    m = mavftc.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.robust_parsing = True
    if key is not None:
        m.signing.secret_key = bytes(key)
        m.signing.link_id = link_id
        m.signing.timestamp = ts_10us
        m.signing.sign_outgoing = True
    return m


def _command(i: int = 0) -> Any:
    return mavftc.MAVLink_command_long_message(1, 1, mavftc.MAV_CMD_DO_SET_MODE, 0,
                                               1.0, float(i), 0, 0, 0, 0, 0)


MESSAGES: dict[str, Callable[[int], Any]] = {
    "attitude": lambda i: mavftc.MAVLink_attitude_message(i, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0),
    "local_position_ned": lambda i: mavftc.MAVLink_local_position_ned_message(i, 1.0, 2.0, -3.0, 0, 0, 0),
    "actuator_output_status": lambda i: mavftc.MAVLink_actuator_output_status_message(
        i, 15, [1500.0 + i % 7] * 4 + [0.0] * 28),
    "heartbeat": lambda i: mavftc.MAVLink_heartbeat_message(2, 0, 0, i % 256, 4, 3),
    "command_long": _command,
    "statustext": lambda i: mavftc.MAVLink_statustext_message(6, b"x" * (i % 50), 0, 0),
}


def _unsigned(msg: Any, mav: mavftc.MAVLink | None = None) -> bytes:
    return bytes(msg.pack(mav or _mav()))


def _signer(key: bytes = KEY, link_id: int = 0, clock: Clock | None = None, **kw: Any) -> sg.Signer:
    return sg.Signer(key, link_id, clock_unix_ns=clock or Clock(), **kw)


def _verifier(key: bytes = KEY, clock: Clock | None = None) -> sg.Verifier:
    return sg.Verifier(key, clock_unix_ns=clock or Clock())


# --- key material -------------------------------------------------------------------------------

def test_passphrase_key_is_mavproxys() -> None:
    from MAVProxy.modules.mavproxy_signing import SigningModule
    for phrase in ("abc", PASSPHRASE, "x" * 100):
        assert bytes(sg.key_from_passphrase(phrase)) == SigningModule.passphrase_to_key(None, phrase)


def test_key_text_hex_or_passphrase() -> None:
    raw = bytes(range(32))
    assert bytes(sg.key_from_text(raw.hex() + "\n")) == raw
    assert bytes(sg.key_from_text(raw.hex().upper())) == raw
    not_hex = "g" * 64
    assert sg.key_from_text(not_hex) == hashlib.sha256(not_hex.encode()).digest()
    assert sg.key_from_text(f"  {PASSPHRASE}\r\n") == KEY


def test_load_key_from_files(tmp_path: Path) -> None:
    f = tmp_path / "key"
    f.write_text(PASSPHRASE + "\n")
    assert sg.load_key(f) == KEY
    f.write_text(bytes(range(32)).hex())
    assert bytes(sg.load_key(str(f))) == bytes(range(32))


@pytest.mark.parametrize(("content", "path_suffix", "reason"), [
    (None, "missing", "does not exist"),
    (None, "dir", "is a directory"),
    (None, "through_file", "cannot be read"),
    (b"", "empty", "is empty"),
    (b" \n\t\n", "blank", "is empty"),
    (b"\xff\xfe" + PASSPHRASE.encode(), "binary", "is not UTF-8"),
    (b"00" * 32, "zero", "all-zero"),
])
def test_bad_key_files_are_typed_errors_naming_the_file_only(
        tmp_path: Path, content: bytes | None, path_suffix: str, reason: str) -> None:
    path = tmp_path / path_suffix
    if path_suffix == "dir":
        path.mkdir()
    elif path_suffix == "through_file":
        (tmp_path / "plain").write_text(PASSPHRASE)
        path = tmp_path / "plain" / "key"  # a file as a directory: ENOTDIR
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(sg.KeyFileError) as info:
        sg.load_key(path)
    err = info.value
    assert isinstance(err, ValueError) and err.path == path and reason in str(err) and str(path) in str(err)
    assert PASSPHRASE not in str(err) and PASSPHRASE not in repr(err)
    assert err.__cause__ is None and (err.__context__ is None or err.__suppress_context__)  # nothing chained


def test_nothing_shows_the_key() -> None:
    shown = [repr(KEY), str(KEY), f"{KEY}", f"{KEY!r}", format(KEY, ""), repr(_signer()), repr(_verifier()),
             str([KEY])]
    for text in shown:
        assert KEY.hex() not in text and PASSPHRASE not in text and "\\x" not in text
    assert KEY == hashlib.sha256(PASSPHRASE.encode()).digest()  # still the bytes for hashing
    with pytest.raises(sg.SigningError):
        sg.SigningKey(b"short")


# --- signing: the bytes pymavlink's signing produces --------------------------------------------

@settings(max_examples=200, deadline=None)
@given(name=st.sampled_from(sorted(MESSAGES)), i=st.integers(0, 10_000), link_id=st.integers(0, 255),
       ts_10us=st.integers(0, sg.TIMESTAMP_LIMIT_10US - 2), key=st.binary(min_size=32, max_size=32),
       seq=st.integers(0, 255), sysid=st.integers(1, 255))
def test_signed_bytes_are_pymavlinks(name: str, i: int, link_id: int, ts_10us: int, key: bytes, seq: int,
                                     sysid: int) -> None:
    ref_mav = _mav(sysid=sysid, key=key, link_id=link_id, ts_10us=ts_10us)
    raw_mav = _mav(sysid=sysid)
    ref_mav.seq = raw_mav.seq = seq
    reference = bytes(MESSAGES[name](i).pack(ref_mav))
    ours = _signer(key, link_id, Clock(ts_10us)).sign(_unsigned(MESSAGES[name](i), raw_mav))
    assert ours == reference


@settings(max_examples=300, deadline=None)
@given(mlen=st.integers(0, 255), data=st.data())
def test_the_crc_adjustment_equals_a_full_crc(mlen: int, data: Any) -> None:
    """Any header and payload, any CRC_EXTRA: the CRC after setting the SIGNED flag is the one a
    full computation gives (pymavlink's x25crc)."""
    head = data.draw(st.binary(min_size=7, max_size=7))  # compat seq sysid compid msgid(3)
    payload = data.draw(st.binary(min_size=mlen, max_size=mlen))
    crc_extra = data.draw(st.integers(0, 255))
    incompat = data.draw(st.integers(0, 255)) & ~framer.INCOMPAT_SIGNED

    def crc(flags: int) -> int:
        return int(mavftc.x25crc(bytes((mlen, flags)) + head + payload + bytes((crc_extra,))).crc)

    packet = bytes((framer.STX_V2, mlen, incompat)) + head + payload + crc(incompat).to_bytes(2, "little")
    signed = _signer().sign(packet)
    got = int.from_bytes(signed[10 + mlen:12 + mlen], "little")
    assert got == crc(incompat | framer.INCOMPAT_SIGNED)


def test_pymavlink_accepts_what_we_sign_and_we_accept_what_it_signs() -> None:
    clock = Clock()
    signer = _signer(link_id=7, clock=clock)
    rx = _mav(sysid=1, compid=1, key=KEY, ts_10us=T0_10US)
    for i in range(20):
        msgs = rx.parse_buffer(signer.sign(_unsigned(_command(i))))
        assert msgs and msgs[0].get_type() == "COMMAND_LONG" and msgs[0].to_dict()["param2"] == float(i)
    assert rx.signing.goodsig_count == 20 and rx.signing.badsig_count == 0
    tx = _mav(key=KEY, link_id=2, ts_10us=T0_10US)
    verifier = _verifier(clock=clock)
    assert all(verifier.check_packet(bytes(_command(i).pack(tx))) is sg.Verdict.ACCEPTED for i in range(20))


def test_pymavlink_with_signing_off_decodes_a_signed_packet() -> None:
    """The wiring docs/signing.md gives: verify here, decode with pymavlink's signing off."""
    msgs = _mav(1, 1).parse_buffer(_signer().sign(_unsigned(_command(7))))
    assert msgs and msgs[0].get_type() == "COMMAND_LONG" and msgs[0].to_dict()["param2"] == 7.0


def test_sign_refuses_what_is_not_one_unsigned_v2_packet() -> None:
    signer = _signer()
    packet = _unsigned(_command())
    signed = signer.sign(packet)
    for bad in (signed, packet[:-1], packet + b"\x00", b"\xfe" + packet[1:], b"", packet[:5]):
        with pytest.raises(sg.PacketError):
            signer.sign(bad)
    with pytest.raises(sg.SigningError):
        sg.Signer(KEY, 256)


# --- the outgoing timestamp ---------------------------------------------------------------------

def _ts(packet: bytes) -> int:
    return int.from_bytes(packet[-12:-6], "little")


def test_timestamp_follows_the_clock_and_never_goes_back() -> None:
    clock = Clock()
    signer = _signer(clock=clock)
    packet = _unsigned(_command())
    assert _ts(signer.sign(packet)) == T0_10US
    clock.ts_10us += 500
    assert _ts(signer.sign(packet)) == T0_10US + 500
    clock.ts_10us -= 10 * sg.TIMESTAMP_UNITS_PER_S  # the wall clock stepped back 10 s
    assert [_ts(signer.sign(packet)) for _ in range(3)] == [T0_10US + 501, T0_10US + 502, T0_10US + 503]


def test_advance_to_only_moves_forward(tmp_path: Path) -> None:
    clock = Clock()
    store = sg.TimestampFile(tmp_path / "ts")
    signer = _signer(clock=clock, store=store, reserve_10us=100)
    signer.advance_to(T0_10US + 5 * sg.TIMESTAMP_UNITS_PER_S)  # a peer, or SETUP_SIGNING, 5 s ahead
    assert signer.next_timestamp_10us() == T0_10US + 5 * sg.TIMESTAMP_UNITS_PER_S + 1
    assert (store.load() or 0) >= signer.last_timestamp_10us  # the jump went through the store
    signer.advance_to(0)
    assert signer.next_timestamp_10us() == T0_10US + 5 * sg.TIMESTAMP_UNITS_PER_S + 2
    with pytest.raises(sg.SigningError):
        signer.advance_to(sg.TIMESTAMP_LIMIT_10US)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, sg.TIMESTAMP_LIMIT_10US // 2), min_size=1, max_size=50))
def test_timestamps_strictly_increase_for_any_clock(readings: list[int]) -> None:
    clock = Clock()
    signer = _signer(clock=clock)
    got = []
    for r in readings:
        clock.ts_10us = r
        got.append(signer.next_timestamp_10us())
        assert got[-1] >= r
    assert all(b > a for a, b in zip(got, got[1:], strict=False))


def test_restart_resumes_past_every_timestamp_used(tmp_path: Path) -> None:
    state = sg.TimestampFile(tmp_path / "signing.ts")
    clock = Clock()
    first = _signer(clock=clock, store=state, reserve_10us=100)  # a small reserve: many writes
    packet = _unsigned(_command())
    used = [_ts(first.sign(packet)) for _ in range(1000)]  # a stuck clock: +1 each
    assert used[-1] == T0_10US + 999
    del first  # a crash: nothing is flushed or closed on the way out
    clock.ts_10us = T0_10US - 3600 * sg.TIMESTAMP_UNITS_PER_S  # and the clock came back an hour early
    second = _signer(clock=clock, store=sg.TimestampFile(tmp_path / "signing.ts"))
    assert _ts(second.sign(packet)) > max(used)


class FailingStore:
    def __init__(self) -> None:
        self.saved: list[int] = []
        self.fail = False

    def load(self) -> int | None:
        return None

    def save(self, timestamp_10us: int) -> None:
        if self.fail:
            raise sg.SigningStateError(Path("x"), "cannot be written (test)")
        self.saved.append(timestamp_10us)


def test_a_timestamp_is_never_used_before_its_bound_is_stored() -> None:
    store, clock = FailingStore(), Clock()
    signer = _signer(clock=clock, store=store, reserve_10us=10)
    packet = _unsigned(_command())
    for _ in range(25):
        ts = _ts(signer.sign(packet))
        assert ts <= store.saved[-1]  # the stored bound covers every timestamp sent
    store.fail = True
    clock.ts_10us += 1000
    with pytest.raises(sg.SigningStateError):
        signer.sign(packet)
    assert signer.signed == 25


def test_state_file_errors(tmp_path: Path) -> None:
    path = tmp_path / "ts"
    assert sg.TimestampFile(path).load() is None
    sg.TimestampFile(path).save(12345)
    assert sg.TimestampFile(path).load() == 12345 and not (tmp_path / "ts.tmp").exists()
    path.write_text("not a number")
    with pytest.raises(sg.SigningStateError):
        sg.TimestampFile(path).load()
    path.write_text(str(sg.TIMESTAMP_LIMIT_10US))
    with pytest.raises(sg.SigningStateError):
        sg.TimestampFile(path).load()
    with pytest.raises(sg.SigningStateError):
        sg.TimestampFile(tmp_path / "missing_dir" / "ts").save(1)


# --- verifying ----------------------------------------------------------------------------------

def test_verdicts() -> None:
    clock = Clock()
    v = _verifier(clock=clock)
    signer = _signer(clock=clock)
    good = signer.sign(_unsigned(_command()))
    assert v.check_packet(good) is sg.Verdict.ACCEPTED
    assert v.check_packet(good) is sg.Verdict.REPLAYED
    assert v.check_packet(_unsigned(_command())) is sg.Verdict.UNSIGNED
    later = Clock(T0_10US + 1)  # newer than ``good``, else it is REPLAYED before its signature is looked at
    forged = _signer(WRONG_KEY, clock=later).sign(_unsigned(_command()))
    assert v.check_packet(forged) is sg.Verdict.BAD_SIGNATURE
    radio = mavftc.MAVLink_radio_status_message(200, 180, 90, 10, 5, 0, 0)
    assert v.check_packet(_unsigned(radio)) is sg.Verdict.UNSIGNED_ALLOWED
    badly_signed_radio = _signer(WRONG_KEY, clock=clock).sign(_unsigned(radio))
    assert v.check_packet(badly_signed_radio) is sg.Verdict.UNSIGNED_ALLOWED
    assert v.check_packet(good[:-3]) is sg.Verdict.MALFORMED  # a cut signature
    assert v.check_packet(b"") is sg.Verdict.MALFORMED
    assert v.check_packet(good + b"\x00") is sg.Verdict.MALFORMED
    assert v.stats.as_dict() == {"accepted": 1, "unsigned_allowed": 2, "unsigned": 1, "bad_signature": 1,
                                 "replayed": 1, "too_old": 0, "malformed": 3}
    assert v.stats.dropped == 6


def test_the_one_minute_window() -> None:
    clock = Clock()
    v = _verifier(clock=clock)
    packet = _unsigned(_command())
    late = _signer(clock=Clock(T0_10US - sg.REPLAY_WINDOW_10US - 1)).sign(packet)
    assert v.check_packet(late) is sg.Verdict.TOO_OLD
    edge = _signer(clock=Clock(T0_10US - sg.REPLAY_WINDOW_10US), link_id=1).sign(packet)
    assert v.check_packet(edge) is sg.Verdict.ACCEPTED
    # held to every packet of a stream, not only its first: a minute later the stream's
    # next packets, if a minute behind, are refused too
    follower = _signer(clock=Clock(T0_10US), link_id=2)
    assert v.check_packet(follower.sign(packet)) is sg.Verdict.ACCEPTED
    clock.ts_10us += sg.REPLAY_WINDOW_10US + 10
    assert v.check_packet(follower.sign(packet)) is sg.Verdict.TOO_OLD
    assert v.check_packet(_signer(clock=clock, link_id=2).sign(packet)) is sg.Verdict.ACCEPTED


def test_streams_are_per_system_component_and_link() -> None:
    clock = Clock()
    v = _verifier(clock=clock)
    for link_id in (0, 1):
        for sysid, compid in ((1, 1), (1, 191), (2, 1)):
            packet = _unsigned(_command(), _mav(sysid, compid))
            assert v.check_packet(_signer(link_id=link_id, clock=clock).sign(packet)) is sg.Verdict.ACCEPTED
    ids = ((1, 1), (1, 191), (2, 1))
    assert set(v.stream_timestamps_10us) == {(s, c, li) for li in (0, 1) for s, c in ids}
    assert set(v.stream_timestamps_10us.values()) == {T0_10US}


def test_a_datagram_of_mixed_packets() -> None:
    clock = Clock()
    signer, v = _signer(clock=clock), _verifier(clock=clock)
    good = [signer.sign(_unsigned(_command(i))) for i in range(3)]
    datagram = b"".join((good[0], _unsigned(_command()), good[1], good[1], good[2], b"\xfd\x05garbage"))
    accepted = [datagram[p.start:p.end] for p in v.accepted_packets(datagram)]
    assert accepted == good
    assert (v.stats.unsigned, v.stats.replayed, v.stats.malformed) == (1, 1, 1)


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(sorted(MESSAGES)), i=st.integers(0, 10_000), data=st.data())
def test_any_flipped_byte_is_rejected(name: str, i: int, data: Any) -> None:
    clock = Clock()
    packet = bytearray(_signer(clock=clock).sign(_unsigned(MESSAGES[name](i))))
    at = data.draw(st.integers(0, len(packet) - 1))
    packet[at] ^= data.draw(st.integers(1, 255))
    verdict = _verifier(clock=clock).check_packet(bytes(packet))
    if verdict is sg.Verdict.UNSIGNED_ALLOWED:  # the flip turned the id into RADIO_STATUS's
        assert framer.v2_msg_id(packet, 0) == sg.MSG_ID_RADIO_STATUS
    else:
        assert not verdict.accepted, verdict


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_raise_and_are_counted(data: bytes) -> None:
    v = _verifier()
    verdict = v.check_packet(data)
    assert sum(v.stats.as_dict().values()) == 1
    assert not verdict.accepted or verdict is sg.Verdict.UNSIGNED_ALLOWED
    list(v.accepted_packets(data))


def test_every_cut_of_a_signed_packet_is_malformed() -> None:
    v = _verifier()
    signed = _signer().sign(_unsigned(_command()))
    verdicts = [v.check_packet(signed[:cut]) for cut in range(len(signed))]
    assert verdicts == [sg.Verdict.MALFORMED] * len(signed)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, sg.TIMESTAMP_LIMIT_10US - 1), min_size=1, max_size=40))
def test_a_stream_accepts_exactly_the_increasing_timestamps(stamps: list[int]) -> None:
    """Random timestamps on one stream, with the verifier's clock at the first: a packet passes
    iff it is newer than every one accepted before and within the window of the clock."""
    clock = Clock(stamps[0])
    v = _verifier(clock=clock)
    packet = _unsigned(_command())
    newest = -1
    for ts in stamps:
        signer = _signer(clock=Clock(ts))
        verdict = v.check_packet(signer.sign(packet))
        expect = ts > newest and ts + sg.REPLAY_WINDOW_10US >= stamps[0]
        assert verdict.accepted == expect, (ts, newest, verdict)
        if expect:
            newest = ts


# --- pymavlink's lock-out, and ours not -----------------------------------------------------------

FORGED = 5
GENUINE = 100


def _forged_and_genuine(clock: Clock) -> tuple[list[bytes], list[bytes]]:
    """Five wrong-key frames on the GCS's stream with a timestamp a day ahead, then 100 genuine
    ones from the GCS on the same (link id, system, component) stream."""
    future = _signer(WRONG_KEY, link_id=0, clock=Clock(T0_10US + 86_400 * sg.TIMESTAMP_UNITS_PER_S))
    forged = [future.sign(_unsigned(_command(i))) for i in range(FORGED)]
    gcs = _signer(KEY, link_id=0, clock=clock)
    genuine = [gcs.sign(_unsigned(_command(i))) for i in range(GENUINE)]
    return forged, genuine


def _commands_decoded(mav: mavftc.MAVLink, packets: list[bytes]) -> int:
    """How many COMMAND_LONGs pymavlink's parser hands on (it drops the ones it rejects)."""
    return sum(1 for b in packets for m in mav.parse_buffer(b) or [] if m.get_type() == "COMMAND_LONG")


def test_pymavlink_is_locked_out_by_forged_future_frames_and_we_are_not() -> None:
    clock = Clock()
    forged, genuine = _forged_and_genuine(clock)
    theirs = _mav(sysid=1, compid=1, key=KEY, ts_10us=T0_10US)
    assert _commands_decoded(theirs, forged) == 0
    accepted_by_pymavlink = _commands_decoded(theirs, genuine)
    ours = _verifier(clock=clock)
    assert [ours.check_packet(f) for f in forged] == [sg.Verdict.BAD_SIGNATURE] * FORGED
    accepted_by_ours = sum(ours.check_packet(g) is sg.Verdict.ACCEPTED for g in genuine)
    assert (accepted_by_pymavlink, accepted_by_ours) == (0, GENUINE)
    # and without the forged frames pymavlink takes them all: the forged frames did it
    clean = _mav(sysid=1, compid=1, key=KEY, ts_10us=T0_10US)
    assert _commands_decoded(clean, genuine) == GENUINE


# --- the figure ---------------------------------------------------------------------------------

N_FIGURE = 1000


def test_none_of_1000_unsigned_wrong_key_or_replayed_commands_pass_all_1000_signed_do() -> None:
    clock = Clock()
    v = _verifier(clock=clock)
    gcs = _signer(KEY, link_id=1, clock=clock)
    ahead = Clock()
    intruder = _signer(WRONG_KEY, link_id=1, clock=ahead)  # newer stamps: they meet the signature check
    genuine, accepted = [], 0
    for i in range(N_FIGURE):
        clock.ts_10us += 2_000  # 50 Hz commands
        ahead.ts_10us = clock.ts_10us + 1_000
        g = gcs.sign(_unsigned(_command(i)))
        genuine.append(g)
        accepted += v.check_packet(g).accepted
        # interleaved with the attacks, so each attack meets a live stream
        assert not v.check_packet(_unsigned(_command(i))).accepted
        assert not v.check_packet(intruder.sign(_unsigned(_command(i)))).accepted
    replayed = sum(v.check_packet(g).accepted for g in genuine)
    assert accepted == N_FIGURE and replayed == 0
    n = N_FIGURE
    assert v.stats.as_dict() == {"accepted": n, "unsigned_allowed": 0, "unsigned": n, "bad_signature": n,
                                 "replayed": n, "too_old": 0, "malformed": 0}


def test_the_benchmark_runs_and_every_pipeline_makes_every_sample() -> None:
    from companion.model.vehicle import load_profile
    from tools import bench_signing

    per_message = bench_signing.bench_per_message(30, 3)
    assert all(per_message[k] > 0 for k in ("sign_us", "verify_accepted_us", "verify_unsigned_us"))
    n = 2 * bench_signing.CHUNK_SAMPLES
    per_sample = bench_signing.bench_per_sample(load_profile("pelican"), n, 500.0)
    for variant in ("unsigned", "verified_then_fast_path", "signed_into_todays_link"):
        assert per_sample[variant]["samples_made"] == n
