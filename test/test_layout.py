"""The package layout: dependencies point down (merlin/sim imports no controller package)."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def imports(package):
    """Return ``{module file: {imported names}}`` of every module of ``package``."""
    out = {}
    for f in sorted((ROOT / package).rglob('*.py')):
        names = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module)
        out[f.relative_to(ROOT)] = names
    return out


@pytest.mark.parametrize('package, forbidden', [
    ('merlin', ('merlin_formation', 'merlin_convoy', 'merlin_bridge')),
    ('merlin_convoy', ('merlin_formation', 'merlin_bridge')),
    ('merlin_formation', ('merlin_convoy', 'merlin_bridge')),
])
def test_dependencies_point_down(package, forbidden):
    bad = {str(f): sorted(n for n in names if n.split('.')[0] in forbidden)
           for f, names in imports(package).items()}
    assert not {f: n for f, n in bad.items() if n}, bad


def test_pure_library_modules_never_import_rclpy():
    pure = ['merlin/sim/model.py', 'merlin/sim/lockstep.py', 'merlin/sim/params.py',
            'merlin/sim/scenario.py', 'merlin_convoy/agent.py', 'merlin_convoy/sim.py',
            'merlin_convoy/scenario.py', 'merlin_convoy/params.py',
            'merlin_convoy/decentralized.py',
            'merlin_convoy/centralized.py', 'merlin_convoy/scenario_plugin.py',
            'merlin_formation/scenario_plugin.py', 'merlin_formation/scenario.py']
    found = imports('merlin') | imports('merlin_convoy') | imports('merlin_formation')
    for f in pure:
        ros = sorted(n for n in found[Path(f)] if n.split('.')[0] in (
            'rclpy', 'nav_msgs', 'geometry_msgs', 'diagnostic_msgs', 'std_msgs'))
        assert not ros, f'{f} imports {ros}'


def test_both_controllers_are_registered_for_merlin_scenario():
    from merlin.sim.scenario import controllers
    assert {'formation', 'convoy'} <= set(controllers())
