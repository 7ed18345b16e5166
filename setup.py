"""Build script for the ``merlin`` ament_python package.

The executables below are the single list of programs: ``ros2 run merlin
<name>`` finds them under ``lib/merlin`` on a ROS install, and the ``merlin
<name>`` dispatcher (``merlin/cli.py``) finds them through the same entry
points in a plain venv.
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'merlin'

# name -> 'module:function'.  Every entry is a ``main(args=None)``.
EXECUTABLES = {
    # merlin_formation (Ch. 3)
    'follower': 'merlin_formation.follower_node:main',
    'delay_buffer': 'merlin_formation.delay_buffer_node:main',
    'sim': 'merlin_formation.sim_node:main',
    'leader': 'merlin_formation.leader_node:main',
    'monitor': 'merlin_formation.monitor_node:main',
    'scenario': 'merlin_formation.scenario_runner:main',
    'tune': 'merlin_formation.tune:main',
    'echo': 'merlin.echo:main',  # ros2 topic echo stand-in for venvs without ros2cli
    # merlin_bridge (MERLIN protocol v1)
    'bridge': 'merlin_bridge.bridge_node:main',
    'robot_emulator': 'merlin_bridge.emulator_node:main',
    'hil': 'merlin_bridge.hil:main',  # follower through bridge + emulator vs the offline sim
}

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', sorted(glob('config/*.yaml'))),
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
        'console_scripts': [f'{name} = {target}' for name, target in EXECUTABLES.items()]
        + ['merlin = merlin.cli:main'],
    },
)
