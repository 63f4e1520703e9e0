"""A resolved mission checked before any of its nodes starts: each smog node's parameters as
its own parameter class takes them (smog_common.params.build), its keys in the mission
keystore when secured (secure.keys_of), and a policy node's policy as it would make it
(make_policy: a checkpoint is read, and must fit the fleet and the grid). Each problem is
said once, with the nodes it concerns, instead of one FATAL line per node (three drones with
a bad time_scale: one line, not three).

The nodes check the same on their own (ros2 launch runs them without this), by the same
classes: this only says it sooner, and once.
"""
from __future__ import annotations

import importlib
import os
from collections.abc import Iterable

import yaml

from smog_common.mission import drone_ids
from smog_common.params import build
from smog_common.secure import keys_of, keystore_root

# (package, executable) -> the parameter class its node declares (also what make params
# generates the configs and docs tables from: tools/gen_params.py).
PARAMS = {
    ('smog_assimilator', 'assimilator'): 'smog_assimilator.params:AssimilatorParams',
    ('smog_drone_sim', 'drone'): 'smog_drone_sim.params:DroneParams',
    ('smog_planner', 'policy'): 'smog_planner.params:PolicyParams',
    ('smog_drone_sim', 'mavlink_bridge'): 'smog_drone_sim.params:BridgeParams',
    ('smog_bringup', 'views'): 'smog_bringup.views:ViewsParams',
}


# The fleet process (fleet_node.py) hosts, per drone, these two nodes.
FLEET = ('smog_bringup', 'fleet')
FLEET_NODES = (('smog_drone_sim', 'drone', 'drone'), ('smog_planner', 'policy', 'policy'))
# The executables that are a drone's vehicle (a drone process of the mission).
VEHICLES = {('smog_drone_sim', 'drone'), ('smog_drone_sim', 'mavlink_bridge')}


def _executable(cmd: list[str]) -> tuple[str, str]:
    # An installed executable lives in <prefix>/lib/<package>/<executable>.
    path = cmd[0] if cmd else ''
    return os.path.basename(os.path.dirname(path)), os.path.basename(path)


def _spec_class(package_executable):
    where = PARAMS.get(package_executable)
    if where is None:
        return None
    module, name = where.split(':')
    return getattr(importlib.import_module(module), name)


def fleet_size(cmd: list[str]) -> int:
    """The --drones of a fleet process's command line."""
    for flag, value in zip(cmd, cmd[1:]):
        if flag == '--drones':
            return int(value)
    raise ValueError(f'a fleet without --drones: {cmd}')


def hosted(spec) -> list[tuple]:
    """(parameter class, node name) of each smog node a process runs: one, or a fleet's."""
    exe = _executable(spec.cmd)
    if exe == FLEET:
        return [(_spec_class((package, executable)), f'/{drone}/{name}')
                for drone in drone_ids(fleet_size(spec.cmd))
                for package, executable, name in FLEET_NODES]
    cls = _spec_class(exe)
    return [(cls, spec.node_name)] if cls is not None and spec.node_name else []


# Memory (PSS, MB) a smog node process takes, and a composed fleet per drone beyond its own,
# measured on the default grid (8 drones: ~60 MB a node process; the fleet 97 MB at 8
# drones, 181 MB at 32).
NODE_MB, FLEET_DRONE_MB = 60.0, 3.5


def memory_needed_mb(specs) -> float:
    """About how much memory the mission's processes take, MB."""
    return sum(NODE_MB + (FLEET_DRONE_MB * fleet_size(s.cmd) if _executable(s.cmd) == FLEET
                          else 0.0) for s in specs)


def memory_available_mb() -> float:
    """MemAvailable of /proc/meminfo, MB (inf where there is none)."""
    try:
        with open('/proc/meminfo', encoding='ascii') as f:
            for line in f:
                if line.startswith('MemAvailable:'):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float('inf')


def drones_started(specs) -> int:
    """How many drones the processes fly: vehicle nodes and the fleets' drones."""
    return sum(fleet_size(s.cmd) if _executable(s.cmd) == FLEET else
               _executable(s.cmd) in VEHICLES for s in specs)


def node_parameters(cmd: list[str], node_name: str) -> dict:
    """The parameters a node started by `cmd` gets from its --params-file files, in order (the
    later wins), from the entries rcl would apply to `node_name`: /**, the name, the node."""
    keys = {'/**', node_name, node_name.lstrip('/'), node_name.rsplit('/', 1)[-1],
            '/**/' + node_name.rsplit('/', 1)[-1]}
    values = {}
    for flag, path in zip(cmd, cmd[1:]):
        if flag != '--params-file':
            continue
        with open(path, encoding='utf-8') as f:
            content = yaml.safe_load(f) or {}
        for key, entry in content.items():
            if key in keys and isinstance(entry, dict):
                values.update(entry.get('ros__parameters') or {})
    return values


def problems(specs: Iterable) -> list[str]:
    """One line per distinct problem of the resolved processes (launcher ProcessSpecs), naming
    the processes it concerns; [] when every node would start."""
    found: dict[str, list[str]] = {}
    made: dict = {}   # (mode, its arguments) -> why make_policy refused them, '' if it did not
    specs = list(specs)
    started = drones_started(specs)
    for spec in specs:
        for cls, node_name in hosted(spec):
            try:
                p = build(cls, node_parameters(spec.cmd, node_name))
                if p.security:   # a keystore's own problem is one line for all its nodes
                    keys_of(node_name, keystore_root(p.keystore))
                if hasattr(p, 'policy_kwargs') and p.mode != 'train':   # a policy node
                    key = (p.mode, tuple(sorted(p.policy_kwargs().items())))
                    if key not in made:
                        made[key] = _refusal(p)
                    if made[key]:
                        raise ValueError(made[key])
                if getattr(p, 'n_drones', None) is not None and \
                        p.n_drones != started:
                    raise ValueError(_fleet_mismatch(p.n_drones, started))
            except (ValueError, OSError) as e:
                names = found.setdefault(str(e), [])
                if spec.name not in names:
                    names.append(spec.name)
    lines = [f'{why} ({", ".join(names)})' for why, names in found.items()]
    need, have = memory_needed_mb(specs), memory_available_mb()
    if need > have:
        lines.append(f'the mission needs about {need:.0f} MB ({len(specs)} processes, '
                     f'{started} drones), more than the {have:.0f} MB this '
                     'machine has available: fly fewer drones, or compose them (fleet:=composed)')
    return lines


def _fleet_mismatch(n_drones: int, started: int) -> str:
    return (f'n_drones {n_drones}, but the launch starts {started} drone(s): a process per '
            'node runs up to 8 drones, the composed fleet (fleet:=composed or auto) any number '
            'of simulated ones (vehicle:=sim)')


def _refusal(p) -> str:
    from smog_planner.planners.policies import make_policy  # torch only for a learned policy
    try:
        p.fit(make_policy(p.mode, **p.policy_kwargs()))   # the grid's fit too
    except (ValueError, OSError) as e:
        return str(e)
    return ''
