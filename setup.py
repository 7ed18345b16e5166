"""
Build script for the ``merlin`` ament_python package.

The executables below are the single list of programs.  Every one is an
entry point of the private group ``merlin.executables``, through which the
``merlin <name>`` dispatcher (``merlin/cli.py``), ``python -m merlin <name>``,
the scenario runner and the tests find it.

Console scripts (files in a ``bin/`` directory) depend on how the package is
installed:

* a wheel (``pip install .``, the venv of the README) gets only ``merlin``:
  bare names such as ``echo`` or ``test`` would shadow system commands on
  the PATH of an activated venv;
* a direct ``setup.py install|develop`` (what colcon and the ROS build farm
  run) also gets the bare names, in ``lib/merlin`` (see ``setup.cfg``), so
  that ``ros2 run merlin <name>`` finds them.  That directory is not on PATH.
"""
from glob import glob
import sys

from setuptools import find_packages, setup

PACKAGE = 'merlin'

# name -> 'module:function'.  Every entry is a ``main(args=None)``.
EXECUTABLES = {
    # merlin_formation (Ch. 3)
    # merlin.sim (what every controller plugs into)
    'sim': 'merlin.sim.sim_node:main',
    'scenario': 'merlin.sim.runner:main',
    # merlin_formation (Ch. 3)
    'follower': 'merlin_formation.follower_node:main',
    'delay_buffer': 'merlin_formation.delay_buffer_node:main',
    'leader': 'merlin_formation.leader_node:main',
    'monitor': 'merlin_formation.monitor_node:main',
    'tune': 'merlin_formation.tune:main',
    'compose': 'merlin.compose:main',  # several nodes in one process (merlin scenario --compose)
    'echo': 'merlin.echo:main',  # ros2 topic echo stand-in for venvs without ros2cli
    'param': 'merlin.param:main',  # ros2 param get|set|list|describe stand-in
    'topic': 'merlin.topic:main',  # ros2 topic list|pub|echo stand-in
    # merlin_bridge (MERLIN protocol v1)
    'bridge': 'merlin_bridge.bridge_node:main',
    'robot_emulator': 'merlin_bridge.emulator_node:main',
    'hil': 'merlin_bridge.hil:main',  # follower through bridge + emulator vs the offline sim
    # merlin_convoy (Ch. 4 readiness, Ch. 5 convoy)
    'readiness': 'merlin_convoy.readiness_cli:main',
    'convoy_agent': 'merlin_convoy.agent_node:main',
    'target': 'merlin_convoy.target_node:main',
    'convoy_monitor': 'merlin_convoy.monitor_node:main',
    'convoy_plan': 'merlin_convoy.plan_cli:main',
    'camera': 'merlin_formation.camera_node:main',  # simulated camera: relative pose (3.7.3)
    'sros2_policy': 'merlin.sros2:main',  # SROS2 policy of a scenario (docs/security.md)
}

#: The controllers ``merlin scenario`` runs (``merlin_scenario.controller`` of a
#: scenario file), each a plug-in module (see ``merlin/sim/scenario.py``).
CONTROLLERS = {
    'formation': 'merlin_formation.scenario_plugin',
    'convoy': 'merlin_convoy.scenario_plugin',
}

#: ``setup.py install`` / ``setup.py develop`` run directly (colcon, bloom): the
#: scripts go to ``lib/merlin`` (``setup.cfg``), where ``ros2 run`` looks.  pip
#: builds a wheel instead (``bdist_wheel`` / ``editable_wheel``), whose scripts
#: land in the venv's ``bin/``.
_INSTALLS_INTO_LIB_MERLIN = bool({'install', 'develop'} & set(sys.argv[1:]))

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', sorted(glob('config/*.yaml') + glob('config/*.json'))),
        ('share/' + PACKAGE + '/config/sros2', sorted(glob('config/sros2/*.xml'))),
        ('share/' + PACKAGE + '/launch', sorted(glob('launch/*.launch.py'))),
        ('share/' + PACKAGE + '/docs', sorted(glob('docs/*.md'))),
    ],
    # rclpy and the ROS message packages are deliberately absent: on a robot
    # they come from the ROS install, in a venv from the PyPI wheels
    # (see README).
    install_requires=['setuptools', 'numpy', 'scipy', 'PyYAML', 'matplotlib',
                      'pyserial', 'rosbags'],
    extras_require={'test': ['pytest', 'pytest-xdist', 'hypothesis']},
    zip_safe=True,
    maintainer='MERLIN formation suite maintainers',
    maintainer_email='merlin-maintainers@example.org',
    description='Delay-compensated formation control and convoy protection '
                'for car-like robots (ROS 2 Jazzy)',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'merlin.executables': [f'{name} = {target}' for name, target in EXECUTABLES.items()],
        'merlin.scenario_controllers': [f'{name} = {target}'
                                        for name, target in CONTROLLERS.items()],
        'console_scripts': ['merlin = merlin.cli:main'] + (
            [f'{name} = {target}' for name, target in EXECUTABLES.items()]
            if _INSTALLS_INTO_LIB_MERLIN else []),
    },
)
