"""``python -m tools.bench_signing``: what MAVLink 2 signing costs, per message and per sample.

Owns: two in-process measurements of :mod:`companion.mavlink.signing` (no sockets):

1. Per message (µs, the median of ``--rounds`` rounds of ``--messages`` each): signing one
   telemetry packet (ATTITUDE, LOCAL_POSITION_NED, ACTUATOR_OUTPUT_STATUS in turn) with
   :class:`~companion.mavlink.signing.Signer`, and pymavlink packing the same messages with and
   without its own signing for comparison; verifying one (accepted; and rejected for a wrong key,
   which costs the same hash; and unsigned, which costs none).
2. Per sample, as an A/B in one run: the companion's per-sample work (link decode → sample →
   observers → severity → decision, :class:`tools.bench_companion_link._Pipeline`) on a frame of
   four telemetry packets, (a) unsigned as today, (b) the same work plus verifying the signed
   frame first (what a link that verifies and then takes its fast path would do), (c) the signed
   frame handed to today's link unchanged (signed packets skip its fast decoder and go through
   pymavlink's full one). Signing cost of a whole frame on the sending side too (median of
   chunks of 25 frames). The three companions get the same frames in alternating chunks of 250,
   so load from other processes hits them alike: read the ratios.

Must not touch: ``sitl``, the network, any key file (a fixed test passphrase is used).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

from companion.mavlink import framer
from companion.mavlink import signing as sg
from companion.mavlink.dialect import mavftc
from companion.model.vehicle import VehicleProfile, load_profile
from tools.bench_companion_link import MSGS_PER_FRAME, _FrameSource, _Pipeline

KEY = sg.key_from_passphrase("bench-signing")
WRONG_KEY = sg.key_from_passphrase("bench-signing-wrong")
CHUNK_SAMPLES = 250
SIGN_CHUNK_FRAMES = 25  # short timed chunks: the median one is then not preempted
US_PER_S = 1e6


def _telemetry(i: int) -> list[Any]:
    t_ms = i * 2
    return [mavftc.MAVLink_attitude_message(t_ms, 0.01, -0.01, 0.1, 0.0, 0.0, 0.0),
            mavftc.MAVLink_local_position_ned_message(t_ms, 0.01, 0.0, -10.0, 0.0, 0.0, 0.0),
            mavftc.MAVLink_actuator_output_status_message(t_ms * 1000, 15, [1500.0 + i % 9] * 4 + [0.0] * 28)]


def _median_us_per_item(rounds: int, n: int, one_round: Callable[[], None]) -> float:
    """Median over rounds of (round time / n), µs."""
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        one_round()
        times.append((time.perf_counter() - t0) / n)
    return round(statistics.median(times) * US_PER_S, 2)


def bench_per_message(n_messages: int, rounds: int) -> dict[str, float]:
    raw_mav = mavftc.MAVLink(None, 1, 1)
    msgs = [m for i in range(n_messages // 3 + 1) for m in _telemetry(i)][:n_messages]
    unsigned = [bytes(m.pack(raw_mav)) for m in msgs]
    signer = sg.Signer(KEY, 0)
    forger = sg.Signer(WRONG_KEY, 0)
    signed_rounds = [[signer.sign(u) for u in unsigned] for _ in range(rounds)]
    forged_rounds = [[forger.sign(u) for u in unsigned] for _ in range(rounds)]
    ref_mav = mavftc.MAVLink(None, 1, 1)
    ref_mav.signing.secret_key = bytes(KEY)
    ref_mav.signing.sign_outgoing = True

    def sign_round() -> None:
        for u in unsigned:
            signer.sign(u)

    def pack_round(mav: mavftc.MAVLink) -> Callable[[], None]:
        def run() -> None:
            for m in msgs:
                m.pack(mav)
        return run

    def verify_rounds(batches: list[list[bytes]]) -> Callable[[], None]:
        it = iter(batches)

        def run() -> None:  # a fresh verifier and fresh packets per round: none is a replay
            v = sg.Verifier(KEY)
            for b in next(it):
                v.check_packet(b)
        return run

    def verify_unsigned() -> None:
        v = sg.Verifier(KEY)
        for u in unsigned:
            v.check_packet(u)

    return {
        "messages_per_round": n_messages, "rounds": rounds,
        "sign_us": _median_us_per_item(rounds, n_messages, sign_round),
        "pymavlink_pack_unsigned_us": _median_us_per_item(rounds, n_messages, pack_round(raw_mav)),
        "pymavlink_pack_signed_us": _median_us_per_item(rounds, n_messages, pack_round(ref_mav)),
        "verify_accepted_us": _median_us_per_item(rounds, n_messages, verify_rounds(signed_rounds)),
        "verify_bad_signature_us": _median_us_per_item(rounds, n_messages, verify_rounds(forged_rounds)),
        "verify_unsigned_us": _median_us_per_item(rounds, n_messages, verify_unsigned),
    }


def _sign_frame(signer: sg.Signer, frame: bytes) -> bytes:
    return b"".join(signer.sign(frame[p.start:p.end]) for p in framer.iter_packets(frame))


def _verify_before_decode(pipe: _Pipeline, verifier: sg.Verifier, twins: dict[bytes, bytes]) -> None:
    """Make ``pipe``'s connection verify each signed datagram and hand the link its unsigned twin
    (what a link that verifies and then takes its fast path would do); anything else (the
    heartbeat) passes as it is. The verification is then inside the pipeline's timed poll."""
    pop = pipe.conn.recv

    def recv(n: int = 0) -> bytes:
        data = pop(n)
        plain = twins.get(data)
        if plain is None:
            return data
        for _ in verifier.accepted_packets(data):
            pass
        return plain

    pipe.conn.recv = recv  # type: ignore[method-assign]


