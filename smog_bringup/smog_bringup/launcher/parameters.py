"""Node parameters: ``param`` entities, a file (from) or one name/value, typed as launch_ros
types them; each name/value becomes a params file of its own, as launch_ros writes them."""
from __future__ import annotations

import dataclasses
import os
import tempfile

import yaml

from .frontend import Entity, LaunchError, is_plain, parse_template
from .substitutions import Context


@dataclasses.dataclass
class _Template:
    parts: list


class Param:
    """A param entity: a file (from) or one name/value."""

    def __init__(self, e: Entity):
        e.refuse('allow_substs', 'substitutions inside parameter files')
        e.refuse('param', 'nested parameters; use dotted names (a.b) instead')
        self.file, self.name = e.template('from'), e.template('name')
        if self.file is not None and self.name is not None:
            raise e.error('name and from attributes are mutually exclusive')
        if self.file is None and self.name is None:
            raise e.error('param entity should have a name or a from attribute')
        self.value = _param_value(e) if self.name is not None else None
        e.assert_parsed()

    def arguments(self, ctx: Context, node: str, written: dict) -> list[str]:
        """The --params-file arguments; a written file's content is added to ``written``."""
        if self.file is not None:
            file = ctx.perform(self.file)
            if not os.path.isfile(file):
                # launch_ros warns and leaves the file out; so do we, loudly.
                ctx.warn(f'Parameter file path is not a file: {file}')
                return []
            return ['--params-file', file]
        name = ctx.perform(self.name)
        content = {node: {'ros__parameters': {name: _evaluate_param(ctx, self.value, name)}}}
        # Each name/value param becomes its own temporary file, as launch_ros does.
        with tempfile.NamedTemporaryFile(mode='w', prefix='launch_params_', delete=False,
                                         dir=ctx.params_dir) as handle:
            yaml.dump(content, handle, default_flow_style=False)
        written[handle.name] = content
        return ['--params-file', handle.name]


def _param_value(param: Entity):
    # parse_if_substitutions: literal YAML scalars are kept as they are (so '3' stays a
    # string), strings with substitutions are typed by YAML rules once performed.
    raw = param.attr('value', 'value', optional=False)

    def one(x):
        if not isinstance(x, str):
            return x
        try:
            parts = parse_template(x)
        except LaunchError as exc:
            raise param.error(exc.message) from None
        return ''.join(parts) if is_plain(parts) else _Template(parts)
    if isinstance(raw, list):
        items = [one(x) for x in raw]
        kinds = {type(x) for x in items if not isinstance(x, _Template)}
        if len(kinds) > 1:
            raise param.error(f'parameter value {raw!r} is a non-uniform list')
        return items
    return one(raw)


def _typed(text: str, name: str):
    # A performed substitution, typed by YAML rules into a parameter value.
    if not text:
        return text
    try:
        result = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise LaunchError(f"parameter '{name}': {text!r} is not valid YAML: {exc}") from None
    if isinstance(result, list):
        if result and not all(isinstance(x, type(result[0])) for x in result):
            raise LaunchError(f"parameter '{name}': {text!r} is a non-uniform list")
        if all(isinstance(x, (str, bool, int, float)) for x in result):
            return result
    elif isinstance(result, (str, bool, int, float)):
        return result
    raise LaunchError(f"parameter '{name}': {text!r} gives a {type(result).__name__}; "
                      'parameters are scalars or uniform lists')


def _evaluate_param(ctx: Context, value, name: str):
    if isinstance(value, _Template):
        return _typed(ctx.perform(value.parts), name)
    if isinstance(value, list):
        items = [_typed(ctx.perform(x.parts), name) if isinstance(x, _Template) else x
                 for x in value]
        if items and not all(isinstance(x, type(items[0])) for x in items):
            raise LaunchError(f"parameter '{name}': {items!r} is a non-uniform list")
        return items
    return value
