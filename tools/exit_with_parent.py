"""``python -m tools.exit_with_parent PARENT_PID -- CMD [ARG ...]``: run CMD so that it is sent
SIGTERM when its parent goes away, however that happens (a SIGKILL included).

Owns: the launcher a pair's children are started through (:class:`tools.pair_processes.ChildProcess`).
The children run in their own session, so a signal to the parent's process group (a terminal's
Ctrl-C, a CI job killing its group) does not reach them, and a parent killed outright (SIGKILL,
the OOM killer) runs no clean-up of its own: without this they would keep flying and sending. On
Linux the launcher asks the kernel for the parent-death signal (``prctl(PR_SET_PDEATHSIG)``, kept
across ``exec``), checks that the parent is still the one it was started by (it may have died in
between), then replaces itself with CMD: same pid, nothing left running between the two. Elsewhere
it only execs CMD. Must not touch: what CMD does.

The kernel sends the signal when the *thread* that started the child ends, not only the process:
start children from a thread that outlives them (the main thread, or a thread that stops them
before it returns, as :func:`tools.pair.run_pair` does).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

#: prctl(2) option: the signal this process gets when its parent (thread) ends
PR_SET_PDEATHSIG = 1
#: exit status when the parent was already gone before CMD started (as a shell's 128 + SIGTERM)
PARENT_GONE_EXIT = 128 + int(signal.SIGTERM)


class LauncherUsageError(ValueError):
    """The command line is not ``PARENT_PID -- CMD [ARG ...]``."""


def parse(argv: list[str]) -> tuple[int, list[str]]:
    """``(parent_pid, cmd)`` from ``PARENT_PID -- CMD [ARG ...]``; :class:`LauncherUsageError`
    names what is wrong."""
    if len(argv) < 3 or argv[1] != "--":
        raise LauncherUsageError(f"usage: PARENT_PID -- CMD [ARG ...], got {argv!r}")
    try:
        parent_pid = int(argv[0])
    except ValueError:
        raise LauncherUsageError(f"PARENT_PID must be an integer, got {argv[0]!r}") from None
    if parent_pid <= 1:
        raise LauncherUsageError(f"PARENT_PID must be a real parent's pid (> 1), got {parent_pid}")
    return parent_pid, argv[2:]


def exit_with_parent(sig: int = int(signal.SIGTERM)) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent ends; False where it
    cannot (not Linux)."""
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, ctypes.c_ulong(sig), 0, 0, 0) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"prctl(PR_SET_PDEATHSIG): {os.strerror(err)}")
    return True


def main(argv: list[str] | None = None) -> int:
    try:
        parent_pid, cmd = parse(sys.argv[1:] if argv is None else argv)
    except LauncherUsageError as exc:
        print(f"tools.exit_with_parent: {exc}", file=sys.stderr)
        return 2
    exit_with_parent()
    if os.getppid() != parent_pid:
        return PARENT_GONE_EXIT  # the parent died before the signal was asked for: do not start
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execvp(cmd[0], cmd)
    except OSError as exc:
        print(f"tools.exit_with_parent: cannot run {cmd[0]!r}: {exc}", file=sys.stderr)
        return 127
    return 0  # not reached: execvp returns only by raising


if __name__ == "__main__":
    raise SystemExit(main())
