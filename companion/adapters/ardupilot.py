"""The ArduPilot (ArduCopter) plugin, recognised by HEARTBEAT.autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA.

Owns: everything ArduPilot-specific: how the supervisor's actions are said to ArduCopter (its
modes, through :class:`~companion.adapters.mode_parking.ModeParkingAdapter`), the streams it must
be asked for, its motor-model parameters (MOT_*, FRAME_*) and their reading into a PWM map, and
what the link must judge itself (:data:`PLUGIN`). Must not touch: sockets, clocks, decisions, the
observers, pymavlink's connection layer, or ``sitl``.

ArduCopter, as flown here (see docs/real_autopilots.md and ../shared/REFERENCE.md):

- Streams are not sent until asked: ATTITUDE, SERVO_OUTPUT_RAW and LOCAL_POSITION_NED at 100 Hz
  with MAV_CMD_SET_MESSAGE_INTERVAL, through :meth:`companion.link.Link.request_stream_rates`
  (position as fast as attitude: ArduCopter stamps the three alike within one loop, so every
  ATTITUDE's sample is complete when its parts arrive instead of waiting up to one attitude
  period for the next ATTITUDE; docs/real_autopilots.md has the live runs);
  the link's one stream check then judges each stream against the rate asked for it and reports
  ok / slow / missing / refused (LOCAL_POSITION_NED only starts once the EKF has an origin, so
  "missing" before that is expected).
- Motor model: MOT_PWM_MIN/MAX, MOT_SPIN_MIN/MAX, MOT_THST_EXPO, FRAME_CLASS/TYPE are asked for with
  PARAM_REQUEST_READ at start; the PARAM_VALUE answers (or a tlog's) are collected by
  :class:`companion.autopilot_params.ParamCollector` and read by :func:`ardupilot_motor_model`:
  the output maps command c ∈ [0, 1] to
  ``PWM = MOT_PWM_MIN + (MOT_SPIN_MIN + c·(MOT_SPIN_MAX − MOT_SPIN_MIN))·(MOT_PWM_MAX − MOT_PWM_MIN)``
  and thrust ∝ ``(1 − MOT_THST_EXPO)·c + MOT_THST_EXPO·c²`` (AP_MotorsMulticopter), exactly the
  profile's :class:`~companion.model.vehicle.PwmMap`. MOT_PWM_MIN/MAX = 0 means "use the throttle
  channel's RC3_MIN/MAX"; those are not read, so the profile's values stand.
- Its land detector flags lift-off early and touchdown late: the link judges ground contact
  itself (:mod:`companion.contact`) and watches for a vehicle lying flipped.
- Modes: MAV_CMD_DO_SET_MODE, param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = custom mode.
- Fault parking: Hold → GUIDED with the hold point as its position target (SET_POSITION_TARGET_
  LOCAL_NED, repeated while holding: BRAKE would only stop wherever the vehicle is), BRAKE if
  GUIDED is refused, LOITER if that is too; Land → LAND mode (ArduCopter descends at LAND_SPEED
  and disarms by itself once its land detector is sure, refusing a MAVLink disarm before that);
  Disarm → in LAND, ArduCopter's own disarm is waited for (a normal disarm only if it has not come
  after OWN_DISARM_WAIT_S); nothing to send if it has already disarmed, a normal disarm otherwise,
  and the force-disarm magic (21196) only if the normal disarm is refused while the vehicle is on
  the ground after landing.
- Mixer compensation only through the project's Lua script (ardupilot_lua/mavftc_mix.lua, on a
  vehicle with FRAME_CLASS 17; docs/real_autopilots.md): once the script's 1 Hz announcement
  (NAMED_VALUE_FLOAT ``MFTC_VER`` > 0 from the autopilot) is heard, COMPENSATION is listed, AFTC is
  accepted once the script has ACKed the first table (pre-loaded at isolation, before AFTA, from
  :class:`~companion.model.ardupilot_mix.StepFaultPrediction`), and each change of the table's
  effectiveness (the estimate through the hand-over rule of
  :class:`~companion.model.ardupilot_mix.TableHandover`, by more than :data:`EFFECTIVENESS_STEP`)
  goes out as MAV_CMD_USER_1 through the command
  channel (retries, ACK): the compensated table at AFTC, the yaw-sacrificing one with parking
  when the weak motor cannot carry its hover share (:mod:`companion.model.ardupilot_mix`).
  Without the announcement, with a profile that is not a quad, or after the script denies or
  does not answer a table: AFTC and PFTC are refused as without the script (the supervisor is
  told REJECTED, the status says why) and an AFTA-level fault is handled by parking; a denied
  table is followed by a reset to the nominal one. Nothing else that ArduPilot would not accept
  from a companion is sent: no RC override, no actuator override, no parameter writes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from companion.adapters.base import AutopilotIdentity, CommandOutcome, ack_result
from companion.adapters.mode_parking import (
    MODE_ADAPTER_CAPABILITIES,
    LinkView,
    ModeParkingAdapter,
    mode_parking_plugin,
)
from companion.autopilot_params import MotorModel, ParamMismatch
from companion.link.records import MS_PER_S
from companion.mavlink.dialect import mavftc
from companion.model import ardupilot_mix
from companion.model.frames import nwu_to_ned
from companion.model.vehicle import PwmMap, VehicleProfile
from companion.samples import CommandAck
from companion.supervisor import Compensate, Hold, SetStrategy, Strategy

if TYPE_CHECKING:
    from companion.observers import Estimate, ObserverConfig

ARDUPILOT_MOTOR_PARAMS = ("MOT_PWM_MIN", "MOT_PWM_MAX", "MOT_SPIN_MIN", "MOT_SPIN_MAX", "MOT_THST_EXPO",
                          "FRAME_CLASS", "FRAME_TYPE")

#: ArduPilot FRAME_CLASS → rotor count (AP_Motors_Class.h), for the frames a profile can describe.
ARDUPILOT_FRAME_CLASS_ROTORS = {1: 4, 2: 6, 3: 8, 4: 8, 5: 6, 7: 3, 10: 8, 12: 12, 14: 10}
ARDUPILOT_FRAME_TYPE_NAMES = {0: "plus", 1: "x", 2: "v", 3: "h", 4: "v-tail", 5: "a-tail", 10: "y6b",
                              12: "dji-x", 13: "clockwise-x", 14: "i", 18: "bf-x"}
#: FRAME_TYPE values whose rotor positions are checked against a quad profile's
FRAME_TYPE_PLUS = 0
FRAME_TYPE_X = 1
#: A rotor closer than this to a body axis is on it (plus frame) [m].
ON_AXIS_TOLERANCE_M = 1e-6

#: What the script announces itself with (NAMED_VALUE_FLOAT.name, the value its version) and the
#: command it takes.
SCRIPT_ANNOUNCEMENT = "MFTC_VER"
MAV_CMD_MIX = mavftc.MAV_CMD_USER_1
#: param6 of MAV_CMD_MIX: which table the script loads (mavftc_mix.lua's TABLE_*)
TABLE_NOMINAL = 0
TABLE_COMPENSATED = 1
TABLE_YAW_SACRIFICE = 2
#: The script announces at 1 Hz: three missed announcements after start mean it is not there [s].
SCRIPT_DETECT_S = 3.0
#: An effectiveness change smaller than this is not sent (one command per step, not per sample) [1].
EFFECTIVENESS_STEP = 0.02
#: GUIDED's hold-point target is sent again this often while parking holds [s].
HOLD_TARGET_PERIOD_S = 0.5
#: SET_POSITION_TARGET_LOCAL_NED.type_mask: position only (velocity, acceleration, yaw and yaw
#: rate ignored: ArduCopter keeps its heading)
POSITION_ONLY_TYPE_MASK = (
    mavftc.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavftc.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavftc.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavftc.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavftc.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavftc.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavftc.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavftc.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
#: A table pre-loaded at isolation is kept only if the supervisor answers the fault with AFTC or
#: parking within this long (on ArduPilot's SITL AFTA followed isolation by 100-110 ms; its
#: escalation confirmation is 0.3 s); otherwise the nominal table is loaded again [s].
PRELOAD_CONFIRM_S = 0.5


class CopterMode:
    """ArduCopter custom modes (HEARTBEAT.custom_mode, DO_SET_MODE param2)."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    POSHOLD = 16
    BRAKE = 17


