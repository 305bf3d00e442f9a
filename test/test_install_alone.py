"""A non-editable install works **alone**: ``pip install .`` into a fresh venv that has only the
PyPI ROS wheels and the dependencies -- no editable install, no source tree on any path.

The tree is copied to a temporary directory (never built in the working tree), installed with
pip (a wheel is built: the same ``find_packages()`` and ``data_files`` as colcon's
``setup.py install``), then, with the venv's interpreter in isolated mode (``python -I``: no
PYTHONPATH, no user site, no current directory on the path) and from a directory outside any
source tree:

* every console script's module and every module of the installed package imports, and each
  ``rfgun_ros*`` module in ``sys.modules`` lies inside the venv's site-packages;
* every installed executable starts (a node with a bad parameter: one error line, exit code 2);
* the closed loop runs from the installed ``rfgun`` executable (its nodes are the installed
  modules), and its bag holds exactly what every publisher counted.

Takes about a minute (the wheels come from pip's cache after ``make venv``).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rfgun_ros.bag import bag_info
from rfgun_ros.bag.verify import check_bag

ROOT = Path(__file__).resolve().parents[1]
PKG = "rfgun_ros"
pytestmark = [pytest.mark.integration, pytest.mark.slow]

_IGNORE = shutil.ignore_patterns(".venv", "venv", ".git", "build", "install", "log", "runs", "bags",
                                 "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis", "*.mcap", "out", "dist")

#: run in the fresh venv with ``python -I``: import everything, report where it came from
PROBE = r"""
import importlib, importlib.metadata as md, json, pathlib, sys
dist = md.distribution("rfgun_ros")
eps = sorted((e.name, e.value) for e in md.entry_points(group="console_scripts") if e.value.startswith("rfgun_ros"))
for _name, value in eps:
    importlib.import_module(value.split(":")[0])
mods = sorted(str(f)[:-3].replace("/", ".").removesuffix(".__init__") for f in dist.files
              if str(f).startswith("rfgun_ros/") and str(f).endswith(".py"))
for m in mods:
    importlib.import_module(m)
loaded = {n: getattr(m, "__file__", None) for n, m in sys.modules.items() if n.split(".")[0] == "rfgun_ros"}
print(json.dumps({"entry_points": eps, "modules": mods, "loaded": loaded, "path": sys.path,
                  "isolated": sys.flags.isolated, "meta_path": [type(f).__name__ for f in sys.meta_path]}))
