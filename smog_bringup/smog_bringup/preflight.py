"""A resolved mission checked before any of its nodes starts: each smog node's parameters as
its own parameter class takes them (smog_common.params.build), its keys in the mission
keystore when secured (secure.keys_of), and a policy node's policy as it would make it
(make_policy: a checkpoint is read, and must fit the fleet). Each problem is said once, with
the nodes it concerns, instead of one FATAL line per node (three drones with a bad
time_scale: one line, not three).

The nodes check the same on their own (ros2 launch runs them without this), by the same
classes: this only says it sooner, and once.
"""
from __future__ import annotations

import importlib
import os
from collections.abc import Iterable

import yaml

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


def _spec_class(cmd: list[str]):
    # An installed executable lives in <prefix>/lib/<package>/<executable>.
    path = cmd[0] if cmd else ''
    where = PARAMS.get((os.path.basename(os.path.dirname(path)), os.path.basename(path)))
    if where is None:
        return None
    module, name = where.split(':')
    return getattr(importlib.import_module(module), name)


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
    for spec in specs:
        cls = _spec_class(spec.cmd)
        if cls is None or not spec.node_name:
            continue
        try:
            p = build(cls, node_parameters(spec.cmd, spec.node_name))
            if p.security:   # a keystore's own problem is one line for all its nodes
                keys_of(spec.node_name, keystore_root(p.keystore))
            if hasattr(p, 'policy_kwargs') and p.mode != 'train':   # a policy node
                key = (p.mode, tuple(sorted(p.policy_kwargs().items())))
                if key not in made:
                    made[key] = _refusal(p)
                if made[key]:
                    raise ValueError(made[key])
        except (ValueError, OSError) as e:
            found.setdefault(str(e), []).append(spec.name)
    return [f'{why} ({", ".join(names)})' for why, names in found.items()]


def _refusal(p) -> str:
    from smog_planner.policies import make_policy  # torch only for a learned policy
    try:
        make_policy(p.mode, **p.policy_kwargs())
    except (ValueError, OSError) as e:
        return str(e)
    return ''
