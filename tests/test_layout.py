"""The packages' dependencies point one way:
planner -> {assimilator, drone_sim} -> common -> msgs, and bringup (what runs the mission)
above them all; inside them, every name has one owner, so no two modules import each other,
directly or through others. Read from the sources' import statements (those inside functions
too: an import deferred to dodge a cycle is still one), so a stray import fails here."""
import ast
import collections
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


def _modules() -> dict[str, pathlib.Path]:
    """Every smog source module by its dotted name (a package by its __init__.py)."""
    found = {}
    for package in sorted(OURS):
        for path in sorted((ROOT / package / package).rglob('*.py')):
            parts = path.relative_to(ROOT / package).with_suffix('').parts
            found['.'.join(parts[:-1] if parts[-1] == '__init__' else parts)] = path
    return found


def _import_graph(modules: dict[str, pathlib.Path]) -> dict[str, dict[str, int]]:
    """module -> {smog module it imports: the line of the first such import}, relative
    imports resolved; `from a import b` is an import of module a.b where there is one."""
    def ours(name):  # the longest prefix of a dotted name that is one of our modules
        while name and name not in modules:
            name = name.rpartition('.')[0]
        return name

    def body(tree):  # a module's code but its `if __name__ == '__main__':` block, which
        # runs only as a script, beside a fresh import of the module (no cycle at run time)
        for stmt in tree.body:
            if not (isinstance(stmt, ast.If) and "__name__ == '__main__'" in
                    ast.unparse(stmt.test).replace('"', "'")):
                yield from ast.walk(stmt)

    graph = {}
    for module, path in modules.items():
        package = module if path.name == '__init__.py' else module.rpartition('.')[0]
        edges = graph[module] = {}
        for node in body(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ''
                if node.level:  # `from ..x import y` in package a.b.c: a.b.x
                    parts = package.split('.')
                    up = parts[:len(parts) - node.level + 1]
                    base = '.'.join(up + ([node.module] if node.module else []))
                names = [f'{base}.{a.name}' for a in node.names]
            else:
                continue
            for name in names:
                target = ours(name)
                if target and target != module:
                    edges[target] = min(node.lineno, edges.get(target, node.lineno))
    return graph


def _cycle_through(graph: dict[str, dict[str, int]], start: str) -> list[str]:
    """The shortest chain of imports from `start` back to it ([] if none): start, ..., start."""
    back = {start: None}
    queue = collections.deque([start])
    while queue:
        module = queue.popleft()
        for target in sorted(graph[module]):
            if target == start:
                chain = [module]
                while back[chain[-1]] is not None:
                    chain.append(back[chain[-1]])
                return [start] + chain[::-1][1:] + [start]
            if target not in back:
                back[target] = module
                queue.append(target)
    return []


def test_no_modules_import_each_other():
    """No import cycle among smog's modules, top-level and function-level imports alike: a
    name two modules need lives in one module below both (the same rule for every pair). A
    module's `__main__` block may delegate to its command line's module."""
    modules = _modules()
    graph = _import_graph(modules)
    cycles, covered = [], set()
    for start in sorted(graph):
        chain = [] if start in covered else _cycle_through(graph, start)
        if chain:
            covered.update(chain)
            cycles.append(' -> '.join(
                f'{a} ({modules[a].relative_to(ROOT)}:{graph[a][b]})'
                for a, b in zip(chain, chain[1:])) + f' -> {chain[0]}')
    assert not cycles, 'modules that import each other (each imports the next, at that ' \
        'line; give the names they share one owner below them):\n  ' + '\n  '.join(cycles)
