"""A real ``sitl serve`` at real time sends most frames by the frame-only wake, and says so.

The in-process tests (tests/unit/test_sitl_endpoint_spans.py) prove that wake sends what the
general loop would, byte for byte; this one proves the command a user runs takes it: over a
real UDP socket, the 100 Hz frames arrive, and its ``--stats-json`` counts the frame-only periods.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

from tests.integration.sitl_harness import REPO, stop_process

#: sim seconds flown (at --speedup 1: as many wall seconds, after start-up)
DURATION_S = 3.0
#: the frames of a 100 Hz stream in that time
FRAMES = int(100 * DURATION_S)
#: the wall time allowed for start-up and the flight [s]
TIMEOUT_S = 60.0


def test_serve_at_real_time_takes_the_frame_only_wake(tmp_path: Path) -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    stats = tmp_path / "stats.json"
    cmd = [sys.executable, "-m", "sitl", "serve", "--speedup", "1", "--duration", f"{DURATION_S:g}",
           "--out", f"udpout:127.0.0.1:{rx.getsockname()[1]}", "--stats-json", str(stats)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    datagrams = 0
    deadline_s = time.monotonic() + TIMEOUT_S
    try:
        while proc.poll() is None:
            assert time.monotonic() < deadline_s, "sitl serve did not end after its --duration"
            try:
                rx.recv(65535)
                datagrams += 1
            except TimeoutError:
                pass
        assert proc.returncode == 0
    finally:
        out = stop_process(proc)
        rx.close()
    summary = json.loads(stats.read_text())
    print(f"frames {summary['frames']}, frame-only periods {summary['frame_only_periods']}")
    assert summary["frames"] >= FRAMES, out
    assert datagrams >= FRAMES
    # every frame but those next to the heartbeat, SYS_STATUS and the other slower streams
    assert summary["frame_only_periods"] >= summary["frames"] // 2, summary
    assert summary["frame_only_periods"] <= summary["frames"]
