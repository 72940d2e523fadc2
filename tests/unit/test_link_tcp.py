"""Link over TCP on loopback: a byte stream, so packets straddle reads (pymavlink's parser path)."""

from __future__ import annotations

import socket
import threading
import time

from link_fakes import FakeAutopilot

from companion.link import Link, LinkConfig, PollResult
from companion.mavlink.signing import Signer, key_from_passphrase
from companion.model.vehicle import load_profile


def test_tcp_stream_split_anywhere_gives_the_same_samples() -> None:
    ap = FakeAutopilot()
    data = ap.heartbeat() + b"".join(b"".join(ap.frame(t)) for t in range(0, 400, 10))
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]

    def serve() -> None:
        conn, _ = srv.accept()
        with conn:
            for i in range(0, len(data), 37):  # odd-sized pieces: packets cut mid-way
                conn.sendall(data[i:i + 37])
                time.sleep(0.001)
            time.sleep(0.5)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    link = Link(f"tcp:127.0.0.1:{port}", load_profile("pelican"), LinkConfig(dry_run=True))
    out = PollResult()
    try:
        end = time.monotonic() + 5.0
        while len(out.samples) < 40 and time.monotonic() < end:
            out.samples += link.poll(timeout_s=0.02).samples
    finally:
        link.close()
        th.join(timeout=5)
        srv.close()
    assert [s.t_boot_ms for s in out.samples] == list(range(0, 400, 10))
    assert link.stats.unknown == 0


KEY = key_from_passphrase("tcp stream")


def _signed_stream(ap: FakeAutopilot, signer: Signer, frames: int) -> list[bytes]:
    """The autopilot's signed packets: a HEARTBEAT, then ``frames`` telemetry frames."""
    packets = [ap.heartbeat()] + [p for t in range(0, 10 * frames, 10) for p in ap.frame(t)]
    return [signer.sign(p) for p in packets]


def _serve(srv: socket.socket, pieces: list[bytes], pause_s: float) -> None:
    conn, _ = srv.accept()
    with conn:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        for piece in pieces:
            conn.sendall(piece)
            time.sleep(pause_s)  # each piece its own read
        time.sleep(0.5)


def _run_signed(pieces: list[bytes], samples: int, pause_s: float = 0.05) -> tuple[Link, list[int]]:
    """A signed link reading ``pieces`` from a real TCP socket; the link and its samples' stamps."""
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    th = threading.Thread(target=_serve, args=(srv, pieces, pause_s), daemon=True)
    th.start()
    link = Link(f"tcp:127.0.0.1:{srv.getsockname()[1]}", load_profile("pelican"),
                LinkConfig(dry_run=True, signing_key=KEY))
    out = PollResult()
    try:
        end = time.monotonic() + 5.0
        while len(out.samples) < samples and time.monotonic() < end:
            out.samples += link.poll(timeout_s=0.02).samples
    finally:
        link.close()
        th.join(timeout=5)
        srv.close()
    return link, [s.t_boot_ms for s in out.samples]


def test_signed_tcp_packet_split_across_two_sends_is_kept() -> None:
    """One signed packet cut in two sends (two reads): verified whole once the second arrives."""
    ap, signer = FakeAutopilot(), Signer(KEY, 0)
    packets = _signed_stream(ap, signer, 3)
    data = b"".join(packets)
    cut = len(packets[0]) + len(packets[1]) + 7  # inside the first frame's LOCAL_POSITION_NED
    link, stamps = _run_signed([data[:cut], data[cut:]], 3)
    assert stamps == [0, 10, 20]
    assert link.stats.signing_dropped == 0
    assert link.verifier is not None and link.verifier.stats.malformed == 0


def test_signed_tcp_stream_cut_anywhere_loses_nothing() -> None:
    ap, signer = FakeAutopilot(), Signer(KEY, 0)
    data = b"".join(_signed_stream(ap, signer, 20))
    link, stamps = _run_signed([data[i:i + 23] for i in range(0, len(data), 23)], 20, pause_s=0.002)
    assert stamps == list(range(0, 200, 10))
    assert link.stats.signing_dropped == 0


def test_signed_tcp_garbage_is_refused_and_the_stream_resyncs() -> None:
    ap, signer = FakeAutopilot(), Signer(KEY, 0)
    packets = _signed_stream(ap, signer, 2)
    garbage = b"\x01\x02\x03"  # no start byte: refused up to the next packet
    data = packets[0] + garbage + b"".join(packets[1:])
    link, stamps = _run_signed([data], 2)
    assert stamps == [0, 10]
    assert link.verifier is not None and link.verifier.stats.malformed == 1
