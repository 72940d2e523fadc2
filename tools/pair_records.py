"""Reading back what a pair run recorded, as arrays on the autopilot clock in the model frames.

Owns: :class:`PairData` and its readers — the companion's ``events.jsonl`` and ``trace.csv``, and
its ``companion.tlog``, whose FTC_SIM_TRUTH (the simulator's truth), ACTUATOR_OUTPUT_STATUS (the
autopilot's motor outputs), FTC_COMPENSATION and HEARTBEAT become arrays. Packets are found with
the project's one framer (:mod:`companion.mavlink.framer`) and only the wanted ones decoded by the
dialect; PWM becomes ω² and U through the flown profile's own PWM map and mixer
(:mod:`companion.model`). Must not touch: processes, scores (:mod:`tools.metrics`), the report.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.mavlink import framer
from companion.mavlink.dialect import mavftc
from companion.model.frames import euler_mavlink_to_model, ned_to_nwu
from sitl.units import MS_PER_S, US_PER_MS

#: the autopilot's component id: its messages in the companion's tlog are the vehicle's
AUTOPILOT_COMPID = mavftc.MAV_COMP_ID_AUTOPILOT1
#: the profile a run is read with when it left no ``pair.json`` to say which it flew
DEFAULT_VEHICLE = "pelican"
#: columns of the companion's trace that hold text, not numbers
TRACE_TEXT = ("severity", "strategy", "parking_phase")
#: the message types :func:`read_pair` reads from the tlog
TLOG_TYPES = ("FTC_SIM_TRUTH", "ACTUATOR_OUTPUT_STATUS", "FTC_COMPENSATION", "HEARTBEAT")


@dataclass
class PairData:
    """A run's records as arrays on the autopilot clock, model frames (NWU/FLU).

    ``truth_*`` come from FTC_SIM_TRUTH (the simulator), ``trace`` from the companion's CSV,
    ``u_cmd`` from the actuator outputs the autopilot reported (through the profile's PWM map and
    mixer: U as commanded, compensation included), ``comp_*`` from the FTC_COMPENSATION the
    companion sent.
    """

    events: list[dict[str, Any]]
    trace: dict[str, np.ndarray]
    truth_t_ms: np.ndarray
    truth_pos_m: np.ndarray  # (N, 3) NWU
    truth_vel_m_s: np.ndarray  # (N, 3) NWU
    truth_euler_rad: np.ndarray  # (N, 3) phi, theta, psi
    truth_u_fault: np.ndarray  # (N, 4)
    truth_rotor_offset: np.ndarray  # (N, n) rad²/s²
    truth_crashed: np.ndarray  # (N,) bool
    u_t_ms: np.ndarray
    u_cmd: np.ndarray  # (M, 4)
    rotor_cmd_omega_sq: np.ndarray  # (M, n)
    comp_t_ms: np.ndarray
    comp_u_offset: np.ndarray  # (K, 4)
    comp_strategy: np.ndarray  # (K,) MAVFTC_STRATEGY
    armed_at_end: bool | None
    last_pwm_us: tuple[float, ...]
    counts: dict[str, int]
    #: the vehicle profile the run flew (name or path, from pair.json)
    vehicle: str = DEFAULT_VEHICLE

    @property
    def parking_bound_n(self) -> float:
        """The flown airframe's tolerable sustained thrust fault, min(m g, T_max − m g): where
        Table 1's ±10 N AFTC bound is capped (docs/paper_errata.md §4.1)."""
        from companion.model.vehicle import load_profile

        return load_profile(self.vehicle).max_tolerable_thrust_fault_n

    def of_type(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e.get("type") == kind]

    @property
    def truth_t_s(self) -> np.ndarray:
        return self.truth_t_ms / MS_PER_S

    @property
    def trace_t_s(self) -> np.ndarray:
        return self.trace.get("t_boot_ms", np.zeros(0)) / MS_PER_S


