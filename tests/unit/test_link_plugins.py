"""The autopilot's plugin, chosen once by the link: ArduPilot / PX4 by HEARTBEAT, the project's
SITL by its AUTOPILOT_VERSION (never by MAV_AUTOPILOT_GENERIC), anything else monitored only."""

from __future__ import annotations

from link_fakes import DatagramConnection, FakeAutopilot, FakeClock, parse_all

from companion.adapters.monitor import MonitorOnlyAdapter
from companion.adapters.px4 import StoppedOutputHold
from companion.adapters.registry import PluginChooser
from companion.adapters.sitl import SitlAdapter
from companion.app import AppConfig, Companion
from companion.link import Link, LinkConfig
from companion.mavlink.dialect import mavftc
from companion.model.vehicle import load_profile
from sitl.telemetry import TelemetryBuilder

PROFILE = load_profile("pelican")


def make_link(kind: str = "auto", dry_run: bool = False) -> tuple[Link, DatagramConnection, FakeClock]:
    conn, clock = DatagramConnection(), FakeClock()
    link = Link("udpin:fake", PROFILE, LinkConfig(dry_run=dry_run), connection=conn, clock=clock)
    link.use_plugins(PluginChooser(kind))
    return link, conn, clock


def feed(link: Link, conn: DatagramConnection, *packets: bytes) -> list[str]:
    conn.chunks.append(b"".join(packets))
    return [f"{e.detail['name']}/{e.detail['by']}" for e in link.poll(timeout_s=0.0).events
            if e.kind == "plugin"]


def requests(conn: DatagramConnection) -> list[int]:
    """The message ids the link asked for with MAV_CMD_REQUEST_MESSAGE."""
    return [int(m.param1) for m in parse_all(b"".join(conn.written))
            if m.get_type() == "COMMAND_LONG" and m.command == mavftc.MAV_CMD_REQUEST_MESSAGE]


def the_sitls_autopilot_version() -> bytes:
    """What the SITL itself answers (its telemetry builder's message), packed as it sends it."""
    msg = TelemetryBuilder.autopilot_version(None)  # type: ignore[arg-type]  # uses nothing of the SITL's state
    return bytes(msg.pack(mavftc.MAVLink(None, 1, 1)))


def test_the_sitl_is_recognised_by_what_it_says_about_itself_not_by_generic() -> None:
    link, conn, _ = make_link()
    ap = FakeAutopilot()
    assert feed(link, conn, ap.heartbeat(autopilot=mavftc.MAV_AUTOPILOT_GENERIC)) == []
    assert link.plugin is None  # GENERIC alone says nothing
    assert requests(conn) == [mavftc.MAVLINK_MSG_ID_AUTOPILOT_VERSION]
    assert feed(link, conn, the_sitls_autopilot_version()) == ["sitl/version"]
    assert link.plugin is not None and link.plugin.name == "sitl"
    # chosen once: a later answer changes nothing
    assert feed(link, conn, ap.autopilot_version([0] * 8)) == [] and link.plugin.name == "sitl"


def test_a_generic_stranger_is_monitored_only_and_its_contact_judged() -> None:
    link, conn, _ = make_link()
    ap = FakeAutopilot()
    feed(link, conn, ap.heartbeat(autopilot=mavftc.MAV_AUTOPILOT_GENERIC))
    assert feed(link, conn, ap.autopilot_version(list(b"otherfw\0"))) == ["monitor/version"]
    assert link.plugin is not None and link.plugin.name == "monitor"
    assert link._asm.judge_contact and link._asm.actuator_filter is None


def test_a_silent_generic_stranger_is_monitored_only_after_the_timeout() -> None:
    # alive (a HEARTBEAT a second) but never answering the request
    link, conn, clock = make_link()
    ap = FakeAutopilot()
    hb = ap.heartbeat(autopilot=mavftc.MAV_AUTOPILOT_GENERIC)
    chosen: list[str] = feed(link, conn, hb)
    start = clock.t
    while clock.t - start < link.config.identify_timeout_s * 0.5:
        clock.t += 1.0
        chosen += feed(link, conn, hb)
    assert chosen == []
    while clock.t - start < link.config.identify_timeout_s * 1.5:
        clock.t += 1.0
        chosen += feed(link, conn, hb)
    assert chosen == ["monitor/unidentified"]


