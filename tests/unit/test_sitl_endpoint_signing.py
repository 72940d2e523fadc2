"""SETUP_SIGNING at the endpoint: obeyed on a link marked secure only, refused elsewhere with a STATUSTEXT."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from companion.mavlink.connection import new_parser
from companion.mavlink.dialect import mavftc as C
from companion.mavlink.signing import Verifier
from sitl.endpoint import Endpoint, EndpointConfig
from sitl.links import LinkStats, split_secure
from sitl.scenario import load_scenario
from sitl.sim import Simulator

KEY = bytes(range(1, 33))


def fake_link(secure: bool) -> Any:
    sent: list[Any] = []
    return SimpleNamespace(stats=LinkStats(), seen=set(), send=sent.append, sent=sent, fileno=lambda: -1,
                           receive=lambda deadline_s, clock: [], param_queue=[], secure=secure,
                           signing=None, wanted=None, is_udp=True)


def setup(secure_first: bool) -> tuple[Endpoint, list[Any]]:
    links = [fake_link(secure_first), fake_link(False)]
    ep = Endpoint(Simulator(load_scenario("scenario2_rotor2")), links, EndpointConfig(speedup=0.0))
    for lk in links:
        lk.streams = ep._new_streams()
    return ep, links


def deliver(ep: Endpoint, link: Any, key: bytes) -> None:
    enc = C.MAVLink(None, srcSystem=255, srcComponent=190)
    buf = C.MAVLink_setup_signing_message(1, 1, list(key), 0).pack(enc)
    for m in new_parser().parse_buffer(buf) or []:
        ep._on_message(link, m, 0.0)


def texts(link: Any) -> list[str]:
    return [m.text for m in link.sent if m.get_type() == "STATUSTEXT"]


def test_split_secure() -> None:
    assert split_secure("udpin:127.0.0.1:14550,secure") == ("udpin:127.0.0.1:14550", True)
    assert split_secure("udpout:127.0.0.1:14550") == ("udpout:127.0.0.1:14550", False)


def test_setup_signing_on_a_link_not_secure_is_refused_and_changes_nothing() -> None:
    ep, links = setup(secure_first=False)
    deliver(ep, links[0], KEY)
    assert all(lk.signing is None for lk in links)
    assert any("not marked secure" in t for t in texts(links[0]))
    assert not texts(links[1])  # said on that link only
    assert ep.stats.setup_signing_refused == 1


def test_setup_signing_on_the_secure_link_keys_every_link_and_zero_turns_it_off() -> None:
    ep, links = setup(secure_first=True)
    deliver(ep, links[1], KEY)  # the other link is not secure: refused
    assert all(lk.signing is None for lk in links)
    deliver(ep, links[0], KEY)
    assert all(lk.signing is not None for lk in links)
    assert [lk.signing.signer.link_id for lk in links] == [0, 1]
    # what the new signer signs, a verifier with the key accepts
    enc = C.MAVLink(None, srcSystem=1, srcComponent=1)
    buf = links[1].signing.signer.sign(C.MAVLink_heartbeat_message(2, 0, 0, 0, 0, 3).pack(enc))
    assert Verifier(KEY).check_packet(buf).accepted
    assert all(KEY.hex() not in t for lk in links for t in texts(lk))
    deliver(ep, links[0], bytes(32))
    assert all(lk.signing is None for lk in links)