def read_events(path: Path) -> list[dict[str, Any]]:
    events: list[dict[str, Any]] = []
    if not path.exists():
        return events
    for line in path.read_text(errors="replace").splitlines():
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            continue  # a killed companion may leave half a line
        if isinstance(ev, dict):
            events.append(ev)
    return events


def read_trace(path: Path) -> dict[str, np.ndarray]:
    if not path.exists():
        return {}
    cols: dict[str, list[Any]] = {}
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        names = list(reader.fieldnames or [])
        for name in names:
            cols[name] = []
        for row in reader:
            if any(v is None for v in row.values()):
                break  # truncated last row
            for name in names:
                v = row[name]
                if name in TRACE_TEXT:
                    cols[name].append(v)
                else:
                    cols[name].append(float(v) if v not in ("", "nan") else np.nan)
    return {k: (np.array(v, dtype=object if k in TRACE_TEXT else float)) for k, v in cols.items()}


def _decode(mav: Any, buf: bytes, p: framer.Packet) -> Any:
    """The packet decoded (its CRC checked by the dialect), or None if it does not check."""
    try:
        return mav.decode(bytearray(buf[p.start:p.end]))
    except mavftc.MAVError:
        return None


def _resync(mav: Any, buf: bytes, start: int) -> int:
    """The offset of the next record after ``start`` whose packet frames and checks, or ``len(buf)``.

    Only for bytes in the middle of a tlog that do not frame (a record cut by a killed writer that
    another run appended to); each candidate is decoded, so a stray start byte is not taken."""
    size = len(buf)
    for i in range(start + 1, size - framer.TLOG_STAMP_LEN):
        j = i + framer.TLOG_STAMP_LEN
        if buf[j] not in (framer.STX_V2, framer.STX_V1):
            continue
        p = framer.packet_at(buf, j)
        if p is not None and _decode(mav, buf, p) is not None:
            return i
    return size


def iter_tlog(path: Path, wanted: tuple[str, ...]) -> Iterator[tuple[Any, bool]]:
    """(message, sent by the autopilot) for the ``wanted`` types in a tlog, in file order.

    Only wanted packets are decoded: a 300 s run holds ~250,000 messages and decoding all of them
    costs ~10 s. A record that does not frame ends a clean stretch; reading goes on at the next
    record that frames and checks (none follows a file cut at its end).
    """
    if not path.exists() or path.stat().st_size == 0:
        return
    ids = {getattr(mavftc, f"MAVLINK_MSG_ID_{w}") for w in wanted}
    mav = mavftc.MAVLink(None)
    buf = path.read_bytes()
    pos, size = 0, len(buf)
    while pos + framer.TLOG_STAMP_LEN < size:
        end = pos
        for rec in framer.iter_tlog(buf, pos):
            p = rec.packet
            end = p.end
            if p.msg_id in ids:
                m = _decode(mav, buf, p)
                if m is not None:
                    yield m, p.compid == AUTOPILOT_COMPID
        pos = _resync(mav, buf, end)


class _TruthColumns:
    """Where each quantity sits in a row of :func:`read_pair`'s truth table (n rotors)."""

    t = 0
    pos = slice(1, 4)
    vel = slice(4, 7)
    euler = slice(7, 10)
    u_fault = slice(10, 14)

    def __init__(self, n_rotors: int) -> None:
        self.n_rotors = n_rotors

    @property
    def rotor_offset(self) -> slice:
        return slice(self.u_fault.stop, self.u_fault.stop + self.n_rotors)

    @property
    def crashed(self) -> int:
        return self.rotor_offset.stop

    @property
    def width(self) -> int:
        return self.crashed + 1


def _table(rows: list[tuple[float, ...]], width: int) -> np.ndarray:
    return np.array(rows, dtype=float).reshape(-1, width) if rows else np.zeros((0, width))


