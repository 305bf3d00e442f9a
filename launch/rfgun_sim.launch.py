"""The closed loop of ``rfgun sim`` as a ROS 2 Jazzy launch file.

    ros2 launch rfgun_ros rfgun_sim.launch.py controller:=mpc scenario:=short bag:=/tmp/run.mcap

Starts the same six nodes with the same parameter values as ``rfgun sim`` (rfgun_ros/sim_cli.py):
mcap_recorder, llrf_emulator, the supervisor (set point, modes; it activates the controller chosen
by ``controller``: pid = BACKUP, mpc = AUTO), both controllers as managed nodes (inactive until
activated) and plant_sim, all with ``use_sim_time: true`` except plant_sim (the clock master, which
publishes /clock); the plant starts by itself (``autostart: true``) once the answering nodes are
present.

How it ends (rfgun_ros.launch_logic.ShutdownPlan, tested as plain Python): when the plant has
finished its scenario the LLRF emulator and the controller are stopped, then the recorder (it
closes its bag), then the bag is compared with every publisher's counts (stats files in
``BAG.stats/``; a loss is an error line per topic) and the launch ends -- exit code 0 if the bag
is complete. A node that dies, or ends by itself before the plant is done, ends the launch at
once with a non-zero exit code. Ctrl-C ends it as usual (every node gets SIGINT; the recorder
closes its bag). Differences from ``rfgun sim``: no run directory, no summary -- run
``rfgun report BAG -o DIR`` afterwards.

``epics_port:=PORT`` also starts epics_gateway (the gun as EPICS Channel Access PVs on 127.0.0.1,
``epics_pvs:=FILE`` for another PV map), with the parameters of ``rfgun sim --epics-port PORT``
(rfgun_ros/bridge/sim_epics.py); it is stopped with the other nodes when the plant is done.

``ROS_AUTOMATIC_DISCOVERY_RANGE`` is set to LOCALHOST unless already set, so a simulation never
talks to the control-room network by accident.
"""
import os
import signal
from datetime import datetime

from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler,
                            SetEnvironmentVariable)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown, matches_action
from launch.events.process import SignalProcess
from launch.substitutions import EnvironmentVariable, LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'rfgun_ros'
CONTROLLERS = ('pid', 'mpc')
#: as rfgun sim (rfgun_ros/sim_cli.py RECORDER_WINDOW_TICKS): lockstep flow control with the recorder
RECORDER_WINDOW_TICKS = 100


class LaunchFailed(RuntimeError):
    """Raised inside the launch so that ``ros2 launch`` ends with a non-zero exit code."""


