"""``python -m tools.bench_companion_link``: how fast the companion's per-sample path is.

Owns: two measurements of the companion as it runs (no mocks of the math):

1. In process: per-sample work = decode the frame's MAVLink bytes → assemble the sample in the
   link → observers → severity classifier → supervisor decision (→ adapter), timed per sample;
   p50/p99 reported (targets: p50 ≤ 100 µs, p99 ≤ 1 ms).
2. Over loopback UDP: a sender process streams 500 Hz telemetry frames (ATTITUDE,
   LOCAL_POSITION_NED, SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS: ~2,000 messages/s) with the
   autopilot's stamps; the companion (this process) receives and processes everything. Reports
   samples received vs sent, the link's drop/gap counters and this process's CPU use (target:
   zero dropped samples at < 30 % of one core).

``--signed``: measurement 1 only, unsigned and MAVLink 2 signed (every packet verified before it
is decoded) side by side in one process, in alternating chunks: the per-sample cost of signing.

``--baseline DIR`` (e.g. a ``git worktree`` of an older commit): measurement 1 only, for DIR's
companion modules and the working tree's side by side in one process, fed the same frames in
alternating chunks of 250, so load from other processes hits both alike; read the ratios.
``--files`` (with ``--baseline``): both companions write their trace and tlog (to a temporary
directory), as the live companion does; ``mean_us`` then counts the work a flush does at once
(``p50_us`` alone would leave out what is deferred to it).
``--whole-round`` (with ``--baseline``): each frame is one whole round of the live loop
(``wait_s`` then ``step``: the companion's and the link's schedules, the HEARTBEAT, the command
channel, FTC_STATUS, the flush), on a link that sends (to nowhere) and whose clock advances one
frame period per frame, as the live companion's does; not only the poll and the samples' work.

Must not touch: ``sitl`` (the sender is a minimal fake autopilot built from the dialect, so the
benchmark measures the companion, not the simulator). The sender subprocess is always stopped.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import math
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

from companion.app import AppConfig, Companion
from companion.link import Link, LinkConfig
from companion.link.records import MS_PER_S
from companion.mavlink.dialect import mavftc
from companion.mavlink.framer import iter_packets
from companion.mavlink.identity import SITL_FLIGHT_CUSTOM_VERSION
from companion.mavlink.signing import Signer, key_from_passphrase
from companion.model import jit
from companion.model.vehicle import VehicleProfile, load_profile

MSGS_PER_FRAME = 4


class _FrameSource:
    """Pre-packed telemetry of a hover with a small wobble, as an autopilot at ``rate_hz``."""

    def __init__(self, profile: VehicleProfile, rate_hz: float, system_id: int = 1) -> None:
        self.mav = mavftc.MAVLink(None, system_id, 1)
        self.period_ms = 1000.0 / rate_hz
        self.hover_pwm = profile.omega_sq_to_pwm(profile.hover_omega_sq_rad2_s2)

    def _pack(self, msg: Any) -> bytes:
        b: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return b

    def heartbeat(self) -> bytes:
        return self._pack(mavftc.MAVLink_heartbeat_message(
            mavftc.MAV_TYPE_QUADROTOR, mavftc.MAV_AUTOPILOT_GENERIC,
            mavftc.MAV_MODE_FLAG_SAFETY_ARMED | mavftc.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,
            mavftc.MAV_STATE_ACTIVE, 3))

    def autopilot_version(self) -> bytes:
        """What the project's SITL answers a REQUEST_MESSAGE(AUTOPILOT_VERSION) with: its signature."""
        return self._pack(mavftc.MAVLink_autopilot_version_message(
            mavftc.MAV_PROTOCOL_CAPABILITY_MAVLINK2, 0, 0, 0, 0, list(SITL_FLIGHT_CUSTOM_VERSION),
            [0] * 8, [0] * 8, 0, 0, 0))

    def frame(self, i: int) -> bytes:
        t_ms = int(round(i * self.period_ms))
        t_s = t_ms / 1000.0
        w = 0.01 * math.sin(2 * math.pi * 0.5 * t_s)
        pwm = [self.hover_pwm + 5.0 * math.sin(2 * math.pi * 1.3 * t_s + k) for k in range(4)]
        return b"".join((
            self._pack(mavftc.MAVLink_attitude_message(t_ms, w, -w, 0.1, 0.0, 0.0, 0.0)),
            self._pack(mavftc.MAVLink_local_position_ned_message(t_ms, w, 0.0, -10.0 + w, 0.0, 0.0, 0.0)),
            self._pack(mavftc.MAVLink_servo_output_raw_message(
                (t_ms * 1000) & 0xFFFFFFFF, 0, int(pwm[0]), int(pwm[1]), int(pwm[2]), int(pwm[3]),
                0, 0, 0, 0)),
            self._pack(mavftc.MAVLink_actuator_output_status_message(t_ms * 1000, 15, pwm + [0.0] * 28)),
        ))


