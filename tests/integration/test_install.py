"""The project as a user gets it: a wheel, installed outside the checkout, and its commands.

Builds the wheel from a copy of the packaged sources (``pip wheel --no-deps
--no-build-isolation``: this environment's setuptools, no network), installs it with ``pip install
--no-deps --target DIR``, and runs the console scripts from a working directory outside the
checkout with ``PYTHONPATH=DIR``: every ``--help``, and one short offline flight of a shipped
scenario, which needs the package data (scenarios, vehicle profiles, bounds, the dialect XML) to
be in the wheel. The dependencies (numpy, pymavlink, ...) come from this environment. Each
command runs with ``PYTHONVERBOSE``, so the interpreter names the file of every module it
imports: the project's modules must all come from DIR, none from the checkout (an editable
install of the checkout is on this environment's path too).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("sitl", "companion", "tools")
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
SCRIPTS = tuple(PYPROJECT["project"]["scripts"])
BUILD_TIMEOUT_S = 300
COMMAND_TIMEOUT_S = 300
#: a verbose interpreter's line for a module it loaded from a file: "# code object from '/p/x.py'"
#: or "# /p/__pycache__/x.cpython-311.pyc matches /p/x.py"
_LOADED_FROM = re.compile(r"^# (?:code object from '?(?P<src>[^']+\.py)'?"
                          r"|\S+\.pyc matches (?P<pyc>\S+\.py))$")


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """DIR: the wheel built from the checkout's packaged files, installed with --target."""
    root = tmp_path_factory.mktemp("install")
    src = root / "src"
    src.mkdir()
    # Only what the wheel is made of: a build in the checkout would leave build/ and egg-info there.
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    wheels = root / "wheels"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels), str(src)],
                   check=True, capture_output=True, timeout=BUILD_TIMEOUT_S)
    (wheel,) = wheels.glob("mavftc-*.whl")
    target = root / "site"
    subprocess.run([*pip, "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, capture_output=True, timeout=BUILD_TIMEOUT_S)
    return target


def run_script(target: Path, name: str, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(target), PYTHONVERBOSE="1")
    return subprocess.run([str(target / "bin" / name), *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=COMMAND_TIMEOUT_S)


def is_project_module(path: Path) -> bool:
    """A file inside one of the project's top-level packages, wherever those are (a folder named
    like one of them inside another package, e.g. ``pymavlink/tools``, is not)."""
    return any(part in PACKAGES and not (Path(*path.parts[:i]) / "__init__.py").exists()
               for i, part in enumerate(path.parts[:-1]) if i > 0)


def project_module_files(verbose_stderr: str) -> list[Path]:
    """Files of the project's modules a verbose interpreter says it loaded."""
    files = []
    for line in verbose_stderr.splitlines():
        m = _LOADED_FROM.match(line)
        if m is not None and is_project_module(path := Path(m.group("src") or m.group("pyc"))):
            files.append(path)
    return files


def assert_imported_from(target: Path, verbose_stderr: str, first_module: str) -> None:
    files = project_module_files(verbose_stderr)
    assert target / first_module in files, f"{first_module} not loaded from {target}"
    outside = [f for f in files if not f.is_relative_to(target)]
    assert outside == [], f"modules loaded from outside the install: {outside[:5]}"
    assert not [f for f in files if f.is_relative_to(REPO)]


def test_the_wheel_holds_the_package_data(installed: Path) -> None:
    (wheel,) = installed.parent.glob("wheels/mavftc-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder, pattern in (("companion/model/profiles", "*.toml"), ("companion/bounds", "*.toml"),
                            ("companion/mavlink/dialect", "*.xml"), ("sitl/scenarios", "*.toml")):
        shipped = {p.relative_to(REPO).as_posix() for p in (REPO / folder).glob(pattern)}
        assert shipped and shipped <= names, f"{folder}: {sorted(shipped - names)} not in the wheel"
    assert not [n for n in names if n.startswith("tests/")]


@pytest.mark.parametrize("name", SCRIPTS)
def test_console_script_help(installed: Path, name: str, tmp_path: Path) -> None:
    r = run_script(installed, name, "--help", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith("usage:"), r.stdout[:200]
    module = PYPROJECT["project"]["scripts"][name].split(":")[0]
    assert_imported_from(installed, r.stderr, module.replace(".", "/") + ".py")


def test_console_script_exit_code_is_mains(installed: Path, tmp_path: Path) -> None:
    # sitl's run returns 2 for a scenario it cannot load (after saying so): the script exits 2
    r = run_script(installed, "mavftc-sitl", "run", "no_such_scenario", "--out", str(tmp_path / "x"),
                   cwd=tmp_path)
    assert r.returncode == 2
    assert "sitl run: bad scenario no_such_scenario" in r.stderr
    assert str(installed / "sitl" / "scenarios" / "no_such_scenario.toml") in r.stderr


def test_offline_flight_of_a_shipped_scenario(installed: Path, tmp_path: Path) -> None:
    out = tmp_path / "flight"
    r = run_script(installed, "mavftc-sitl", "run", "takeoff_land", "--duration", "2", "--no-plots",
                   "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "trace.npz").stat().st_size > 0
    assert (out / "events.csv").exists()
    assert_imported_from(installed, r.stderr, "sitl/scenario.py")
    assert_imported_from(installed, r.stderr, "companion/model/vehicle.py")
