"""Bounds files: severity bounds (§4.1, Table 1) and the FTC tuning, TOML → frozen dataclasses.

Owns: the bounds-file schema (:class:`BoundsFile`), its loader :func:`load_bounds`, the shipped
files (``companion/bounds/<profile>.toml``) and the conversion of relative bounds to physical
units with the airframe's caps. Must not touch: classification logic (``companion.severity``),
I/O beyond reading the file.

Caps (why): a sustained collective-thrust fault beyond ``profile.max_tolerable_thrust_fault_n`` =
min(m g, T_max − m g) cannot be compensated (a loss leaves too little thrust to hover, a gain
cannot be cancelled since rotors do not push down), so every thrust bound is capped there and
beyond it is PARKING whatever the file says. Torque bounds are fractions of the torque the
rotors can add about that axis at hover without leaving their [ω²_min, ω²_max] range; rotor
bounds are fractions of the hover ω².
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from companion.model.config import ConfigError, from_mapping, read_toml, require
from companion.observers import DetectionConfig, IsolationConfig, ObserverConfig
from companion.severity import LevelBounds, SeverityConfig
from companion.supervisor import SupervisorConfig

if TYPE_CHECKING:
    from companion.model.vehicle import VehicleProfile

BOUNDS_DIR = Path(__file__).parent

#: A mixer-inverse entry below this [rad²/s² per N m] is rounding: the rotor does not act on
#: that axis and sets no limit to its authority.
NO_AUTHORITY = 1e-15


@dataclass(frozen=True)
class Fractions:
    na: float
    pfta: float
    afta: float

    def __post_init__(self) -> None:
        require(0.0 < self.na <= self.pfta <= self.afta, "fractions", "need 0 < na <= pfta <= afta")

    def times(self, scale: float) -> LevelBounds:
        return LevelBounds(self.na * scale, self.pfta * scale, self.afta * scale)


@dataclass(frozen=True)
class SeverityTable:
    """The ``[severity]`` table as written in the file."""

    thrust_n: LevelBounds
    torque_frac_authority: Fractions = Fractions(0.3, 0.6, 0.9)
    rotor_frac_hover: Fractions = Fractions(0.1, 0.2, 0.5)
    #: Explicit torque bounds override the fractions for that axis.
    roll_n_m: LevelBounds | None = None
    pitch_n_m: LevelBounds | None = None
    yaw_n_m: LevelBounds | None = None
    envelope_window_s: float = 30.0
    escalate_confirm_s: float = 0.3
    deescalate_dwell_s: float = 10.0
    escalate_confirm_min_s: float = 0.1
    escalate_margin_frac: float = 0.02


@dataclass(frozen=True)
class BoundsFile:
    severity: SeverityTable
    profile: str = ""
    description: str = ""
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    isolation: IsolationConfig = field(default_factory=IsolationConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)


@dataclass(frozen=True)
class FtcSettings:
    """Everything the FTC core needs, in physical units, caps applied."""

    severity: SeverityConfig
    observer: ObserverConfig
    detection: DetectionConfig
    isolation: IsolationConfig
    supervisor: SupervisorConfig
    source: str
    #: Human-readable notes of every cap that changed a bound from the file.
    caps_applied: tuple[str, ...] = ()


def torque_authority_n_m(profile: VehicleProfile) -> tuple[float, float, float]:
    """Largest torque per axis the rotors can add at hover within their ω² range (either sign)."""
    mixer = profile.mixer()
    h = profile.hover_omega_sq_rad2_s2
    lo, hi = mixer.omega_sq_min, mixer.omega_sq_max
    out = []
    for k in (1, 2, 3):
        best = float("inf")
        for row in mixer.inverse:
            c = row[k]
            if abs(c) < NO_AUTHORITY:
                continue
            best = min(best, (hi - h) / abs(c), (h - lo) / abs(c))
        out.append(best)
    return (out[0], out[1], out[2])


def settings_from_file(bf: BoundsFile, profile: VehicleProfile, source: str = "") -> FtcSettings:
    st = bf.severity
    notes: list[str] = []
    cap = profile.max_tolerable_thrust_fault_n
    thrust = st.thrust_n.capped(cap)
    if thrust != st.thrust_n:
        notes.append(f"thrust bounds capped at max_tolerable_thrust_fault_n = {cap:.3g} N")
    auth = torque_authority_n_m(profile)
    torques = []
    for name, explicit, a in zip(("roll", "pitch", "yaw"), (st.roll_n_m, st.pitch_n_m, st.yaw_n_m), auth,
                                 strict=True):
        b = explicit if explicit is not None else st.torque_frac_authority.times(a)
        c = b.capped(a)
        if c != b:
            notes.append(f"{name} bounds capped at the hover torque authority {a:.3g} N m")
        torques.append(c)
    rotor = st.rotor_frac_hover.times(profile.hover_omega_sq_rad2_s2)
    sev = SeverityConfig(thrust, torques[0], torques[1], torques[2], rotor, st.envelope_window_s,
                         st.escalate_confirm_s, st.deescalate_dwell_s, st.escalate_confirm_min_s,
                         st.escalate_margin_frac)
    return FtcSettings(sev, bf.observer, bf.detection, bf.isolation, bf.supervisor, source, tuple(notes))


def load_bounds(name_or_path: str | Path, profile: VehicleProfile) -> FtcSettings:
    """Load a shipped bounds file by profile name (``pelican``) or a bounds TOML by path."""
    p = Path(name_or_path)
    if p.suffix != ".toml" and not p.exists():
        p = BOUNDS_DIR / f"{name_or_path}.toml"
        if not p.exists():
            shipped = ", ".join(sorted(x.stem for x in BOUNDS_DIR.glob("*.toml")))
            raise ConfigError("bounds", f"no bounds file named {name_or_path!r} (shipped: {shipped})")
    bf = from_mapping(BoundsFile, read_toml(p))
    if bf.profile and bf.profile != profile.name:
        raise ConfigError("profile", f"bounds file is for {bf.profile!r}, vehicle is {profile.name!r}")
    return settings_from_file(bf, profile, str(p))
