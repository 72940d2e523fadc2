"""The zenoh telemetry key space and payload encoding (schema version 1).

Owns: the key expressions (``mavftc/<vehicle>/{estimate,severity,event,status}`` and
``sim/<vehicle>/truth``), the JSON payload of each key, encoding to bytes and decoding with
validation of the schema version. Pure functions and constants: no zenoh import, no sockets,
no clocks, so that tools and tests can use it without a session.
Must not touch: zenoh sessions (``companion.telemetry.publish``), the FTC math, ``sitl``.

Why JSON: the payloads are small (a few hundred bytes), the rates are at most ~100 Hz per key,
and JSON is readable in a terminal, greppable in a JSONL recording and decodable by any
dashboard or language without a schema compiler. A compact binary encoding would save a few
microseconds per sample that the FTC loop does not need (see ``docs/zenoh.md`` for the
measured cost). Every payload carries ``schema`` (this module's :data:`SCHEMA_VERSION`),
``kind`` (the last key chunk) and ``vehicle``, so a recorded line is self-describing.

Non-finite floats (NaN, ±inf) are not JSON; they are encoded as ``null``.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

SCHEMA_VERSION = 1
"""Bumped on any incompatible change of a payload (a field renamed, removed or retyped)."""

ENCODING = "application/json"
"""The zenoh encoding every telemetry sample is published with."""

ROOT = "mavftc"
SIM_ROOT = "sim"

ESTIMATE = "estimate"
SEVERITY = "severity"
EVENT = "event"
STATUS = "status"
TRUTH = "truth"

COMPANION_KINDS = (ESTIMATE, SEVERITY, EVENT, STATUS)
SIM_KINDS = (TRUTH,)

# Characters zenoh reserves in key expressions; a vehicle name is a single key chunk.
_FORBIDDEN_IN_CHUNK = set("/*$?#")


class SchemaError(ValueError):
    """A payload is not valid mavftc telemetry (bad JSON, missing field, wrong version)."""


class InvalidVehicleName(ValueError):
    """A vehicle name cannot be used as a single zenoh key chunk."""


def check_vehicle(vehicle: str) -> str:
    """Return ``vehicle`` if it is a valid single key chunk, else raise :class:`InvalidVehicleName`."""
    if not vehicle or any(c in _FORBIDDEN_IN_CHUNK for c in vehicle) or vehicle != vehicle.strip():
        raise InvalidVehicleName(
            f"vehicle name {vehicle!r} must be non-empty, not padded with spaces, and free of '/*$?#'"
        )
    return vehicle


def key(vehicle: str, kind: str) -> str:
    """The key expression of ``kind`` for ``vehicle`` (``sim/<v>/truth`` or ``mavftc/<v>/<kind>``)."""
    check_vehicle(vehicle)
    if kind in SIM_KINDS:
        return f"{SIM_ROOT}/{vehicle}/{kind}"
    if kind in COMPANION_KINDS:
        return f"{ROOT}/{vehicle}/{kind}"
    raise ValueError(f"unknown telemetry kind {kind!r}")


def parse_key(key_expr: str) -> tuple[str, str, str]:
    """Split a concrete key into ``(root, vehicle, kind)``; raise :class:`SchemaError` otherwise."""
    parts = str(key_expr).split("/")
    if len(parts) != 3 or parts[0] not in (ROOT, SIM_ROOT) or not parts[1]:
        raise SchemaError(f"not a mavftc telemetry key: {key_expr!r}")
    root, vehicle, kind = parts
    if (root == ROOT and kind not in COMPANION_KINDS) or (root == SIM_ROOT and kind not in SIM_KINDS):
        raise SchemaError(f"unknown telemetry kind in key {key_expr!r}")
    return root, vehicle, kind


# Fields required in each payload beyond the envelope (schema, kind, vehicle).
REQUIRED_FIELDS: dict[str, tuple[str, ...]] = {
    ESTIMATE: ("t_boot_ms", "f_hat", "rotor_f_hat", "residual_norm"),
    SEVERITY: ("t_boot_ms", "level", "channel", "strategy"),
    EVENT: ("event",),
    STATUS: ("link", "severity", "strategy", "capabilities", "config"),
    TRUTH: ("t_boot_ms", "u_fault", "rotor_omega_sq_offset", "rotor_effectiveness", "pos_m", "euler_rad"),
}


def _float(x: Any) -> float | None:
    v = float(x)
    return v if math.isfinite(v) else None


def floats(values: Iterable[Any]) -> list[float | None]:
    """A JSON-safe list of floats (non-finite values become ``None``)."""
    return [_float(v) for v in values]


def jsonable(obj: Any) -> Any:
    """Convert plain values, dataclasses, enums, tuples and numpy arrays/scalars to JSON types."""
    if obj is None or isinstance(obj, bool | str | int):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, enum.Enum):
        return obj.name if not isinstance(obj.value, str | int) else obj.value
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    tolist = getattr(obj, "tolist", None)  # numpy arrays and scalars, without importing numpy
    if callable(tolist):
        return jsonable(tolist())
    if isinstance(obj, Sequence | set | frozenset):
        return [jsonable(v) for v in obj]
    return str(obj)


def _envelope(kind: str, vehicle: str) -> dict[str, Any]:
    return {"schema": SCHEMA_VERSION, "kind": kind, "vehicle": vehicle}


def estimate_payload(
    vehicle: str,
    t_boot_ms: int,
    f_hat: Iterable[Any],
    rotor_f_hat: Iterable[Any],
    residual_norm: float,
) -> dict[str, Any]:
    """``mavftc/<v>/estimate``: the adaptive Thau observer's estimate at one sample.

    ``f_hat``: the generalized-input fault estimate (U_T [N], U_phi, U_theta, U_psi [N m]);
    ``rotor_f_hat``: per-rotor estimate (one per rotor, the companion's unit, ω² offset);
    ``residual_norm``: the detection residual's norm.
    """
    d = _envelope(ESTIMATE, vehicle)
    d["t_boot_ms"] = int(t_boot_ms)
    d["f_hat"] = floats(f_hat)
    d["rotor_f_hat"] = floats(rotor_f_hat)
    d["residual_norm"] = _float(residual_norm)
    return d


def severity_payload(vehicle: str, t_boot_ms: int, level: Any, channel: Any, strategy: Any) -> dict[str, Any]:
    """``mavftc/<v>/severity``: the severity class (NA/PFTA/AFTA/PARKING/ROTOR_LOST), the faulty channel or
    rotor (``None`` when there is none) and the strategy chosen for it."""
    d = _envelope(SEVERITY, vehicle)
    d["t_boot_ms"] = int(t_boot_ms)
    d["level"] = jsonable(level)
    d["channel"] = jsonable(channel)
    d["strategy"] = jsonable(strategy)
    return d


def event_payload(vehicle: str, event: Mapping[str, Any] | Any) -> dict[str, Any]:
    """``mavftc/<v>/event``: the companion's JSONL event object, unchanged, under ``event``."""
    d = _envelope(EVENT, vehicle)
    d["event"] = jsonable(event)
    return d


def status_payload(vehicle: str, status: Mapping[str, Any] | Any) -> dict[str, Any]:
    """``mavftc/<v>/status``: what the companion's status provider returns, with the envelope.

    Expected fields: ``link`` (``{"state": "ok"|"lost"|..., ...}``), ``severity``, ``strategy``,
    ``capabilities`` (list of str), ``config`` (a summary mapping). Missing ones are ``None``
    so that a partial provider still yields a valid payload; extra fields are kept.
    """
    body = jsonable(status)
    if not isinstance(body, dict):
        raise SchemaError(
            f"status provider must return a mapping or a dataclass, got {type(status).__name__}"
        )
    d = _envelope(STATUS, vehicle)
    for name in REQUIRED_FIELDS[STATUS]:
        d[name] = None
    for k, v in body.items():
        if k not in ("schema", "kind", "vehicle"):
            d[k] = v
    return d


def truth_payload(
    vehicle: str,
    t_boot_ms: int,
    u_fault: Iterable[Any],
    rotor_omega_sq_offset: Iterable[Any],
    rotor_effectiveness: Iterable[Any],
    pos_m: Iterable[Any],
    euler_rad: Iterable[Any],
    vel_m_s: Iterable[Any] | None = None,
) -> dict[str, Any]:
    """``sim/<v>/truth``: the simulator's true fault and state, model frame (world NWU, body FLU).

    ``u_fault``: true generalized-input offset (4); ``rotor_omega_sq_offset`` [rad²/s²] and
    ``rotor_effectiveness`` (1.0 = healthy), one per rotor; ``pos_m``, ``euler_rad`` (phi, theta, psi),
    optional ``vel_m_s``.
    """
    d = _envelope(TRUTH, vehicle)
    d["t_boot_ms"] = int(t_boot_ms)
    d["u_fault"] = floats(u_fault)
    d["rotor_omega_sq_offset"] = floats(rotor_omega_sq_offset)
    d["rotor_effectiveness"] = floats(rotor_effectiveness)
    d["pos_m"] = floats(pos_m)
    d["euler_rad"] = floats(euler_rad)
    d["vel_m_s"] = None if vel_m_s is None else floats(vel_m_s)
    return d


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, ensure_ascii=False)