COPTER_MODE_NAMES = {v: k for k, v in vars(CopterMode).items() if k.isupper()}

#: Streams ArduCopter must be asked for, and the rates (Hz) asked (position at attitude's rate:
#: the module docstring).
ARDUPILOT_STREAMS_HZ: dict[int, float] = {
    mavftc.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    mavftc.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 100.0,
    mavftc.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 100.0,
    mavftc.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
}


def set_copter_mode(mode: int) -> tuple[int, tuple[float, ...]]:
    """MAV_CMD_DO_SET_MODE with the custom-mode flag and an ArduCopter mode number."""
    return mavftc.MAV_CMD_DO_SET_MODE, (float(mavftc.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode))


class ArduPilotAdapter(ModeParkingAdapter):
    """ArduCopter: GUIDED to the hold point (else BRAKE, else LOITER) to hold, LAND mode to land;
    see the module docstring."""

    name = "ardupilot"
    autopilot_name = "ArduPilot"
    streams_hz = ARDUPILOT_STREAMS_HZ
    param_names = ARDUPILOT_MOTOR_PARAMS
    compensation_note = ("mixer compensation only through mavftc_mix.lua (FRAME_CLASS 17), once its "
                         "announcement is heard; until then an AFTA-level fault is handled by parking")

    def __init__(self, autopilot: AutopilotIdentity, link: LinkView, *, assume_accepted: bool = False,
                 request_streams: bool = True) -> None:
        super().__init__(autopilot, link, assume_accepted=assume_accepted, request_streams=request_streams)
        #: fault parking's hold point (NWU, m), flown to in GUIDED
        self._hold_point: tuple[float, float, float] | None = None
        self._next_hold_target_s = -math.inf
        self.mix = ScriptMix(self, getattr(link, "profile", None), link.now_s,
                             replay=bool(getattr(link, "replay", False)))

    @property
    def capabilities(self) -> int:  # type: ignore[override]
        return MODE_ADAPTER_CAPABILITIES | (mavftc.MAVFTC_CAPABILITY_COMPENSATION if self.mix.usable else 0)

    def on_message(self, msg: Any) -> None:
        """A message from the link (the app forwards each one): the script's announcement."""
        self.mix.on_message(msg)

    def on_estimate(self, est: Estimate, observer: ObserverConfig) -> None:
        """Every sample's estimate (the app hands it on): the table pre-loaded at isolation."""
        self.mix.on_estimate(est, observer, self._link.now_s)

    def apply(self, action: Any, t_boot_ms: int, now_s: float) -> None:
        if isinstance(action, Hold):
            self._hold_point = action.position_m
            self._next_hold_target_s = -math.inf
        if not self.mix.usable:
            super().apply(action, t_boot_ms, now_s)
        elif isinstance(action, Compensate):
            self.mix.compensate(action, now_s)
        elif isinstance(action, SetStrategy) and action.strategy is Strategy.AFTC:
            self.status.strategy = int(action.strategy)
            self.mix.await_first_table(action.command_id)
        else:
            if isinstance(action, SetStrategy) and action.strategy is Strategy.NONE:
                self.mix.reset(now_s)
            super().apply(action, t_boot_ms, now_s)

    def stream(self, t_boot_ms: int, now_s: float) -> None:
        super().stream(t_boot_ms, now_s)
        self.mix.check_detection(now_s)
        self._steer_to_hold_point(t_boot_ms, now_s)

    def _steer_to_hold_point(self, t_boot_ms: int, now_s: float) -> None:
        """While parking holds in GUIDED: the hold point as GUIDED's position target, repeated at
        :data:`HOLD_TARGET_PERIOD_S` (ArduCopter ignores a target outside GUIDED and sends no
        acknowledgement for one, so it is sent again rather than confirmed)."""
        link = self._link
        if (self._hold_point is None or self.status.parking_phase != mavftc.MAVFTC_PARKING_HOLD
                or link.custom_mode != CopterMode.GUIDED or now_s < self._next_hold_target_s):
            return
        self._next_hold_target_s = now_s + HOLD_TARGET_PERIOD_S
        north, east, down = nwu_to_ned(self._hold_point)
        link.send(mavftc.MAVLink_set_position_target_local_ned_message(
            t_boot_ms, self.autopilot.system_id, self.autopilot.component_id, mavftc.MAV_FRAME_LOCAL_NED,
            POSITION_ONLY_TYPE_MASK, north, east, down, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))

    def _hold_commands(self) -> list[tuple[int, tuple[float, ...]]]:
        return [set_copter_mode(CopterMode.GUIDED), set_copter_mode(CopterMode.BRAKE),
                set_copter_mode(CopterMode.LOITER)]

    def _land_commands(self) -> list[tuple[int, tuple[float, ...]]]:
        return [set_copter_mode(CopterMode.LAND)]

    def _disarms_itself(self) -> bool:
        # ArduCopter's LAND disarms when its land detector sets land_complete; a MAVLink disarm
        # before that is FAILED (AP_Arming_Copter::disarm: "do not allow disarm via mavlink if we
        # think we are flying"), and after it there is nothing left to disarm.
        return self._link.custom_mode == CopterMode.LAND


