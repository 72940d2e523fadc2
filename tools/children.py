"""Stopping a benchmark's child process whose stdout is a pipe, and collecting what it printed.

Owns: :func:`stop_piped` only (light: the wake-floor's own child processes import it at their
start). Must not touch: what the children do. A pair's children, with their logs in files, are
:class:`tools.pair_processes.ChildProcess`.
"""

from __future__ import annotations

import subprocess

#: how long a child gets to handle SIGTERM (print its counts, close its sockets) before SIGKILL [s]
STOP_GRACE_S = 5.0


def stop_piped(proc: subprocess.Popen[str], grace_s: float = STOP_GRACE_S) -> str:
    """SIGTERM, then SIGKILL after ``grace_s``; what the child printed on its stdout."""
    proc.terminate()
    try:
        out, _ = proc.communicate(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out or ""
