"""A degraded link between two MAVLink peers: a seeded UDP impairment proxy on loopback.

Owns: the impairment SPEC (:class:`ChaosSpec`, parsed from ``loss=0.1,delay=20ms,...``), the
per-datagram impairment decisions (:func:`decide`, a pure function), and the proxy that applies
them to live datagrams in both directions (:class:`ChaosProxy`, a thread), with its per-direction
counters. Must not touch: MAVLink content (datagrams are opaque bytes here), the SITL or the
companion (they are two ordinary UDP peers on either side).

Topology (``--listen A --forward B``)::

    peer 1: sitl serve --out udpout:127.0.0.1:A      peer 2: companion --master udpin:127.0.0.1:B
        ──▶ A [listen socket] ── forward ──▶ [own ephemeral socket] ──▶ B
        ◀── (to where peer 1's last datagram came from) ◀── reverse ── (what B sends back)

"forward" is peer 1 → peer 2, "reverse" peer 2 → peer 1. A reverse datagram arriving before peer 1
has sent anything has nowhere to go and is dropped (counted as ``no_peer``).

Impairment model, per direction, per datagram index ``i`` (0, 1, 2 ... in arrival order):

- ``loss=P``: dropped with probability P (independent, in the good state of the burst chain).
- ``burst=R/L``: a Gilbert–Elliott two-state chain stepped once per datagram: good → bad with
  probability R, bad → good with probability 1/L (so bursts are geometric with mean L datagrams);
  in the bad state a datagram is dropped with probability ``burst_loss`` (default 1).
- ``dup=P``: a datagram that is not dropped is sent twice with probability P; the copy gets its
  own delay draw, so it may arrive before the original.
- ``delay=D,jitter=J``: each copy waits ``max(0, D + J·(2u − 1))``, u uniform in [0, 1): uniform
  in [D − J, D + J], clamped at 0 (so with J > D some datagrams go at once). Datagrams are
  delivered in order of their due times, so jitter reorders; without jitter nothing reorders.
- ``outage=T+D`` (may repeat): everything arriving in [T, T + D) seconds of the proxy's outage
  clock (by default seconds since :meth:`ChaosProxy.start`) is dropped, both ways.
- ``dir=both|forward|reverse``: which directions are impaired (the other passes untouched).
- ``queue=N``: at most N datagrams waiting per direction; more are dropped (``overflow``).
- ``seed=S``: the seed of every draw.

Reproducibility: every draw is a hash of (seed, direction, datagram index, which draw), not a
stream of a shared generator, so the decision for datagram ``i`` (drop, duplicate, its delays)
is the same in every run with the same seed, whatever the timing — except the outage, which
depends on the arrival time, and the burst state, which depends on the draws of the earlier
indices only (so it too is a function of the seed and the index). When a datagram is actually
delivered depends on the wall clock by nature (scheduling, the peers' pace): two runs give the
same decisions, not the same delivery instants.

Loopback only: both addresses must be on 127.0.0.0/8.

CLI::

    python -m tools.chaos --listen 127.0.0.1:A --forward 127.0.0.1:B --spec SPEC [--duration S]
                          [--stats-json FILE]

runs until SIGINT/SIGTERM (or ``--duration``) and prints the per-direction counts at exit.
"""

from __future__ import annotations

import argparse
import enum
import heapq
import ipaddress
import json
import math
import re
import selectors
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any

#: bytes of the kernel's receive buffer per socket: a burst of telemetry (hundreds of datagrams
#: in a scheduler hiccup) must queue in the kernel rather than be dropped outside the model
SOCKET_BUFFER_BYTES = 4 << 20
#: the largest UDP payload
MAX_DATAGRAM_BYTES = 65535
#: datagrams read per socket before the delivery queue is serviced again
READ_BATCH = 256
#: longest wait in the proxy's select (s) when nothing is due: bounds how late a stop is noticed
#: even if the wake-up byte were lost
IDLE_WAIT_S = 0.2
DEFAULT_QUEUE_LIMIT = 100_000

_MASK64 = (1 << 64) - 1
#: 2⁻⁵³: a 53-bit integer to a float in [0, 1)
_UNIT = 1.0 / (1 << 53)