class ScriptMix:
    """The plugin's side of mavftc_mix.lua: detection by announcement, the tables sent, fallback.

    The first table is pre-loaded the moment the observers isolate a rotor, before the
    supervisor's AFTA (:meth:`on_estimate`): the effectiveness the converging estimate is heading
    for (:class:`~companion.model.ardupilot_mix.StepFaultPrediction`); kept if AFTC or parking
    follows within :data:`PRELOAD_CONFIRM_S`, else the nominal table is loaded again. Then
    :class:`~companion.model.ardupilot_mix.TableHandover` decides: the compensated table holds,
    the yaw-sacrificing one (parking, a motor below its hover share) follows the confirmed
    estimate down for 0.6 s. One
    command in flight at a time; a newer wish waits and replaces an older waiting one, so the
    script always ends on the latest table. ``usable`` turns False for good on a denial or an
    unanswered table (the vehicle then parks as without the script)."""

    def __init__(self, adapter: ArduPilotAdapter, profile: VehicleProfile | None, now_s: float, *,
                 replay: bool) -> None:
        self._adapter = adapter
        self._quad = profile is not None and profile.n_rotors == ardupilot_mix.QUAD_ROTORS
        self._detect_by_s = now_s + SCRIPT_DETECT_S
        self._replay = replay
        self.version: int | None = None
        self.usable = False
        self._failed = False
        self._seq = 0
        self._applied: tuple[int, tuple[float, ...]] | None = None
        self._sending: tuple[int, tuple[float, ...]] | None = None  # the table in flight
        self._wanted: tuple[int, tuple[float, ...]] | None = None
        self._aftc_ack_id: int | None = None
        self._handover = ardupilot_mix.TableHandover(profile) if profile is not None and self._quad else None
        self._prediction: ardupilot_mix.StepFaultPrediction | None = None
        #: when the table pre-loaded at isolation went out, until the supervisor takes it over
        self._preloaded_s: float | None = None
        #: the supervisor streams compensation for this fault (AFTC or parking)
        self._supervised = False

    def _note(self, key: str, text: str) -> None:
        self._adapter._say_once(key, f"ArduPilot: {text}")

    # -- detection -----------------------------------------------------------------------
    def on_message(self, msg: Any) -> None:
        if msg.get_type() != "NAMED_VALUE_FLOAT" or msg.get_srcSystem() != self._adapter.autopilot.system_id:
            return
        name = msg.name if isinstance(msg.name, str) else bytes(msg.name).decode(errors="replace")
        if name.rstrip("\0") != SCRIPT_ANNOUNCEMENT or self.version is not None:
            return
        self.version = round(msg.value)
        if self.version <= 0:
            self._note("script", f"mavftc_mix.lua v{-self.version} is loaded but inactive "
                                 "(unknown frame or a failed set-up, see its STATUSTEXT): "
                                 "parking handles an AFTA-level fault")
        elif not self._quad:
            self._note("script", f"mavftc_mix.lua v{self.version} found, but profile is not a quad: "
                                 "no compensation, parking handles an AFTA-level fault")
        else:
            self.usable = True
            self._note("script", f"mavftc_mix.lua v{self.version} found: COMPENSATION (motor-mix tables "
                                 "over MAV_CMD_USER_1) at AFTA and with parking")

    def check_detection(self, now_s: float) -> None:
        """Once per sample: say once why there is no compensation if no announcement came."""
        if self.version is None and not self._replay and now_s >= self._detect_by_s:
            self._note("script", f"no mavftc_mix.lua announcement in {SCRIPT_DETECT_S:g} s: no motor-mix "
                                 "compensation, parking handles an AFTA-level fault "
                                 "(docs/real_autopilots.md: installing the script)")

    # -- tables --------------------------------------------------------------------------
    def await_first_table(self, action_id: int) -> None:
        """AFTC is acknowledged to the supervisor with the script's answer to the first table
        (at once when the table pre-loaded at isolation is already in force)."""
        self._aftc_ack_id = action_id
        self._supervised = True
        self._preloaded_s = None
        if self._applied is not None and self._applied[0] != TABLE_NOMINAL and self._sending is None:
            self._ack_aftc(CommandOutcome.ACCEPTED)

    def on_estimate(self, est: Estimate, observer: ObserverConfig, now_s: float) -> None:
        """Pre-load at isolation (see the class docstring); a pre-load not taken over by the
        supervisor in time, or whose isolation is gone, is undone."""
        if not self.usable or self._handover is None or observer.form != "butterworth":
            return
        if self._prediction is None:
            self._prediction = ardupilot_mix.StepFaultPrediction(
                max(observer.omega_b_thrust_rad_s, observer.omega_b_torque_rad_s))
        self._prediction.push(est.effectiveness, est.t_boot_ms / MS_PER_S)
        if self._supervised or not self._adapter._link.armed:
            return
        if self._preloaded_s is not None:
            if est.isolation is None or now_s - self._preloaded_s >= PRELOAD_CONFIRM_S:
                self._preloaded_s = None
                self.reset(now_s)
            return
        if est.isolation is None or self._applied is not None or self._sending is not None:
            return
        i = est.isolation.rotor - 1
        eff = [1.0] * ardupilot_mix.QUAD_ROTORS
        eff[i] = self._prediction.effectiveness(i)
        if eff[i] > 1.0 - EFFECTIVENESS_STEP:
            return
        self._preloaded_s = now_s
        self._wanted = (TABLE_COMPENSATED, self._handover.start(eff, now_s))
        self._send_wanted(now_s)

    def compensate(self, action: Compensate, now_s: float) -> None:
        assert self._handover is not None
        if not self._adapter._link.armed:
            self._handover.reset()
            self._supervised = False
            return  # the script denies tables while disarmed and is on its nominal table then
        self._supervised = True
        self._preloaded_s = None
        eff = self._handover.update(action.effectiveness, now_s, parking=action.strategy is Strategy.PARKING)
        if all(e >= 1.0 for e in eff):
            kind = TABLE_NOMINAL
        elif self._handover.yaw_sacrifice:
            kind = TABLE_YAW_SACRIFICE
        else:
            kind = TABLE_COMPENSATED
        wish = (kind, eff)
        last = self._wanted or self._sending or self._applied
        if last is not None and last[0] == kind and all(
                abs(a - b) < EFFECTIVENESS_STEP for a, b in zip(last[1], eff, strict=True)):
            return
        if last is None and kind == TABLE_NOMINAL and self._aftc_ack_id is None:
            return  # nothing was changed: nothing to restore
        self._wanted = wish
        self._send_wanted(now_s)

    def reset(self, now_s: float) -> None:
        self._supervised = False
        if self._handover is not None:
            self._handover.reset()
        # a table still in flight is followed by the nominal one
        if any(t is not None and t[0] != TABLE_NOMINAL for t in (self._applied, self._sending)):
            self._wanted = (TABLE_NOMINAL, (1.0,) * ardupilot_mix.QUAD_ROTORS)
            self._send_wanted(now_s)

    def _send_wanted(self, now_s: float) -> None:
        if self._sending is not None or self._wanted is None:
            return
        kind, eff = self._sending = self._wanted
        self._wanted = None
        self._seq += 1
        params = (*eff, float(self._seq), float(kind), float(ardupilot_mix.QUAD_ROTORS))

        def done(outcome: CommandOutcome) -> None:
            self._sending = None
            self._table_done(kind, eff, outcome, now_s)

        self._adapter._send(MAV_CMD_MIX, params, now_s, done)

    def _table_done(self, kind: int, eff: tuple[float, ...], outcome: CommandOutcome, now_s: float) -> None:
        adapter = self._adapter
        dry = outcome is CommandOutcome.NOT_SENT and adapter._assume_accepted
        if outcome is CommandOutcome.ACCEPTED or dry:
            self._applied = (kind, eff)
            self._ack_aftc(outcome)
            self._send_wanted(now_s)
            return
        if outcome is CommandOutcome.NOT_SENT:
            return  # link lost: the next Compensate after the reconnect sends the table again
        if kind == TABLE_NOMINAL and self._aftc_ack_id is None:
            # a refused reset changed nothing; compensation itself did not fail (e.g. it was
            # disarmed in between: the script is on its nominal table then)
            self._applied = None
            self._note("reset", f"mavftc_mix.lua answered the nominal table {outcome.value} "
                                "(see its STATUSTEXT)")
            return
        was_usable = self.usable
        self.usable = False
        self._wanted = None
        if was_usable:
            adapter.status.notes.append(
                f"ArduPilot: mavftc_mix.lua answered a motor-mix table {outcome.value}: compensation off, "
                "falls back to parking (as without the script); nominal table requested")
            # best effort: a denied table changed nothing in the script, but an older one may be loaded
            self._seq += 1
            adapter._send(MAV_CMD_MIX, (1.0,) * ardupilot_mix.QUAD_ROTORS
                          + (float(self._seq), float(TABLE_NOMINAL), float(ardupilot_mix.QUAD_ROTORS)),
                          now_s, lambda _outcome: None)
        if self._aftc_ack_id is not None:
            adapter.status.strategy = mavftc.MAVFTC_STRATEGY_NONE
        self._ack_aftc(outcome)

    def _ack_aftc(self, outcome: CommandOutcome) -> None:
        if self._aftc_ack_id is None:
            return
        action_id, self._aftc_ack_id = self._aftc_ack_id, None
        if outcome is CommandOutcome.ACCEPTED or outcome is CommandOutcome.NOT_SENT:
            self._adapter._report(action_id, outcome)
        else:
            self._adapter._acks.append(CommandAck(action_id, ack_result(CommandOutcome.UNSUPPORTED)))


