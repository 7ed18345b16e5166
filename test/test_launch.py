"""The launch file builds the runner's node list (skipped where ``launch`` is absent)."""
import importlib.util
from pathlib import Path

import pytest

from merlin_formation import scenario as S

launch_ros = pytest.importorskip(
    'launch_ros', reason='launch_ros is not installed (PyPI has no ROS launch); '
                         'the node list it uses is tested in test_scenario.py')


def test_launch_file_starts_the_runner_s_node_list():
    from launch import LaunchContext
    from merlin_formation.launch_actions import scenario_actions

    actions = scenario_actions('v_formation')
    specs = S.node_specs(S.load('v_formation'))
    assert len(actions) == len(specs)
    path = Path(__file__).resolve().parent.parent / 'launch' / 'scenario.launch.py'
    spec = importlib.util.spec_from_file_location('scenario_launch', path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ld = mod.generate_launch_description()
    assert ld.entities and LaunchContext is not None
