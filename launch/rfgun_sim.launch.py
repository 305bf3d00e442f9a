"""The closed loop of ``rfgun sim`` as a ROS 2 Jazzy launch file.

    ros2 launch rfgun_ros rfgun_sim.launch.py controller:=mpc scenario:=short bag:=/tmp/run.mcap

Starts the same four nodes with the same parameter values as ``rfgun sim`` (rfgun_ros/sim_cli.py):
mcap_recorder, llrf_emulator, the controller chosen by ``controller`` (pid | mpc) and plant_sim,
all with ``use_sim_time: true`` except plant_sim (the clock master, which publishes /clock);
the plant starts by itself (``autostart: true``) once the answering nodes are present.
Differences from ``rfgun sim``: no run directory, no stats files, no summary at the end --
run ``rfgun report BAG -o DIR`` afterwards.

``ROS_AUTOMATIC_DISCOVERY_RANGE`` is set to LOCALHOST unless already set, so a simulation never
talks to the control-room network by accident.
"""
from datetime import datetime

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import EnvironmentVariable, EqualsSubstitution, LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = 'rfgun_ros'
CONTROLLERS = ('pid', 'mpc')


def _str(name):
    return ParameterValue(LaunchConfiguration(name), value_type=str)


def _mpc_node(context):
    """The MPC node; like rfgun sim, its model defaults to the plant's parameter file."""
    model = (LaunchConfiguration('model_params_file').perform(context)
             or LaunchConfiguration('plant_params_file').perform(context))
    return [Node(package=PACKAGE, executable='mpc_controller', name='mpc_controller', output='screen',
                 parameters=[{'scenario': _str('scenario'), 'variant': _str('mpc_variant'),
                              'model_params_file': ParameterValue(model, value_type=str),
                              'use_sim_time': True}])]


def generate_launch_description():
    scenario = _str('scenario')
    args = [
        DeclareLaunchArgument('controller', default_value='mpc', choices=list(CONTROLLERS),
                              description='valve controller: pid or mpc'),
        DeclareLaunchArgument('scenario', default_value='default',
                              description='scenario name (share/rfgun_ros/config/scenarios/NAME.yaml) or YAML path'),
        DeclareLaunchArgument('bag', default_value=f'rfgun_{datetime.now():%Y%m%d-%H%M%S}.mcap',
                              description='MCAP bag the recorder writes (must not exist)'),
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
    ]
    env = SetEnvironmentVariable(
        'ROS_AUTOMATIC_DISCOVERY_RANGE',
        EnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', default_value='LOCALHOST'))

    recorder = Node(package=PACKAGE, executable='mcap_recorder', name='mcap_recorder', output='screen',
                    parameters=[{'output': _str('bag'), 'use_sim_time': True}])
    llrf = Node(package=PACKAGE, executable='llrf_emulator', name='llrf_emulator', output='screen',
                parameters=[{'scenario': scenario, 'model': _str('llrf_model'), 'use_sim_time': True}])
    pid = Node(package=PACKAGE, executable='pid_controller', name='pid_controller', output='screen',
               parameters=[{'use_sim_time': True}],
               condition=IfCondition(EqualsSubstitution(LaunchConfiguration('controller'), 'pid')))
    mpc = OpaqueFunction(function=_mpc_node,
                         condition=IfCondition(EqualsSubstitution(LaunchConfiguration('controller'), 'mpc')))
    plant = Node(package=PACKAGE, executable='plant_sim', name='plant_sim', output='screen',
                 parameters=[{'scenario': scenario, 'mode': _str('mode'),
                              'rate_factor': ParameterValue(LaunchConfiguration('rate'), value_type=float),
                              'autostart': True, 'require_controller': True,
                              'plant_params_file': _str('plant_params_file')}])
    # same start order as rfgun sim: recorder first, plant last
    return LaunchDescription([*args, env, recorder, llrf, pid, mpc, plant])
