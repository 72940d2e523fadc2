"""Ground contact: the one touchdown / lift-off rule of the companion.

Owns: :class:`ContactConfig` (the thresholds, units in the names) and :class:`GroundContactRule`,
pure logic fed one sample at a time. Used by the link (``Sample.on_ground`` for ArduPilot / PX4,
whose land detectors flag lift-off early and touchdown seconds late), the observers (freeze at
the physical touchdown, before any landed flag: the ground's reaction is not a fault) and the
supervisor (fault parking's touchdown → disarm). Must not touch: I/O, MAVLink, clocks (time
comes in with the sample), what a caller does with the answer.

The rule (docs/companion.md, "Ground contact"), per sample, heights and speeds up-positive:

1. The autopilot reports the vehicle on the ground → contact. The ground's height is the lowest
   height seen while it says so (a caller fed a lagged flag, as the observers are for ArduPilot
   / PX4 through the link's ``Sample.on_ground``, still gets the real ground's height).
2. Lift-off: after such a report, still in contact until the vehicle is ``liftoff_height_m``
   above the ground's height (the ground carries part of the weight while the autopilot already
   says "taking off"). Any time after, within ``near_ground_m`` of the ground's height is
   contact (a vehicle that comes down outside a landing, e.g. a crash, is on the ground).
3. Touchdown, only while the vehicle is being landed (``landing``: fault parking's LAND phase,
   or the autopilot reporting LANDING): contact once it has been seen descending faster than
   ``descent_speed_m_s`` and then its vertical speed rises above ``−stop_speed_m_s`` (the ground
   stopped it; a bounce upward counts too), or once it is within ``near_ground_m`` of the
   ground's height (0, the local origin where it armed, until a report gave one); latched
   until the landing ends. A stop in mid-air outside a landing is never a contact.
4. ``settled``: contact without a break for ``settle_s`` (what a disarm waits for when the
   autopilot has not said "on the ground" itself).
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.model.config import require


@dataclass(frozen=True)
class ContactConfig:
    """Thresholds of :class:`GroundContactRule` (``[observer.contact]`` in a bounds file)."""

    liftoff_height_m: float = 0.3
    descent_speed_m_s: float = 0.2
    stop_speed_m_s: float = 0.15
    near_ground_m: float = 0.05
    settle_s: float = 1.0

    def __post_init__(self) -> None:
        require(self.liftoff_height_m >= 0.0, "observer.contact.liftoff_height_m", "must be >= 0")
        require(self.stop_speed_m_s > 0.0, "observer.contact.stop_speed_m_s", "must be > 0")
        require(self.descent_speed_m_s >= self.stop_speed_m_s, "observer.contact.descent_speed_m_s",
                "must be >= stop_speed_m_s")
        require(self.near_ground_m >= 0.0, "observer.contact.near_ground_m", "must be >= 0")
        require(self.settle_s >= 0.0, "observer.contact.settle_s", "must be >= 0")


class GroundContactRule:
    """The rule of the module docstring; one instance per caller (each feeds its own samples)."""

    __slots__ = ("cfg", "ground_z_m", "_reported", "_lifted", "_descended", "_touchdown", "contact",
                 "_since_s")

    def __init__(self, cfg: ContactConfig | None = None) -> None:
        self.cfg = cfg or ContactConfig()
        #: The ground's height (the lowest of the last reported on-ground period), None until one.
        self.ground_z_m: float | None = None
        self._reported = False
        self._lifted = True  # never seen on the ground (started in the air): airborne
        self._descended = False
        self._touchdown = False
        self.contact = False
        self._since_s = 0.0

    def update(self, t_s: float, z_up_m: float, vz_up_m_s: float, reported_on_ground: bool | None,
               landing: bool) -> bool:
        """One sample; True while in contact. ``reported_on_ground``: the autopilot's own flag
        (None: it says nothing)."""
        cfg = self.cfg
        if reported_on_ground:
            g = self.ground_z_m
            if not self._reported or g is None or z_up_m < g:
                self.ground_z_m = z_up_m
            self._reported = True
            self._lifted, self._touchdown, self._descended = False, False, False
            contact = True
        else:
            self._reported = False
            ground = self.ground_z_m
            contact = False
            if ground is not None:
                if not self._lifted:
                    if z_up_m - ground >= cfg.liftoff_height_m:
                        self._lifted = True
                    else:
                        contact = True
                if z_up_m - ground <= cfg.near_ground_m:
                    contact = True
            if not landing:
                self._touchdown = self._descended = False
            elif not self._touchdown:
                if vz_up_m_s < -cfg.descent_speed_m_s:
                    self._descended = True
                elif self._descended and vz_up_m_s > -cfg.stop_speed_m_s:
                    self._touchdown = True
                if z_up_m - (ground if ground is not None else 0.0) <= cfg.near_ground_m:
                    self._touchdown = True
            contact = contact or self._touchdown
        if contact and not self.contact:
            self._since_s = t_s
        self.contact = contact
        return contact

    def settled(self, t_s: float) -> bool:
        """In contact without a break for ``settle_s`` up to ``t_s``."""
        return self.contact and t_s - self._since_s >= self.cfg.settle_s