class ChaosSpecError(ValueError):
    """A SPEC string that cannot be parsed; the message names the offending part."""


class ChaosError(OSError):
    """The proxy cannot run as asked (an address off loopback, a port in use)."""


class Direction(enum.IntEnum):
    FORWARD = 0  # listen side → forward address
    REVERSE = 1  # forward address → listen side's peer

    @property
    def label(self) -> str:
        return self.name.lower()


class DropReason(enum.Enum):
    LOSS = "loss"
    BURST = "burst"
    OUTAGE = "outage"
    OVERFLOW = "overflow"  # the delivery queue was full (decided at run time, not by decide())
    NO_PEER = "no_peer"  # a reverse datagram before the listen side's peer was known


@dataclass(frozen=True)
class Outage:
    start_s: float
    duration_s: float

    def covers(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


_DIRECTIONS = {"both": (Direction.FORWARD, Direction.REVERSE), "forward": (Direction.FORWARD,),
               "reverse": (Direction.REVERSE,)}
_DURATION = re.compile(r"^([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)(us|ms|s)$")
_DURATION_UNIT_S = {"us": 1e-6, "ms": 1e-3, "s": 1.0}


def _format_duration(seconds: float) -> str:
    ms = seconds * 1e3
    return f"{ms:g}ms" if ms == int(ms) and seconds < 1.0 else f"{seconds:g}s"


@dataclass(frozen=True)
class ChaosSpec:
    """What the proxy does to each direction's datagrams (see the module docstring)."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    dup: float = 0.0
    #: Gilbert–Elliott: P(good → bad) per datagram, and the mean burst length in datagrams
    burst_rate: float = 0.0
    burst_len: float = 1.0
    burst_loss: float = 1.0
    outages: tuple[Outage, ...] = ()
    seed: int = 0
    directions: tuple[Direction, ...] = (Direction.FORWARD, Direction.REVERSE)
    queue: int = DEFAULT_QUEUE_LIMIT

    def __post_init__(self) -> None:
        for name in ("loss", "dup", "burst_rate", "burst_loss"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ChaosSpecError(f"{name}={v}: a probability in [0, 1]")
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ChaosSpecError(f"{name}={v}: a finite duration >= 0")
        if not (math.isfinite(self.burst_len) and self.burst_len >= 1.0):
            raise ChaosSpecError(f"burst length {self.burst_len}: at least 1 datagram")
        for o in self.outages:
            if not (math.isfinite(o.start_s) and math.isfinite(o.duration_s) and o.start_s >= 0
                    and o.duration_s > 0):
                raise ChaosSpecError(f"outage {o.start_s}+{o.duration_s}: start >= 0 and duration > 0")
        if self.queue < 1:
            raise ChaosSpecError(f"queue={self.queue}: at least 1")
        if not 0 <= self.seed <= _MASK64:
            raise ChaosSpecError(f"seed={self.seed}: an integer in [0, 2^64)")

    @classmethod
    def parse(cls, text: str) -> ChaosSpec:
        """``loss=0.1,delay=20ms,jitter=50ms,dup=0.02,burst=0.01/8,outage=30s+3s,seed=1``.

        Empty text (or ``none``) is a clean link. Durations need a unit (us, ms, s)."""
        text = text.strip()
        if text in ("", "none"):
            return cls()
        kw: dict[str, Any] = {}
        outages: list[Outage] = []
        seen: set[str] = set()
        for part in text.split(","):
            part = part.strip()
            key, eq, value = part.partition("=")
            key, value = key.strip(), value.strip()
            if not eq or not key or not value:
                raise ChaosSpecError(f"chaos spec part {part!r}: expected KEY=VALUE")
            if key in seen and key != "outage":
                raise ChaosSpecError(f"chaos spec part {part!r}: {key} given twice")
            seen.add(key)
            try:
                if key in ("loss", "dup", "burst_loss"):
                    kw[key] = _probability(value)
                elif key in ("delay", "jitter"):
                    kw[f"{key}_s"] = _duration(value)
                elif key == "burst":
                    rate, slash, length = value.partition("/")
                    if not slash:
                        raise ValueError("expected RATE/MEAN_LENGTH, e.g. 0.01/8")
                    kw["burst_rate"], kw["burst_len"] = _probability(rate), float(length)
                elif key == "outage":
                    start, plus, duration = value.partition("+")
                    if not plus:
                        raise ValueError("expected START+DURATION, e.g. 30s+3s")
                    outages.append(Outage(_duration(start), _duration(duration)))
                elif key == "seed":
                    kw["seed"] = int(value)
                elif key == "queue":
                    kw["queue"] = int(value)
                elif key == "dir":
                    if value not in _DIRECTIONS:
                        raise ValueError(f"one of {', '.join(_DIRECTIONS)}")
                    kw["directions"] = _DIRECTIONS[value]
                else:
                    raise ValueError("unknown key (loss, delay, jitter, dup, burst, burst_loss, outage, "
                                     "dir, queue, seed)")
                cls(**kw)  # the range checks, so that the error names this part
            except (ValueError, ChaosSpecError) as e:
                raise ChaosSpecError(f"chaos spec part {part!r}: {e}") from None
        try:
            return cls(outages=tuple(outages), **kw)
        except ChaosSpecError as e:
            raise ChaosSpecError(f"chaos spec {text!r}: {e}") from None

    def __str__(self) -> str:
        """The canonical SPEC text (``ChaosSpec.parse(str(s)) == s``)."""
        parts = []
        d = ChaosSpec()
        if self.loss != d.loss:
            parts.append(f"loss={self.loss:g}")
        if self.delay_s:
            parts.append(f"delay={_format_duration(self.delay_s)}")
        if self.jitter_s:
            parts.append(f"jitter={_format_duration(self.jitter_s)}")
        if self.dup:
            parts.append(f"dup={self.dup:g}")
        if self.burst_rate:
            parts.append(f"burst={self.burst_rate:g}/{self.burst_len:g}")
        if self.burst_loss != d.burst_loss:
            parts.append(f"burst_loss={self.burst_loss:g}")
        parts += [f"outage={_format_duration(o.start_s)}+{_format_duration(o.duration_s)}"
                  for o in self.outages]
        for name, text in _DIRECTIONS.items():
            if self.directions == text and self.directions != d.directions:
                parts.append(f"dir={name}")
        if self.queue != d.queue:
            parts.append(f"queue={self.queue}")
        parts.append(f"seed={self.seed}")
        return ",".join(parts)

    def impairs(self, direction: Direction) -> bool:
        return direction in self.directions

    @property
    def delays(self) -> bool:
        return self.delay_s > 0.0 or self.jitter_s > 0.0


def _probability(text: str) -> float:
    v = float(text)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{text}: a probability in [0, 1]")
    return v


def _duration(text: str) -> float:
    m = _DURATION.match(text)
    if m is None:
        raise ValueError(f"{text!r}: a duration with a unit (us, ms, s), e.g. 20ms")
    return float(m.group(1)) * _DURATION_UNIT_S[m.group(2)]


# -- the pure decision function --------------------------------------------------------------

class _Draw(enum.IntEnum):
    """Which of a datagram's independent uniforms (each a separate hash input)."""

    LOSS = 1
    DUP = 2
    DELAY = 3
    DUP_DELAY = 4
    BURST_STEP = 5
    BURST_LOSS = 6


def _mix64(x: int) -> int:
    """splitmix64's finaliser: a bijective 64-bit mix with full avalanche."""
    x = (x + 0x9E3779B97F4A7C15) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return x ^ (x >> 31)


def uniform(seed: int, direction: Direction, index: int, draw: int) -> float:
    """A uniform in [0, 1) that depends on nothing but its four arguments."""
    h = _mix64(_mix64(_mix64(seed ^ (int(direction) << 62)) ^ (index & _MASK64)) ^ draw)
    return (h >> 11) * _UNIT


@dataclass(frozen=True)
class Decision:
    """What happens to one datagram: dropped (and why), or sent once or twice after these delays."""

    drop: DropReason | None
    delays_s: tuple[float, ...]
    in_burst: bool  # the burst chain's state after this datagram (input to the next one's decision)

    @property
    def duplicated(self) -> bool:
        return len(self.delays_s) > 1


_PASS = Decision(None, (0.0,), False)


def decide(spec: ChaosSpec, direction: Direction, index: int, t_s: float, in_burst: bool = False) -> Decision:
    """The fate of datagram ``index`` of ``direction``, arriving at ``t_s`` on the outage clock,
    with the burst chain in state ``in_burst`` after datagram ``index − 1`` (False before the first).

    Pure: the same arguments always give the same decision (see the module docstring)."""
    if not spec.impairs(direction):
        return _PASS
    seed = spec.seed
    bad = in_burst
    if spec.burst_rate > 0.0:
        u = uniform(seed, direction, index, _Draw.BURST_STEP)
        bad = u < (1.0 - 1.0 / spec.burst_len) if in_burst else u < spec.burst_rate
    if any(o.covers(t_s) for o in spec.outages):
        return Decision(DropReason.OUTAGE, (), bad)
    if bad:
        if uniform(seed, direction, index, _Draw.BURST_LOSS) < spec.burst_loss:
            return Decision(DropReason.BURST, (), bad)
    elif spec.loss > 0.0 and uniform(seed, direction, index, _Draw.LOSS) < spec.loss:
        return Decision(DropReason.LOSS, (), bad)
    first = _delay(spec, direction, index, _Draw.DELAY)
    if spec.dup > 0.0 and uniform(seed, direction, index, _Draw.DUP) < spec.dup:
        return Decision(None, (first, _delay(spec, direction, index, _Draw.DUP_DELAY)), bad)
    return Decision(None, (first,), bad)


def _delay(spec: ChaosSpec, direction: Direction, index: int, draw: _Draw) -> float:
    if not spec.jitter_s:
        return spec.delay_s
    u = uniform(spec.seed, direction, index, draw)
    return max(0.0, spec.delay_s + spec.jitter_s * (2.0 * u - 1.0))


def decisions(spec: ChaosSpec, direction: Direction, n: int,
              times_s: Sequence[float] | None = None) -> Iterator[Decision]:
    """The decisions for datagrams 0 .. n−1 (arriving at ``times_s``, default all at −1 s, before
    any outage), carrying the burst chain from one to the next as the proxy does."""
    in_burst = False
    for i in range(n):
        d = decide(spec, direction, i, -1.0 if times_s is None else times_s[i], in_burst)
        in_burst = d.in_burst
        yield d


# -- the proxy ----------------------------------------------------------------------------------

@dataclass
class DirectionStats:
    received: int = 0
    #: datagrams sent on (duplicates included)
    forwarded: int = 0
    duplicated: int = 0
    #: delivered after a datagram that arrived later than it
    reordered: int = 0
    dropped_loss: int = 0
    dropped_burst: int = 0
    dropped_outage: int = 0
    dropped_overflow: int = 0
    dropped_no_peer: int = 0
    send_errors: int = 0
    #: most datagrams waiting for their delivery time at once
    max_queue: int = 0

    @property
    def dropped(self) -> int:
        return (self.dropped_loss + self.dropped_burst + self.dropped_outage + self.dropped_overflow
                + self.dropped_no_peer)

    def count_drop(self, reason: DropReason) -> None:
        name = f"dropped_{reason.value}"
        setattr(self, name, getattr(self, name) + 1)

    def as_dict(self) -> dict[str, int]:
        d = asdict(self)
        d["dropped"] = self.dropped
        return d


@dataclass
class ProxyStats:
    forward: DirectionStats = field(default_factory=DirectionStats)
    reverse: DirectionStats = field(default_factory=DirectionStats)

    def of(self, direction: Direction) -> DirectionStats:
        return self.forward if direction is Direction.FORWARD else self.reverse

    def as_dict(self) -> dict[str, dict[str, int]]:
        return {"forward": self.forward.as_dict(), "reverse": self.reverse.as_dict()}

    def table(self) -> str:
        """The counts as a small text table, one column per direction."""
        names = ["received", "forwarded", "dropped"] + [f.name for f in fields(DirectionStats)
                                                        if f.name.startswith("dropped_")]
        names += ["duplicated", "reordered", "max_queue", "send_errors"]
        fw, rv = self.forward.as_dict(), self.reverse.as_dict()
        lines = [f"{'':18s}{'forward':>12s}{'reverse':>12s}"]
        lines += [f"{n:18s}{fw[n]:12d}{rv[n]:12d}" for n in names]
        return "\n".join(lines)


def _loopback(addr: tuple[str, int], what: str) -> tuple[str, int]:
    host, port = addr
    try:
        ip = ipaddress.ip_address(socket.gethostbyname(host))
    except (OSError, ValueError) as e:
        raise ChaosError(f"{what} {host}:{port}: {e}") from None
    if not ip.is_loopback or ip.version != 4:
        raise ChaosError(f"{what} {host}:{port}: the proxy runs on 127.0.0.0/8 only")
    if not 0 <= port <= 65535:
        raise ChaosError(f"{what} {host}:{port}: port out of range")
    return str(ip), int(port)


def parse_address(text: str, what: str = "address") -> tuple[str, int]:
    """``HOST:PORT`` on loopback; :class:`ChaosError` otherwise."""
    host, colon, port = text.rpartition(":")
    if not colon or not port.isdigit():
        raise ChaosError(f"{what} {text!r}: expected HOST:PORT")
    return _loopback((host or "127.0.0.1", int(port)), what)


def _udp_socket(bind: tuple[str, int]) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
            s.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER_BYTES)
        s.bind(bind)
    except OSError as e:
        s.close()
        raise ChaosError(f"cannot bind {bind[0]}:{bind[1]}: {e}") from None
    s.setblocking(False)
    return s


