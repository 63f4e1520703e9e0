"""A parsed launch file: its declared arguments, and the processes it resolves to."""
from __future__ import annotations

import dataclasses
import os
import shlex
import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Optional, Union

import yaml

from .actions import Arg, Group, ProcessSpec, parse_children, remove_params_files
from .frontend import LaunchError, describe, load_root
from .substitutions import Context


@dataclasses.dataclass
class LaunchArgument:
    """A declared launch argument (an ``arg`` action), as ``ros2 launch --show-args`` lists it."""

    name: str
    default: Optional[str]       # described like launch does: "'3'", or None when required
    description: str
    choices: Optional[list[str]]
    conditional: bool            # declared under an if/unless: only used in some runs
    line: int


class LaunchDescription:
    """A parsed YAML launch file: its declared arguments, and its processes once resolved."""

    # Launch configurations that ExecuteProcess reads although no file declares them.
    BUILTIN_ARGUMENTS = ('sigterm_timeout', 'sigkill_timeout')

    def __init__(self, path: str):
        self.path = os.path.abspath(path)
        root = load_root(self.path)
        root.refuse('deprecated', 'a deprecation notice')
        self.actions = parse_children(root)
        root.assert_parsed()
        self.arguments = self._collect_arguments(self.actions, False, {})

    def _collect_arguments(self, actions, conditional, seen) -> list[LaunchArgument]:
        # Like LaunchDescription.get_launch_arguments(): every arg in the tree, first wins.
        for action in actions:
            under_condition = conditional or action.condition is not None
            if isinstance(action, Arg) and action.name not in seen:
                seen[action.name] = LaunchArgument(
                    action.name, None if action.default is None else describe(action.default),
                    action.description, action.choices, under_condition, action.line)
            elif isinstance(action, Group):
                self._collect_arguments(action.children, under_condition, seen)
        return list(seen.values())

    def format_arguments(self) -> str:
        """The argument listing of ``ros2 launch --show-args``."""
        lines = ["Arguments (pass arguments as '<name>:=<value>'):"]
        for arg in self.arguments:
            lines.append(f"\n    '{arg.name}'{'*' if arg.conditional else ''}:\n"
                         f'        {arg.description}')
            if arg.default is not None:
                lines[-1] += f'\n        (default: {arg.default})'
        if not self.arguments:
            lines.append('\n  No arguments.')
        elif any(a.conditional for a in self.arguments):
            lines.append('\n* argument(s) which are only used if specific conditions occur')
        return '\n'.join(lines)

    def resolve(self, arguments: Union[Mapping[str, str], Iterable[str], None] = None, *,
                environ: Optional[Mapping[str, str]] = None, params_dir: Optional[str] = None,
                warn: Optional[Callable[[str], None]] = None) -> list[ProcessSpec]:
        """Evaluate the file with ``arguments`` (a mapping, or 'name:=value' strings).

        Name/value parameters are written to files in ``params_dir`` (default: the temporary
        directory); run() removes them, and so does a failed resolve.
        """
        configs = _parse_arguments(arguments)
        known = {a.name for a in self.arguments} | set(self.BUILTIN_ARGUMENTS)
        unknown = sorted(set(configs) - known)
        if unknown:
            raise LaunchError(f"unknown launch argument(s) {', '.join(unknown)} for "
                              f'{os.path.basename(self.path)}\n' + self.format_arguments())
        if warn is None:
            def warn(message):
                print(f'[WARNING] [launch_ros]: {message}', file=sys.stderr)
        ctx = Context(self.path, configs, dict(os.environ if environ is None else environ),
                      params_dir, warn)
        try:
            for action in self.actions:
                action.visit(ctx)
        except LaunchError:
            remove_params_files(ctx.specs)
            raise
        return ctx.specs

    @classmethod
    def from_file(cls, path: str, arguments=None, **kwargs) -> list[ProcessSpec]:
        """Parse and resolve ``path``: the processes ``ros2 launch path arguments`` starts."""
        return cls(path).resolve(arguments, **kwargs)


def _parse_arguments(arguments) -> dict[str, str]:
    if arguments is None:
        return {}
    if isinstance(arguments, Mapping):
        return {str(k): str(v) for k, v in arguments.items()}
    result = {}
    for item in arguments:
        name, sep, value = item.partition(':=')
        if not sep or not name:
            raise LaunchError(f"malformed launch argument '{item}', expected format "
                              "'<name>:=<value>'")
        result[name] = value
    return result


def format_specs(specs: Iterable[ProcessSpec]) -> str:
    """The resolved command lines, with the contents of the params files written for them."""
    lines = []
    for spec in specs:
        flags = [f for f, on in (('required', spec.required), ('respawn', spec.respawn)) if on]
        lines.append(f'[{spec.name}] {shlex.join(spec.cmd)}'
                     + (f"    # {', '.join(flags)}" if flags else ''))
        for path, content in spec.params.items():
            text = yaml.dump(content, default_flow_style=True).strip()
            lines.append(f'    # {path}: {text}')
    return '\n'.join(lines)
