"""Test harness for the SITL autopilot over real UDP on 127.0.0.1 (ephemeral ports only).

Owns: starting/stopping ``python -m sitl serve`` processes (always stopped, also on failure)
and a small pymavlink client that waits on the vehicle's clock (``time_boot_ms``), not on sleeps.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from companion.mavlink.connection import open_connection
from companion.mavlink.dialect import mavftc

REPO = Path(__file__).resolve().parents[2]
C = mavftc


class Client:
    """A ground station / companion on its own ephemeral UDP port (``udpin:127.0.0.1:0``)."""

    def __init__(self, sysid: int = 255, compid: int = 190) -> None:
        self.conn = open_connection("udpin:127.0.0.1:0", sysid, compid, autoreconnect=False)
        self.port = int(self.conn.port.getsockname()[1])
        self.time_boot_ms = 0
        self.texts: list[str] = []
        self.seen: list[Any] = []
        self.keep: set[str] = set()

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    @property
    def mav(self) -> Any:
        return self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def recv(self, timeout_s: float = 1.0) -> Any:
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is None:
            return None
        t = m.get_type()
        if t == "STATUSTEXT":
            self.texts.append(m.text)
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None and t in ("ATTITUDE", "LOCAL_POSITION_NED", "SYSTEM_TIME", "GLOBAL_POSITION_INT"):
            self.time_boot_ms = max(self.time_boot_ms, int(tb))
        if t in self.keep:
            self.seen.append(m)
        return m

    def wait(self, pred: Callable[[Any], bool], wall_timeout_s: float = 20.0, what: str = "") -> Any:
        end = time.monotonic() + wall_timeout_s
        while time.monotonic() < end:
            m = self.recv(0.5)
            if m is not None and pred(m):
                return m
        raise TimeoutError(f"timed out waiting for {what or pred}; texts: {self.texts[-10:]}")

    def wait_type(self, mtype: str, cond: Callable[[Any], bool] = lambda m: True,
                  wall_timeout_s: float = 20.0) -> Any:
        return self.wait(lambda m: m.get_type() == mtype and cond(m), wall_timeout_s, mtype)

    def wait_sim(self, seconds: float, wall_timeout_s: float = 30.0) -> None:
        """Let ``seconds`` of vehicle time pass (needs a time-stamped stream)."""
        self.wait_type("ATTITUDE", wall_timeout_s=5.0)
        t0 = self.time_boot_ms
        self.wait(lambda m: self.time_boot_ms - t0 >= seconds * 1000.0, wall_timeout_s, f"{seconds} sim s")

    def heartbeat(self) -> Any:
        m = self.wait_type("HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1)
        return m

    def command(self, cmd: int, *params: float, confirmation: int = 0, target: tuple[int, int] = (1, 1),
                wait_ack: bool = True, retries: int = 4) -> Any:
        """COMMAND_LONG with the command protocol's retransmission (confirmation + 1 per retry).

        Retrying matters here: at high speedup a pure-Python client can fall behind the
        telemetry and the kernel drops datagrams (possibly the ACK) from its full socket buffer.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        for attempt in range(retries + 1):
            self.mav.command_long_send(target[0], target[1], cmd, confirmation + attempt, *p)
            if not wait_ack:
                return None
            try:
                return self.wait_type("COMMAND_ACK", lambda m: m.command == cmd, wall_timeout_s=1.5)
            except TimeoutError:
                continue
        raise TimeoutError(f"no COMMAND_ACK for {cmd} after {retries + 1} attempts")

    def command_int(self, cmd: int, frame: int, p1: float = 0, p2: float = 0, p3: float = 0, p4: float = 0,
                    x: int = 0, y: int = 0, z: float = 0.0) -> Any:
        self.mav.command_int_send(1, 1, frame, cmd, 0, 0, p1, p2, p3, p4, x, y, z)
        return self.wait_type("COMMAND_ACK", lambda m: m.command == cmd, wall_timeout_s=5.0)

    def set_interval(self, msg_id: int, hz: float) -> Any:
        us = -1 if hz == 0 else (0 if math.isnan(hz) else 1e6 / hz)
        return self.command(C.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, us)

    def quiet(self, hz: float = 25.0) -> None:
        """Lower the 100 Hz streams so the (slow, pure-Python) test client keeps up at high speedup."""
        for m in (C.MAVLINK_MSG_ID_ATTITUDE, C.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                  C.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW):
            assert self.set_interval(m, hz).result == C.MAV_RESULT_ACCEPTED
        for m in (C.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            assert self.set_interval(m, 0).result == C.MAV_RESULT_ACCEPTED

    def param_set(self, name: str, value: float, ptype: int = C.MAV_PARAM_TYPE_REAL32) -> Any:
        self.mav.param_set_send(1, 1, name.encode(), value, ptype)
        return self.wait_type("PARAM_VALUE", lambda m: m.param_id == name, wall_timeout_s=5.0)

    def param_get(self, name: str) -> Any:
        self.mav.param_request_read_send(1, 1, name.encode(), -1)
        return self.wait_type("PARAM_VALUE", lambda m: m.param_id == name, wall_timeout_s=5.0)

    def takeoff(self, alt_m: float = 10.0) -> None:
        assert self.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == C.MAV_RESULT_ACCEPTED
        ack = self.command(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m)
        assert ack.result == C.MAV_RESULT_ACCEPTED
        self.wait(lambda m: "Takeoff complete" in self.texts, 30.0, "takeoff complete")


def sitl_cmd(outs: list[str], speedup: float = 20.0, extra: tuple[str, ...] = ()) -> list[str]:
    cmd = [sys.executable, "-m", "sitl", "serve", "--speedup", str(speedup)]
    for o in outs:
        cmd += ["--out", o]
    return cmd + list(extra)


@contextmanager
def sitl_process(outs: list[str], speedup: float = 20.0, extra: tuple[str, ...] = ()) -> Iterator[Any]:
    """A ``python -m sitl serve`` process, terminated (then killed) when the block exits."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(sitl_cmd(outs, speedup, extra), cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield proc
    finally:
        stop_process(proc)


def stop_process(proc: subprocess.Popen[Any]) -> str:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    if proc.stdout is None or proc.stdout.closed:
        return ""  # stopped before: its output went to that caller
    out = proc.stdout.read()
    proc.stdout.close()
    return out or ""
