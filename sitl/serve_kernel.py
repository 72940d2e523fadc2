"""The paced endpoint's frame-only wake in one compiled call: the Simulator's ticks, then the frame.

Owns: :func:`advance_frame` (:func:`sitl.sim_kernel.advance_ticks`, and when those ticks ran to
the end without an event, the frame's sample taken from the state they left and the frame packed
by :func:`sitl.frame_kernel.pack_frame`) and :func:`sample_into` (that sample: the measurement,
the rotors' commanded and effective ω², the true state and the fault truth, into the frame
kernel's ``inp`` as :class:`sitl.frame_kernel.FramePacker` writes them from the Simulator's public
members). Must not touch: the ticks and the packing (their kernels own them), what a field
means, sockets, sequence numbers beyond the frame's own (the caller's link advances its own).

Why: at real time the endpoint wakes a hundred times a second for a frame, in a process whose
caches its neighbours have emptied; every Python call and every conversion of a vector to
Python floats costs several times what it does hot (docs/performance.md, "The SITL's loop at
real time"). One call does what three did (the ticks, the sample, the pack).
"""

from __future__ import annotations

import numpy as np

from companion.model.jit import jit
from sitl.frame_kernel import (
    IN_CMD,
    IN_Y,
    IO_BYTES,
    IO_SEQ,
    IO_STAMP_US,
    NOT_PACKED,
    TRUTH_ROTOR_VECTORS,
    TRUTH_U,
    pack_frame,
)
from sitl.sim_kernel import (
    ADVANCE_TICKS_ARGS,
    ADVANCE_TICKS_RETURNS,
    K_CRASH,
    K_FAULTED,
    N_SENSOR,
    V_Y,
    advance_ticks,
    fault_truth_into,
    kernel_arrays,
)
from sitl.telemetry import NEVER_US, SCHED_FIRST, SCHED_MASK, SCHED_N, SCHED_STREAMS


@jit(exact=True, inline=True)
def sample_into(inp: np.ndarray, ki: np.ndarray, kv: np.ndarray, s: np.ndarray, om: np.ndarray,
                w2: np.ndarray, chan: np.ndarray, cmd: np.ndarray, fmix: np.ndarray) -> None:
    """The frame's sample of the state the compiled ticks left (FramePacker.sample and
    sample_truth): the measurement, each rotor's commanded ω², its effective ω² (the faulted ω²
    while a fault acts, else ω·ω), the true state, the fault truth, crashed (1.0)."""
    n = om.shape[0]
    faulted = ki[K_FAULTED] != 0
    for i in range(N_SENSOR):
        inp[IN_Y + i] = kv[V_Y + i]
    for i in range(n):
        inp[IN_CMD + i] = cmd[i]
        inp[IN_CMD + n + i] = w2[i] if faulted else om[i] * om[i]
    t = IN_CMD + 2 * n  # sitl.frame_kernel.in_truth: the true state, then the fault truth
    for i in range(TRUTH_U):
        inp[t + i] = s[i]
    fault_truth_into(inp, t + TRUTH_U, om, w2, chan, fmix, faulted)
    inp[t + TRUTH_ROTOR_VECTORS + 2 * n] = 1.0 if ki[K_CRASH] != 0 else 0.0


@jit(exact=True, inline=True)
def advance_schedule(sched: np.ndarray, now_us: int) -> None:
    """:meth:`sitl.telemetry.StreamScheduler.advance_due` at ``now_us`` (no one-shot request
    pending) on its vector: each stream due by then one interval on (the next stamps before it
    kept), the next due stamp and its mask of what that leaves."""
    n = sched[SCHED_N]
    s = SCHED_STREAMS
    first = NEVER_US
    mask = 0
    for i in range(n):
        nxt = sched[s + i]
        sched[s + 2 * n + i] = nxt
        iv = sched[s + n + i]
        if iv > 0:
            if nxt <= now_us:
                nxt += iv
                if nxt <= now_us:
                    nxt = (now_us // iv + 1) * iv
                sched[s + i] = nxt
            if nxt < first:
                first = nxt
                mask = 1 << i
            elif nxt == first:
                mask |= 1 << i
    sched[SCHED_FIRST] = first
    sched[SCHED_MASK] = mask


#: after the compiled ticks' arguments: the frame's vectors, its first sequence number and stamp, the schedule
_FRAME_ARGS = "u1[::1], i8[::1], f8[::1], i8, i8, i8[::1]"


@jit(exact=True, aot=f"{ADVANCE_TICKS_RETURNS}({ADVANCE_TICKS_ARGS}, {_FRAME_ARGS})")
def advance_frame(n_ticks: int, ki: np.ndarray, kv: np.ndarray, cfg: np.ndarray, ft: np.ndarray,
                  sn_block: np.ndarray, an_block: np.ndarray, rows: np.ndarray, row_every: int,
                  stop_on_crash: bool, ev: np.ndarray, out: np.ndarray, io: np.ndarray, inp: np.ndarray,
                  seq: int, stamp_us: int, sched: np.ndarray) -> tuple[int, int, int, int]:
    """:func:`sitl.sim_kernel.advance_ticks` (its arguments, its answer), then, if it advanced
    all ``n_ticks`` and raised no event, the frame of ``io``'s head (the messages and the ids,
    :meth:`sitl.frame_kernel.FramePacker.set_run`) stamped ``stamp_us``, sequence numbers from
    ``seq`` on, sampled from the state it left and packed into ``out``: the bytes written (or
    REFUSED) into ``io[IO_BYTES]``, and the stream schedule ``sched`` advanced to ``stamp_us``
    (:func:`advance_schedule`); NOT_PACKED there otherwise, the schedule left as it was."""
    done, code, nr, ne = advance_ticks(n_ticks, ki, kv, cfg, ft, sn_block, an_block, rows, row_every,
                                       stop_on_crash, ev)
    io[IO_BYTES] = NOT_PACKED
    if done == n_ticks and ne == 0:
        io[IO_SEQ] = seq
        io[IO_STAMP_US] = stamp_us
        s, om, _, w2, chan, _, cmd, _, _, _, _, _, _, fmix, _, _, _ = kernel_arrays(ki, kv, cfg)
        sample_into(inp, ki, kv, s, om, w2, chan, cmd, fmix)
        io[IO_BYTES] = pack_frame(out, io, inp)
        advance_schedule(sched, stamp_us)
    return done, code, nr, ne


__all__ = ["advance_frame", "advance_schedule", "sample_into"]