def ardupilot_motor_model(params: Mapping[str, float], profile: VehicleProfile) -> MotorModel:
    """ArduPilot MOT_* parameters over the profile's PWM map, field by field; frame checked."""
    base = profile.pwm
    fields = {"min_us": base.min_us, "max_us": base.max_us, "spin_min": base.spin_min,
              "spin_max": base.spin_max, "thrust_expo": base.thrust_expo}
    sources = dict.fromkeys(fields, "profile")
    warnings: list[str] = []
    pwm_min, pwm_max = params.get("MOT_PWM_MIN"), params.get("MOT_PWM_MAX")
    if pwm_min is not None and pwm_max is not None and pwm_min > 0 and pwm_max > pwm_min:
        fields["min_us"], fields["max_us"] = pwm_min, pwm_max
        sources["min_us"] = sources["max_us"] = "param"
    elif pwm_min is not None or pwm_max is not None:
        warnings.append(f"MOT_PWM_MIN/MAX = {pwm_min}/{pwm_max}: range taken from RC3 by ArduPilot, "
                        "not read here; profile values used")
    spin_min, spin_max = params.get("MOT_SPIN_MIN"), params.get("MOT_SPIN_MAX")
    if spin_min is not None and spin_max is not None and 0.0 <= spin_min < spin_max <= 1.0:
        fields["spin_min"], fields["spin_max"] = spin_min, spin_max
        sources["spin_min"] = sources["spin_max"] = "param"
    elif spin_min is not None or spin_max is not None:
        warnings.append(f"MOT_SPIN_MIN/MAX = {spin_min}/{spin_max} incomplete or invalid; "
                        "profile values used")
    expo = params.get("MOT_THST_EXPO")
    if expo is not None:
        if -1.0 < expo <= 1.0:
            fields["thrust_expo"] = expo
            sources["thrust_expo"] = "param"
        else:
            warnings.append(f"MOT_THST_EXPO = {expo} out of (-1, 1]; profile value used")
    frame = _check_ardupilot_frame(params, profile)
    return MotorModel(PwmMap(**fields), sources, frame, tuple(warnings))


