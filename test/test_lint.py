"""
The standard ament lint of a ROS 2 Python package: ament_flake8 and ament_pep257.

Both come from the PyPI wheels ros-jazzy-ament-flake8 / -pep257 (with the
flake8 plugins ament's config names), installed by tools/setup.sh; on a ROS
install they are the package's test_depends.  Every Python file of the
package, its tests, benchmarks and launch files is checked; nothing is
excluded.
"""
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PATHS = [str(ROOT / p) for p in (
    'merlin', 'merlin_formation', 'merlin_bridge', 'merlin_convoy', 'test', 'bench', 'launch',
    'setup.py')]


@pytest.mark.linter
def test_flake8():
    main = pytest.importorskip('ament_flake8.main').main_with_errors
    rc, errors = main(argv=PATHS)
    assert rc == 0, f'{len(errors)} flake8 errors:\n' + '\n'.join(errors[:50])


@pytest.mark.linter
def test_pep257():
    main = pytest.importorskip('ament_pep257.main').main
    rc = main(argv=PATHS)
    assert rc == 0, 'pep257 errors (printed above)'
