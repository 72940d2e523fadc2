"""The parameters that tune the simulator behind the SITL: controller gains, sensor noise, engine failure.

Owns: which simulator settings are parameters (their names, ranges and units) and the ``on_set``
hooks that apply a new value to the simulator (a new ControlConfig or NoiseConfig, the engine
multipliers). Must not touch: the parameter protocol (:mod:`sitl.param_protocol`), the table's
semantics (:mod:`sitl.params`), links, or the simulator's insides (only its public setters).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from companion.model.config import ConfigError
from sitl.params import ParamError, ParamSpec, ParamTable

#: parameter → (ControlConfig field, lowest, highest, units); a range widens to hold the default
GAINS: dict[str, tuple[str, float, float, str]] = {
    "ATT_WN": ("attitude_wn_rad_s", 0.5, 60.0, "rad/s"),
    "ATT_XI": ("attitude_xi", 0.1, 3.0, ""),
    "YAW_WN": ("yaw_wn_rad_s", 0.2, 30.0, "rad/s"),
    "YAW_XI": ("yaw_xi", 0.1, 3.0, ""),
    "POS_WN": ("position_wn_rad_s", 0.1, 10.0, "rad/s"),
    "POS_XI": ("position_xi", 0.1, 3.0, ""),
    "ALT_WN": ("altitude_wn_rad_s", 0.1, 20.0, "rad/s"),
    "ALT_XI": ("altitude_xi", 0.1, 3.0, ""),
    "ALT_KI": ("altitude_ki_1_s3", 0.0, 20.0, "1/s^3"),
    "TILT_MAX": ("tilt_max_rad", 0.05, 1.3, "rad"),
}

#: parameter → NoiseConfig field (one value for every axis)
NOISE: dict[str, str] = {
    "SIM_NOISE_POS": "pos_power",
    "SIM_NOISE_VEL": "vel_power",
    "SIM_NOISE_ATT": "euler_power",
    "SIM_NOISE_RATE": "rates_power",
    "SIM_NOISE_ACT": "actuator_power",
}

#: the highest noise power a parameter accepts unless the scenario's is higher
NOISE_POWER_MAX = 1.0


class SimParams:
    """Binds the simulator's tunables into a parameter table (``bind``) and applies sets."""

    def __init__(self, sim: Any, params: ParamTable) -> None:
        self.sim = sim
        self.params = params

    def bind(self) -> None:
        p = self.params
        p.on_set("SIM_ENGINE_FAIL", lambda n, v: self._apply_engine())
        p.on_set("SIM_ENGINE_MUL", lambda n, v: self._apply_engine())
        cfg = self.sim.controller.cfg
        for name, (attr, lo, hi, units) in GAINS.items():
            v = float(getattr(cfg, attr))
            p.add(ParamSpec(name, v, min(lo, v), max(hi, v), doc=f"ControlConfig.{attr}", units=units),
                  self._set_gain)
        nz = self.sim.scenario.noise
        for name, attr in NOISE.items():
            v = float(max(getattr(nz, attr)))
            p.add(ParamSpec(name, v, 0.0, max(v, NOISE_POWER_MAX), doc=f"NoiseConfig.{attr} (largest axis; "
                            "set = all axes)", units="power"), self._set_noise)

    def _apply_engine(self) -> None:
        mask = self.params.get_int("SIM_ENGINE_FAIL")
        mul = self.params.get("SIM_ENGINE_MUL")
        self.sim.engine_mul = [mul if mask & (1 << i) else 1.0 for i in range(self.sim.n_rotors)]

    def _set_gain(self, name: str, value: float) -> None:
        attr = GAINS[name][0]
        ctl = self.sim.controller
        try:
            cfg = dataclasses.replace(ctl.cfg, **{attr: value})
        except ConfigError as e:
            raise ParamError(f"{name}: {e}") from e
        self.sim.set_control_config(cfg)

    def _set_noise(self, name: str, value: float) -> None:
        attr = NOISE[name]
        nz = self.sim.scenario.noise
        n = len(getattr(nz, attr))
        try:
            new = dataclasses.replace(nz, **{attr: (value,) * n})
        except ConfigError as e:
            raise ParamError(f"{name}: {e}") from e
        self.sim.set_noise(new)


__all__ = ["GAINS", "NOISE", "SimParams"]
