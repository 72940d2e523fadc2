"""``python -m tools.bench_wake_floor``: what merely waking at the telemetry rate costs here.

Owns: one measurement of the floor under the per-process CPU targets (≤ 2 % of a core for
``sitl serve`` and for the companion at 100 Hz). Three plain Python processes, none of the
project's code in them, each doing only what those loops cannot avoid:

- ``waker``: sleeps in ``select`` (no socket ready) until the next period, ``--rate-hz`` times a
  second: the wake-up alone;
- ``sender``: the same, and one ``sendto`` of a ``--datagram-bytes`` datagram per period to the
  receiver below: the floor of a paced SITL sending one datagram per frame;
- ``receiver``: sleeps in ``select`` on its socket and reads each datagram with ``recvfrom``: the
  floor of a companion reading that link.

Each one's CPU (user + system, from ``/proc``, as :mod:`tools.bench_companion_idle` and the fleet
read it) over a steady window after start-up, as a share of one core, printed with what is left
of the 2 % target per wake. On a shared VM the wake-up's cost depends on the neighbours (an idle
host pays more per wake: the vCPU is woken from halt), so compare with the benchmark in question
in the same minutes, not across hours.

Must not touch: the project's code. Every process started here is stopped here, also on an error.
"""

from __future__ import annotations

import argparse
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from tools.children import stop_piped

REPO = Path(__file__).resolve().parents[1]
#: the telemetry rate of the targets [Hz]
DEFAULT_RATE_HZ = 100.0
#: about one 100 Hz frame of the SITL's hot messages in one datagram [bytes]
DEFAULT_DATAGRAM_BYTES = 320
#: CPU before this long after start is start-up (the interpreter's imports) [wall s]
DEFAULT_WARMUP_S = 2.0
#: the steady window the CPU is measured over [wall s]
DEFAULT_WINDOW_S = 20.0
#: the target per process of docs/performance.md [share of a core]
TARGET_SHARE = 0.02
#: a receiver waits at most this long in one select, so it notices its parent is gone [s]
RECEIVER_WAIT_S = 0.5
#: the largest UDP datagram read [bytes]
MAX_DATAGRAM_BYTES = 65535
US_PER_S = 1_000_000
ROLES = ("waker", "sender", "receiver")


class FloorError(RuntimeError):
    """A floor process failed to start or ended during the measurement."""


def _paced(rate_hz: float, send: socket.socket | None, dst: tuple[str, int], size: int) -> None:
    """Wake at ``rate_hz`` from ``select`` (on a socket that never becomes ready), send if asked."""
    idle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    idle.bind(("127.0.0.1", 0))
    period_s = 1.0 / rate_hz
    payload = bytes(size)
    sent = _count_until_terminated("sent")
    t0 = time.monotonic()
    k = 0
    while True:
        k += 1
        wait_s = t0 + k * period_s - time.monotonic()
        if wait_s > 0.0:
            select.select([idle], [], [], wait_s)
        if send is not None:
            try:
                send.sendto(payload, dst)
                sent[0] += 1
            except ConnectionRefusedError:
                pass  # the receiver is not up yet, or gone: a datagram lost, as on a real link


def _receive(sock: socket.socket) -> None:
    counted = _count_until_terminated("received", lambda: _drain(sock))
    while True:
        ready, _, _ = select.select([sock], [], [], RECEIVER_WAIT_S)
        if ready:
            sock.recvfrom(MAX_DATAGRAM_BYTES)
            counted[0] += 1


def _drain(sock: socket.socket) -> int:
    """The datagrams already in the socket when the receiver is told to stop (sent before the
    sender stopped, not read yet)."""
    sock.setblocking(False)
    n = 0
    while True:
        try:
            sock.recvfrom(MAX_DATAGRAM_BYTES)
        except BlockingIOError:
            return n
        n += 1


def _count_until_terminated(word: str, last: Callable[[], int] = lambda: 0) -> list[int]:
    """A counter printed as ``WORD N`` (with what ``last`` adds) when SIGTERM ends the process:
    the parent compares what the sender sent with what the receiver read."""
    counted = [0]

    def stop(_signum: int, _frame: object) -> None:
        print(f"{word} {counted[0] + last()}", flush=True)
        sys.exit(0)

    signal.signal(signal.SIGTERM, stop)
    return counted


