"""MAVProxy (headless) relaying between the SITL autopilot and a pymavlink client."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.sitl_harness import REPO, C, Client, sitl_process, stop_process
from tools.pair import free_udp_port

pytestmark = pytest.mark.integration

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


@pytest.mark.skipif(not MAVPROXY.exists() and shutil.which("mavproxy.py") is None,
                    reason="MAVProxy not installed")
def test_mavproxy_relays_telemetry_and_commands(tmp_path: Path) -> None:
    client = Client()
    p_master = free_udp_port()
    exe = str(MAVPROXY) if MAVPROXY.exists() else str(shutil.which("mavproxy.py"))
    proxy = None
    try:
        with sitl_process([f"udpout:127.0.0.1:{p_master}"], speedup=5.0):
            proxy = subprocess.Popen(
                [sys.executable, exe, f"--master=udpin:127.0.0.1:{p_master}", f"--out={client.url}",
                 "--daemon", "--non-interactive", "--nowait", "--no-state", f"--state-basedir={tmp_path}"],
                cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(REPO)),
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
            hb = client.heartbeat()
            assert hb.type == C.MAV_TYPE_QUADROTOR
            client.quiet()
            client.takeoff(6.0)
            pos = client.wait_type("LOCAL_POSITION_NED")
            assert abs(pos.z + 6.0) < 0.4
            assert client.command(C.MAV_CMD_NAV_LAND).result == C.MAV_RESULT_ACCEPTED
            client.wait_type("HEARTBEAT", lambda m: m.get_srcComponent() == 1
                             and not m.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED, wall_timeout_s=60.0)
            assert client.param_get("LAND_SPEED").param_value == pytest.approx(0.5)
            assert not math.isnan(client.wait_type("ATTITUDE").roll)
    finally:
        if proxy is not None:
            stop_process(proxy)
        client.close()