class ChaosProxy:
    """The impairment proxy as a library object: :meth:`start` runs it in a daemon thread,
    :meth:`stop` ends it and returns the counts. Also a context manager.

    ``outage_clock`` (seconds) places the SPEC's outages; by default seconds since :meth:`start`
    on ``time.monotonic``. A caller that wants outages in simulated time passes its own (e.g.
    ``lambda: (time.monotonic() - t0) * speedup``). Delays are always wall time.
    """

    def __init__(self, spec: ChaosSpec, listen: tuple[str, int], forward: tuple[str, int], *,
                 outage_clock: Callable[[], float] | None = None) -> None:
        self.spec = spec
        self._forward_addr = _loopback(forward, "--forward")
        self._a = _udp_socket(_loopback(listen, "--listen"))
        try:
            self._b = _udp_socket((self._forward_addr[0], 0))
        except ChaosError:
            self._a.close()
            raise
        self._peer_a: tuple[str, int] | None = None
        self._outage_clock = outage_clock
        self._t0 = 0.0
        self.stats = ProxyStats()
        self._index = [0, 0]
        self._in_burst = [False, False]
        self._highest_delivered = [-1, -1]
        self._pending = [0, 0]
        # (due time, tie-break, direction, index, payload)
        self._heap: list[tuple[float, int, Direction, int, bytes]] = []
        self._tie = 0
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    @property
    def listen_address(self) -> tuple[str, int]:
        """Where peer 1 sends (the bound port, also when 0 was asked for)."""
        host, port = self._a.getsockname()[:2]
        return str(host), int(port)

    @property
    def forward_address(self) -> tuple[str, int]:
        return self._forward_addr

    @property
    def reply_address(self) -> tuple[str, int]:
        """The proxy's own socket towards peer 2 (where peer 2's replies arrive)."""
        host, port = self._b.getsockname()[:2]
        return str(host), int(port)

    def now_s(self) -> float:
        """The outage clock."""
        return self._outage_clock() if self._outage_clock is not None else time.monotonic() - self._t0

    def start(self) -> ChaosProxy:
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="chaos-proxy", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> ProxyStats:
        """Stop the thread (datagrams still waiting are discarded), close the sockets, return the counts."""
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for s in (self._a, self._b, self._wake_r, self._wake_w):
            s.close()
        return self.stats

    def __enter__(self) -> ChaosProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the loop --------------------------------------------------------------------------
    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._a, selectors.EVENT_READ, Direction.FORWARD)
        sel.register(self._b, selectors.EVENT_READ, Direction.REVERSE)
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        try:
            while not self._stop.is_set():
                wait = IDLE_WAIT_S
                if self._heap:
                    wait = min(wait, max(0.0, self._heap[0][0] - time.monotonic()))
                for key, _ in sel.select(wait):
                    if key.data is None:
                        continue
                    self._read(self._a if key.data is Direction.FORWARD else self._b, key.data)
                self._deliver_due()
        except BaseException as e:  # reported by the caller (tools.pair, the CLI), not swallowed
            self.error = e
        finally:
            sel.close()

    def _read(self, sock: socket.socket, direction: Direction) -> None:
        for _ in range(READ_BATCH):
            try:
                data, src = sock.recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # ICMP errors surfacing on the socket: nothing to read
            if direction is Direction.FORWARD:
                self._peer_a = src
            self._arrive(direction, data)

    def _arrive(self, direction: Direction, data: bytes) -> None:
        d = int(direction)
        st = self.stats.of(direction)
        st.received += 1
        index = self._index[d]
        self._index[d] = index + 1
        decision = decide(self.spec, direction, index, self.now_s(), self._in_burst[d])
        self._in_burst[d] = decision.in_burst
        if decision.drop is not None:
            st.count_drop(decision.drop)
            return
        if decision.duplicated:
            st.duplicated += 1
        now = time.monotonic()
        for delay in decision.delays_s:
            if delay <= 0.0 and not self._heap:
                self._send(direction, index, data)
                continue
            if self._pending[d] >= self.spec.queue:
                st.count_drop(DropReason.OVERFLOW)
                continue
            self._tie += 1
            heapq.heappush(self._heap, (now + delay, self._tie, direction, index, data))
            self._pending[d] += 1
            st.max_queue = max(st.max_queue, self._pending[d])

    def _deliver_due(self) -> None:
        heap = self._heap
        now = time.monotonic()
        while heap and heap[0][0] <= now:
            _, _, direction, index, data = heapq.heappop(heap)
            self._pending[int(direction)] -= 1
            self._send(direction, index, data)

    def _send(self, direction: Direction, index: int, data: bytes) -> None:
        d = int(direction)
        st = self.stats.of(direction)
        dest = self._forward_addr if direction is Direction.FORWARD else self._peer_a
        if dest is None:
            st.count_drop(DropReason.NO_PEER)
            return
        sock = self._b if direction is Direction.FORWARD else self._a
        if index < self._highest_delivered[d]:
            st.reordered += 1
        else:
            self._highest_delivered[d] = index
        try:
            sock.sendto(data, dest)
            st.forwarded += 1
        except OSError:
            st.send_errors += 1