def _graph(context):
    from rfgun_ros.launch_logic import ShutdownPlan

    arg = {k: LaunchConfiguration(k).perform(context) for k in (
        'controller', 'scenario', 'bag', 'mode', 'rate', 'llrf_model', 'plant_params_file', 'mpc_variant',
        'model_params_file', 'epics_port', 'epics_pvs')}
    bag = os.path.abspath(arg['bag'])
    stats_dir = bag + '.stats'
    os.makedirs(stats_dir, exist_ok=True)
    stats = {n: os.path.join(stats_dir, f'{n}.stats.json')
             for n in ('mcap_recorder', 'llrf_emulator', 'controller', 'backup_controller', 'supervisor',
                       'plant_sim')}
    window = RECORDER_WINDOW_TICKS if arg['mode'] == 'lockstep' else 0
    try:
        rate = float(arg['rate'])
    except ValueError:
        raise LaunchFailed(f"rate:={arg['rate']!r}: expected a number (plant s per wall s)") from None
    ctrl = arg['controller']
    recorder = Node(package=PACKAGE, executable='mcap_recorder', name='mcap_recorder', output='screen',
                    parameters=[{'output': bag, 'use_sim_time': True, 'stats_file': stats['mcap_recorder']}])
    llrf = Node(package=PACKAGE, executable='llrf_emulator', name='llrf_emulator', output='screen',
                parameters=[{'scenario': arg['scenario'], 'model': arg['llrf_model'], 'use_sim_time': True,
                             'stats_file': stats['llrf_emulator']}])
    # the supervisor owns the set point and the mode: AUTO activates the MPC, BACKUP the PID
    supervisor = Node(package=PACKAGE, executable='supervisor', name='supervisor', output='screen',
                      parameters=[{'scenario': arg['scenario'], 'use_sim_time': False,
                                   'stats_file': stats['supervisor'], 'mode': 'AUTO' if ctrl == 'mpc' else 'BACKUP',
                                   'manage_controllers': True, 'operating_modes': True,
                                   'model_params_file': arg['model_params_file'] or arg['plant_params_file'],
                                   # the operating modes answer each tick after its sensors: no set
                                   # point ahead (docs/recovery.md), as in rfgun sim
                                   'setpoint_ahead': False}])
    # both controllers run as managed nodes, inactive until the supervisor activates one
    pid = Node(package=PACKAGE, executable='pid_controller', name='pid_controller', output='screen',
               parameters=[{'use_sim_time': True, 'initial_state': 'inactive', 'timing': 'lockstep',
                            'stats_file': stats['controller' if ctrl == 'pid' else 'backup_controller']}])
    # like rfgun sim, the MPC's model defaults to the plant's parameter file
    model = arg['model_params_file'] or arg['plant_params_file']
    mpc = Node(package=PACKAGE, executable='mpc_controller', name='mpc_controller', output='screen',
               parameters=[{'scenario': arg['scenario'], 'variant': arg['mpc_variant'],
                            'model_params_file': model, 'use_sim_time': True, 'initial_state': 'inactive',
                            'timing': 'lockstep',
                            'stats_file': stats['controller' if ctrl == 'mpc' else 'backup_controller']}])
    plant = Node(package=PACKAGE, executable='plant_sim', name='plant_sim', output='screen',
                 parameters=[{'scenario': arg['scenario'], 'mode': arg['mode'], 'rate_factor': rate,
                              'autostart': True, 'require_controller': True,
                              'controller_node': 'pid_controller,mpc_controller,supervisor',
                              'heater_commander': 'supervisor',
                              'plant_params_file': arg['plant_params_file'], 'stats_file': stats['plant_sim'],
                              'recorder_window_ticks': window, 'command_timing': 'tied'}])
    procs = {'mcap_recorder': recorder, 'llrf_emulator': llrf, 'supervisor': supervisor, 'pid_controller': pid,
             'mpc_controller': mpc, 'plant_sim': plant}
    # the EPICS gateway on request, as rfgun sim --epics-port PORT [--epics-pvs FILE]
    from rfgun_ros.bridge.sim_epics import launch_port
    from rfgun_ros.errors import ConfigError
    try:
        epics_port = launch_port(arg['epics_port'])
    except ConfigError as exc:
        raise LaunchFailed(str(exc)) from None
    if arg['epics_pvs'] and epics_port is None:
        raise LaunchFailed(f"epics_pvs:={arg['epics_pvs']}: needs epics_port:=PORT (the gateway is not started "
                           "otherwise)")
    if epics_port is not None:
        pvs = os.path.abspath(arg['epics_pvs']) if arg['epics_pvs'] else ''
        procs['epics_gateway'] = Node(package=PACKAGE, executable='epics_gateway', name='epics_gateway',
                                      output='screen',
                                      parameters=[{'server_port': epics_port, 'interfaces': '127.0.0.1',
                                                   'use_sim_time': True, 'pv_file': pvs,
                                                   'stats_file': os.path.join(stats_dir,
                                                                              'epics_gateway.stats.json')}])
    plan = ShutdownPlan(tuple(procs))

    def verify():
        from rfgun_ros.launcher import verify_recording
        if not verify_recording('rfgun_sim.launch.py', bag, stats.values()):
            raise LaunchFailed(f'{bag}: the bag misses published messages (error lines above)')
        print(f'rfgun_sim.launch.py: scenario complete; {bag} holds every published message', flush=True)

    def on_exit(name):
        def handler(event, ctx):
            out = []
            for act in plan.on_exit(name, event.returncode, shutting_down=ctx.is_shutdown):
                if act.kind == 'stop':
                    out += [EmitEvent(event=SignalProcess(signal_number=signal.SIGINT,
                                                          process_matcher=matches_action(procs[n])))
                            for n in act.nodes]
                elif act.kind == 'verify':
                    out += [OpaqueFunction(function=lambda _c: verify()),
                            EmitEvent(event=Shutdown(reason='scenario complete, bag closed'))]
                else:   # fail: the raise ends the launch with exit code 1 ("Caught exception in launch")
                    def fail(_c, reason=act.reason):
                        raise LaunchFailed(reason)
                    out += [OpaqueFunction(function=fail)]
            return out
        return handler

    handlers = [RegisterEventHandler(OnProcessExit(target_action=proc, on_exit=on_exit(name)))
                for name, proc in procs.items()]
    # same start order as rfgun sim: recorder first, the gateway before the plant, plant last
    gateway = [procs['epics_gateway']] if 'epics_gateway' in procs else []
    return [*handlers, recorder, llrf, supervisor, pid, mpc, *gateway, plant]


def generate_launch_description():
    args = [
        DeclareLaunchArgument('controller', default_value='mpc', choices=list(CONTROLLERS),
                              description='valve controller: pid or mpc'),
        DeclareLaunchArgument('scenario', default_value='default',
                              description='scenario name (share/rfgun_ros/config/scenarios/NAME.yaml) or YAML path'),
        DeclareLaunchArgument('bag', default_value=f'rfgun_{datetime.now():%Y%m%d-%H%M%S}.mcap',
                              description='MCAP bag the recorder writes (must not exist); publishers\' '
                                          'counts go to BAG.stats/'),
        DeclareLaunchArgument('mode', default_value='lockstep', choices=['lockstep', 'realtime'],
                              description='lockstep: as fast as the graph goes; realtime: wall clock x rate'),
        DeclareLaunchArgument('rate', default_value='1.0',
                              description='realtime mode: plant seconds per wall second'),
        DeclareLaunchArgument('llrf_model', default_value='',
                              description="LLRF model: '' = the scenario's, fit (eq. 40) or amplitude_loop"),
        DeclareLaunchArgument('plant_params_file', default_value='',
                              description="plant parameter YAML ('' = the scenario's)"),
        DeclareLaunchArgument('mpc_variant', default_value='', choices=['', 'paper', 'offset_free', 'offset_free_ff'],
                              description="mpc: '' = config/mpc.yaml's variant, paper, offset_free or offset_free_ff"),
        DeclareLaunchArgument('model_params_file', default_value='',
                              description="mpc: parameter YAML of the controller's model ('' = the plant's)"),
        DeclareLaunchArgument('epics_port', default_value='',
                              description="also start epics_gateway: EPICS Channel Access PVs on 127.0.0.1, CA "
                                          "server port PORT (beacons to PORT+1); '' = no gateway"),
        DeclareLaunchArgument('epics_pvs', default_value='',
                              description="PV map for epics_port ('' = the shipped config/epics_pvs.yaml)"),
    ]
    env = SetEnvironmentVariable(
        'ROS_AUTOMATIC_DISCOVERY_RANGE',
        EnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', default_value='LOCALHOST'))
    return LaunchDescription([*args, env, OpaqueFunction(function=_graph)])
