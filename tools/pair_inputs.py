"""The files a pair run hands its two processes: the scenario the SITL flies, the bounds the companion reads.

Owns: choosing them from a :class:`PairConfig` and writing the copies a strategy needs (a
scenario flown with the PFTC controller, bounds that make any thrust fault AFTA). Copies are
written by parsing the TOML (``tomllib``) and writing it back (``tomli_w``): keys land in their
tables whatever the file's layout; the copy loses the original's comments, which a derived file in
the run's directory does not need. Must not touch: processes, records, the report, or what the
fields mean (the scenario and bounds schemas own that).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any

import tomli_w

if TYPE_CHECKING:
    from sitl.scenario import Scenario

#: |f̂_T| beyond which ``--strategy aftc`` compensates (well above the fault-free estimate's noise)
AFTC_FORCE_BOUND_N = 0.1
#: sim seconds per wall second of a pair run unless told otherwise
DEFAULT_SPEEDUP = 20.0
#: wall seconds without any new companion output (while both run) before the run counts as hung
STALL_S = 20.0
#: the wall-clock budget unless told: this many times the paced duration, plus a start-up allowance
BUDGET_FACTOR = 3.0
BUDGET_ALLOWANCE_S = 60.0


class PairConfigError(ValueError):
    """Bad arguments for a pair run (a scenario or bounds file that cannot be read or adapted)."""


class Strategy(StrEnum):
    AUTO = "auto"
    NONE = "none"
    PFTC = "pftc"
    AFTC = "aftc"


@dataclass(frozen=True)
class PairConfig:
    scenario: str
    out: Path
    speedup: float = DEFAULT_SPEEDUP
    strategy: Strategy = Strategy.AUTO
    vehicle: str = "pelican"
    duration_s: float | None = None  # None: the scenario's
    timeout_s: float | None = None  # None: BUDGET_FACTOR × duration / speedup + BUDGET_ALLOWANCE_S
    bounds: Path | None = None  # None: the vehicle's shipped bounds file
    companion_args: tuple[str, ...] = ()
    sitl_args: tuple[str, ...] = ()
    stall_s: float = STALL_S
    #: a key file passed to both processes (``--signing-key``): the link is signed both ways
    signing_key: Path | None = None
    #: an impairment SPEC (:mod:`tools.chaos`) for a proxy between the two; durations in sim seconds
    chaos: str | None = None

    def wall_budget_s(self, duration_s: float) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        return BUDGET_FACTOR * duration_s / max(self.speedup, 1.0) + BUDGET_ALLOWANCE_S


def read_toml_file(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise PairConfigError(f"{path}: {e}") from e


def with_values(data: dict[str, Any], values: dict[tuple[str, ...], Any]) -> dict[str, Any]:
    """A copy of parsed TOML with each ``(table, ..., key)`` set to its value (tables created)."""
    out = _deep_copy(data)
    for keys, value in values.items():
        table = out
        for name in keys[:-1]:
            sub = table.setdefault(name, {})
            if not isinstance(sub, dict):
                raise PairConfigError(f"{'.'.join(keys)}: {name!r} is not a table")
            table = sub
        table[keys[-1]] = value
    return out


def _deep_copy(data: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in data.items()}


def write_toml_copy(src: Path, dst: Path, values: dict[tuple[str, ...], Any]) -> Path:
    """``src`` parsed, ``values`` set, written to ``dst``; returns ``dst``."""
    dst.write_text(tomli_w.dumps(with_values(read_toml_file(src), values)))
    return dst


def derive_scenario(cfg: PairConfig) -> Path:
    """The scenario file the SITL flies: the given one, or for ``pftc`` a copy with that controller."""
    from sitl.scenario import resolve_path

    src = resolve_path(cfg.scenario)
    if not src.exists():
        raise PairConfigError(f"no scenario {cfg.scenario!r} (a path, or a name in sitl/scenarios/)")
    if cfg.strategy is not Strategy.PFTC:
        return src
    return write_toml_copy(src, cfg.out / f"{src.stem}_pftc.toml", {("controller",): "pftc"})


def derive_bounds(cfg: PairConfig) -> Path | None:
    """The bounds file the companion reads (None: its default); ``aftc`` forces compensation:
    the thrust NA and PFTA bounds at :data:`AFTC_FORCE_BOUND_N`, the file's own AFTA (parking) kept."""
    if cfg.strategy is not Strategy.AFTC:
        return cfg.bounds
    from companion.bounds import BOUNDS_DIR  # the companion's observer stack: only when a copy is made

    src = cfg.bounds if cfg.bounds is not None else BOUNDS_DIR / f"{cfg.vehicle}.toml"
    if not src.exists():
        raise PairConfigError(f"no bounds file {src} to derive from (give --bounds)")
    thrust = read_toml_file(src).get("severity", {}).get("thrust_n")
    if not isinstance(thrust, dict) or "afta" not in thrust:
        raise PairConfigError(f"{src}: no [severity] thrust_n = {{ na, pfta, afta }} to derive from")
    forced = dict(thrust, na=AFTC_FORCE_BOUND_N, pfta=AFTC_FORCE_BOUND_N)
    dst = cfg.out / f"bounds_{cfg.strategy.value}.toml"
    return write_toml_copy(src, dst, {("severity", "thrust_n"): forced})


def scenario_duration_s(path: Path) -> float:
    """The scenario's duration; a scenario the pair cannot fly is a PairConfigError that says why."""
    from sitl.scenario import load_scenario

    sc = load_scenario(path)
    check_pair_flyable(sc)
    return float(sc.duration_s)


def check_pair_flyable(sc: Scenario) -> None:
    """A PairConfigError unless the scenario starts armed and airborne (what the runner can fly)."""
    ini = sc.initial
    if not (ini.armed and ini.pos_m[2] > 0.0):
        # `sitl serve` starts such a scenario disarmed on the ground and waits to be armed, like a
        # real autopilot; the pair runner sends no commands of its own, so nothing would fly.
        raise PairConfigError(
            f"scenario {sc.name!r} starts on the ground or disarmed (initial.pos_m z = {ini.pos_m[2]:g} m, "
            f"armed = {ini.armed}): the pair runner flies airborne scenarios (the paper's); fly this one "
            "with `python -m sitl serve` and arm it over MAVLink, or offline with `python -m sitl run`")


__all__ = [
    "AFTC_FORCE_BOUND_N", "PairConfig", "PairConfigError", "Strategy", "check_pair_flyable",
    "derive_bounds", "derive_scenario", "scenario_duration_s", "with_values", "write_toml_copy",
]