def test_an_autopilot_lost_before_it_answers_is_asked_again_not_taken_for_a_stranger() -> None:
    # a SITL stalled at start-up (loaded machine): its first HEARTBEAT, then silence past the
    # identification timeout; the request was cancelled with the loss
    link, conn, clock = make_link()
    ap = FakeAutopilot()
    feed(link, conn, ap.heartbeat(autopilot=mavftc.MAV_AUTOPILOT_GENERIC))
    assert requests(conn) == [mavftc.MAVLINK_MSG_ID_AUTOPILOT_VERSION]
    clock.t += link.config.identify_timeout_s + link.config.silence_timeout_s + 1.0
    assert feed(link, conn) == []
    assert link.state.name == "LOST" and link.plugin is None
    conn.written.clear()
    assert feed(link, conn, ap.heartbeat(autopilot=mavftc.MAV_AUTOPILOT_GENERIC)) == []
    assert requests(conn) == [mavftc.MAVLINK_MSG_ID_AUTOPILOT_VERSION]  # asked again
    assert feed(link, conn, the_sitls_autopilot_version()) == ["sitl/version"]


def test_ardupilot_and_px4_by_heartbeat_with_their_filters() -> None:
    for autopilot, name in ((mavftc.MAV_AUTOPILOT_ARDUPILOTMEGA, "ardupilot"),
                            (mavftc.MAV_AUTOPILOT_PX4, "px4")):
        link, conn, _ = make_link(dry_run=True)
        assert feed(link, conn, FakeAutopilot().heartbeat(autopilot=autopilot)) == [f"{name}/heartbeat"]
        assert link._asm.judge_contact
        assert isinstance(link._asm.actuator_filter, StoppedOutputHold) == (name == "px4")
        assert requests(conn) == []


def test_forced_sitl_plugin_and_no_plugins_at_all() -> None:
    link, conn, _ = make_link("sitl")
    generic = FakeAutopilot().heartbeat(autopilot=mavftc.MAV_AUTOPILOT_GENERIC)
    assert feed(link, conn, generic) == ["sitl/heartbeat"]
    bare = Link("udpin:fake", PROFILE, LinkConfig(), connection=(c := DatagramConnection()))
    assert feed(bare, c, FakeAutopilot().heartbeat()) == [] and bare.plugin is None and requests(c) == []


def companion_for(autopilot_version: bytes) -> tuple[Companion, DatagramConnection]:
    conn = DatagramConnection()
    link = Link("udpin:fake", PROFILE, LinkConfig(), connection=conn)
    app = Companion(AppConfig(master="udpin:fake", vehicle="pelican"), PROFILE, link=link)
    ap = FakeAutopilot()
    conn.chunks.append(ap.heartbeat(autopilot=mavftc.MAV_AUTOPILOT_GENERIC))
    app.step(timeout_s=0.0)
    conn.chunks.append(autopilot_version)
    app.step(timeout_s=0.0)
    return app, conn


def test_only_the_sitl_is_offered_compensation() -> None:
    sitl_app, _ = companion_for(the_sitls_autopilot_version())
    assert isinstance(sitl_app.adapter, SitlAdapter)
    assert sitl_app.adapter.capabilities & mavftc.MAVFTC_CAPABILITY_COMPENSATION
    stranger, _ = companion_for(FakeAutopilot().autopilot_version([0] * 8))
    assert isinstance(stranger.adapter, MonitorOnlyAdapter)
    assert not stranger.adapter.capabilities & mavftc.MAVFTC_CAPABILITY_COMPENSATION
    for app in (sitl_app, stranger):
        app.close()