"""

#: a bad parameter per node: the node module imports completely, then refuses it (exit 2)
BAD_PARAM = {
    "plant_sim": ("mode:=bogus", "plant_sim.mode"),
    "llrf_emulator": ("scenario:=no_such_scenario", "no_such_scenario"),
    "pid_controller": ("frozen_ticks:=-1", "pid_controller.frozen_ticks"),
    "mpc_controller": ("frozen_ticks:=-1", "mpc_controller.frozen_ticks"),
    "mcap_recorder": ("output:=''", "mcap_recorder.output"),
    "mcap_player": ("bag:=/no/such.mcap", "/no/such.mcap"),
    "supervisor": ("mode:=bogus", "mode = 'bogus'"),
    "epics_gateway": ("pv_file:=/no/such.yaml", "/no/such.yaml"),
}


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("install_alone")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=_IGNORE)
    venv = tmp / "venv"
    base = getattr(sys, "_base_executable", sys.executable)
    subprocess.run([base, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    # a current pip builds a wheel (PEP 517) as colcon-less installs do; an old ensurepip pip
    # without `wheel` falls back to `setup.py install`, whose setup.cfg puts the scripts in
    # lib/rfgun_ros (the ament layout): either place is looked up below
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--upgrade", "pip"], capture_output=True, timeout=300)
    # --no-compile: no .pyc written at install time for the thousands of modules of the ROS wheels;
    # the modules imported below compile as they load, as in any install
    res = subprocess.run([str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check", "--no-compile",
                          "-r", str(src / "requirements-ros.txt"), str(src)],
                         capture_output=True, text=True, timeout=900, cwd=tmp)
    assert res.returncode == 0, f"pip install failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    shutil.rmtree(src)   # no source tree left to fall back on
    site = next((venv / "lib").glob("python3*/site-packages"))
    return {"tmp": tmp, "venv": venv, "py": py, "site": site}


def _exe(fresh, name: str) -> str:
    """An installed executable: venv/bin (wheel install) or venv/lib/rfgun_ros (setup.cfg layout)."""
    for d in (fresh["venv"] / "bin", fresh["venv"] / "lib" / PKG):
        if (d / name).is_file():
            return str(d / name)
    raise AssertionError(f"executable {name} not installed in {fresh['venv']}/bin or lib/{PKG}")


def _env(fresh, ros_env) -> dict:
    env = {k: v for k, v in ros_env.items() if not k.startswith("PYTHON") and k != "VIRTUAL_ENV"}
    env["AMENT_PREFIX_PATH"] = str(fresh["venv"])
    env["PATH"] = f"{fresh['venv'] / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return env


def test_no_editable_install_and_no_source_on_any_path(fresh, ros_env):
    site = fresh["site"]
    assert not [p.name for p in site.iterdir() if "editable" in p.name.lower() or p.suffix == ".egg-link"]
    assert (site / PKG / "nodes" / "__init__.py").is_file()
    probe = subprocess.run([str(fresh["py"]), "-I", "-c", PROBE], env=_env(fresh, ros_env), cwd=fresh["tmp"],
                           capture_output=True, text=True, timeout=120)
    assert probe.returncode == 0, probe.stderr[-3000:]
    doc = json.loads(probe.stdout.strip().splitlines()[-1])
    assert doc["isolated"] == 1
    assert not any(str(ROOT) in p for p in doc["path"]), doc["path"]
    assert not any("editable" in f.lower() for f in doc["meta_path"])
    assert {name for name, _ in doc["entry_points"]} == {"rfgun", *BAD_PARAM}
    assert f"{PKG}.nodes.plant_sim" in doc["modules"] and f"{PKG}.nodes" in doc["modules"]
    outside = {n: f for n, f in doc["loaded"].items() if f is None or not Path(f).is_relative_to(site)}
    assert not outside, f"modules not from the install: {outside}"
    assert set(doc["modules"]) <= set(doc["loaded"])


@pytest.mark.parametrize("exe", sorted(BAD_PARAM))
def test_every_installed_node_starts_and_refuses_a_bad_parameter(fresh, ros_env, exe):
    arg, needle = BAD_PARAM[exe]
    proc = subprocess.run([_exe(fresh, exe), "--ros-args", "-p", arg], env=_env(fresh, ros_env),
                          cwd=fresh["tmp"], capture_output=True, text=True, timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out
    assert needle in out and "Traceback" not in out, out


def test_closed_loop_from_the_installed_rfgun(fresh, ros_env, tmp_path):
    env = _env(fresh, ros_env)
    help_ = subprocess.run([_exe(fresh, "rfgun"), "--help"], env=env, cwd=tmp_path,
                           capture_output=True, text=True, timeout=60)
    assert help_.returncode == 0 and "usage: rfgun" in help_.stdout, help_.stderr
    run_dir = tmp_path / "run"
    res = subprocess.run([_exe(fresh, "rfgun"), "sim", "short", "--controller", "mpc",
                          "--run-dir", str(run_dir), "--no-plot"], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "controller mpc, scenario short:" in res.stdout
    # the nodes ran from the install: their command lines name the venv's interpreter
    params = (run_dir / "params.yaml").read_text()
    assert str(ROOT) not in params
    info = bag_info(str(run_dir / "run.mcap"))
    assert info["complete"]
    losses, published = check_bag(run_dir / "run.mcap", sorted(run_dir.glob("*.stats.json")))
    assert losses == [] and published["/clock"] == 600
