"""A pair's children die with their parent, even when the parent is SIGKILLed (tools.exit_with_parent)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tools.exit_with_parent import PARENT_GONE_EXIT, LauncherUsageError, parse
from tools.pair_processes import LAUNCHER, REPO

#: how long the kernel and init may take to end and reap an orphan [s]
GONE_WITHIN_S = 10.0

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="prctl(PR_SET_PDEATHSIG) is Linux's")


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for its reaper counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rpartition(")")[2].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_parse_names_what_is_wrong() -> None:
    assert parse(["123", "--", "python", "-V"]) == (123, ["python", "-V"])
    with pytest.raises(LauncherUsageError, match="PARENT_PID must be an integer, got 'x'"):
        parse(["x", "--", "true"])
    with pytest.raises(LauncherUsageError, match="usage"):
        parse(["123", "true"])
    with pytest.raises(LauncherUsageError, match="> 1"):
        parse(["1", "--", "true"])


@linux_only
def test_a_child_whose_parent_is_already_gone_does_not_start(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    r = subprocess.run([sys.executable, str(LAUNCHER), str(os.getpid() + 10_000_000), "--", sys.executable,
                        "-c", f"open({str(marker)!r}, 'w').close()"], capture_output=True, timeout=30)
    assert r.returncode == PARENT_GONE_EXIT
    assert not marker.exists()


@linux_only
def test_a_childprocess_ends_when_its_parent_is_killed(tmp_path: Path) -> None:
    # The parent: starts a long-sleeping child the way a pair run does, says its pid, then waits.
    parent_src = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "from tools.pair_processes import ChildProcess\n"
        "c = ChildProcess('sleeper', [sys.executable, '-c', 'import time; time.sleep(120)'],\n"
        f"                 Path({str(tmp_path)!r}))\n"
        "print(c.pid, flush=True)\n"
        "time.sleep(120)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", parent_src], cwd=REPO, stdout=subprocess.PIPE, text=True,
                              env=dict(os.environ, PYTHONPATH=str(REPO)))
    child_pid = 0
    try:
        assert parent.stdout is not None
        child_pid = int(parent.stdout.readline())
        deadline = time.monotonic() + GONE_WITHIN_S
        # until the launcher has become the command (its own command line names the launcher)
        while str(LAUNCHER) in Path(f"/proc/{child_pid}/cmdline").read_bytes().decode(errors="replace"):
            assert time.monotonic() < deadline, "the launcher never became the child's command"
            time.sleep(0.02)
        assert _alive(child_pid)
        parent.kill()  # no clean-up of its own runs
        parent.wait(timeout=10)
        deadline = time.monotonic() + GONE_WITHIN_S
        while _alive(child_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(child_pid), "the child outlived its SIGKILLed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(timeout=10)
        if child_pid and _alive(child_pid):
            os.kill(child_pid, signal.SIGKILL)
