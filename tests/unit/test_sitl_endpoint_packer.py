"""The SITL's cached packer gives pymavlink's bytes: random field values, truncation, sequence, signing."""

from __future__ import annotations

import random
import socket
import struct
from typing import Any

import pytest

from companion.mavlink.dialect import mavftc as C
from companion.mavlink.framer import SIGNATURE_LEN
from companion.mavlink.signing import Signer
from sitl.links import Link, LinkSigning
from sitl.packer import HOT_MESSAGES, HOT_PACKERS, OTHER_MESSAGES, HotPacker

#: random messages per class and case
N_RANDOM = 300
KEY = bytes(range(32))

_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}
_FLOATS = (0.0, -0.0, 1.0, -1.5, 1e-40, 3.4e38, float("inf"), float("-inf"), float("nan"))


def _value(rng: random.Random, ftype: str, zero: bool) -> Any:
    if zero:
        return 0.0 if ftype in ("float", "double") else 0
    if ftype in ("float", "double"):
        if rng.random() < 0.2:
            return rng.choice(_FLOATS)
        return struct.unpack("<f", struct.pack("<I", rng.getrandbits(32)))[0] if rng.random() < 0.3 \
            else rng.uniform(-1e4, 1e4)
    lo, hi = _INT_RANGES[ftype]
    return rng.randint(lo, hi)


def random_message(cls: Any, rng: random.Random, zero_share: float) -> Any:
    """A message of ``cls`` with random values; each field (array element) zero with ``zero_share``
    probability, and with a random tail of the wire order all zero (so truncation cuts it)."""
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    names = list(cls.ordered_fieldnames)
    zero_from = rng.randint(0, len(names)) if rng.random() < 0.5 else len(names)
    values = {}
    for i, name in enumerate(names):
        n = lengths[name]
        pick = [_value(rng, types[name], i >= zero_from or rng.random() < zero_share)
                for _ in range(max(n, 1))]
        values[name] = pick if n else pick[0]
    return cls(*(values[n] for n in cls.fieldnames))


def pymavlink_pack(msg: Any, seq: int, sysid: int, compid: int,
                   signing: tuple[int, int] | None = None) -> bytes:
    mav = C.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    if signing is not None:
        mav.signing.secret_key = KEY
        mav.signing.link_id, mav.signing.timestamp = signing
        mav.signing.sign_outgoing = True
    return bytes(msg.pack(mav))


@pytest.mark.parametrize("cls", HOT_MESSAGES + OTHER_MESSAGES, ids=lambda c: c.msgname)
@pytest.mark.parametrize("zero_share", [0.0, 0.5, 1.0])
def test_packets_equal_pymavlinks_for_random_values(cls: Any, zero_share: float) -> None:
    rng = random.Random(f"{cls.msgname}{zero_share}")
    packer = HOT_PACKERS[cls]
    truncated = 0
    for _ in range(N_RANDOM):
        msg = random_message(cls, rng, zero_share)
        seq, sysid, compid = rng.randint(0, 255), rng.randint(1, 255), rng.randint(0, 255)
        want = pymavlink_pack(msg, seq, sysid, compid)
        assert packer.pack(msg, seq, sysid, compid) == want
        truncated += want[1] < cls.unpacker.size
    assert truncated > 0  # the truncation of trailing zeros was exercised


@pytest.mark.parametrize("cls", HOT_MESSAGES + OTHER_MESSAGES, ids=lambda c: c.msgname)
def test_signed_packets_equal_pymavlinks_signing(cls: Any) -> None:
    rng = random.Random(cls.msgname)
    packer = HOT_PACKERS[cls]
    for _ in range(N_RANDOM // 3):
        msg = random_message(cls, rng, 0.3)
        seq, link_id = rng.randint(0, 255), rng.randint(0, 255)
        ts = rng.randint(1, 2**40)
        signer = Signer(KEY, link_id, clock_unix_ns=lambda: 0)
        signer.advance_to(ts - 1)  # its next timestamp is ts, the one pymavlink is given
        got = signer.sign(packer.pack(msg, seq, 7, 1))
        assert got == pymavlink_pack(msg, seq, 7, 1, signing=(link_id, ts))


def test_an_all_zero_payload_keeps_one_byte() -> None:
    msg = C.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    got = HOT_PACKERS[type(msg)].pack(msg, 0, 1, 1)
    assert got[1] == 1 and got == pymavlink_pack(msg, 0, 1, 1)


def test_a_message_with_text_is_left_to_pymavlink() -> None:
    with pytest.raises(ValueError, match="char"):
        HotPacker(C.MAVLink_statustext_message)


def test_a_link_sends_pymavlinks_bytes_with_its_own_sequence_and_signature() -> None:
    # STATUSTEXT has a field named ``id``: it must go to pymavlink's pack, not to HEARTBEAT's packer
    cold = [C.MAVLink_statustext_message(4, b"Takeoff complete"),
            C.MAVLink_command_ack_message(22, 0, 0, 0, 255, 190)]
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    rng = random.Random(3)
    links = [Link(f"udpout:127.0.0.1:{rx.getsockname()[1]}", 9, 1),
             Link(f"udpout:127.0.0.1:{rx.getsockname()[1]}", 9, 1,
                  signing=LinkSigning.with_key(KEY, 4, False))]
    try:
        for link in links:
            for i in range(300):  # past 255: the sequence number wraps as pymavlink's does
                msg = (random_message(HOT_MESSAGES[i % len(HOT_MESSAGES)], rng, 0.3) if i % 10
                       else cold[i % 20 // 10])
                link.send(msg)
                got = rx.recv(4096)
                signing = None
                if link.signing is not None:
                    # the timestamp is the signer's (wall clock): take it from the packet's signature block
                    block = got[-SIGNATURE_LEN:]
                    signing = (block[0], int.from_bytes(block[1:7], "little"))
                    assert signing[0] == 4
                assert got == pymavlink_pack(msg, i % 256, 9, 1, signing)
    finally:
        for link in links:
            link.close()
        rx.close()


def test_the_frames_payloads_equal_pymavlinks_pack_of_the_built_messages() -> None:
    from sitl.endpoint import Endpoint, EndpointConfig
    from sitl.scenario import load_scenario
    from sitl.sim import Simulator

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    link = Link(f"udpout:127.0.0.1:{rx.getsockname()[1]}", 1, 1)
    ep = Endpoint(Simulator(load_scenario("rectangle_serious")), [link],
                  EndpointConfig(speedup=0.0, truth=True))
    try:
        compared = 0
        for _ in range(40):
            ep.run(0.25)
            tel = ep.telemetry
            tel.begin_frame(ep.sim.time_usec)
            for cls in HOT_MESSAGES:
                seq = link.encoder.seq
                wire = tel.build_for_wire(cls.id)
                assert wire is not None and wire.get_type() == cls.msgname
                got = link._packet(wire)
                assert got == pymavlink_pack(tel.build(cls.id), seq, 1, 1), cls.msgname
                compared += 1
        assert compared == 40 * len(HOT_MESSAGES)
    finally:
        link.close()
        rx.close()
