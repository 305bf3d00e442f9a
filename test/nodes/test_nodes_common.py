"""SensorGuard and the fault-spec parsing helpers (rfgun_ros/nodes/common.py): the rules of docs/faults.md."""

import math

from rfgun_ros.nodes.common import SensorGuard


def _run(guard: SensorGuard, readings):
    """Feed ``readings`` (value or None = no message; variance 1e-6) at t = 0, 1, 2, ... s;
    returns the list of accepted flags."""
    ok = []
    for k, v in enumerate(readings):
        raw = {} if v is None else {"t_g": v, "t_g_var": 1e-6}
        ok.append(math.isfinite(guard.check(float(k), raw)["t_g"]))
    return ok


def test_each_kind_counted_once_per_bad_tick():
    g = SensorGuard(["t_g"], lo_degC=-50.0, hi_degC=200.0, frozen_ticks=3)
    readings = [61.0, 61.1, float("nan"), float("inf"), 61.2, 250.0, -60.0, 61.3, None, None, 61.4,
                62.0, 62.0, 62.0, 62.0, 61.5]
    ok = _run(g, readings)
    assert ok == [True, True, False, False, True, False, False, True, False, False, True,
                  True, True, False, False, True]
    assert g.counts == {"t_g_missing": 2, "t_g_nonfinite": 2, "t_g_range": 2, "t_g_frozen": 2}
    assert g.unconnected == {"t_g": 0}
    assert g.bad_since == {}


def test_noise_free_sensor_may_repeat():
    g = SensorGuard(["t_g"], frozen_ticks=3)
    for k in range(10):
        assert g.check(float(k), {"t_g": 61.0, "t_g_var": 0.0})["t_g"] == 61.0
    assert sum(g.counts.values()) == 0


def test_not_yet_connected_is_not_a_dropout():
    """A restarted controller whose T_g subscription is matched later than the others: the ticks
    before the first T_g message are rejected (the command is held) but are not sensor faults."""
    g = SensorGuard(["t_g"], frozen_ticks=0)
    ok = _run(g, [None] * 7 + [61.0, None, 61.0])
    assert ok == [False] * 7 + [True, False, True]
    assert g.unconnected == {"t_g": 7}
    assert g.counts["t_g_missing"] == 1
    assert sum(g.counts.values()) == 1


def test_bad_since_and_level():
    g = SensorGuard(["t_g"], frozen_ticks=0)
    _run(g, [61.0] + [float("nan")] * 25)
    assert g.bad_since == {"t_g": 1.0}
    assert g.level(4.0, warn_s=3.0, error_s=20.0)[0] == 1
    assert g.level(2.0, warn_s=3.0, error_s=20.0)[0] == 0
    assert g.level(21.0, warn_s=3.0, error_s=20.0)[0] == 2
    g.check(26.0, {"t_g": 61.0, "t_g_var": 1e-6})
    assert g.level(26.0, 3.0, 20.0) == (0, "all sensors valid")


def test_fault_window_specs_parse_and_name_the_bad_entry():
    from rfgun_ros.nodes.common import parsed_by
    from rfgun_ros.nodes.mpc_controller import parse_solver_faults
    from rfgun_ros.nodes.plant_sim import parse_valve_faults
    assert parse_solver_faults(" 150:160 ; 300:305.5") == [(150.0, 160.0), (300.0, 305.5)]
    assert parse_valve_faults("stuck:1:2;stuck_hidden:3:4") == [(1.0, 2.0, False), (3.0, 4.0, True)]
    check = parsed_by(parse_solver_faults, "start_s:end_s[;...]")
    assert check("") is None and check("1:2") is None
    assert check(5) == "expected a string start_s:end_s[;...]"
    assert check("1:2:3") == "solver_faults entry '1:2:3': expected start_s:end_s"
    assert check("9:3") == "solver_faults entry '9:3': expected 0 <= start_s < end_s (s)"
    assert check("a:b") == "solver_faults entry 'a:b': start_s/end_s must be numbers in s"
    assert check("1:inf") == "solver_faults entry '1:inf': expected 0 <= start_s < end_s (s)"


def test_the_change_hook_sees_the_new_values(ros_env):
    """ParamNode.on_params_changed runs after the values are set (it ran in the on-set callback,
    where p() still gave the old value: a PID gain change took effect one change late); a refused
    change does not call it."""
    import rclpy
    from rclpy.parameter import Parameter
    from rfgun_ros.nodes.common import Param, ParamNode, positive

    seen: list[float] = []

    class Hooked(ParamNode):
        PARAMS = {"gain_per_K": Param(1.0, "a gain, 1/K", positive)}

        def on_params_changed(self, names) -> None:
            seen.append(self.p("gain_per_K"))

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        node = Hooked("hooked", context=ctx)
        assert node.set_parameters([Parameter("gain_per_K", value=2.0)])[0].successful
        assert not node.set_parameters([Parameter("gain_per_K", value=-1.0)])[0].successful
        assert node.set_parameters([Parameter("gain_per_K", value=3.0)])[0].successful
        assert seen == [2.0, 3.0]
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_nodes_load_the_shipped_dds_profile_unless_one_is_set():
    """``use_dds_profile``: the shipped config/fastdds.xml (a Fast DDS profile whose default writer
    has a heartbeat shorter than Fast DDS's 3 s) when the variable is unset or empty; a profile set
    by the user is kept."""
    import xml.etree.ElementTree as ET

    from rfgun_ros.nodes.common import DDS_PROFILE_VAR, use_dds_profile
    env = {}
    use_dds_profile(env)
    root = ET.parse(env[DDS_PROFILE_VAR]).getroot()
    ns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    (writer,) = root.iterfind("f:data_writer", ns)
    assert writer.get("is_default_profile") == "true"
    hb = writer.find("f:times/f:heartbeatPeriod", ns)
    period_s = int(hb.find("f:sec", ns).text) + int(hb.find("f:nanosec", ns).text) * 1e-9
    assert 0.0 < period_s < 3.0, period_s
    env = {DDS_PROFILE_VAR: ""}
    use_dds_profile(env)
    assert env[DDS_PROFILE_VAR].endswith("fastdds.xml")
    env = {DDS_PROFILE_VAR: "/etc/facility/dds.xml"}
    use_dds_profile(env)
    assert env == {DDS_PROFILE_VAR: "/etc/facility/dds.xml"}


def test_a_tick_older_than_the_kept_set_points_is_not_ours():
    """``ControllerNode.ours`` (lockstep): a tick whose set point named this node, or named no
    commander, is ours; one named for another commander is not; and one older than every set point
    still kept (the last 8) is stale, not ours -- an inactive MPC's backlog that completes after the
    supervisor switched to it must not become its first active tick (it handed over from a state 9
    ticks old once, on a loaded host)."""
    from types import SimpleNamespace

    from rfgun_ros import topics
    from rfgun_ros.nodes.common import ControllerNode
    S = 1_000_000_000
    me = "mpc_controller"
    other = next(c for c in topics.COMMANDERS if c != me)
    node = SimpleNamespace(sampled=False, get_name=lambda: me,
                           named={k * S: (other if k < 1156 else me) for k in range(1149, 1157)})
    assert ControllerNode.ours(node, 1156 * S)
    assert not ControllerNode.ours(node, 1150 * S)
    assert not ControllerNode.ours(node, 1147 * S)           # forgotten: stale
    node.named = {1156 * S: me}
    assert ControllerNode.ours(node, 1157 * S)               # newer than every kept one (not yet seen)
    node.named = {}
    assert ControllerNode.ours(node, 3 * S)                  # no set point source that names commanders
