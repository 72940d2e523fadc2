"""tools.chaos: the SPEC, the pure per-datagram decisions, and the proxy over real loopback UDP."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from tools.chaos import (
    ChaosError,
    ChaosProxy,
    ChaosSpec,
    ChaosSpecError,
    Direction,
    DropReason,
    Outage,
    decide,
    decisions,
    main,
)

REPO = Path(__file__).resolve().parents[2]
N = 20_000
#: a count outside mean ± this many binomial standard deviations fails (false alarm ~6e-7)
SIGMAS = 5.0
F, R = Direction.FORWARD, Direction.REVERSE


def within_binomial(count: int, n: int, p: float) -> bool:
    sd = math.sqrt(n * p * (1.0 - p))
    return abs(count - n * p) <= SIGMAS * sd


# -- SPEC ---------------------------------------------------------------------------------------

def test_spec_parses_every_part() -> None:
    s = ChaosSpec.parse("loss=0.1, delay=20ms,jitter=50ms,dup=0.02,burst=0.01/8,burst_loss=0.9,"
                        "outage=30s+3s,outage=1.5s+500ms,dir=forward,queue=10,seed=7")
    assert s == ChaosSpec(loss=0.1, delay_s=0.02, jitter_s=0.05, dup=0.02, burst_rate=0.01, burst_len=8.0,
                          burst_loss=0.9, outages=(Outage(30.0, 3.0), Outage(1.5, 0.5)),
                          directions=(F,), queue=10, seed=7)
    assert ChaosSpec.parse(str(s)) == s
    assert ChaosSpec.parse("") == ChaosSpec.parse("none") == ChaosSpec()
    assert ChaosSpec.parse("delay=250us").delay_s == pytest.approx(250e-6)


@pytest.mark.parametrize(("text", "names"), [
    ("loss=1.5", "loss=1.5"),
    ("loss=0.1,dup=-0.1", "dup=-0.1"),
    ("delay=20", "delay=20"),
    ("jitter=fast", "jitter=fast"),
    ("loss", "'loss'"),
    ("loss=0.1,,dup=0.1", "''"),
    ("wobble=3", "wobble=3"),
    ("burst=0.1", "burst=0.1"),
    ("burst=0.1/0.5", "burst=0.1/0.5"),
    ("outage=30s", "outage=30s"),
    ("outage=30s+0s", "outage=30s+0s"),
    ("seed=one", "seed=one"),
    ("queue=0", "queue=0"),
    ("dir=sideways", "dir=sideways"),
    ("loss=0.1,loss=0.2", "loss=0.2"),
])
def test_spec_errors_name_the_bad_part(text: str, names: str) -> None:
    with pytest.raises(ChaosSpecError) as e:
        ChaosSpec.parse(text)
    assert names in str(e.value)


# -- decisions ------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 12345])
def test_loss_fraction_is_binomial(seed: int) -> None:
    spec = ChaosSpec(loss=0.1, seed=seed)
    drops = Counter(d.drop for d in decisions(spec, F, N))
    assert set(drops) <= {None, DropReason.LOSS}
    assert within_binomial(drops[DropReason.LOSS], N, 0.1), drops


def test_decisions_are_a_pure_function_of_seed_direction_index() -> None:
    spec = ChaosSpec(loss=0.2, dup=0.1, jitter_s=0.05, burst_rate=0.01, burst_len=5, seed=3)
    a = list(decisions(spec, F, 2000))
    assert a == list(decisions(spec, F, 2000))
    # any index on its own, given the chain state the one before it left
    for i in (0, 1, 999, 1999):
        prev = a[i - 1].in_burst if i else False
        assert decide(spec, F, i, -1.0, prev) == a[i]
    assert a != list(decisions(spec, R, 2000))  # directions draw independently
    assert a != list(decisions(ChaosSpec(loss=0.2, dup=0.1, jitter_s=0.05, burst_rate=0.01, burst_len=5,
                                         seed=4), F, 2000))


def test_duplicates_are_binomial_and_get_their_own_delay() -> None:
    spec = ChaosSpec(dup=0.05, delay_s=0.02, jitter_s=0.01, seed=2)
    ds = list(decisions(spec, F, N))
    dup = [d for d in ds if d.duplicated]
    assert within_binomial(len(dup), N, 0.05)
    assert all(len(d.delays_s) == 2 for d in dup)
    assert sum(d.delays_s[0] != d.delays_s[1] for d in dup) > 0.9 * len(dup)
    assert all(0.01 <= t <= 0.03 for d in ds for t in d.delays_s)


def _delivery_order(spec: ChaosSpec, n: int, spacing_s: float) -> list[int]:
    due = [(i * spacing_s + t, i) for i, d in enumerate(decisions(spec, F, n)) for t in d.delays_s]
    return [i for _, i in sorted(due)]


def test_jitter_reorders_and_a_fixed_delay_does_not() -> None:
    order = _delivery_order(ChaosSpec(delay_s=0.02, jitter_s=0.05, seed=1), 2000, 0.002)
    late = sum(1 for a, b in zip(order, order[1:], strict=False) if b < a)
    assert late > 100
    assert _delivery_order(ChaosSpec(delay_s=0.02, seed=1), 2000, 0.002) == list(range(2000))
    # jitter clamps at zero delay, never negative
    spec = ChaosSpec(delay_s=0.02, jitter_s=0.05, seed=1)
    assert min(t for d in decisions(spec, F, N) for t in d.delays_s) == 0.0


def test_outage_drops_everything_in_its_window_and_nothing_else() -> None:
    spec = ChaosSpec(outages=(Outage(1.0, 0.5),), seed=9)
    times = [k * 0.001 for k in range(3000)]
    ds = list(decisions(spec, F, len(times), times))
    for t, d in zip(times, ds, strict=True):
        assert (d.drop is DropReason.OUTAGE) == (1.0 <= t < 1.5), t
    assert all(decide(spec, R, 0, t).drop is DropReason.OUTAGE for t in (1.0, 1.2, 1.4999))


def test_bursts_follow_the_gilbert_elliott_chain() -> None:
    rate, length = 0.01, 8.0
    spec = ChaosSpec(burst_rate=rate, burst_len=length, seed=5)
    n = 200_000
    drops = [d.drop is DropReason.BURST for d in decisions(spec, F, n)]
    runs: list[int] = []
    k = 0
    for dropped in drops + [False]:
        if dropped:
            k += 1
        elif k:
            runs.append(k)
            k = 0
    mean_run = sum(runs) / len(runs)
    assert mean_run == pytest.approx(length, rel=0.1)
    stationary_bad = rate / (rate + 1.0 / length)
    assert sum(drops) / n == pytest.approx(stationary_bad, rel=0.1)
    # independent loss of the same average drops in runs of ~1
    iid = [d.drop is not None for d in decisions(ChaosSpec(loss=stationary_bad, seed=5), F, n)]
    iid_runs = sum(1 for a, b in zip(iid, iid[1:], strict=False) if b and not a)
    assert sum(iid) / iid_runs < 1.2


def test_dir_leaves_the_other_direction_clean() -> None:
    spec = ChaosSpec.parse("loss=0.5,dup=0.5,delay=10ms,dir=forward,seed=1")
    assert all(d.drop is None and d.delays_s == (0.0,) for d in decisions(spec, R, 1000))
    assert any(d.drop is not None for d in decisions(spec, F, 1000))


# -- the proxy over loopback ---------------------------------------------------------------------

def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


#: how long a test waits for datagrams it expects (a loaded machine may starve the proxy thread)
RECV_TIMEOUT_S = 10.0
#: after the expected ones, how long to look for extras
EXTRA_WAIT_S = 0.2


def _recv_all(s: socket.socket, n: int) -> list[tuple[bytes, tuple[str, int]]]:
    """The ``n`` datagrams expected, then any extra that arrives within EXTRA_WAIT_S."""
    out = []
    end = time.monotonic() + RECV_TIMEOUT_S
    while len(out) < n and time.monotonic() < end:
        s.settimeout(max(0.01, end - time.monotonic()))
        try:
            out.append(s.recvfrom(65535))
        except TimeoutError:
            break
    s.settimeout(EXTRA_WAIT_S)
    while True:
        try:
            out.append(s.recvfrom(65535))
        except TimeoutError:
            return out


def test_udp_round_trip_both_directions() -> None:
    peer1, peer2 = _socket(), _socket()
    proxy = ChaosProxy(ChaosSpec(), ("127.0.0.1", 0), peer2.getsockname()).start()
    try:
        for i in range(50):
            peer1.sendto(b"up %d" % i, proxy.listen_address)
        got = _recv_all(peer2, 50)
        assert [d for d, _ in got] == [b"up %d" % i for i in range(50)]
        reply_to = got[0][1]
        assert reply_to != peer1.getsockname()  # the proxy's own socket, not peer 1
        for i in range(20):
            peer2.sendto(b"down %d" % i, reply_to)
        back = _recv_all(peer1, 20)
        assert [d for d, _ in back] == [b"down %d" % i for i in range(20)]
        assert {a for _, a in back} == {proxy.listen_address}
    finally:
        stats = proxy.stop()
        peer1.close()
        peer2.close()
    assert (stats.forward.received, stats.forward.forwarded, stats.forward.dropped) == (50, 50, 0)
    assert (stats.reverse.received, stats.reverse.forwarded, stats.reverse.dropped) == (20, 20, 0)
    assert proxy.error is None


def test_live_drops_and_duplicates_are_the_decision_functions() -> None:
    """Whatever the timing, the live counts are exactly what decide() says for those indices."""
    spec = ChaosSpec(loss=0.3, dup=0.2, delay_s=0.002, jitter_s=0.004, seed=11)
    n = 300
    want = list(decisions(spec, F, n))
    expect = Counter(i for i, d in enumerate(want) for _ in d.delays_s)
    peer1, peer2 = _socket(), _socket()
    proxy = ChaosProxy(spec, ("127.0.0.1", 0), peer2.getsockname()).start()
    try:
        for i in range(n):
            peer1.sendto(b"%d" % i, proxy.listen_address)
            if i % 50 == 0:
                time.sleep(0.002)
        got = _recv_all(peer2, sum(expect.values()))
    finally:
        stats = proxy.stop()
        peer1.close()
        peer2.close()
    assert Counter(int(d) for d, _ in got) == expect
    assert stats.forward.received == n
    assert stats.forward.dropped_loss == sum(d.drop is DropReason.LOSS for d in want)
    assert stats.forward.duplicated == sum(d.duplicated for d in want)
    assert stats.forward.forwarded == sum(expect.values())
    assert stats.forward.max_queue >= 1


def test_reverse_before_any_forward_has_no_peer() -> None:
    peer1, peer2 = _socket(), _socket()
    proxy = ChaosProxy(ChaosSpec(), ("127.0.0.1", 0), peer2.getsockname()).start()
    try:
        peer2.sendto(b"too early", proxy.reply_address)
        deadline = time.monotonic() + 2.0
        while proxy.stats.reverse.received == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        peer1.sendto(b"hello", proxy.listen_address)
        assert peer2.recvfrom(100)[0] == b"hello"
        peer2.sendto(b"now", proxy.reply_address)
        assert peer1.recvfrom(100)[0] == b"now"
    finally:
        stats = proxy.stop()
        peer1.close()
        peer2.close()
    assert stats.reverse.dropped_no_peer == 1 and stats.reverse.forwarded == 1


def test_off_loopback_is_refused() -> None:
    with pytest.raises(ChaosError, match="127.0.0.0/8"):
        ChaosProxy(ChaosSpec(), ("127.0.0.1", 0), ("8.8.8.8", 53))
    with pytest.raises(ChaosError, match="--listen"):
        ChaosProxy(ChaosSpec(), ("0.0.0.0", 0), ("127.0.0.1", 9))


def test_cli_bad_spec_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--listen", "127.0.0.1:0", "--forward", "127.0.0.1:9", "--spec", "loss=2"]) == 2
    assert "loss=2" in capsys.readouterr().err


def test_cli_prints_the_counts_at_exit(tmp_path: Path) -> None:
    peer2 = _socket()
    cmd = [sys.executable, "-m", "tools.chaos", "--listen", "127.0.0.1:0", "--forward",
           f"127.0.0.1:{peer2.getsockname()[1]}", "--spec", "loss=0.1,seed=1", "--duration", "0.3",
           "--stats-json", str(tmp_path / "s.json")]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=30)
    peer2.close()
    assert r.returncode == 0, r.stderr
    for word in ("forward", "reverse", "received", "dropped", "duplicated", "max_queue"):
        assert word in r.stdout
    assert "loss=0.1" in (tmp_path / "s.json").read_text()
