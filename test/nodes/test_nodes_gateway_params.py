"""The EPICS gateway's view of the supervisor's parameters takes the newest event only: an older
/parameter_events sample delivered after a newer one (a DDS repair) must not take a PV back (CI,
2026-12-20: SP:REQ went back from the accepted 62.5 to the declared 61.35)."""
from __future__ import annotations

from types import SimpleNamespace

from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterType, ParameterValue

from rfgun_ros.nodes.epics_gateway import EpicsGateway


def _event(node: str, name: str, value: float, new: bool = False) -> ParameterEvent:
    p = Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))
    return ParameterEvent(node=node, new_parameters=[p] if new else [], changed_parameters=[] if new else [p])


def _gateway():
    posted: list[dict] = []
    gw = SimpleNamespace(supervisor="/supervisor", param_pvs={"setpoint_degC": ["RFGUN:SP:REQ"]},
                         param_event_ns={}, stale_param_events=0, _post_params=posted.append)
    return gw, posted


def test_an_older_event_after_a_newer_one_is_dropped():
    gw, posted = _gateway()
    EpicsGateway._on_param_event(gw, _event("/supervisor", "setpoint_degC", 62.5), {"source_timestamp": 2_000})
    # the declared value, sent first, repaired and delivered last
    EpicsGateway._on_param_event(gw, _event("/supervisor", "setpoint_degC", 61.35, new=True), {"source_timestamp": 1_000})
    EpicsGateway._on_param_event(gw, _event("/supervisor", "setpoint_degC", 63.0), {"source_timestamp": 3_000})
    assert posted == [{"setpoint_degC": 62.5}, {}, {"setpoint_degC": 63.0}]
    assert gw.stale_param_events == 1


def test_in_order_events_and_other_nodes():
    """The control: events in order are all applied; another node's events are not the supervisor's."""
    gw, posted = _gateway()
    EpicsGateway._on_param_event(gw, _event("/supervisor", "setpoint_degC", 61.35, new=True), {"source_timestamp": 1_000})
    EpicsGateway._on_param_event(gw, _event("/pid_controller", "setpoint_degC", 70.0), {"source_timestamp": 5_000})
    EpicsGateway._on_param_event(gw, _event("/supervisor", "setpoint_degC", 62.5), {"source_timestamp": 2_000})
    assert posted == [{"setpoint_degC": 61.35}, {"setpoint_degC": 62.5}] and gw.stale_param_events == 0
