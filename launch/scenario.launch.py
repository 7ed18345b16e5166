"""
Start any merlin scenario on a ROS install: every node in its own process.

    ros2 launch merlin scenario.launch.py scenario:=v_formation
    ros2 launch merlin scenario.launch.py scenario:=/path/to/my_robots.yaml

The node list comes from the controller plug-in's ``node_specs``, the same
code the ``merlin scenario`` runner uses (tested without ``launch``).  The
runner additionally records an MCAP bag and prints the summary; with launch,
use ``ros2 bag record`` and the monitor's ``summary_file`` for that.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration

from merlin.sim.launch_actions import scenario_actions


def _setup(context):
    return scenario_actions(LaunchConfiguration('scenario').perform(context),
                            LaunchConfiguration('summary_file').perform(context) or None)


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('scenario', default_value='v_formation',
                              description='shipped scenario name or path to a scenario YAML'),
        DeclareLaunchArgument('summary_file', default_value='',
                              description='where the monitor writes its JSON summary at exit'),
        OpaqueFunction(function=_setup),
    ])
