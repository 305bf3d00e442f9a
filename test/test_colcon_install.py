"""``colcon build`` of a copy of the source tree installs the ament_python layout ROS 2 expects.

Skipped unless colcon (colcon-core + colcon-ros) is importable or on PATH. The build runs in a
temporary directory on a copy of the tree, never in the working tree. Then one installed
executable is started with PYTHONPATH = the install's site-packages and AMENT_PREFIX_PATH
including the install prefix (what ``source install/setup.bash`` gives on a Jazzy machine).
"""
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from test_install_alone import PROBE

ROOT = Path(__file__).resolve().parents[1]
EXECUTABLES = ("plant_sim", "llrf_emulator", "pid_controller", "mpc_controller", "mcap_recorder", "mcap_player",
               "epics_gateway", "supervisor", "rfgun")
PKG = "rfgun_ros"


def _colcon_cmd():
    """argv prefix running colcon, or None when it is not available."""
    exe = shutil.which("colcon")
    if exe:
        return [exe]
    if importlib.util.find_spec("colcon_core") is not None and importlib.util.find_spec("colcon_ros") is not None:
        sibling = Path(sys.executable).with_name("colcon")
        if sibling.is_file():
            return [str(sibling)]
        return [sys.executable, "-c", "import sys; from colcon_core.command import main; sys.exit(main())"]
    return None


COLCON = _colcon_cmd()
pytestmark = pytest.mark.skipif(COLCON is None, reason="colcon (colcon-core + colcon-ros) not installed")

_IGNORE = shutil.ignore_patterns(".venv", "venv", ".git", "build", "install", "log", "runs", "bags",
                                 "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis", "*.mcap", "out")


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("colcon")
    src = tmp / "src" / PKG
    shutil.copytree(ROOT, src, ignore=_IGNORE)
    env = dict(os.environ, COLCON_LOG_PATH=str(tmp / "log"))
    proc = subprocess.run(
        [*COLCON, "build", "--base-paths", str(tmp / "src"), "--build-base", str(tmp / "build"),
         "--install-base", str(tmp / "install"), "--event-handlers", "console_direct-"],
        cwd=tmp, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert f"Finished <<< {PKG}" in proc.stdout + proc.stderr
    return tmp / "install"


def _site_packages(prefix: Path) -> Path:
    found = sorted(prefix.glob("lib/python3*/site-packages"))
    assert len(found) == 1, f"expected one site-packages under {prefix}, found {found}"
    return found[0]


def _env(install: Path, ros_env) -> dict:
    prefix = install / PKG
    env = dict(ros_env)
    env["PYTHONPATH"] = str(_site_packages(prefix))
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(prefix), ros_env["AMENT_PREFIX_PATH"]])
    return env


def test_layout(install):
    prefix = install / PKG
    for name in EXECUTABLES:
        exe = prefix / "lib" / PKG / name
        assert exe.is_file(), f"{exe} not installed"
        assert os.access(exe, os.X_OK)
    assert (prefix / "share/ament_index/resource_index/packages" / PKG).is_file()
    assert (prefix / "share" / PKG / "package.xml").is_file()
    assert (prefix / "share" / PKG / "config/plant_nominal.yaml").is_file()
    for scenario in sorted((ROOT / "config/scenarios").glob("*.yaml")):
        assert (prefix / "share" / PKG / "config/scenarios" / scenario.name).is_file()
    assert (prefix / "share" / PKG / "config/scenarios/default.yaml").is_file()
    for launch in sorted((ROOT / "launch").glob("*.py")):
        assert (prefix / "share" / PKG / "launch" / launch.name).is_file()
    # the Python package itself, without the tests
    site = _site_packages(prefix)
    assert (site / PKG / "model" / "plant.py").is_file()
    assert not (site / "test").exists()


def test_installed_rfgun_runs_from_the_install(install, ros_env):
    env = _env(install, ros_env)
    exe = install / PKG / "lib" / PKG / "rfgun"
    proc = subprocess.run([str(exe), "--help"], env=env, cwd=install, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "usage: rfgun" in proc.stdout
    for sub in ("sim", "report", "bag"):
        assert sub in proc.stdout
    # every console script's module and every installed module import from the install itself:
    # this interpreter (.venv) also has the editable finder of the working tree, which would
    # supply a subpackage the install lacks -- so check where each loaded module came from
    where = subprocess.run([sys.executable, "-c", PROBE], env=env, cwd=install, capture_output=True, text=True,
                           timeout=120)
    assert where.returncode == 0, where.stderr[-3000:]
    doc = json.loads(where.stdout.strip().splitlines()[-1])
    assert f"{PKG}.nodes.plant_sim" in doc["modules"]
    outside = {n: f for n, f in doc["loaded"].items() if f is None or not Path(f).is_relative_to(install)}
    assert not outside, f"modules not from the colcon install: {outside}"


def test_installed_plant_sim_rejects_bad_parameter(install, ros_env):
    env = _env(install, ros_env)
    exe = install / PKG / "lib" / PKG / "plant_sim"
    proc = subprocess.run([str(exe), "--ros-args", "-p", "mode:=bogus"], env=env, cwd=install,
                          capture_output=True, text=True, timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out
    assert "plant_sim.mode" in out and "bogus" in out