def _check_ardupilot_frame(params: Mapping[str, float], profile: VehicleProfile) -> str | None:
    fc, ft = params.get("FRAME_CLASS"), params.get("FRAME_TYPE")
    if fc is None:
        return None
    n = ARDUPILOT_FRAME_CLASS_ROTORS.get(int(fc))
    if n is not None and n != profile.n_rotors:
        raise ParamMismatch(f"FRAME_CLASS {int(fc)} has {n} motors, profile {profile.name} has "
                            f"{profile.n_rotors}")
    kind = ARDUPILOT_FRAME_TYPE_NAMES.get(int(ft), f"type {int(ft)}") if ft is not None else "?"
    if ft is not None and profile.n_rotors == 4 and int(ft) in (FRAME_TYPE_PLUS, FRAME_TYPE_X):
        # plus: every rotor on a body axis; x: none on an axis
        on_axis = [abs(r.x_m) < ON_AXIS_TOLERANCE_M or abs(r.y_m) < ON_AXIS_TOLERANCE_M
                   for r in profile.rotors]
        if (int(ft) == FRAME_TYPE_PLUS) != all(on_axis) or (int(ft) == FRAME_TYPE_X and any(on_axis)):
            raise ParamMismatch(f"FRAME_TYPE {int(ft)} ({kind}) does not match profile {profile.name}'s "
                                "rotor positions")
    return f"class {int(fc)}, {kind}"


PLUGIN = mode_parking_plugin(
    "ardupilot", mavftc.MAV_AUTOPILOT_ARDUPILOTMEGA, ArduPilotAdapter, judge_contact=True,
    motor_params=ARDUPILOT_MOTOR_PARAMS, motor_model=ardupilot_motor_model,
    # ArduPilot casts integer parameters to float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
    params_bytewise=False,
)

__all__ = ["ARDUPILOT_MOTOR_PARAMS", "ARDUPILOT_STREAMS_HZ", "COPTER_MODE_NAMES", "MAV_CMD_MIX", "PLUGIN",
           "SCRIPT_ANNOUNCEMENT", "ArduPilotAdapter", "ScriptMix",
           "CopterMode", "ardupilot_motor_model", "set_copter_mode"]
