"""The packages' dependencies point one way:
planner -> {assimilator, drone_sim} -> common -> msgs, and bringup (what runs the mission)
above them all. Read from the sources' import statements, so a stray import fails here."""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
OURS = {'smog_common', 'smog_drone_sim', 'smog_assimilator', 'smog_planner', 'smog_bringup'}
ALLOWED = {
    'smog_common': set(),
    'smog_drone_sim': {'smog_common'},
    'smog_assimilator': {'smog_common'},
    'smog_planner': {'smog_common', 'smog_drone_sim', 'smog_assimilator'},
    'smog_bringup': OURS - {'smog_bringup'},
}


def _imports(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split('.')[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split('.')[0])
    return names & OURS


@pytest.mark.parametrize('package', sorted(ALLOWED))
def test_package_imports_only_what_it_may(package):
    wrong = {}
    for path in sorted((ROOT / package / package).rglob('*.py')):
        bad = _imports(path) - ALLOWED[package] - {package}
        if bad:
            wrong[str(path.relative_to(ROOT))] = sorted(bad)
    assert not wrong, f'imports against the dependency direction: {wrong}'


def test_science_never_imports_rclpy():
    """Pure cores: only node files (and common's ROS plumbing) may import rclpy."""
    ros_side = {'qos.py', 'spin.py', 'convert.py'}
    wrong = []
    for package in OURS - {'smog_bringup'}:
        for path in (ROOT / package / package).rglob('*.py'):
            if path.name.endswith('_node.py') or path.name in ros_side:
                continue
            tree = ast.parse(path.read_text())
            mods = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
            mods |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
            if any(m == 'rclpy' or m.startswith('rclpy.') for m in mods):
                wrong.append(str(path.relative_to(ROOT)))
    assert not wrong, f'science modules importing rclpy: {wrong}'


def test_node_executables_start_through_the_light_entry():
    """A node's console script imports only smog_common.entry before it can stop quietly."""
    wrong = []
    for package in sorted(OURS):
        for line in (ROOT / package / 'setup.py').read_text().splitlines():
            if '_node:' in line:
                wrong.append(f'{package}/setup.py: {line.strip()}')
    assert not wrong, f'node executables that bypass smog_common.entry: {wrong}'
