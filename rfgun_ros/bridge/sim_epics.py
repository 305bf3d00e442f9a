"""``rfgun sim --epics-port PORT [--epics-pvs FILE]``: start the EPICS gateway with the graph.

The few hooks rfgun_ros/sim_cli.py calls (kept here so sim_cli changes by one line per hook):
:func:`add_arguments`, :func:`validate`, :func:`params`, :func:`start`, :func:`expect`.
The gateway serves on 127.0.0.1 only (a facility runs ``ros2 run rfgun_ros epics_gateway`` with
its own parameter file to serve on other interfaces). No rclpy here.
"""
from __future__ import annotations

from pathlib import Path

from rfgun_ros import topics
from rfgun_ros.errors import ConfigError

NODE = "epics_gateway"
MODULE = "rfgun_ros.nodes.epics_gateway"


def add_arguments(p) -> None:
    p.add_argument("--epics-port", type=int, metavar="PORT",
                   help="also start epics_gateway: the gun as EPICS Channel Access PVs on 127.0.0.1, CA server "
                        "port PORT (beacons to PORT+1); clients: EPICS_CA_ADDR_LIST=127.0.0.1 "
                        "EPICS_CA_AUTO_ADDR_LIST=NO EPICS_CA_SERVER_PORT=PORT")
    p.add_argument("--epics-pvs", metavar="FILE", help="PV map for --epics-port (default config/epics_pvs.yaml)")


def validate(args) -> None:
    """Check the options (ConfigError naming the option and value) and the PV map."""
    port = getattr(args, "epics_port", None)
    pvs = getattr(args, "epics_pvs", None)
    if port is None:
        if pvs:
            raise ConfigError(f"--epics-pvs {pvs}: needs --epics-port PORT (the gateway is not started otherwise)")
        return
    if not 1 <= port <= 65534:
        raise ConfigError(f"--epics-port = {port}: expected a port 1..65534 (PORT+1 is the beacon port)")
    from rfgun_ros.bridge.signal_map import load_signal_map
    load_signal_map(pvs)


def params(args, run_dir: Path) -> dict:
    """The gateway's entry of the run's parameter file ({} without --epics-port)."""
    if getattr(args, "epics_port", None) is None:
        return {}
    return {NODE: {"server_port": int(args.epics_port), "interfaces": "127.0.0.1", "use_sim_time": True,
                   "pv_file": str(Path(args.epics_pvs).resolve()) if args.epics_pvs else "",
                   "stats_file": str(Path(run_dir) / f"{NODE}.stats.json")}}


def start(launcher, args) -> None:
    """Start the gateway process (before the plant's first tick, so it sees every tick)."""
    if getattr(args, "epics_port", None) is not None:
        launcher.start(NODE, MODULE)


def expect(args, exp_subs: dict[str, set[str]]) -> None:
    """Add the gateway's subscriptions (topics.OPTIONAL_SUBSCRIPTIONS) to those ``rfgun sim``
    waits for before tick 0: it then sees every tick from the first."""
    if getattr(args, "epics_port", None) is not None:
        for topic in topics.OPTIONAL_SUBSCRIPTIONS[NODE]:
            exp_subs.setdefault(topic, set()).add(NODE)


def launch_port(text: str) -> int | None:
    """The launch argument ``epics_port:=PORT`` ('' = no gateway) as a port, ConfigError naming
    the argument and the value otherwise (the launch file's check; same range as --epics-port)."""
    if text.strip() == "":
        return None
    try:
        port = int(text)
    except ValueError:
        raise ConfigError(f"epics_port:={text!r}: expected a port 1..65534 (PORT+1 is the beacon port) or ''") \
            from None
    if not 1 <= port <= 65534:
        raise ConfigError(f"epics_port:={port}: expected a port 1..65534 (PORT+1 is the beacon port)")
    return port
