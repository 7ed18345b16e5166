r"""
Start the nodes of one real MERLIN robot on a ROS install: bridge, delay buffer, follower.

    ros2 launch merlin robot.launch.py ns:=merlin2 leader:=merlin1
    ros2 launch merlin robot.launch.py ns:=merlin3 leader:=merlin1 delay:=false \
        params_file:=/path/to/my_robots.yaml bridge_params_file:=/path/to/bridge.yaml
    ros2 launch merlin robot.launch.py ns:=merlin4 leader:=merlin3 leader_reports:=true

``bridge`` talks to the robot (docs/bridge.md), the ``follower`` follows
``leader``; with ``delay:=true`` (default, as in the MERLIN experiment of
3.7.2) a ``delay_buffer`` delays the leader's odometry on its way to the
follower.  The follower measures the delay of what it gets from the stamps
(rule 4) and reports it on ``formation`` and ``formation/values``.  The node
list comes from ``merlin_formation.scenario.robot_specs`` (tested without
``launch``, which PyPI does not have).  Robots run on wall time, never in
lockstep.  With ``leader_reports:=true`` (the leader is itself a follower
robot) the follower also reads ``/<leader>/formation`` and stops while the
leader reports that it lost its data (docs/reliability.md).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from merlin_formation import scenario as S


def _setup(context):
    def arg(name):
        return LaunchConfiguration(name).perform(context)
    config = S.config_dir()
    params_file = arg('params_file') or str(config / 'merlin_experiment.yaml')
    bridge_file = arg('bridge_params_file') or str(config / 'bridge_example.yaml')
    delay = arg('delay').lower() in ('true', '1', 'yes')
    reports = arg('leader_reports').lower() in ('true', '1', 'yes')
    actions = []
    for spec in S.robot_specs(arg('ns'), arg('leader'), delay, reports):
        files = [bridge_file] if spec.executable == 'bridge' else [params_file]
        actions.append(Node(package='merlin', executable=spec.executable, name=spec.name,
                            namespace=spec.namespace, parameters=files + [dict(spec.parameters)],
                            remappings=list(spec.remappings), output='screen'))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('ns', default_value='merlin2',
                              description='this robot: namespace of its nodes and topics'),
        DeclareLaunchArgument('leader', default_value='merlin1',
                              description='the robot this one follows (/<leader>/odom)'),
        DeclareLaunchArgument('params_file', default_value='',
                              description='params file of follower and delay_buffer '
                                          '(default: config/merlin_experiment.yaml)'),
        DeclareLaunchArgument('bridge_params_file', default_value='',
                              description='params file of the bridge '
                                          '(default: config/bridge_example.yaml)'),
        DeclareLaunchArgument('delay', default_value='true',
                              description='delay the leader odometry with a delay_buffer'),
        DeclareLaunchArgument('leader_reports', default_value='false',
                              description='the leader is itself a follower: stop while its '
                                          'formation report says it lost its data'),
        OpaqueFunction(function=_setup),
    ])
