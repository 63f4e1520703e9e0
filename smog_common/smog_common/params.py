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


def _is_real(default) -> bool:
    return isinstance(default, float) or (isinstance(default, tuple) and bool(default)
                                          and all(isinstance(v, float) for v in default))


def _as_real(name: str, value):
    """A number (or array of them) for a real-valued parameter: 15 is as good as 15.0."""
    def one(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f'parameter {name} must be a number, got {v!r}')
        return float(v)
    return tuple(one(v) for v in value) if isinstance(value, (list, tuple)) else one(value)


def declare(node, spec):
    """Declare every parameter of `spec` on an rclpy node; its values as a spec instance.

    Each is declared with its doc as description (`ros2 param describe`). Tuple defaults are
    ROS arrays, read back as tuples so the instance stays hashable and equal to one built
    in-process. Real-valued ones also take integers (`-p altitude_m:=15`), as users type.
    """
    from rcl_interfaces.msg import ParameterDescriptor
    values = {}
    for name, default, doc in entries(spec):
        real = _is_real(default)
        declared = list(default) if isinstance(default, tuple) else default
        v = node.declare_parameter(name, declared, ParameterDescriptor(
            description=doc, dynamic_typing=real)).value
        if real:
            v = _as_real(name, v)
        values[name] = tuple(v) if isinstance(default, tuple) else v
    return spec(**values)
