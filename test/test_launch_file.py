"""launch/rfgun_sim.launch.py starts the graph of ``rfgun sim`` with the same parameters.

The static part (always runs) parses the launch file, rfgun_ros/sim_cli.py and setup.py with
``ast``: the executables, node names and parameter keys must be exactly those ``rfgun sim``
starts and writes into RUN_DIR/params.yaml (less its stats files). The dynamic part loads the
launch description with launch / launch_ros and runs only where they import.
"""
import ast
import importlib.util
from pathlib import Path

import pytest

from rfgun_ros import sim_cli

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "rfgun_sim.launch.py"
RUN_ONLY = {"stats_file"}  # per-run files of rfgun sim, not part of the graph's configuration
OPTIONAL = {"epics_gateway"}   # started on request only (launch epics_port:=PORT, rfgun sim --epics-port PORT)


def _const(node):
    return node.value if isinstance(node, ast.Constant) else None


def _call_name(call):
    f = call.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None


def _dict_keys(node):
    """The literal keys of a dict display; ``**(...)`` entries (key None: rfgun sim's extras of
    ``--timing sampled``, which the launch file does not offer) are left out."""
    return {_const(k) for k in node.keys if k is not None} if isinstance(node, ast.Dict) else set()


def launch_nodes():
    """{executable: {'name', 'params': {key: ast value}}} of every launch_ros Node(...) call."""
    out = {}
    tree = ast.parse(LAUNCH.read_text(encoding="utf-8"))
    consts = {t.id: n.value.value for n in tree.body if isinstance(n, ast.Assign)
              and isinstance(n.value, ast.Constant) for t in n.targets if isinstance(t, ast.Name)}
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and _call_name(call) == "Node":
            kw = {k.arg: k.value for k in call.keywords}
            params = {}
            for d in (kw["parameters"].elts if "parameters" in kw else []):
                assert isinstance(d, ast.Dict), "parameters must be dict literals"
                params.update({_const(k): v for k, v in zip(d.keys, d.values)})
            exe = _const(kw["executable"])
            assert exe not in out, f"{exe} started twice"
            pkg = kw["package"]
            assert (_const(pkg) if isinstance(pkg, ast.Constant) else consts.get(pkg.id)) == "rfgun_ros"
            out[exe] = {"name": _const(kw["name"]), "params": params}
    return out


def sim_graph():
    """What rfgun sim starts: {node name: module} from launcher.start(...) calls and
    CONTROLLER_MODULES, and {node name: parameter keys} from its params dict literals."""
    tree = ast.parse(Path(sim_cli.__file__).read_text(encoding="utf-8"))
    started, params = {}, {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and _call_name(node) == "start" and len(node.args) == 2:
            name, module = (_const(a) for a in node.args)
            if name is not None and module is not None:
                started[name] = module
        if isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] == ["params"]:
            for k, v in zip(node.value.keys, node.value.values):
                params[_const(k)] = _dict_keys(v)
        if isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] == ["cparams"]:
            ctrl_keys = _dict_keys(node.value)
        if (isinstance(node, ast.Call) and _call_name(node) == "update"
                and getattr(node.func.value, "id", None) == "cparams"):
            mpc_extra = _dict_keys(node.args[0])
    for key, module in sim_cli.CONTROLLER_MODULES.items():
        started[f"{key}_controller"] = module
        params[f"{key}_controller"] = ctrl_keys | (mpc_extra if key == "mpc" else set())
    return started, params


def test_same_executables_and_names_as_rfgun_sim():
    started, _ = sim_graph()
    nodes = {exe: n for exe, n in launch_nodes().items() if exe not in OPTIONAL}
    assert set(started) == {"mcap_recorder", "llrf_emulator", "supervisor", "pid_controller", "mpc_controller",
                            "plant_sim"}
    assert set(nodes) == {m.rsplit(".", 1)[1] for m in started.values()}
    assert {n["name"] for n in nodes.values()} == set(started)
    # every executable is the console script of the module rfgun sim runs
    setup = ast.parse((ROOT / "setup.py").read_text(encoding="utf-8"))
    scripts = next(ast.literal_eval(k.value)["console_scripts"] for c in ast.walk(setup)
                   if isinstance(c, ast.Call) and _call_name(c) == "setup" for k in c.keywords
                   if k.arg == "entry_points")
    entry = dict(s.replace(" ", "").split("=") for s in scripts)
    for name, module in started.items():
        exe = next(e for e, n in nodes.items() if n["name"] == name)
        assert entry[exe] == f"{module}:main"


def test_same_parameters_as_rfgun_sim():
    _, sim_params = sim_graph()
    for exe, node in launch_nodes().items():
        if exe in OPTIONAL:
            continue
        want = sim_params[node["name"]] - RUN_ONLY
        if node["name"] == "plant_sim":
            # rfgun sim starts the plant by a service call; the launch file lets it start itself
            assert _const(node["params"]["autostart"]) is True
        # the launch file writes its stats files too (BAG.stats/), for the end-of-run bag check
        assert set(node["params"]) - RUN_ONLY == want | {"use_sim_time"} - ({"use_sim_time"} if exe == "plant_sim" else set()), exe
        assert "stats_file" in node["params"], exe
        if exe == "supervisor":   # it works on the stamps of /clock (rfgun sim: use_sim_time false)
            assert _const(node["params"]["use_sim_time"]) is False
        elif exe != "plant_sim":
            assert _const(node["params"]["use_sim_time"]) is True, exe
        else:
            assert "use_sim_time" not in node["params"]


