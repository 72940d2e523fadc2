"""Child processes of a pair run: starting them, watching them, stopping them whatever happens.

Owns: the child-process wrapper (own session, tied to our life, stdout/stderr in files, SIGTERM
then SIGKILL), the free-port helper, and the watchdogs a pair run needs (the companion's start-up,
crash, hang, the wall-clock budget), which raise :class:`PairError` / :class:`PairTimeout` naming
the process and quoting its log; :class:`PairRun`, the record of what was started and how it
ended. Wall time is used here only. Must not touch: what the processes compute, the
records they write (:mod:`tools.pair_records` reads those), or the report.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from tools.pair_inputs import PairConfig

#: the checkout the children run from (their ``PYTHONPATH`` and working directory)
REPO = Path(__file__).resolve().parents[1]

#: the launcher that ties a child's life to ours (:mod:`tools.exit_with_parent`)
LAUNCHER = Path(__file__).resolve().with_name("exit_with_parent.py")
#: how long the companion may take to import pymavlink/numpy and write its ``start`` event
START_TIMEOUT_S = 30.0
#: how often the watchdogs look at the children and their files [wall s]
START_POLL_S = 0.05
WATCH_POLL_S = 0.1
#: how long a child gets to handle SIGTERM (flush and close its files) before SIGKILL
STOP_GRACE_S = 5.0
#: lines of a child's log quoted in an error
LOG_TAIL_LINES = 12


class PairError(RuntimeError):
    """One of the two processes crashed, hung or could not start; names it and quotes its log."""

    def __init__(self, process: str, reason: str, log_tail: list[str] | None = None) -> None:
        self.process = process
        self.reason = reason
        self.log_tail = list(log_tail or [])
        tail = "\n".join(f"    {line}" for line in self.log_tail) or "    (nothing)"
        super().__init__(f"{process}: {reason}\n  last lines of the {process}'s stderr:\n{tail}")


def rejected_flag(log_tail: list[str], flags: tuple[str, ...]) -> str | None:
    """The first of ``flags`` a process's argparse refused (``unrecognized arguments: ...``), if any."""
    for line in log_tail:
        if "unrecognized arguments" in line:
            return next((f for f in flags if f in line), None)
    return None


class PairTimeout(PairError, TimeoutError):
    """The run did not finish within its wall-clock budget, or a process stopped making progress."""


@dataclass
class PairRun:
    """What a run did: paths, exit codes, wall time, and the failure if there was one."""

    config: PairConfig
    scenario_path: Path
    duration_s: float
    port: int = 0
    sitl_rc: int | None = None
    companion_rc: int | None = None
    wall_s: float = 0.0
    error: PairError | None = None
    files: dict[str, Path] = field(default_factory=dict)
    #: the impairment proxy's SPEC as applied (wall-clock delays) and its per-direction counts
    chaos_spec: str | None = None
    chaos_stats: dict[str, dict[str, int]] | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def to_json(self) -> dict[str, Any]:
        c = self.config
        return {"scenario": c.scenario, "scenario_file": str(self.scenario_path),
                "strategy": c.strategy.value,
                "speedup": c.speedup, "duration_s": self.duration_s, "vehicle": c.vehicle,
                "bounds": None if c.bounds is None else str(c.bounds), "port": self.port,
                "signed": c.signing_key is not None, "chaos": c.chaos, "chaos_applied": self.chaos_spec,
                "chaos_stats": self.chaos_stats,
                "sitl_rc": self.sitl_rc, "companion_rc": self.companion_rc, "wall_s": round(self.wall_s, 2),
                "error": None if self.error is None else {"process": self.error.process,
                                                          "reason": self.error.reason,
                                                          "log_tail": self.error.log_tail},
                "files": {k: str(v) for k, v in self.files.items()}}