def read_pair(out: Path, vehicle: str | None = None) -> PairData:
    """Read what a run left in ``out`` (complete or not).

    ``vehicle`` defaults to the profile the run flew (``pair.json``), so PWM is converted with the
    vehicle's own map; :data:`DEFAULT_VEHICLE` only if the run left no pair.json.
    """
    from companion.model.vehicle import load_profile

    if vehicle is None:
        meta = out / "pair.json"
        vehicle = json.loads(meta.read_text()).get("vehicle", DEFAULT_VEHICLE) if meta.exists() \
            else DEFAULT_VEHICLE
    profile = load_profile(vehicle)
    mixer = profile.mixer()
    n = profile.n_rotors
    cols = _TruthColumns(n)
    truth: list[tuple[float, ...]] = []
    u_rows: list[tuple[float, ...]] = []
    comp_rows: list[tuple[float, ...]] = []
    counts: dict[str, int] = {}
    armed: bool | None = None
    last_pwm: tuple[float, ...] = ()
    for m, from_autopilot in iter_tlog(out / "companion.tlog", TLOG_TYPES):
        t = m.get_type()
        counts[t] = counts.get(t, 0) + 1
        if t == "FTC_SIM_TRUTH":
            p, v, a = m.position_ned, m.velocity_ned, m.attitude_rpy
            truth.append((m.time_boot_ms, *ned_to_nwu((p[0], p[1], p[2])), *ned_to_nwu((v[0], v[1], v[2])),
                          *euler_mavlink_to_model(a[0], a[1], a[2]),
                          *m.u_fault, *m.rotor_omega_sq_offset[:n], float(m.crashed)))
        elif t == "ACTUATOR_OUTPUT_STATUS" and from_autopilot:
            pwm = tuple(float(x) for x in m.actuator[:n])
            w2 = [profile.pwm_to_omega_sq(x) for x in pwm]
            u_rows.append((m.time_usec // US_PER_MS, *mixer.forward(w2), *w2))
            last_pwm = pwm
        elif t == "FTC_COMPENSATION" and not from_autopilot:
            comp_rows.append((m.time_boot_ms, m.strategy, *m.u_offset))
        elif t == "HEARTBEAT" and from_autopilot:
            armed = bool(m.base_mode & mavftc.MAV_MODE_FLAG_SAFETY_ARMED)
    u_width = 1 + 4 + n  # stamp, U (4), ω² per rotor
    tr = _table(truth, cols.width)
    ur = _table(u_rows, u_width)
    cr = _table(comp_rows, 1 + 1 + 4)  # stamp, strategy, U offset (4)
    # the tlog also holds duplicates a lossy link would show; keep one row per stamp, in order
    tr = _unique_by_time(tr)
    ur = _unique_by_time(ur)
    return PairData(
        events=read_events(out / "events.jsonl"), trace=read_trace(out / "trace.csv"),
        truth_t_ms=tr[:, cols.t].astype(np.int64), truth_pos_m=tr[:, cols.pos], truth_vel_m_s=tr[:, cols.vel],
        truth_euler_rad=tr[:, cols.euler], truth_u_fault=tr[:, cols.u_fault],
        truth_rotor_offset=tr[:, cols.rotor_offset], truth_crashed=tr[:, cols.crashed] > 0.5,
        u_t_ms=ur[:, 0].astype(np.int64), u_cmd=ur[:, 1:5], rotor_cmd_omega_sq=ur[:, 5:5 + n],
        comp_t_ms=cr[:, 0].astype(np.int64), comp_u_offset=cr[:, 2:6],
        comp_strategy=cr[:, 1].astype(int), armed_at_end=armed, last_pwm_us=last_pwm, counts=counts,
        vehicle=vehicle)


def _unique_by_time(a: np.ndarray) -> np.ndarray:
    if len(a) == 0:
        return a
    _, idx = np.unique(a[:, 0], return_index=True)  # sorted by stamp, first copy of each
    return a[idx]


__all__ = ["AUTOPILOT_COMPID", "TLOG_TYPES", "PairData", "iter_tlog", "read_events", "read_pair",
           "read_trace"]
