"""mavftc_mix.lua under a real Lua 5.3 (lupa.lua53; ArduPilot embeds 5.3.6) against a fake of the
ArduPilot bindings it uses (tests/unit/ardupilot_lua_fake.lua, written from AP_Scripting's docs.lua):
the tables it loads are companion.model.ardupilot_mix's, bad commands are denied and change
nothing, disarm and script errors leave the nominal table. Commands reach the script as the bytes
ArduPilot hands over (a mavlink_message_t of a frame packed by the project's dialect) and its
answers leave as packed payloads, decoded here with the dialect."""

from __future__ import annotations

import math
import struct
from importlib import resources
from pathlib import Path
from typing import Any

import lupa.lua53 as lua53  # the test extra's: a missing interpreter fails here, it is never skipped
import pytest

from companion.link.records import LinkStats
from companion.link.transport import DatagramSplitter
from companion.mavlink.dialect import mavftc
from companion.model import ardupilot_mix as law
from companion.model.vehicle import load_profile

FAKE = Path(__file__).with_name("ardupilot_lua_fake.lua")
SCRIPT = resources.files("companion.adapters").joinpath("ardupilot_lua/mavftc_mix.lua").read_text()
MAV_CMD_USER_1 = 31010
ACCEPTED, DENIED = 0, 2
COMPANION = (1, 191)
#: the Lua tables are computed in floats of another order of operations
TOL = 1e-12
PROFILES = {0: "ardupilot_quad", 1: "px4_sih_quadx"}  # FRAME_TYPE → a profile of that geometry
EFFECTIVENESS = [(1.0, 1.0, 1.0, 1.0), (1.0, 1.0, 0.49, 1.0), (0.36, 1.0, 1.0, 1.0),
                 (0.8, 0.9, 0.7, 0.6), (1.0, 0.05, 1.0, 1.0)]
#: the messages the script decodes or encodes with ArduPilot's MAVLink/mavlink_msgs module
MESSAGES = (mavftc.MAVLink_command_long_message, mavftc.MAVLink_command_ack_message)
#: Python struct code → Lua string.pack format (little-endian, sizes explicit)
LUA_FORMAT = {"f": "<f", "d": "<d", "B": "<B", "b": "<b", "H": "<I2", "h": "<i2", "I": "<I4", "i": "<i4",
              "Q": "<I8", "q": "<i8"}
#: sizeof(mavlink_message_t): the 12 header bytes, payload64[(255 + 2 + 7) / 8], ck[2], signature[13]
HEADER_BYTES = 12
PAYLOAD_BYTES = (255 + 2 + 7) // 8 * 8
MESSAGE_T_BYTES = HEADER_BYTES + PAYLOAD_BYTES + 2 + 13
#: MAVLink 2 frame: magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)
FRAME_HEADER_BYTES = 10
CRC_BYTES = 2
LUA_STRING_ENCODING = "latin-1"


def f32(x: float) -> float:
    """x as it arrives in a COMMAND_LONG float parameter."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def message_t(msg: Any, sender: tuple[int, int]) -> bytes:
    """The mavlink_message_t ArduPilot gives the script (lua_mavlink_receive_chan) for msg from sender:
    the frame's checksum first, its header, the payload as sent zero-filled to the buffer's size."""
    frame = bytes(msg.pack(mavftc.MAVLink(None, srcSystem=sender[0], srcComponent=sender[1])))
    payload_len = frame[1]
    payload = frame[FRAME_HEADER_BYTES:FRAME_HEADER_BYTES + payload_len]
    checksum = frame[FRAME_HEADER_BYTES + payload_len:FRAME_HEADER_BYTES + payload_len + CRC_BYTES]
    body = checksum + frame[:FRAME_HEADER_BYTES] + payload
    return body + bytes(MESSAGE_T_BYTES - len(body))


def unpack_payload(cls: Any, payload: bytes) -> dict[str, Any]:
    """A payload the script packed, decoded with the dialect's wire layout."""
    values = cls.unpacker.unpack(payload)
    return dict(zip(cls.ordered_fieldnames, values, strict=True))


def command_long(e: tuple[float, ...], kind: float = 1, seq: float = 1, count: float = 4) -> Any:
    return mavftc.MAVLink_command_long_message(1, 1, MAV_CMD_USER_1, 0, e[0], e[1], e[2], e[3],
                                               seq, kind, count)