def run_role(role: str, rate_hz: float, port: int, size: int) -> None:
    """The body of one floor process (runs until it is terminated)."""
    if role == "receiver":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", port))
        print("ready", flush=True)
        _receive(sock)
    elif role == "sender":
        _paced(rate_hz, socket.socket(socket.AF_INET, socket.SOCK_DGRAM), ("127.0.0.1", port), size)
    else:
        _paced(rate_hz, None, ("127.0.0.1", port), size)


def _spawn(role: str, rate_hz: float, port: int, size: int) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "tools.bench_wake_floor", "--role", role, "--rate-hz", str(rate_hz),
           "--port", str(port), "--datagram-bytes", str(size)]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)


def _cpu_s(proc: subprocess.Popen[str], role: str) -> float:
    # imported here: the floor processes run this module too, and must not pay for the fleet's
    # imports (the project's link code) at their start
    from tools.fleet import proc_cpu_s

    cpu = proc_cpu_s(proc.pid)
    if cpu is None or proc.poll() is not None:
        raise FloorError(f"the {role} process ended during the measurement (exit {proc.poll()})")
    return cpu


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def measure(rate_hz: float, size: int, warmup_s: float, window_s: float) -> dict[str, float]:
    """Each role's steady share of a core, the three side by side in one window, and the
    datagrams sent and received over the whole run (``sent``, ``received``)."""
    port = _free_port()
    procs: dict[str, subprocess.Popen[str]] = {}
    try:
        procs["receiver"] = _spawn("receiver", rate_hz, port, size)
        assert procs["receiver"].stdout is not None
        if procs["receiver"].stdout.readline().strip() != "ready":
            raise FloorError("the receiver did not start")
        for role in ("waker", "sender"):
            procs[role] = _spawn(role, rate_hz, port, size)
        time.sleep(warmup_s)
        cpu0 = {role: _cpu_s(p, role) for role, p in procs.items()}
        t0 = time.monotonic()
        time.sleep(window_s)
        cpu1 = {role: _cpu_s(p, role) for role, p in procs.items()}
        wall_s = time.monotonic() - t0
    finally:
        # the senders first, so the receiver has read all they sent when it counts
        outputs = {role: stop_piped(p) for role, p in reversed(procs.items())}
    figures = {role: (cpu1[role] - cpu0[role]) / wall_s for role in ROLES}
    figures["sent"] = _count(outputs["sender"], "sent")
    figures["received"] = _count(outputs["receiver"], "received")
    return figures


def _count(output: str, word: str) -> float:
    words = output.split()
    if words[-2:-1] != [word]:
        raise FloorError(f"a floor process did not say what it {word}: {output!r}")
    return float(words[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench_wake_floor", description=__doc__.split("\n")[0])
    ap.add_argument("--rate-hz", type=float, default=DEFAULT_RATE_HZ)
    ap.add_argument("--datagram-bytes", type=int, default=DEFAULT_DATAGRAM_BYTES)
    ap.add_argument("--warmup", type=float, default=DEFAULT_WARMUP_S, help="wall s of start-up left out")
    ap.add_argument("--window", type=float, default=DEFAULT_WINDOW_S, help="wall s measured")
    ap.add_argument("--role", choices=ROLES, help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.rate_hz <= 0.0:
        ap.error(f"--rate-hz must be > 0, got {args.rate_hz:g}")
    if not 0 < args.datagram_bytes <= MAX_DATAGRAM_BYTES:
        ap.error(f"--datagram-bytes must be 1..{MAX_DATAGRAM_BYTES}, got {args.datagram_bytes}")
    if args.role is not None:
        try:
            run_role(args.role, args.rate_hz, args.port, args.datagram_bytes)
        except KeyboardInterrupt:
            pass
        return 0
    shares = measure(args.rate_hz, args.datagram_bytes, args.warmup, args.window)
    budget_us = TARGET_SHARE * US_PER_S / args.rate_hz
    print(f"wake floor at {args.rate_hz:g} Hz, {args.datagram_bytes} B datagrams, {args.window:g} s window "
          f"(the receiver read {shares['received']:.0f} of the {shares['sent']:.0f} sent)")
    for role in ROLES:
        used_us = shares[role] * US_PER_S / args.rate_hz
        print(f"  {role:9s} {100 * shares[role]:5.2f} % of a core   {used_us:6.1f} µs per wake   "
              f"left of the {100 * TARGET_SHARE:g} % target: {budget_us - used_us:6.1f} µs per wake")
    return 0


if __name__ == "__main__":
    sys.exit(main())
