"""launch_yaml's frontend: the YAML tree with line numbers, entities with launch_yaml's type
checks, and the substitution grammar (launch/frontend/grammar.lark), hand-parsed.

Parsing only; evaluating substitutions is substitutions.py's, the actions are actions.py's.
"""
from __future__ import annotations

import dataclasses
import re
import shlex
from collections.abc import Mapping
from typing import Optional

import yaml


class LaunchError(Exception):
    """A problem with a launch file or its arguments; says where when it knows."""

    def __init__(self, message: str, *, path: Optional[str] = None, line: Optional[int] = None):
        super().__init__(message)
        self.message, self.path, self.line = message, path, line

    def __str__(self) -> str:
        where = self.path or ''
        if self.line:
            where += f':{self.line}'
        return f'{where}: {self.message}' if where else self.message


# ----------------------------------------------------------------------------------------
# YAML with line numbers, so that errors can say where.

class _Map(dict):
    line = 0


class _Loader(yaml.SafeLoader):
    pass


def _construct_map(loader, node):
    loader.flatten_mapping(node)
    result = _Map(loader.construct_mapping(node, deep=True))
    result.line = node.start_mark.line + 1
    return result


_Loader.add_constructor('tag:yaml.org,2002:map', _construct_map)


def load_root(path: str) -> Entity:
    """The 'launch' entity of a YAML launch file."""
    try:
        with open(path) as handle:
            tree = yaml.load(handle, Loader=_Loader)  # noqa: S506 - a SafeLoader
    except OSError as exc:
        raise LaunchError(f'cannot read launch file: {exc.strerror}', path=path) from None
    except yaml.YAMLError as exc:
        raise LaunchError(f'not valid YAML: {exc}', path=path) from None
    if not isinstance(tree, dict) or list(tree) != ['launch']:
        raise LaunchError("expected exactly one top-level key, 'launch'", path=path,
                          line=getattr(tree, 'line', 1))
    return Entity('launch', tree['launch'], tree.line, path)


# ----------------------------------------------------------------------------------------
# Substitutions. A template is a list of parts; a part is a str or a Sub whose args are
# templates.

@dataclasses.dataclass
class Sub:
    name: str
    args: list


# name: (least, most) arguments, as each substitution's parse() checks them; substitutions.py
# evaluates exactly these.
SUBSTITUTIONS = {'var': (1, 2), 'env': (1, 2), 'eval': (1, 2), 'find-pkg-share': (1, 1),
                 'find-pkg-prefix': (1, 1), 'dirname': (0, 0)}
_IDENT = re.compile(r'[A-Za-z][A-Za-z0-9_-]*')


class _SubstitutionParser:
    def __init__(self, text: str):
        self.s, self.i = text, 0

    def error(self, message: str):
        raise LaunchError(f'cannot parse substitution in {self.s!r} (column {self.i + 1}): '
                          f'{message}')

    def parts(self, quote: Optional[str], stop=None, forbidden: str = '') -> list:
        # Text and $( ... ) until stop(c) holds for the next character c; \x means x.
        parts, buf, s = [], '', self.s
        while self.i < len(s) and not (stop and stop(s[self.i])):
            c = s[self.i]
            if s.startswith('$(', self.i):
                if buf:
                    parts.append(buf)
                    buf = ''
                parts.append(self.substitution(quote))
            elif c == '\\' and self.i + 1 < len(s):
                buf += s[self.i + 1]
                self.i += 2
            elif c in forbidden:
                self.error(f'{c!r} must be escaped or the argument quoted')
            else:
                buf += c
                self.i += 1
        if buf:
            parts.append(buf)
        return parts

    def template(self) -> list:
        # Top level: everything is text except $( ... ); quotes are literal.
        return self.parts(None) or ['']

    def substitution(self, quote: Optional[str]) -> Sub:
        start = self.i
        self.i += 2
        match = _IDENT.match(self.s, self.i)
        if not match:
            self.error("expected a substitution name after '$('")
        name, self.i = match.group(), match.end()
        args = []
        while True:
            if self.i >= len(self.s):
                self.error(f"'$({name}' is not closed with ')'")
            c = self.s[self.i]
            if c == ')':
                self.i += 1
                break
            if c != ' ':
                self.error(f"expected ' ' or ')' in '$({name} ...', got {c!r}")
            self.i += 1
            args.append(self.argument(quote))
        if name not in SUBSTITUTIONS:
            raise LaunchError(
                f"unsupported substitution '$({name} ...)' in {self.s!r}; this runner supports "
                + ', '.join(f'$({n})' for n in SUBSTITUTIONS))
        least, most = SUBSTITUTIONS[name]
        if not least <= len(args) <= most:
            expected = str(least) if least == most else f'{least} or {most}'
            raise LaunchError(f'{name} substitution expects {expected} argument(s), got '
                              f'{len(args)}: {self.s[start:self.i]!r}')
        return Sub(name, args)

    def argument(self, quote: Optional[str]) -> list:
        # A quoted template (only at the outer level, as in the grammar) or unquoted parts
        # that end at ' ' or ')'.
        s = self.s
        if quote is None and self.i < len(s) and s[self.i] in '\'"':
            q = s[self.i]
            self.i += 1
            parts = self.parts(q, lambda c: c == q)
            if self.i >= len(s):
                self.error(f'unterminated {q}-quoted argument')
            self.i += 1
            return parts or ['']
        # Unquoted, quotes and parentheses of the text must be escaped.
        parts = self.parts(quote, lambda c: c in ' )', '()' + ('\'"' if quote is None else quote))
        if not parts:
            self.error('empty substitution argument')
        return parts


def parse_template(text: str) -> list:
    return _SubstitutionParser(text).template()