class Vehicle:
    """The script running on the fake bindings."""

    def __init__(self, frame_type: int = 0, *, rx_taken: bool = False) -> None:
        # Lua strings are bytes: latin-1 maps each byte to one character and back
        self.lua = lua53.LuaRuntime(unpack_returned_tuples=True, encoding=LUA_STRING_ENCODING)
        self.lua.execute(FAKE.read_bytes())
        self.fake = self.lua.globals().fake
        self.fake.params["FRAME_TYPE"] = frame_type
        self.fake.rx_taken = rx_taken
        for cls in MESSAGES:
            fields = [self.lua.table_from([name, LUA_FORMAT[code]]) for name, code in
                      zip(cls.ordered_fieldnames, cls.unpacker.format.lstrip("<"), strict=True)]
            self.fake.msg_defs[cls.msgname] = self.lua.table_from(
                {"id": cls.id, "crc_extra": cls.crc_extra, "fields": self.lua.table_from(fields)})
        chunk = self.lua.eval("function(src) return assert(load(src, '=mavftc_mix')) end")(SCRIPT.encode())
        self.update, _ = chunk()
        self.seq = 0

    def tick(self, dt_ms: int = 10) -> None:
        self.fake.now_ms += dt_ms
        self.update, _ = self.update()

    def command(self, e: tuple[float, ...] = (1.0, 1.0, 0.5, 1.0), *, kind: float = 1,
                seq: float | None = None, count: float = 4, sender: tuple[int, int] = COMPANION) -> int:
        """Send MAV_CMD_USER_1; returns the ACK's result."""
        if seq is None:
            self.seq += 1
            seq = self.seq
        n_sent = len(self.fake.sent)
        self.receive(command_long(e, kind, seq, count), sender)
        acks = [unpack_payload(mavftc.MAVLink_command_ack_message, s.msg.encode(LUA_STRING_ENCODING))
                for s in self.sent_since(n_sent) if s.msgid == mavftc.MAVLINK_MSG_ID_COMMAND_ACK]
        assert len(acks) == 1
        ack = acks[0]
        assert ack["command"] == MAV_CMD_USER_1
        assert (ack["target_system"], ack["target_component"]) == sender
        return int(ack["result"])

    def receive(self, msg: Any, sender: tuple[int, int] = COMPANION, *, raw: bytes | None = None) -> None:
        """msg reaches the script's receive queue (as raw bytes if given), then one update runs."""
        self.fake.rx[len(self.fake.rx) + 1] = message_t(msg, sender) if raw is None else raw
        self.tick()

    def sent_since(self, n: int) -> list:
        return [self.fake.sent[i] for i in range(n + 1, len(self.fake.sent) + 1)]

    def named_since(self, n: int) -> list:
        return [self.fake.named[i] for i in range(n + 1, len(self.fake.named) + 1)]

    def loaded(self) -> list[tuple[float, ...]]:
        last = self.fake.loaded[len(self.fake.loaded)]
        return [tuple(last[i][k] for k in range(1, 5)) for i in range(1, 5)]

    def texts(self) -> list[str]:
        return [self.fake.texts[i][2] for i in range(1, len(self.fake.texts) + 1)]


def _close(a: list[tuple[float, ...]], b: list[tuple[float, float, float, float]]) -> bool:
    return all(math.isclose(x, y, abs_tol=TOL) for ra, rb in zip(a, b, strict=True)
               for x, y in zip(ra, rb, strict=True))


@pytest.mark.parametrize("frame_type", [0, 1])
def test_setup_loads_the_nominal_table_and_blocks_the_command(frame_type: int) -> None:
    v = Vehicle(frame_type)
    profile = load_profile(PROFILES[frame_type])
    assert _close(v.loaded(), law.nominal_table(profile).rows())
    assert v.fake.init_n == 4 and sorted(v.fake.motors.keys()) == [0, 1, 2, 3]
    assert list(v.fake.blocked.values()) == [MAV_CMD_USER_1]
    assert list(v.fake.registered.values()) == [76]


@pytest.mark.parametrize("frame_type", [0, 1])
@pytest.mark.parametrize("e", EFFECTIVENESS)
def test_loaded_tables_equal_the_python_law(frame_type: int, e: tuple[float, ...]) -> None:
    profile = load_profile(PROFILES[frame_type])
    v = Vehicle(frame_type)
    v.fake.armed = True
    v.tick()
    e_sent = tuple(f32(x) for x in e)  # what a COMMAND_LONG float parameter carries
    assert v.command(e, kind=1) == ACCEPTED
    assert _close(v.loaded(), law.compensated_table(profile, e_sent).rows())
    assert v.command(e, kind=2) == ACCEPTED
    assert _close(v.loaded(), law.yaw_sacrificing_table(profile, e_sent).rows())
    assert v.command(e, kind=0) == ACCEPTED
    assert _close(v.loaded(), law.nominal_table(profile).rows())


def test_announces_its_version_at_1_hz() -> None:
    v = Vehicle()
    n = len(v.fake.named)
    for _ in range(250):  # 2.5 s
        v.tick()
    announced = v.named_since(n)
    assert len(announced) in (2, 3)
    assert all(m.name == "MFTC_VER" and m.value == 1 for m in announced)


def test_the_announcement_survives_the_companions_udp_read_path() -> None:
    v = Vehicle()
    v.tick(1000)
    m = v.named_since(0)[-1]
    frame = mavftc.MAVLink_named_value_float_message(v.fake.now_ms, m.name.encode(), m.value).pack(
        mavftc.MAVLink(None, srcSystem=1, srcComponent=1))
    stats = LinkStats()
    msgs = DatagramSplitter(4, stats).split(mavftc.MAVLink(None), bytes(frame), None, 0.0, False)
    assert stats.not_decoded == 0
    assert [(x.get_type(), x.name, x.value) for x in msgs] == [("NAMED_VALUE_FLOAT", "MFTC_VER", 1.0)]


