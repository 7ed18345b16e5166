"""Test environment: every xdist worker talks DDS on its own domain, on localhost."""
import os
import tempfile

# the DDS tests' shared fixtures, for every test module
from rosutil import node_process, ros_node

__all__ = ['node_process', 'ros_node']


def pytest_collection_modifyitems(session, config, items):
    """Run the soak run first: started last, its 5 minutes would be the run's tail."""
    items.sort(key=lambda item: item.get_closest_marker('soak') is None)


_worker = os.environ.get('PYTEST_XDIST_WORKER', 'gw0')
_index = int(_worker[2:]) if _worker[2:].isdigit() else 0
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(int(os.environ.get('MERLIN_TEST_DOMAIN_BASE', '10')) + _index)
os.environ.setdefault('HOME', tempfile.gettempdir())
os.environ.setdefault('ROS_LOG_DIR',
                      os.path.join(tempfile.gettempdir(), f'merlin-ros-log-{_worker}'))