def bench_per_sample(profile: VehicleProfile, n_samples: int, rate_hz: float) -> dict[str, Any]:
    src = _FrameSource(profile, rate_hz)
    signer = sg.Signer(KEY, 0)
    plain = [(i, src.frame(i)) for i in range(n_samples)]
    signed: list[tuple[int, bytes]] = []
    chunk_us: list[float] = []
    for k in range(0, n_samples, SIGN_CHUNK_FRAMES):
        t0 = time.perf_counter()
        part = [(i, _sign_frame(signer, f)) for i, f in plain[k:k + SIGN_CHUNK_FRAMES]]
        chunk_us.append((time.perf_counter() - t0) / len(part) * US_PER_S)
        signed += part
    sign_frame_us = round(statistics.median(chunk_us), 2)
    twins = {s: f for (_, f), (_, s) in zip(plain, signed, strict=True)}
    unsigned_pipe, verifying, signed_as_is = (_Pipeline(profile, src) for _ in range(3))
    verifier = sg.Verifier(KEY)
    _verify_before_decode(verifying, verifier, twins)
    for k in range(0, n_samples, CHUNK_SAMPLES):
        unsigned_pipe.run(plain[k:k + CHUNK_SAMPLES])
        verifying.run(signed[k:k + CHUNK_SAMPLES])
        signed_as_is.run(signed[k:k + CHUNK_SAMPLES])
    if verifier.stats.accepted != n_samples * MSGS_PER_FRAME:
        raise RuntimeError(f"bench: the verifier dropped packets: {verifier.stats}")
    a, b, c = unsigned_pipe.result(), verifying.result(), signed_as_is.result()
    return {
        "samples": n_samples, "messages_per_sample": MSGS_PER_FRAME,
        "sign_frame_us": sign_frame_us,
        "unsigned": a, "verified_then_fast_path": b, "signed_into_todays_link": c,
        "ratio_p50_verified": round(b["p50_us"] / a["p50_us"], 3),
        "ratio_p50_signed_into_todays_link": round(c["p50_us"] / a["p50_us"], 3),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench_signing", description=__doc__.split("\n")[0])
    p.add_argument("--vehicle", default="pelican")
    # many short rounds: on a shared machine the median round is then one nothing else preempted
    p.add_argument("--messages", type=int, default=300, help="messages per round (default 300)")
    p.add_argument("--rounds", type=int, default=31, help="rounds, the median is reported (default 31)")
    p.add_argument("--samples", type=int, default=5000, help="per-sample A/B: samples (default 5000)")
    p.add_argument("--rate", type=float, default=500.0, help="telemetry frame rate, Hz (default 500)")
    args = p.parse_args(argv)
    print(json.dumps({"per_message": bench_per_message(args.messages, args.rounds)}), flush=True)
    profile = load_profile(args.vehicle)
    print(json.dumps({"per_sample": bench_per_sample(profile, args.samples, args.rate)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
