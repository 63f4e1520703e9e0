"""Node parameters from one source: a frozen dataclass per node whose fields are the node's
parameters, with their defaults and one-line docs.

The node declares them from it (`declare`); the installed YAML configs and the tables of
docs/nodes.md are generated from it (`make params`; a test checks that they are current).
Mission-wide defaults come from `mission.MissionConfig`.
"""
from __future__ import annotations

import dataclasses
from typing import Any


def param(default, doc: str):
    """A parameter field: its default and the line that documents it."""
    return dataclasses.field(default=default, metadata={'doc': doc})


def entries(spec) -> list[tuple[str, Any, str]]:
    """(name, default, doc) of each parameter of a spec class."""
    return [(f.name, f.default, f.metadata.get('doc', '')) for f in dataclasses.fields(spec)]


def declare(node, spec):
    """Declare every parameter of `spec` on an rclpy node; its values as a spec instance.

    Tuple defaults are declared as lists (ROS arrays) and read back as tuples, so the
    instance stays hashable and equal to one built in-process.
    """
    values = {}
    for name, default, _ in entries(spec):
        declared = list(default) if isinstance(default, tuple) else default
        v = node.declare_parameter(name, declared).value
        values[name] = tuple(v) if isinstance(default, tuple) else v
    return spec(**values)
