"""Contact use: the link's own judgement of ground contact, for autopilots whose plugin asks it.

Owns: applying the one ground-contact rule (:class:`companion.contact.GroundContactRule`) to
each sample, and :class:`FlippedOnGround`, the evidence that a vehicle lies on the ground upside
down or on its side whatever its landed state says. Must not touch: the contact rule's logic
(:mod:`companion.contact` owns it), messages, which autopilot this is (the plugin's
``judge_contact`` says whether this runs).
"""

from __future__ import annotations

from collections.abc import Sequence

from companion.contact import ContactConfig, GroundContactRule

#: Tilt beyond which a still vehicle is lying on something, not flying [rad] (60°).
FLIPPED_TILT_RAD = 1.05
#: Every velocity component below this counts as still [m/s].
FLIPPED_STILL_SPEED_M_S = 0.3
#: How long the evidence must hold (autopilot time) [s].
FLIPPED_HOLD_S = 2.0


class FlippedOnGround:
    """Evidence that a vehicle lies on the ground upside down or on its side, whatever its landed state.

    PX4 after a total rotor loss flips, hits the ground and keeps reporting IN_AIR, armed (the
    shared px4_m1_off log: roll 132°, "Attitude failure (roll)" only). The evidence: tilt above
    ``tilt_rad`` with speed below ``speed_m_s`` (all axes) for ``hold_s`` of autopilot time. No
    flight holds that: at 60° of tilt the thrust that carries the weight pushes sideways at
    g·tan 60° ≈ 17 m/s², so a vehicle that stays still that tilted is resting on something.
    ``update`` returns True once the evidence holds; any sample outside it clears it.
    """

    def __init__(self, tilt_rad: float = FLIPPED_TILT_RAD, speed_m_s: float = FLIPPED_STILL_SPEED_M_S,
                 hold_s: float = FLIPPED_HOLD_S) -> None:
        self.tilt_rad = tilt_rad
        self.speed_m_s = speed_m_s
        self.hold_s = hold_s
        self._since_s: float | None = None
        self.holds = False

    def update(self, t_s: float, euler_rad: Sequence[float], velocity_m_s: Sequence[float]) -> bool:
        tilted = max(abs(euler_rad[0]), abs(euler_rad[1])) > self.tilt_rad
        still = max(abs(v) for v in velocity_m_s) < self.speed_m_s
        if not (tilted and still):
            self._since_s, self.holds = None, False
            return False
        if self._since_s is None:
            self._since_s = t_s
        self.holds = t_s - self._since_s >= self.hold_s
        return self.holds


class GroundJudge:
    """Per sample: in contact by the rule (whatever the autopilot's flag says), and flipped."""

    def __init__(self, contact: ContactConfig) -> None:
        self.rule = GroundContactRule(contact)
        self.flipped = FlippedOnGround()

    def update(self, t_s: float, position_m: Sequence[float], velocity_m_s: Sequence[float],
               euler_rad: Sequence[float], reported_on_ground: bool | None,
               landing: bool) -> tuple[bool | None, bool]:
        """(on_ground for the sample, flipped on the ground) for one sample, model frames."""
        on_ground = reported_on_ground
        if self.rule.update(t_s, position_m[2], velocity_m_s[2], reported_on_ground, landing):
            on_ground = True
        return on_ground, self.flipped.update(t_s, euler_rad, velocity_m_s)


__all__ = ["FLIPPED_HOLD_S", "FLIPPED_STILL_SPEED_M_S", "FLIPPED_TILT_RAD", "FlippedOnGround", "GroundJudge"]