# -- CLI ----------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.chaos", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", required=True, metavar="HOST:PORT",
                   help="where peer 1 sends (e.g. the SITL's --out udpout:HOST:PORT)")
    p.add_argument("--forward", required=True, metavar="HOST:PORT",
                   help="where to send on (e.g. the companion's --master udpin:HOST:PORT)")
    p.add_argument("--spec", default="", metavar="SPEC",
                   help="e.g. loss=0.1,delay=20ms,jitter=50ms,dup=0.02,burst=0.01/8,outage=30s+3s,seed=1")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--stats-json", default=None, metavar="FILE", help="write the counts here at exit")
    a = p.parse_args(argv)
    try:
        spec = ChaosSpec.parse(a.spec)
        proxy = ChaosProxy(spec, parse_address(a.listen, "--listen"), parse_address(a.forward, "--forward"))
    except (ChaosSpecError, ChaosError) as e:
        print(f"tools.chaos: {e}", file=sys.stderr)
        return 2
    if a.duration is not None and not (math.isfinite(a.duration) and a.duration > 0):
        print(f"tools.chaos: --duration {a.duration}: must be > 0", file=sys.stderr)
        return 2
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    proxy.start()
    host, port = proxy.listen_address
    fh, fp = proxy.forward_address
    print(f"tools.chaos: {host}:{port} <-> {fh}:{fp}, spec {spec}", flush=True)
    done.wait(a.duration)
    stats = proxy.stop()
    print(stats.table(), flush=True)
    if a.stats_json:
        with open(a.stats_json, "w") as f:
            json.dump({"spec": str(spec), **stats.as_dict()}, f, indent=1)
    if proxy.error is not None:
        print(f"tools.chaos: proxy failed: {proxy.error!r}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