def free_udp_port() -> int:
    """An ephemeral port on 127.0.0.1 (bound to 0, then released; the companion binds it next)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def tail_lines(path: Path, n: int = LOG_TAIL_LINES) -> list[str]:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return []
    return [line for line in text.splitlines() if line.strip()][-n:]


def launched(cmd: list[str]) -> list[str]:
    """``cmd`` started through :mod:`tools.exit_with_parent` (SIGTERM when this process ends), by
    the launcher's path: it imports only the standard library, so it runs for any checkout's
    command (a baseline's too)."""
    return [sys.executable, str(LAUNCHER), str(os.getpid()), "--", *cmd]


class ChildProcess:
    """A child process with its stdout/stderr in files; :meth:`stop` always ends it."""

    def __init__(self, name: str, cmd: list[str], out: Path, repo: Path = REPO) -> None:
        """``repo``: the checkout it runs in (its working directory and PYTHONPATH)."""
        self.name = name
        self.cmd = cmd
        self.stdout_path = out / f"{name}.stdout.log"
        self.stderr_path = out / f"{name}.stderr.log"
        self._files: list[IO[str]] = [open(self.stdout_path, "w"), open(self.stderr_path, "w")]  # noqa: SIM115
        env = dict(os.environ, PYTHONPATH=str(repo), PYTHONUNBUFFERED="1")
        # Own session: a Ctrl-C in the terminal reaches only us, and we stop the children in order
        # (SIGTERM lets each flush and close its files). Started through the launcher, so a parent
        # killed outright (SIGKILL) still takes them with it.
        self.popen = subprocess.Popen(launched(cmd), cwd=repo, env=env, stdout=self._files[0],
                                      stderr=self._files[1], start_new_session=True)

    @property
    def pid(self) -> int:
        return int(self.popen.pid)

    def poll(self) -> int | None:
        return self.popen.poll()

    def stderr_tail(self, n: int = LOG_TAIL_LINES) -> list[str]:
        return tail_lines(self.stderr_path, n) or tail_lines(self.stdout_path, n)

    def stop(self, grace_s: float = STOP_GRACE_S) -> int:
        p = self.popen
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.send_signal(signal.SIGCONT)  # a stopped (SIGSTOP) process must run to handle SIGTERM
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=grace_s)
        for f in self._files:
            f.close()
        return int(p.returncode)


def output_size(paths: list[Path]) -> int:
    total = 0
    for p in paths:
        try:
            total += p.stat().st_size
        except OSError:
            pass
    return total


def last_event(path: Path) -> dict[str, Any] | None:
    lines = tail_lines(path, 1)
    if not lines:
        return None
    try:
        ev = json.loads(lines[-1])
    except json.JSONDecodeError:
        return None
    return ev if isinstance(ev, dict) else None


def wait_companion_started(comp: ChildProcess, events: Path) -> None:
    """Until the companion's ``start`` event: it listens before the SITL's first frame."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while output_size([events]) == 0:
        rc = comp.poll()
        if rc is not None:
            raise PairError("companion", f"exited with code {rc} during start-up", comp.stderr_tail())
        if time.monotonic() > deadline:
            raise PairTimeout("companion", f"wrote no start event within {START_TIMEOUT_S:g} s",
                              comp.stderr_tail())
        time.sleep(START_POLL_S)


def watch_pair(comp: ChildProcess, sitl: ChildProcess, events: Path, trace: Path, stall_s: float,
               deadline: float, budget_s: float) -> None:
    """Until the SITL ends its --duration: crash → PairError; no progress/timeout → PairTimeout.

    Progress is new bytes in the companion's events or trace; ``deadline`` is on ``time.monotonic``.
    """
    watched = [events, trace]
    size = output_size(watched)
    progress_at = time.monotonic()
    while True:
        rc = sitl.poll()
        if rc is not None:
            if rc != 0:
                raise PairError("sitl", f"exited with code {rc}", sitl.stderr_tail())
            return
        rc = comp.poll()
        if rc is not None:
            raise PairError("companion", f"exited with code {rc} while the SITL was running",
                            comp.stderr_tail())
        now = time.monotonic()
        new_size = output_size(watched)
        if new_size != size:
            size, progress_at = new_size, now
        elif now - progress_at > stall_s:
            last = last_event(events) or {}
            if last.get("type") == "link" and last.get("state") == "lost":
                raise PairTimeout("sitl", f"hung: no telemetry for {now - progress_at:.0f} s "
                                  "(the companion reports the link lost)", sitl.stderr_tail())
            raise PairTimeout("companion", f"hung: no new events or trace rows for {now - progress_at:.0f} s",
                              comp.stderr_tail())
        if now > deadline:
            raise PairTimeout("sitl", f"still running after the {budget_s:.0f} s "
                              "wall-clock budget (--timeout)", sitl.stderr_tail())
        time.sleep(WATCH_POLL_S)


__all__ = [
    "REPO", "ChildProcess", "PairError", "PairRun", "PairTimeout", "free_udp_port", "rejected_flag",
    "tail_lines",
    "wait_companion_started", "watch_pair",
]
