"""The companion's one ground-contact rule (companion.contact) and its three callers."""

from __future__ import annotations

from link_fakes import DatagramConnection

from companion.bounds import load_bounds
from companion.contact import ContactConfig, GroundContactRule
from companion.link import Link, LinkConfig
from companion.model.vehicle import load_profile
from companion.observers import Estimate
from companion.samples import AckResult, CommandAck, Sample
from companion.severity import Channel, Severity, SeverityState
from companion.supervisor import (
    Disarm,
    FtcCore,
    Hold,
    Land,
    ParkingPhase,
    SetStrategy,
    Supervisor,
    SupervisorConfig,
)

PROFILE = load_profile("pelican")


def test_liftoff_touchdown_and_never_a_mid_air_stop() -> None:
    g = GroundContactRule()
    assert g.update(0.0, 0.1, 0.0, True, False)  # reported on the ground: its height is the ground's
    assert g.update(0.1, 0.2, 0.3, False, False)  # 0.1 m up, "taking off": the ground still carries it
    assert not g.update(0.2, 0.45, 1.0, False, False)  # 0.35 m up: lifted
    assert not g.update(0.3, 10.0, 0.0, False, False)  # a hover is not a contact (not landing)
    assert not g.update(0.4, 5.0, 0.0, False, True)  # landing, stopped in mid-air, never descended
    assert not g.update(0.5, 5.0, -0.5, False, True)  # descending
    assert not g.update(0.6, 0.5, -0.3, False, True)
    assert g.update(1.0, 0.3, -0.05, False, True)  # the ground stopped it
    assert g.update(1.5, 0.35, 0.3, False, True)  # a bounce: latched
    assert not g.settled(1.9) and g.settled(2.0)  # settle_s = 1 after the first contact
    assert not g.update(2.1, 0.35, 0.0, False, False)  # landing over: released
    near = GroundContactRule()
    assert near.update(0.0, 0.04, -0.05, None, True)  # within 5 cm of the origin while landing
    assert not GroundContactRule().update(0.0, 10.0, 0.0, False, False)  # started in the air


def test_thresholds_come_from_one_config_for_all_three_callers() -> None:
    settings = load_bounds("pelican", PROFILE)
    cfg = settings.observer.contact
    assert isinstance(cfg, ContactConfig)
    core = FtcCore(PROFILE, settings)
    link = Link("bench", PROFILE, LinkConfig(dry_run=True, contact=cfg), connection=DatagramConnection())
    for rule in (core.observers.contact, link._ground):
        assert type(rule) is GroundContactRule and rule.cfg is cfg
    assert core.supervisor.contact_cfg is cfg


H = PROFILE.hover_omega_sq_rad2_s2
MIXER = PROFILE.mixer()


def _sample(t_ms: int, z: float, vz: float) -> Sample:
    """No on-ground flag (on_ground None): the supervisor must judge the touchdown itself."""
    return Sample.from_outputs(t_ms, (0.0, 0.0, z), (0.0, 0.0, vz), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                               (H,) * 4, MIXER, on_ground=None, armed=True)


def _landing_supervisor() -> tuple[Supervisor, Estimate, SeverityState]:
    """A supervisor in fault parking's LAND phase (fatal thrust fault, hold and land accepted)."""
    sup = Supervisor(SupervisorConfig(), MIXER)
    est = Estimate(0, (-11.0, 0.0, 0.0, 0.0), MIXER.inverse_unclipped((-11.0, 0.0, 0.0, 0.0)), (1.0,) * 4,
                   (0.0,) * 4, (0.0,) * 4, (False,) * 4, (), None, False, False, MIXER.forward((H,) * 4),
                   (H,) * 4)
    sev = SeverityState(Severity.PARKING, Channel.THRUST, 0, False, (Severity.PARKING,) * 8)
    for k in range(300):  # hold, stable for 1 s, then land
        d = sup.step(_sample(10 * k, 5.0, 0.0), est._replace(t_boot_ms=10 * k), sev)
        for a in d.actions:
            if isinstance(a, SetStrategy | Hold | Land):
                sup.on_ack(CommandAck(a.command_id, AckResult.ACCEPTED))
        if sup.phase is ParkingPhase.LAND:
            break
    assert sup.phase is ParkingPhase.LAND
    return sup, est, sev


def _disarms(z_vz: list[tuple[float, float]], t0_ms: int = 20_000) -> list[int]:
    """Times of the Disarm commands while the samples ``(z, v_z)`` arrive in the LAND phase."""
    sup, est, sev = _landing_supervisor()
    out = []
    for k, (z, vz) in enumerate(z_vz):
        t = t0_ms + 10 * k
        d = sup.step(_sample(t, z, vz), est._replace(t_boot_ms=t), sev)
        out += [t for a in d.actions if isinstance(a, Disarm)]
    return out


def test_supervisor_touchdown_is_the_contact_rule() -> None:
    # A land command the vehicle does not follow (it hovers at 5 m, |v_z| < 0.1): the supervisor's
    # own rule used to call that a touchdown after 2 s and disarm in the air.
    assert _disarms([(5.0, 0.0)] * 500) == []
    # A real landing: descends at 0.5 m/s, stops at 0 m; disarm once the contact has settled (1 s).
    descent = [(2.0 - 0.005 * k, -0.5) for k in range(400)]
    times = _disarms(descent + [(0.0, 0.0)] * 200)
    t_contact = 20_000 + 10 * 390  # within 5 cm of the origin at k = 390
    assert times and abs(times[0] - (t_contact + 1000)) <= 20
