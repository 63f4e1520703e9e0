"""Node parameters from one source: a frozen dataclass per node whose fields are the node's
parameters, with their defaults and one-line docs.

The node declares them from it (`declare`); the installed YAML configs and the tables of
docs/nodes.md are generated from it (`make params`; a test checks that they are current).
Mission-wide defaults come from `mission.MissionConfig`.
"""
from __future__ import annotations

import dataclasses
import math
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


def require(spec, at_least_0=(), above_0=()) -> None:
    """Every real-valued parameter of `spec` is finite (inf or NaN would fail later, in a timer
    or a message, far from its cause), those named in at_least_0 >= 0, in above_0 > 0: each
    refused here by its parameter's name, before a core refuses it by its own."""
    for f in dataclasses.fields(spec):
        v = getattr(spec, f.name)
        if any(isinstance(x, float) and not math.isfinite(x)
               for x in (v if isinstance(v, tuple) else (v,))):
            raise ValueError(f'{f.name} must be finite, got {v!r}')
    for names, rule, ok in ((at_least_0, '>= 0', lambda v: v >= 0),
                            (above_0, '> 0', lambda v: v > 0)):
        for name in names:
            if not ok(getattr(spec, name)):
                raise ValueError(f'{name} must be {rule}, got {getattr(spec, name)!r}')


def build(spec, values: dict):
    """A spec instance from parameter values by name (the rest at their defaults), typed as a
    node takes them (declare): what the launcher checks before a node starts."""
    kwargs = {}
    for name, default, _ in entries(spec):
        v = values.get(name, default)
        if _is_real(default):
            v = _as_real(name, v)
        kwargs[name] = tuple(v) if isinstance(default, tuple) else v
    return spec(**kwargs)


def declare(node, spec):
    """Declare every parameter of `spec` on an rclpy node; its values as a spec instance.

    Each is declared with its doc as description (`ros2 param describe`). Tuple defaults are
    ROS arrays, read back as tuples so the instance stays hashable and equal to one built
    in-process. Real-valued ones also take integers (`-p altitude_m:=15`), as users type.
    """
    from rcl_interfaces.msg import ParameterDescriptor
    values = {}
    for name, default, doc in entries(spec):
        declared = list(default) if isinstance(default, tuple) else default
        values[name] = node.declare_parameter(name, declared, ParameterDescriptor(
            description=doc, dynamic_typing=_is_real(default))).value
    return build(spec, values)