def test_parameter_keys_are_declared_by_the_nodes():
    pytest.importorskip("rclpy")
    for exe, node in launch_nodes().items():
        spec = importlib.util.find_spec(f"rfgun_ros.nodes.{exe}")
        if spec is None:  # the node is not part of this build yet
            continue
        module = importlib.import_module(f"rfgun_ros.nodes.{exe}")
        # the node classes of the module and their bases (a managed controller's lifecycle keys)
        declared = set().union(*(getattr(base, key, {}).keys() for obj in vars(module).values()
                                 if isinstance(obj, type) and obj.__module__ == module.__name__
                                 for base in obj.__mro__ for key in ("PARAMS", "SENSOR_PARAMS", "LIFECYCLE_PARAMS")))
        assert set(node["params"]) - {"use_sim_time"} <= declared, exe


def test_localhost_discovery_unless_set():
    text = LAUNCH.read_text(encoding="utf-8")
    calls = [c for c in ast.walk(ast.parse(text))
             if isinstance(c, ast.Call) and _call_name(c) == "SetEnvironmentVariable"]
    assert len(calls) == 1
    name, value = calls[0].args
    assert _const(name) == "ROS_AUTOMATIC_DISCOVERY_RANGE"
    assert _call_name(value) == "EnvironmentVariable" and _const(value.args[0]) == "ROS_AUTOMATIC_DISCOVERY_RANGE"
    assert {k.arg: _const(k.value) for k in value.keywords} == {"default_value": "LOCALHOST"}


def test_installed_by_setup_py():
    text = (ROOT / "setup.py").read_text(encoding="utf-8")
    assert "('share/' + package_name + '/launch', _files('launch/*.py'))" in text


def test_launch_description_loads():
    pytest.importorskip("launch_ros")
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument
    from launch.launch_description_sources import get_launch_description_from_python_launch_file

    ld = get_launch_description_from_python_launch_file(str(LAUNCH))
    assert isinstance(ld, LaunchDescription)
    declared = {a.name: a for a in ld.entities if isinstance(a, DeclareLaunchArgument)}
    assert declared["controller"].choices == ["pid", "mpc"]
    assert {"scenario", "bag", "mode", "rate"} <= set(declared)


def test_recorder_window_is_the_same_as_rfgun_sims():
    tree = ast.parse(LAUNCH.read_text(encoding="utf-8"))
    const = next(n.value.value for n in tree.body if isinstance(n, ast.Assign)
                 and [getattr(t, "id", None) for t in n.targets] == ["RECORDER_WINDOW_TICKS"])
    assert const == sim_cli.RECORDER_WINDOW_TICKS > 0


# ---- the EPICS gateway on request (issue #13) --------------------------------------------------------
def _declared_arguments():
    tree = ast.parse(LAUNCH.read_text(encoding="utf-8"))
    return {_const(c.args[0]): {k.arg: _const(k.value) for k in c.keywords} for c in ast.walk(tree)
            if isinstance(c, ast.Call) and _call_name(c) == "DeclareLaunchArgument"}


def test_epics_port_argument_starts_the_gateway_as_rfgun_sim_does(tmp_path):
    """``epics_port`` ('' = no gateway) and ``epics_pvs`` are launch arguments; the gateway's Node
    is created only under ``if epics_port is not None`` and gets the parameter keys of ``rfgun sim
    --epics-port`` (rfgun_ros/bridge/sim_epics.params) with the same fixed values (127.0.0.1 only,
    sim time), its executable being the console script of sim_epics.MODULE."""
    import argparse

    from rfgun_ros.bridge import sim_epics
    declared = _declared_arguments()
    assert declared["epics_port"]["default_value"] == "" and declared["epics_pvs"]["default_value"] == ""
    node = launch_nodes()["epics_gateway"]
    assert node["name"] == sim_epics.NODE
    want = sim_epics.params(argparse.Namespace(epics_port=5064, epics_pvs=None), tmp_path)[sim_epics.NODE]
    assert set(node["params"]) == set(want)
    for key in ("interfaces", "use_sim_time"):
        assert _const(node["params"][key]) == want[key], key
    # the Node(...) of the gateway sits inside `if epics_port is not None:`
    tree = ast.parse(LAUNCH.read_text(encoding="utf-8"))
    guarded = [n for n in ast.walk(tree) if isinstance(n, ast.If) and "epics_port" in ast.unparse(n.test)
               and any(isinstance(c, ast.Call) and _call_name(c) == "Node" for b in n.body for c in ast.walk(b))]
    assert len(guarded) == 1 and ast.unparse(guarded[0].test) == "epics_port is not None"
    setup = (ROOT / "setup.py").read_text(encoding="utf-8")
    assert f"'epics_gateway = {sim_epics.MODULE}:main'" in setup


@pytest.mark.parametrize("text,port", [("", None), ("  ", None), ("5064", 5064), ("65534", 65534)])
def test_epics_port_values(text, port):
    from rfgun_ros.bridge.sim_epics import launch_port
    assert launch_port(text) == port


@pytest.mark.parametrize("text", ["0", "65535", "ca", "50.5"])
def test_epics_port_refused_with_its_value(text):
    from rfgun_ros.bridge.sim_epics import launch_port
    from rfgun_ros.errors import ConfigError
    with pytest.raises(ConfigError) as ei:
        launch_port(text)
    assert str(ei.value).startswith(f"epics_port:=") and text.strip("'") in str(ei.value)
