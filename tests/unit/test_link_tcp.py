"""Link over TCP on loopback: a byte stream, so packets straddle reads (pymavlink's parser path)."""

from __future__ import annotations

import socket
import threading
import time

from link_fakes import FakeAutopilot

from companion.link import Link, LinkConfig, PollResult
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