def test_unknown_frame_is_announced_inactive_and_loads_nothing() -> None:
    v = Vehicle(frame_type=3)
    v.tick(1000)
    announced = v.named_since(0)
    assert announced and all(m.value == -1 for m in announced)
    assert len(v.fake.loaded) == 0
    assert any("FRAME_TYPE 3" in t for t in v.texts())


def test_a_command_long_another_script_took_leaves_it_inactive() -> None:
    v = Vehicle(rx_taken=True)
    v.tick(1000)
    announced = v.named_since(0)
    assert announced and all(m.value == -1 for m in announced)
    assert any("already taken" in t for t in v.texts())
    v.fake.armed = True
    n_sent = len(v.fake.sent)
    v.receive(command_long((1.0, 1.0, 0.5, 1.0)))
    assert len(v.fake.sent) == n_sent  # nothing read, nothing answered: the companion parks


@pytest.mark.parametrize("bad", [
    {"e": (1.0, 1.0, float("nan"), 1.0)},
    {"e": (1.0, 1.0, float("inf"), 1.0)},
    {"e": (1.0, 1.0, 0.01, 1.0)},
    {"e": (1.0, 1.2, 1.0, 1.0)},
    {"sender": (1, 190)},
    {"sender": (2, 191)},
    {"count": 6},
    {"seq": 1},  # replayed: 1 was accepted before
    {"seq": 1.5},
    {"kind": 3},
])
def test_bad_commands_are_denied_and_change_nothing(bad: dict) -> None:
    v = Vehicle()
    v.fake.armed = True
    v.tick()
    assert v.command((1.0, 1.0, 0.5, 1.0), seq=1) == ACCEPTED
    before = v.loaded()
    n_loaded = len(v.fake.loaded)
    n_texts = len(v.fake.texts)
    assert v.command(**bad) == DENIED
    assert len(v.fake.loaded) == n_loaded and v.loaded() == before
    assert any("denied" in t for t in v.texts()[n_texts:])
    # the sequence was not consumed: the next one is still accepted
    assert v.command((1.0, 1.0, 0.6, 1.0), seq=2) == ACCEPTED


def test_a_frame_whose_checksum_fails_is_ignored() -> None:
    v = Vehicle()
    v.fake.armed = True
    v.tick()
    raw = bytearray(message_t(command_long((1.0, 1.0, 0.5, 1.0)), COMPANION))
    raw[HEADER_BYTES + 8] ^= 0x01  # a bit of param3
    n_sent, n_loaded = len(v.fake.sent), len(v.fake.loaded)
    v.receive(None, raw=bytes(raw))
    assert len(v.fake.sent) == n_sent and len(v.fake.loaded) == n_loaded
    assert v.command((1.0, 1.0, 0.5, 1.0)) == ACCEPTED  # the intact frame is taken


def test_disarmed_commands_are_denied() -> None:
    v = Vehicle()
    v.tick()
    assert v.command() == DENIED
    assert len(v.fake.loaded) == 1  # the nominal table of the set-up only


def test_disarm_restores_the_nominal_table_and_restarts_the_sequence() -> None:
    profile = load_profile(PROFILES[0])
    v = Vehicle()
    v.fake.armed = True
    v.tick()
    assert v.command(seq=5) == ACCEPTED
    assert not _close(v.loaded(), law.nominal_table(profile).rows())
    v.fake.armed = False
    v.tick()
    assert _close(v.loaded(), law.nominal_table(profile).rows())
    v.fake.armed = True
    v.tick()
    assert v.command(seq=1) == ACCEPTED


def armed_with_a_compensated_table() -> Vehicle:
    v = Vehicle()
    v.fake.armed = True
    v.tick()
    assert v.command((1.0, 1.0, 0.5, 1.0)) == ACCEPTED
    return v


def test_a_lua_error_in_the_handler_leaves_the_nominal_table() -> None:
    profile = load_profile(PROFILES[0])
    v = armed_with_a_compensated_table()
    # the handler fails inside load_factors; the recovery's own load then succeeds
    v.lua.execute("""
        local real = Motors_dynamic.load_factors
        local calls = 0
        Motors_dynamic.load_factors = function(self, t)
          calls = calls + 1
          if calls == 1 then error("boom") end
          return real(self, t)
        end""")
    assert v.command((1.0, 1.0, 0.4, 1.0)) == DENIED
    assert _close(v.loaded(), law.nominal_table(profile).rows())
    assert any("error" in t and "boom" in t for t in v.texts())


def test_a_lua_error_in_the_step_leaves_the_nominal_table() -> None:
    profile = load_profile(PROFILES[0])
    v = armed_with_a_compensated_table()
    v.lua.execute("mavlink.receive_chan = function() error('rx broken') end")
    v.tick()
    assert _close(v.loaded(), law.nominal_table(profile).rows())
    assert any("rx broken" in t for t in v.texts())