class _BytesConnection:
    """A UDP-like connection handing out pre-packed datagrams: the link's decode path is real."""

    datagrams = True  # the link treats it as UDP (whole packets per read)

    def __init__(self) -> None:
        self.mav = mavftc.MAVLink(self, 1, 191)
        self.mav.robust_parsing = True
        self.chunks: list[bytes] = []

    def recv(self, n: int = 0) -> bytes:
        return self.chunks.pop(0) if self.chunks else b""

    def select(self, timeout: float) -> bool:
        return False

    def write(self, buf: bytes) -> None:
        pass

    def close(self) -> None:
        pass


class _Pipeline:
    """One companion fed by pre-packed frames: ``run(frames)`` times each frame's per-sample work."""

    def __init__(self, profile: VehicleProfile, src: _FrameSource, link_cls: Any = Link,
                 link_config_cls: Any = LinkConfig, app_cls: Any = Companion,
                 app_config_cls: Any = AppConfig, signer: Signer | None = None,
                 files: Path | None = None, whole_round: bool = False) -> None:
        """``files``: a directory the companion writes its trace and tlog to (None: neither).
        ``whole_round``: :meth:`run` times the live loop's whole round on a link that sends, on
        a clock one frame period per frame (see the module docstring)."""
        self.conn = _BytesConnection()
        dry_run = not whole_round
        cfg = link_config_cls(dry_run=dry_run) if signer is None else link_config_cls(dry_run=dry_run,
                                                                                       signing_key=BENCH_KEY)
        self.whole_round = whole_round
        self.period_s = src.period_ms / MS_PER_S
        self.now_s = 0.0
        self.link = link_cls("bench", profile, cfg, connection=self.conn, clock=lambda: self.now_s)
        outputs: dict[str, Any] = {} if files is None else {"trace": files / "trace.csv",
                                                            "tlog": files / "companion.tlog"}
        self.app = app_cls(app_config_cls(master="bench", vehicle=profile.name, dry_run=dry_run, **outputs),
                           profile, link=self.link)
        self._signer = signer
        self.heartbeat = self.sign(src.heartbeat())
        # the SITL's heartbeat and its AUTOPILOT_VERSION (the link asks for it; a baseline link
        # that does not ask ignores it): both pipelines run the SITL's plugin
        self.conn.chunks.append(self.heartbeat + self.sign(src.autopilot_version()))
        self.app.step(timeout_s=0.0)
        self.per_sample: list[float] = []

    def sign(self, data: bytes) -> bytes:
        """``data``'s packets signed (with a signer), else ``data``."""
        signer = self._signer
        if signer is None:
            return data
        return b"".join(signer.sign(data[p.start:p.end]) for p in iter_packets(data))

    def run(self, frames: list[tuple[int, bytes]], heartbeats: bool = True) -> None:
        """``heartbeats``: add the autopilot's HEARTBEAT every 1000 frames (False: ``frames``
        carry their own, as the signed variant's, signed in order with them)."""
        conn, link, app, out = self.conn, self.link, self.app, self.per_sample
        clock = time.perf_counter
        for i, data in frames:
            conn.chunks.append(data)
            if self.whole_round:
                self.now_s = i * self.period_s
                t0 = clock()
                app.step(app.wait_s())
                out.append(clock() - t0)
            else:
                t0 = clock()
                r = link.poll(max_messages=MSGS_PER_FRAME, timeout_s=0.0)
                for s in r.samples:
                    app.process(s)
                out.append(clock() - t0)
            if heartbeats and i % 1000 == 0:
                conn.chunks.append(self.heartbeat)

    def result(self) -> dict[str, Any]:
        self.app.close()
        warm = self.per_sample[min(len(self.per_sample) // 10, 500):]
        q = statistics.quantiles(warm, n=100)
        return {"samples": len(self.per_sample), "p50_us": round(q[49] * 1e6, 1),
                "p99_us": round(q[98] * 1e6, 1), "max_us": round(max(warm) * 1e6, 1),
                "mean_us": round(statistics.fmean(warm) * 1e6, 1),
                "samples_made": self.link.stats.samples, "messages_out": self.link.stats.messages_out}


def bench_in_process(profile: VehicleProfile, n_samples: int, rate_hz: float) -> dict[str, Any]:
    src = _FrameSource(profile, rate_hz)
    pipe = _Pipeline(profile, src)
    pipe.run([(i, src.frame(i)) for i in range(n_samples)])
    return pipe.result()


#: The modules a ``--baseline`` tree supplies, in import order (each resolves its companion
#: imports to the baseline's modules loaded before it; everything else is the working tree's).
#: ``bounds`` must come along: its settings carry the severity module's enums, which the
#: classifier compares by identity.
#: A name the baseline tree does not have (a module added since) stays the working tree's; one the
#: working tree does not have (a module moved since, e.g. ``companion.mixer``) is the baseline's
#: only while the baseline's objects are built and run.
BASELINE_MODULES = ("config", "dialect", "frames", "mixer", "vehicle", "samples", "contact", "observers",
                    "severity", "rotor_lost", "supervisor", "bounds", "telemetry_schema", "telemetry",
                    "autopilot_params", "model.ardupilot_mix", "adapters.base", "adapters.mode_parking",
                    "adapters.ardupilot", "adapters.px4", "adapters.sitl", "outputs", "link.transport",
                    "link.omega", "link.streams", "link.assembly", "link.steady", "link.link", "link", "app")


def baseline_aot(directory: Path) -> ModuleType | None:
    """``directory``'s own ahead-of-time module (built by its ``mavftc-compile`` for its kernel
    sources), loaded beside the working tree's; None when it has none."""
    python = directory / ".venv" / "bin" / "python"
    if not python.exists():
        return None
    found = subprocess.run([str(python), "-c", "from companion.model.jit import aot_path; print(aot_path())"],
                           cwd=directory, capture_output=True, text=True, check=False).stdout.strip()
    path = Path(found) if found else None
    if path is None or not path.exists():
        return None
    # the init function is named after the last part of the module's name: a package of its own
    spec = importlib.util.spec_from_file_location(f"baseline_aot.{jit.AOT_MODULE_NAME}", path)
    if spec is None or spec.loader is None:
        return None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def bind_baseline_kernels(modules: dict[str, ModuleType], aot: ModuleType | None) -> None:
    """The baseline's kernel modules bind the baseline's own compiled kernels at their hot call
    sites (the working tree's ahead-of-time module has the same names with the working tree's
    signatures): its ahead-of-time function, else numba's dispatcher of its own source."""
    own = {f"companion.{n}" for n in modules}

    def fast(kernel: Any) -> Any:
        k = jit.kernel_of(kernel)
        if k is None or k.__module__ not in own:
            return jit.fast_callable(kernel)
        if aot is not None and hasattr(aot, k.symbol):
            return getattr(aot, k.symbol)
        return k.dispatcher

    for mod in modules.values():
        if getattr(mod, "fast_callable", None) is jit.fast_callable:
            mod.fast_callable = fast  # type: ignore[attr-defined]


def load_baseline(directory: Path, names: tuple[str, ...] = BASELINE_MODULES) -> dict[str, ModuleType]:
    """Import ``directory``'s copies of ``companion.<names>`` beside the working tree's."""
    current: dict[str, ModuleType | None] = {}
    for n in names:
        try:
            current[n] = importlib.import_module(f"companion.{n}")  # the working tree's, put back afterwards
        except ModuleNotFoundError:
            current[n] = None  # moved since the baseline: only the baseline has it
    out: dict[str, ModuleType] = {}
    try:
        for n in names:
            path = directory / "companion" / (n.replace(".", "/") + ".py")
            package = path.with_suffix("")
            if not path.is_file() and not package.is_dir():
                continue  # added since the baseline: both use the working tree's
            if package.is_dir():  # a package (companion.bounds): its __init__ and data files
                spec = importlib.util.spec_from_file_location(f"companion.{n}", package / "__init__.py",
                                                              submodule_search_locations=[str(package)])
            else:
                spec = importlib.util.spec_from_file_location(f"companion.{n}", path)
            if spec is None or spec.loader is None:
                raise SystemExit(f"bench: no companion/{n}.py under {directory}")
            mod = importlib.util.module_from_spec(spec)
            sys.modules[f"companion.{n}"] = mod  # the baseline's own imports resolve to its modules
            spec.loader.exec_module(mod)
            out[n] = mod
    finally:
        _restore(current)
    return out


def _restore(saved: dict[str, ModuleType | None]) -> None:
    for n, mod in saved.items():
        if mod is None:
            sys.modules.pop(f"companion.{n}", None)
        else:
            sys.modules[f"companion.{n}"] = mod


@contextlib.contextmanager
def installed(modules: dict[str, ModuleType]) -> Iterator[None]:
    """Make ``modules`` (from :func:`load_baseline`) the ``companion.*`` ones for a while.

    Build the baseline's objects inside: config loading resolves type hints through
    ``sys.modules``, which would otherwise hand the baseline the working tree's classes and enums.
    """
    saved = {n: sys.modules.get(f"companion.{n}") for n in modules}
    sys.modules.update({f"companion.{n}": m for n, m in modules.items()})
    try:
        yield
    finally:
        _restore(saved)


def bench_ab(profile: VehicleProfile, n_samples: int, rate_hz: float, baseline: Path,
             files: Path | None = None, whole_round: bool = False) -> dict[str, Any]:
    """Baseline and working tree in one process, fed the same frames in alternating chunks of 250,
    so load from other processes on a shared machine hits both alike: read the ratios.
    ``files``: a directory both write their trace and tlog under (one subdirectory each).
    ``whole_round``: each frame is a whole round of the live loop (:class:`_Pipeline`)."""
    base = load_baseline(baseline)
    bind_baseline_kernels(base, baseline_aot(baseline))
    src = _FrameSource(profile, rate_hz)
    out = {k: None if files is None else files / k for k in ("baseline", "current")}
    for d in out.values():
        if d is not None:
            d.mkdir(parents=True, exist_ok=True)
    with installed(base):
        old = _Pipeline(profile, src, base["link"].Link, base["link"].LinkConfig, base["app"].Companion,
                        base["app"].AppConfig, files=out["baseline"], whole_round=whole_round)
    new = _Pipeline(profile, src, files=out["current"], whole_round=whole_round)
    pipes = {"baseline": old, "current": new}
    frames = [(i, src.frame(i)) for i in range(n_samples)]
    for k in range(0, n_samples, 250):
        for pipe in pipes.values():
            pipe.run(frames[k:k + 250])
    res = {k: p.result() for k, p in pipes.items()}
    b, c = res["baseline"], res["current"]
    return {"baseline": b, "current": c, "ratio_p50": round(c["p50_us"] / b["p50_us"], 3),
            "ratio_p99": round(c["p99_us"] / b["p99_us"], 3),
            "ratio_mean": round(c["mean_us"] / b["mean_us"], 3)}


#: The signed variant's key (a benchmark's own: nothing is secret here)
BENCH_KEY = key_from_passphrase("bench_companion_link")


def bench_signing(profile: VehicleProfile, n_samples: int, rate_hz: float) -> dict[str, Any]:
    """Unsigned and signed pipelines of this tree in one process, fed the same frames (the signed
    one signed beforehand, as the autopilot would) in alternating chunks of 250."""
    src = _FrameSource(profile, rate_hz)
    pipes = {"unsigned": _Pipeline(profile, src),
             "signed": _Pipeline(profile, src, signer=Signer(BENCH_KEY, 0))}
    # the heartbeat every 1000 frames inside the frames, so the signed ones are signed in order
    raw = [(i, (src.heartbeat() if i % 1000 == 0 else b"") + src.frame(i)) for i in range(n_samples)]
    frames = {"unsigned": raw, "signed": [(i, pipes["signed"].sign(d)) for i, d in raw]}
    for k in range(0, n_samples, 250):
        for name, pipe in pipes.items():
            pipe.run(frames[name][k:k + 250], heartbeats=False)
    res = {k: p.result() for k, p in pipes.items()}
    u, sg = res["unsigned"], res["signed"]
    verifier = pipes["signed"].link.verifier
    assert verifier is not None
    return {"unsigned": u, "signed": sg, "verified": verifier.stats.accepted,
            "refused": verifier.stats.dropped,
            "signing_cost_p50_us": round(sg["p50_us"] - u["p50_us"], 1),
            "ratio_p50": round(sg["p50_us"] / u["p50_us"], 3)}


def run_sender(port_file: Path, rate_hz: float, seconds: float, vehicle: str) -> int:
    """Sender subprocess: bind, wait for the companion's first datagram, stream, then stop."""
    profile = load_profile(vehicle)
    src = _FrameSource(profile, rate_hz)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    sock.bind(("127.0.0.1", 0))
    port_file.write_text(str(sock.getsockname()[1]))
    sock.settimeout(10.0)
    _, peer = sock.recvfrom(65536)
    sock.setblocking(False)
    n = int(rate_hz * seconds)
    period = 1.0 / rate_hz
    start = time.monotonic()
    sent_msgs = 0
    sock.sendto(src.heartbeat(), peer)
    for i in range(n):
        target = start + i * period
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        data = src.frame(i)
        if i % int(rate_hz) == 0:
            data = src.heartbeat() + data
        sock.sendto(data, peer)
        sent_msgs += MSGS_PER_FRAME
        try:  # drain what the companion sends (heartbeats, status) so its socket never blocks
            while True:
                sock.recvfrom(65536)
        except (BlockingIOError, OSError):
            pass
    sock.close()
    print(json.dumps({"frames": n, "messages": sent_msgs, "elapsed_s": round(time.monotonic() - start, 3)}))
    return 0


def bench_udp(profile: VehicleProfile, rate_hz: float, seconds: float, tmp: Path) -> dict[str, Any]:
    port_file = tmp / "bench_sender.port"
    port_file.unlink(missing_ok=True)
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.bench_companion_link", "--send", str(port_file), "--rate", str(rate_hz),
         "--seconds", str(seconds), "--vehicle", profile.name],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 10.0
        while not port_file.exists() or not port_file.read_text():
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("benchmark sender did not start")
            time.sleep(0.02)
        port = int(port_file.read_text())
        app = Companion(AppConfig(master=f"udpout:127.0.0.1:{port}", vehicle=profile.name), profile)
        app.measure = True
        cpu0, wall0 = time.process_time(), time.monotonic()
        while proc.poll() is None:
            app.step(timeout_s=0.01)
        for _ in range(20):  # whatever is still in the socket buffer
            app.step(timeout_s=0.01)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        out, _ = proc.communicate(timeout=5)
        sent = json.loads(out.strip().splitlines()[-1])
        st = app.link.stats
        work = sorted(app.sample_work_s)
        app.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    return {
        "rate_hz": rate_hz, "frames_sent": sent["frames"], "messages_sent": sent["messages"] + int(seconds),
        "samples": st.samples, "dropped": st.dropped_samples, "gaps": st.gaps,
        "messages_per_s": round(st.messages_in / wall, 0), "cpu_fraction_of_core": round(cpu / wall, 3),
        "per_sample_p50_us": round(work[len(work) // 2] * 1e6, 1) if work else None,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench_companion_link",
                                description=__doc__.split("\n")[0])
    p.add_argument("--vehicle", default="pelican")
    p.add_argument("--samples", type=int, default=5000, help="in-process samples (default 5000)")
    p.add_argument("--rate", type=float, default=500.0, help="telemetry frame rate, Hz (default 500)")
    p.add_argument("--seconds", type=float, default=10.0, help="UDP run length (default 10)")
    p.add_argument("--skip-udp", action="store_true")
    p.add_argument("--baseline", type=Path, metavar="DIR",
                   help="A/B the in-process path against DIR's companion modules (e.g. a git worktree of "
                        "an older commit), interleaved in one process; implies --skip-udp")
    p.add_argument("--signed", action="store_true",
                   help="A/B unsigned against MAVLink 2 signed input (verified per packet) in one process; "
                        "implies --skip-udp")
    p.add_argument("--files", action="store_true",
                   help="with --baseline: both write their trace and tlog (to a temporary directory)")
    p.add_argument("--whole-round", action="store_true",
                   help="with --baseline: time the live loop's whole round (wait_s + step, sending on) "
                        "per frame, not only the poll and the samples' work")
    p.add_argument("--send", type=Path, metavar="PORTFILE", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.send is not None:
        return run_sender(args.send, args.rate, args.seconds, args.vehicle)
    profile = load_profile(args.vehicle)
    if args.baseline is not None:
        with tempfile.TemporaryDirectory() as tmp:
            res = bench_ab(profile, args.samples, args.rate, args.baseline,
                           Path(tmp) if args.files else None, args.whole_round)
        print(json.dumps(res), flush=True)
        return 0
    if args.signed:
        print(json.dumps(bench_signing(profile, args.samples, args.rate)), flush=True)
        return 0
    result: dict[str, Any] = {"in_process": bench_in_process(profile, args.samples, args.rate)}
    print(json.dumps(result["in_process"]), flush=True)
    if not args.skip_udp:
        with tempfile.TemporaryDirectory() as tmp:
            result["udp"] = bench_udp(profile, args.rate, args.seconds, Path(tmp))
        print(json.dumps(result["udp"]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