def encode(payload: Mapping[str, Any]) -> bytes:
    """Compact UTF-8 JSON. Payload builders above already made every value JSON-safe."""
    try:
        return _ENCODER.encode(payload).encode()
    except (TypeError, ValueError) as exc:
        raise SchemaError(f"payload is not JSON-serializable: {exc}") from None


def decode(data: bytes | str, kind: str | None = None) -> dict[str, Any]:
    """Parse and validate one payload; raise :class:`SchemaError` if it is not schema-1 telemetry."""
    try:
        obj = json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise SchemaError(f"payload is not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise SchemaError("payload is not a JSON object")
    version = obj.get("schema")
    if version != SCHEMA_VERSION:
        raise SchemaError(f"schema version {version!r} is not {SCHEMA_VERSION}")
    got_kind = obj.get("kind")
    if got_kind not in REQUIRED_FIELDS:
        raise SchemaError(f"unknown kind {got_kind!r}")
    if kind is not None and got_kind != kind:
        raise SchemaError(f"kind {got_kind!r} does not match key kind {kind!r}")
    missing = [f for f in ("vehicle", *REQUIRED_FIELDS[got_kind]) if f not in obj]
    if missing:
        raise SchemaError(f"{got_kind} payload lacks {', '.join(missing)}")
    return obj


def _num(x: Any) -> str:
    v = float(x)
    # repr of a finite float is valid JSON (e.g. "1e-05", "0.25") and round-trips exactly.
    return repr(v) if math.isfinite(v) else "null"


def estimate_prefix(vehicle: str) -> str:
    """The constant head of every estimate payload of ``vehicle`` (for :func:`encode_estimate`)."""
    head = _ENCODER.encode(_envelope(ESTIMATE, check_vehicle(vehicle)))
    return head[:-1] + ',"t_boot_ms":'


def encode_estimate(
    prefix: str, t_boot_ms: int, f_hat: Iterable[Any], rotor_f_hat: Iterable[Any], residual_norm: float
) -> bytes:
    """Encode an estimate payload without building a dict: the FTC loop's hot path.

    Produces the same JSON object as ``encode(estimate_payload(...))`` (a test checks it) in
    about a third of the time, which keeps the per-sample publish cost under the 10 µs budget.
    """
    return (
        f'{prefix}{int(t_boot_ms)},"f_hat":[{",".join(map(_num, f_hat))}],'
        f'"rotor_f_hat":[{",".join(map(_num, rotor_f_hat))}],"residual_norm":{_num(residual_norm)}}}'
    ).encode()


def truth_prefix(vehicle: str) -> str:
    """The constant head of every truth payload of ``vehicle`` (for :func:`encode_truth`)."""
    head = _ENCODER.encode(_envelope(TRUTH, check_vehicle(vehicle)))
    return head[:-1] + ',"t_boot_ms":'


def _arr(values: Iterable[Any]) -> str:
    """``values`` as :func:`_num` writes each, in a JSON array. Joined in one C loop: the repr of
    a finite float has no "n", that of inf and nan has, and then each goes through _num."""
    floats = tuple(map(float, values))
    body = ",".join(map(repr, floats))
    if "n" in body:
        body = ",".join(map(_num, floats))
    return f"[{body}]"


#: per place of encode_truth's fault truth: the last tuple written there and its text (a healthy
#: vehicle's fault truth is the same tuples, sample after sample; a tuple of numbers never changes)
_KEPT_ARRS: dict[int, tuple[Any, str]] = {}


def _kept_arr(place: int, values: Iterable[Any]) -> str:
    """:func:`_arr` of ``values``, the text kept for the very tuple last written at ``place``."""
    kept = _KEPT_ARRS.get(place)
    if kept is not None and kept[0] is values:
        return kept[1]
    text = _arr(values)
    if type(values) is tuple:
        _KEPT_ARRS[place] = (values, text)
    return text


def encode_truth(
    prefix: str,
    t_boot_ms: int,
    u_fault: Iterable[Any],
    rotor_omega_sq_offset: Iterable[Any],
    rotor_effectiveness: Iterable[Any],
    pos_m: Iterable[Any],
    euler_rad: Iterable[Any],
    vel_m_s: Iterable[Any] | None = None,
) -> bytes:
    """Encode a truth payload without building a dict (the SITL loop's path).

    The same JSON object as ``encode(truth_payload(...))`` (a test checks it), about twice as fast.
    """
    vel = "null" if vel_m_s is None else _arr(vel_m_s)
    return (
        f'{prefix}{int(t_boot_ms)},"u_fault":{_kept_arr(0, u_fault)},'
        f'"rotor_omega_sq_offset":{_kept_arr(1, rotor_omega_sq_offset)},'
        f'"rotor_effectiveness":{_kept_arr(2, rotor_effectiveness)},"pos_m":{_arr(pos_m)},'
        f'"euler_rad":{_arr(euler_rad)},"vel_m_s":{vel}}}'
    ).encode()