def is_plain(parts: list) -> bool:
    return all(isinstance(p, str) for p in parts)


def describe(parts: list) -> str:
    """Like launch's describe(): text quoted, substitutions named."""
    def one(p):
        if isinstance(p, str):
            return f"'{p}'"
        return f'$({p.name}' + ''.join(' ' + ''.join(
            a if isinstance(a, str) else one(a) for a in arg) for arg in p.args) + ')'
    return ' + '.join(one(p) for p in parts)


def split_cmdline(parts: list) -> list[list]:
    """A cmd template as a list of argument templates (ExecuteProcess._parse_cmdline):
    literal text is split like a shell would, while a substitution's result always stays
    inside one argument, spaces and all."""
    result, arg = [], []
    for part in parts:
        if not isinstance(part, str):
            arg.append(part)
            continue
        tokens = shlex.split(part)
        if not tokens:
            result.append(arg)
            arg = []
            continue
        if part[0].isspace() and arg:
            result.append(arg)
            arg = []
        arg.append(tokens[0])
        if len(tokens) > 1:
            result.append(arg)
            arg = [tokens[-1]]
        if len(tokens) > 2:
            result.extend([t] for t in tokens[1:-1])
        if part[-1].isspace():
            result.append(arg)
            arg = []
    if arg:
        result.append(arg)
    return result


def unescape(text: str) -> str:
    return re.sub(r'\\(.)', r'\1', text)


# ----------------------------------------------------------------------------------------
# Entities: launch_yaml's view of a mapping, with its type checks.

_TYPE_WORDS = {str: 'a string', bool: 'a YAML boolean (true/false)',
               float: 'a YAML float (e.g. 5.0)', int: 'a YAML integer'}


class Entity:
    def __init__(self, type_name: str, element, line: int, path: str):
        self.type_name, self.element, self.line, self.path = type_name, element, line, path
        self.read: set[str] = set()

    def error(self, message: str) -> LaunchError:
        return LaunchError(f"'{self.type_name}': {message}", path=self.path, line=self.line)

    def attr(self, name: str, kind=str, optional: bool = True):
        """The attribute, checked to be a ``kind``, 'entities' (a list of mappings) or
        'value' (a parameter value: a scalar or a uniform list); None when absent."""
        if not isinstance(self.element, dict) or name not in self.element:
            if optional:
                return None
            raise self.error(f"missing required attribute '{name}'")
        self.read.add(name)
        value = self.element[name]
        if kind == 'entities':
            if not (isinstance(value, list) and value and all(isinstance(v, dict)
                                                               for v in value)):
                raise self.error(f"attribute '{name}' must be a list of mappings")
            return [Entity(name, v, getattr(v, 'line', self.line), self.path) for v in value]
        if kind == 'value':
            if isinstance(value, (str, bool, int, float)) or (
                    isinstance(value, list)
                    and all(isinstance(v, (str, bool, int, float)) for v in value)):
                return value
            raise self.error(f"attribute '{name}' must be a scalar or a list of scalars, got "
                             f'{type(value).__name__}')
        self._check_type(name, value, kind)
        return value

    def _check_type(self, name: str, value, kind):
        # launch_yaml only accepts the declared type (strings everywhere but a few places);
        # strings where a bool/number is declared pass its check but then misbehave (the
        # string 'false' is truthy), so they are refused here.
        if isinstance(value, kind) and not (kind in (int, float) and isinstance(value, bool)):
            return
        hint = ''
        if kind is str and value is None:
            hint = " (an empty value is null in YAML: write '' for an empty string)"
        elif kind is str and not isinstance(value, (dict, list)):
            hint = f" (quote it: {name}: '{value}')"
        raise self.error(f"attribute '{name}' must be {_TYPE_WORDS[kind]}, got "
                         f'{type(value).__name__} {value!r}{hint}')

    def template(self, name: str, optional: bool = True) -> Optional[list]:
        text = self.attr(name, str, optional)
        if text is None:
            return None
        try:
            return parse_template(text)
        except LaunchError as exc:
            raise self.error(f"attribute '{name}': {exc.message}") from None

    def refuse(self, name: str, why: str):
        """Valid launch that this runner does not support: an error, never ignored."""
        if isinstance(self.element, dict) and name in self.element:
            raise self.error(f"attribute '{name}' is valid launch but not supported by this "
                             f'runner: {why}')

    def children(self) -> list[Entity]:
        if isinstance(self.element, dict):
            if 'children' not in self.element:
                raise self.error("expected a 'children' list")
            self.read.add('children')
            items = self.element['children']
        else:
            items = self.element
        if not isinstance(items, list):
            raise self.error('children must be a list of single-key mappings')
        result = []
        for item in items:
            if not isinstance(item, dict) or len(item) != 1:
                raise LaunchError('each child must be a mapping with one key, the entity type; '
                                  f'got {item!r}', path=self.path,
                                  line=getattr(item, 'line', self.line))
            (type_name, element), = item.items()
            result.append(Entity(str(type_name), element,
                                 getattr(element, 'line', 0) or item.line, self.path))
        return result

    def assert_parsed(self, hints: Optional[Mapping[str, str]] = None):
        """Every key was read: launch_yaml rejects unknown keys, so do we."""
        if not isinstance(self.element, dict):
            if self.element is not None and not isinstance(self.element, list):
                raise self.error(f'expected a mapping, got {self.element!r}')
            return
        unexpected = sorted(set(self.element) - self.read)
        if unexpected:
            hint = ''.join(f'; {(hints or {})[k]}' for k in unexpected if k in (hints or {}))
            raise self.error(f'unexpected key(s) {unexpected} (launch_yaml rejects them too)'
                             + hint)
