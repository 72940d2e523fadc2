"""MAVProxy (headless) relaying between the SITL autopilot and a pymavlink client."""

from __future__ import annotations

import json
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


needs_mavproxy = pytest.mark.skipif(not MAVPROXY.exists() and shutil.which("mavproxy.py") is None,
                                    reason="MAVProxy not installed")
PASSPHRASE = "mavftc-mavproxy-signing-test"  # one word: MAVProxy takes the first word only


def _fly_through_mavproxy(tmp_path: Path, sitl_extra: tuple[str, ...] = (),
                          proxy_extra: tuple[str, ...] = ()) -> str:
    """Take off, land and read a parameter through MAVProxy; returns the SITL's output."""
    client = Client()
    p_master = free_udp_port()
    exe = str(MAVPROXY) if MAVPROXY.exists() else str(shutil.which("mavproxy.py"))
    proxy = None
    try:
        with sitl_process([f"udpout:127.0.0.1:{p_master}"], speedup=5.0, extra=sitl_extra) as sitl:
            proxy = subprocess.Popen(
                [sys.executable, exe, f"--master=udpin:127.0.0.1:{p_master}", f"--out={client.url}",
                 "--daemon", "--non-interactive", "--nowait", "--no-state", f"--state-basedir={tmp_path}",
                 *proxy_extra],
                cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(REPO), MAVLINK20="1", HOME=str(tmp_path)),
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
            return stop_process(sitl)
    finally:
        if proxy is not None:
            stop_process(proxy)
        client.close()


@needs_mavproxy
def test_mavproxy_relays_telemetry_and_commands(tmp_path: Path) -> None:
    _fly_through_mavproxy(tmp_path)


@needs_mavproxy
def test_mavproxy_with_its_signing_module_relays_the_signed_sitl(tmp_path: Path) -> None:
    """MAVProxy's ``signing key PASSPHRASE`` (SHA-256 of it, as the SITL derives it) on its master
    link: it verifies what the signed SITL sends and signs what it forwards from the (unsigned)
    client, which the SITL would otherwise drop."""
    key_file = tmp_path / "key.txt"
    key_file.write_text(PASSPHRASE)
    stats = tmp_path / "stats.json"
    out = _fly_through_mavproxy(tmp_path, ("--signing-key", str(key_file), "--stats-json", str(stats)),
                                (f"--cmd=signing key {PASSPHRASE}",))
    assert PASSPHRASE not in out
    st = json.loads(stats.read_text())
    assert st["signing_accepted"] > 0 and st["commands_executed"] > 0
