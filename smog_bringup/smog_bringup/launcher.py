"""Run a ROS 2 YAML launch file the way ``ros2 launch`` would, without the launch packages.

ROS 2 comes from PyPI wheels here and ``launch``, ``launch_ros`` and ``ros2cli`` are not
installable, so this module reads the standard launch_yaml schema of ROS 2 Jazzy (launch 3.4,
launch_ros 0.26) and starts the same executables with the same command lines that
launch_ros builds. A mission is therefore described once: the same file works with
``ros2 launch`` on a full install and with this runner here.

Constructs outside the supported subset are refused with the file and line, never ignored;
attribute types are checked as launch_yaml checks them, so a file accepted here is also
accepted by ``ros2 launch``.

Supported: actions ``arg`` (default, description, choice), ``let``, ``group`` (scoped),
``push-ros-namespace``/``push_ros_namespace``, ``set_env``, ``unset_env``, ``node`` and
``executable``; ``if``/``unless`` on every action; substitutions ``$(var)``, ``$(env)``,
``$(eval)``, ``$(find-pkg-share)``, ``$(find-pkg-prefix)``, ``$(dirname)``, ``$(filename)``.

Pure Python (PyYAML only, no rclpy), so it is cheap to import and to test.
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib
import math
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from typing import Callable, Iterable, Mapping, Optional, Union

import yaml

__all__ = ['LaunchError', 'LaunchArgument', 'ProcessSpec', 'LaunchDescription', 'run',
           'format_specs', 'find_package_prefix', 'find_package_share']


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


@dataclasses.dataclass
class LaunchArgument:
    """A declared launch argument (an ``arg`` action), as ``ros2 launch --show-args`` lists it."""

    name: str
    default: Optional[str]       # described like launch does: "'3'", or None when required
    description: str
    choices: Optional[list[str]]
    conditional: bool            # declared under an if/unless: only used in some runs
    line: int


@dataclasses.dataclass
class ProcessSpec:
    """One process to start, fully resolved."""

    name: str                    # launch's label: exec_name or executable basename, plus '-N'
    cmd: list[str]
    env: dict[str, str]
    cwd: Optional[str] = None
    node_name: Optional[str] = None    # fully qualified ROS node name, when launch can know it
    required: bool = False       # on_exit: shutdown, ROS 2's form of ROS 1's required="true"
    respawn: bool = False
    respawn_delay: float = 0.0
    respawn_max_retries: int = -1
    sigterm_timeout: float = 5.0
    sigkill_timeout: float = 5.0
    output: str = 'log'          # launch's default: stdout to the log file, stderr to the screen
    params: dict[str, dict] = dataclasses.field(default_factory=dict)  # params files we wrote
    line: int = 0


# ----------------------------------------------------------------------------------------
# The ament index, as ament_index_python and `ros2 run` read it.

def find_package_prefix(package: str, environ: Optional[Mapping[str, str]] = None) -> str:
    """Return the AMENT_PREFIX_PATH entry where ``package`` is registered."""
    environ = os.environ if environ is None else environ
    search = environ.get('AMENT_PREFIX_PATH', '')
    if not search:
        raise LaunchError('AMENT_PREFIX_PATH is not set (source setup.bash first)')
    for prefix in search.split(os.pathsep):
        marker = os.path.join(prefix, 'share', 'ament_index', 'resource_index', 'packages',
                              package)
        if prefix and os.path.isfile(marker):
            return prefix
    raise LaunchError(f"package '{package}' not found, searching: {search.split(os.pathsep)}")


def find_package_share(package: str, environ: Optional[Mapping[str, str]] = None) -> str:
    return os.path.join(find_package_prefix(package, environ), 'share', package)


def _find_executable(package: str, executable: str, environ: Mapping[str, str]) -> str:
    # launch_ros's ExecutableInPackage, which is what `ros2 run` does too.
    prefix = find_package_prefix(package, environ)
    libexec = os.path.join(prefix, 'lib', package)
    if not os.path.exists(libexec):
        raise LaunchError(f"package '{package}' found at '{prefix}', but libexec directory "
                          f"'{libexec}' does not exist")
    found = shutil.which(executable, path=libexec)
    if found is None:
        raise LaunchError(f"executable '{executable}' not found on the libexec directory "
                          f"'{libexec}'")
    return found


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


# ----------------------------------------------------------------------------------------
# Substitutions: launch's frontend grammar (launch/frontend/grammar.lark), hand-parsed.
# A template is a list of parts; a part is a str or a _Sub whose args are templates.

@dataclasses.dataclass
class _Sub:
    name: str
    args: list


# name: (least, most) arguments, as each substitution's parse() checks them.
_SUBSTITUTIONS = {'var': (1, 2), 'env': (1, 2), 'eval': (1, 2), 'find-pkg-share': (1, 1),
                  'find-pkg-prefix': (1, 1), 'dirname': (0, 0), 'filename': (0, 0)}
_IDENT = re.compile(r'[A-Za-z][A-Za-z0-9_-]*')


class _SubstitutionParser:
    def __init__(self, text: str):
        self.s, self.i = text, 0

    def error(self, message: str):
        raise LaunchError(f'cannot parse substitution in {self.s!r} (column {self.i + 1}): '
                          f'{message}')

    def template(self) -> list:
        # Top level: everything is text except $( ... ); quotes are literal, \x means x.
        parts, buf, s = [], '', self.s
        while self.i < len(s):
            if s.startswith('$(', self.i):
                if buf:
                    parts.append(buf)
                    buf = ''
                parts.append(self.substitution(quote=None))
            elif s[self.i] == '\\' and self.i + 1 < len(s):
                buf += s[self.i + 1]
                self.i += 2
            else:
                buf += s[self.i]
                self.i += 1
        if buf or not parts:
            parts.append(buf)
        return parts

    def substitution(self, quote: Optional[str]) -> _Sub:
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
            args.append(self.value(quote))
        if name not in _SUBSTITUTIONS:
            raise LaunchError(
                f"unsupported substitution '$({name} ...)' in {self.s!r}; this runner supports "
                + ', '.join(f'$({n})' for n in _SUBSTITUTIONS))
        least, most = _SUBSTITUTIONS[name]
        if not least <= len(args) <= most:
            expected = str(least) if least == most else f'{least} or {most}'
            raise LaunchError(f'{name} substitution expects {expected} argument(s), got '
                              f'{len(args)}: {self.s[start:self.i]!r}')
        return _Sub(name, args)

    def value(self, quote: Optional[str]) -> list:
        # One argument: a quoted template (only at the outer level, as in the grammar) or
        # unquoted parts that end at ' ' or ')'.
        s = self.s
        if quote is None and self.i < len(s) and s[self.i] in '\'"':
            q = s[self.i]
            self.i += 1
            parts, buf = [], ''
            while True:
                if self.i >= len(s):
                    self.error(f'unterminated {q}-quoted argument')
                c = s[self.i]
                if c == q:
                    self.i += 1
                    break
                if s.startswith('$(', self.i):
                    if buf:
                        parts.append(buf)
                        buf = ''
                    parts.append(self.substitution(quote=q))
                elif c == '\\' and self.i + 1 < len(s):
                    buf += s[self.i + 1]
                    self.i += 2
                else:
                    buf += c
                    self.i += 1
            if buf or not parts:
                parts.append(buf)
            return parts
        forbidden = '()' + ('\'"' if quote is None else quote)
        parts, buf = [], ''
        while self.i < len(s) and s[self.i] not in ' )':
            c = s[self.i]
            if s.startswith('$(', self.i):
                if buf:
                    parts.append(buf)
                    buf = ''
                parts.append(self.substitution(quote=quote))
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
        if not parts:
            self.error('empty substitution argument')
        return parts


def _parse_template(text: str) -> list:
    return _SubstitutionParser(text).template()


def _is_plain(parts: list) -> bool:
    return all(isinstance(p, str) for p in parts)


def _describe(parts: list) -> str:
    # Like launch's describe(): text quoted, substitutions named.
    def one(p):
        if isinstance(p, str):
            return f"'{p}'"
        return f'$({p.name}' + ''.join(' ' + ''.join(
            a if isinstance(a, str) else one(a) for a in arg) for arg in p.args) + ')'
    return ' + '.join(one(p) for p in parts)


def _split_cmdline(parts: list) -> list[list]:
    # ExecuteProcess._parse_cmdline: literal text is split like a shell would, while a
    # substitution's result always stays inside one argument, spaces and all.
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


# ----------------------------------------------------------------------------------------
# The launch context: launch configurations and environment, scoped by groups.

class _Context:
    def __init__(self, path: str, configs: dict, environ: dict, params_dir: Optional[str],
                 warn: Callable[[str], None]):
        self.path, self.configs, self.env = path, configs, environ
        self.params_dir, self.warn = params_dir, warn
        self.stack: list = []
        self.specs: list[ProcessSpec] = []

    def push(self):
        self.stack.append((dict(self.configs), dict(self.env)))

    def pop(self):
        self.configs, self.env = self.stack.pop()

    def perform(self, parts: list) -> str:
        return ''.join(p if isinstance(p, str) else self.substitute(p) for p in parts)

    def substitute(self, sub: _Sub) -> str:
        args = sub.args
        if sub.name == 'var':
            name = self.perform(args[0])
            if name in self.configs:
                return self.configs[name]
            if len(args) == 2:
                return self.perform(args[1])
            raise LaunchError(f"launch configuration '{name}' does not exist")
        if sub.name == 'env':
            default = self.perform(args[1]) if len(args) == 2 else None
            name = self.perform(args[0])
            value = self.env.get(name, default)
            if value is None:
                raise LaunchError(f"environment variable '{name}' does not exist")
            return value
        if sub.name == 'eval':
            return self.evaluate(args)
        if sub.name == 'find-pkg-share':
            return find_package_share(self.perform(args[0]), self.env)
        if sub.name == 'find-pkg-prefix':
            return find_package_prefix(self.perform(args[0]), self.env)
        if sub.name == 'dirname':
            return os.path.dirname(self.path)
        if sub.name == 'filename':
            return self.path
        raise AssertionError(sub.name)

    def evaluate(self, args: list) -> str:
        # launch's PythonExpression: eval() with math's names in scope, the result as str().
        modules = ['math']
        if len(args) == 2:
            if not _is_plain(args[1]):
                raise LaunchError('the module list of $(eval) must be plain text')
            modules = [m.strip() for m in ''.join(args[1]).split(',')]
        expression = self.perform(args[0])
        scope: dict = {}
        try:
            for name in modules:
                module = importlib.import_module(name)
                if module is math:
                    scope.update(vars(math))
                scope[module.__name__] = module
            return str(eval(expression, {}, scope))  # noqa: S307 - launch's semantics
        except Exception as exc:
            raise LaunchError(f'$(eval) of {expression!r} failed: {type(exc).__name__}: {exc}')


# ----------------------------------------------------------------------------------------
# Entities: launch_yaml's view of a mapping, with its type checks.

_TYPE_WORDS = {str: 'a string', bool: 'a YAML boolean (true/false)',
               float: 'a YAML float (e.g. 5.0)', int: 'a YAML integer'}


class _Entity:
    def __init__(self, type_name: str, element, line: int, path: str):
        self.type_name, self.element, self.line, self.path = type_name, element, line, path
        self.read: set[str] = set()

    def error(self, message: str) -> LaunchError:
        return LaunchError(f"'{self.type_name}': {message}", path=self.path, line=self.line)

    def attr(self, name: str, kind=str, optional: bool = True):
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
            return [_Entity(name, v, getattr(v, 'line', self.line), self.path) for v in value]
        if kind == 'value':    # a parameter value: a scalar or a uniform list
            if isinstance(value, (str, bool, int, float)) or (
                    isinstance(value, list)
                    and all(isinstance(v, (str, bool, int, float)) for v in value)):
                return value
            raise self.error(f"attribute '{name}' must be a scalar or a list of scalars, got "
                             f'{type(value).__name__}')
        # launch_yaml only accepts the declared type (strings everywhere but a few places);
        # strings where a bool/number is declared pass its check but then misbehave (the
        # string 'false' is truthy), so they are refused here.
        ok = isinstance(value, kind) and not (kind in (int, float) and isinstance(value, bool))
        if not ok:
            hint = ''
            if kind is str and value is None:
                hint = " (an empty value is null in YAML: write '' for an empty string)"
            elif kind is str and not isinstance(value, (dict, list)):
                hint = f" (quote it: {name}: '{value}')"
            raise self.error(f"attribute '{name}' must be {_TYPE_WORDS[kind]}, got "
                             f'{type(value).__name__} {value!r}{hint}')
        return value

    def template(self, name: str, optional: bool = True) -> Optional[list]:
        text = self.attr(name, str, optional)
        if text is None:
            return None
        try:
            return _parse_template(text)
        except LaunchError as exc:
            raise self.error(f"attribute '{name}': {exc.message}") from None

    def refuse(self, name: str, why: str):
        if isinstance(self.element, dict) and name in self.element:
            raise self.error(f"attribute '{name}' is valid launch but not supported by this "
                             f'runner: {why}')

    def children(self) -> list['_Entity']:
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
            result.append(_Entity(str(type_name), element,
                                  getattr(element, 'line', 0) or item.line, self.path))
        return result

    def assert_parsed(self, hints: Optional[Mapping[str, str]] = None):
        if not isinstance(self.element, dict):
            if self.element is not None and not isinstance(self.element, list):
                raise self.error(f'expected a mapping, got {self.element!r}')
            return
        unexpected = sorted(set(self.element) - self.read)
        if unexpected:
            hint = ''.join(f'; {(hints or {})[k]}' for k in unexpected if k in (hints or {}))
            raise self.error(f'unexpected key(s) {unexpected} (launch_yaml rejects them too)'
                             + hint)


def _condition(entity: _Entity):
    # Action.parse: every action may carry one of if/unless.
    if_, unless = entity.template('if'), entity.template('unless')
    if if_ is not None and unless is not None:
        raise entity.error("if and unless conditions can't be used simultaneously")
    if if_ is not None:
        return ('if', if_)
    if unless is not None:
        return ('unless', unless)
    return None


def _holds(ctx: _Context, condition) -> bool:
    if condition is None:
        return True
    kind, parts = condition
    text = ctx.perform(parts).strip().lower()
    if text not in ('true', '1', 'false', '0'):
        raise LaunchError(f"'{kind}' condition {_describe(parts)} evaluated to {text!r}; "
                          "expected one of 'true', '1', 'false', '0' (any case)")
    return (text in ('true', '1')) == (kind == 'if')


# ----------------------------------------------------------------------------------------
# Actions. parse() runs for the whole file before anything executes, so an unsupported
# construct is refused even inside a group whose condition is false, as launch does.

class _Action:
    line = 0
    condition = None

    def visit(self, ctx: _Context):
        try:
            if _holds(ctx, self.condition):
                self.execute(ctx)
        except LaunchError as exc:
            if exc.line is None:
                exc.path, exc.line = ctx.path, self.line
            raise

    def execute(self, ctx: _Context):
        raise NotImplementedError


class _Arg(_Action):
    def __init__(self, e: _Entity):
        self.name = _unescape(e.attr('name', optional=False))
        self.default = e.template('default')
        description = e.attr('description')
        choices = e.attr('choice', 'entities')
        self.choices = None
        if choices is not None:
            self.choices = []
            for c in choices:
                self.choices.append(_unescape(c.attr('value', optional=False)))
                c.assert_parsed()
        # DeclareLaunchArgument's wording, so --show-args reads like ros2 launch's.
        if description is None:
            description = ('no description given' if self.choices is None
                           else f'One of: {self.choices}')
        else:
            description = _unescape(description)
            if self.choices is not None:
                description += ('' if description.endswith('.') else '.') + \
                    f' Valid choices are: {self.choices}'
        self.description = description

    def execute(self, ctx):
        if self.name not in ctx.configs:
            if self.default is None:
                raise LaunchError(f"required launch argument '{self.name}' (description: "
                                  f"'{self.description}') was not provided: pass "
                                  f'{self.name}:=<value>')
            ctx.configs[self.name] = ctx.perform(self.default)
        value = ctx.configs[self.name]
        if self.choices is not None and value not in self.choices:
            raise LaunchError(f"argument '{self.name}' provided value '{value}' is not valid. "
                              f'Valid options are: {self.choices}')


class _Let(_Action):
    def __init__(self, e: _Entity):
        self.name, self.value = e.template('name', False), e.template('value', False)

    def execute(self, ctx):
        ctx.configs[ctx.perform(self.name)] = ctx.perform(self.value)


class _SetEnv(_Action):
    def __init__(self, e: _Entity):
        self.name, self.value = e.template('name', False), e.template('value', False)

    def execute(self, ctx):
        ctx.env[ctx.perform(self.name)] = ctx.perform(self.value)


class _UnsetEnv(_Action):
    def __init__(self, e: _Entity):
        self.name = e.template('name', False)

    def execute(self, ctx):
        ctx.env.pop(ctx.perform(self.name), None)


class _PushNamespace(_Action):
    def __init__(self, e: _Entity):
        self.namespace = e.template('namespace', False)

    def execute(self, ctx):
        pushed = ctx.perform(self.namespace)
        previous = ctx.configs.get('ros_namespace')
        namespace = _absolute(_prefix_namespace(previous, pushed))
        _validate_namespace(namespace)
        # Kept where launch_ros keeps it, so $(var ros_namespace) works as it does there.
        ctx.configs['ros_namespace'] = namespace


class _Group(_Action):
    def __init__(self, e: _Entity, parse_children):
        e.refuse('forwarding', 'only the default forwarding: true is supported')
        e.refuse('keep', "use 'let' inside the group instead")
        scoped = e.attr('scoped', bool)
        self.scoped = True if scoped is None else scoped
        self.children = parse_children(e)

    def execute(self, ctx):
        # Scoped (the default): launch configurations, the pushed ROS namespace included,
        # and environment changes end with the group.
        if self.scoped:
            ctx.push()
        try:
            for action in self.children:
                action.visit(ctx)
        finally:
            if self.scoped:
                ctx.pop()


_OUTPUTS = ('screen', 'log', 'both')


class _Process(_Action):
    """What ExecuteProcess.parse reads; shared by `executable` and `node`."""

    def __init__(self, e: _Entity):
        e.refuse('launch-prefix', 'prefixes (gdb, valgrind) would change what is started')
        shell = e.attr('shell', bool)
        if shell:
            raise e.error("attribute 'shell: true' is not supported by this runner")
        emulate_tty = e.attr('emulate_tty', bool)
        if emulate_tty:
            raise e.error("attribute 'emulate_tty: true' is not supported by this runner")
        self.cwd = e.template('cwd')
        self.output = e.template('output')
        on_exit = e.attr('on_exit')
        if on_exit is not None and on_exit != 'shutdown':
            raise e.error(f"attribute on_exit expected to be 'shutdown', got {on_exit!r} "
                          '(other on_exit actions are not supported by launch frontends)')
        self.required = on_exit == 'shutdown'
        self.respawn = e.template('respawn')
        self.respawn_delay = e.attr('respawn_delay', float)
        self.respawn_max_retries = e.attr('respawn_max_retries', int)
        self.sigterm_timeout = e.attr('sigterm_timeout', float)
        self.sigkill_timeout = e.attr('sigkill_timeout', float)
        for what, value in (('respawn_delay', self.respawn_delay),
                            ('sigterm_timeout', self.sigterm_timeout),
                            ('sigkill_timeout', self.sigkill_timeout)):
            if value is not None and value < 0:
                raise e.error(f"attribute {what} must be non-negative, got {value}")
        self.env_entries = []
        for entry in e.attr('env', 'entities') or []:
            self.env_entries.append((entry.template('name', False),
                                     entry.template('value', False)))
            entry.assert_parsed()

    def make_spec(self, ctx: _Context, label: str, cmd: list[str], **extra) -> ProcessSpec:
        env = dict(ctx.env)
        for name, value in self.env_entries:
            env[ctx.perform(name)] = ctx.perform(value)
        # ExecuteLocal honours this override before anything in the file.
        output = ctx.env.get('OVERRIDE_LAUNCH_PROCESS_OUTPUT') or (
            ctx.perform(self.output) if self.output is not None else 'log')
        if output not in _OUTPUTS:
            raise LaunchError(f"output {output!r} is not supported (use one of {_OUTPUTS})")
        respawn = False
        if self.respawn is not None:
            respawn = _to_bool(ctx.perform(self.respawn), 'respawn')

        def timeout(attribute, config):
            if attribute is not None:
                return attribute
            # Like ExecuteProcess's default LaunchConfiguration('sigterm_timeout', default=5).
            text = ctx.configs.get(config, '5')
            try:
                return float(text)
            except ValueError:
                raise LaunchError(f'launch configuration {config}={text!r} is not a number')
        ctx_count = len(ctx.specs) + 1
        spec = ProcessSpec(
            name=f'{label}-{ctx_count}', cmd=cmd, env=env,
            cwd=ctx.perform(self.cwd) if self.cwd is not None else None,
            required=self.required, respawn=respawn,
            respawn_delay=self.respawn_delay or 0.0,
            respawn_max_retries=-1 if self.respawn_max_retries is None
            else self.respawn_max_retries,
            sigterm_timeout=timeout(self.sigterm_timeout, 'sigterm_timeout'),
            sigkill_timeout=timeout(self.sigkill_timeout, 'sigkill_timeout'),
            output=output, line=self.line, **extra)
        ctx.specs.append(spec)
        return spec


class _Executable(_Process):
    def __init__(self, e: _Entity):
        super().__init__(e)
        self.cmd = _split_cmdline(e.template('cmd', False))
        self.label = e.template('name')

    def execute(self, ctx):
        cmd = [ctx.perform(arg) for arg in self.cmd]
        if not cmd or not cmd[0]:
            raise LaunchError("'executable' has an empty cmd")
        if shutil.which(cmd[0], path=ctx.env.get('PATH')) is None:
            raise LaunchError(f"executable '{cmd[0]}' not found (PATH and file checked)")
        label = ctx.perform(self.label) if self.label is not None else os.path.basename(cmd[0])
        self.make_spec(ctx, label, cmd)


class _Node(_Process):
    """launch_ros's Node: the executable from the ament index, then the ROS arguments."""

    def __init__(self, e: _Entity):
        super().__init__(e)
        e.refuse('node-name', 'use name')
        args, ros_args = e.template('args'), e.template('ros_args')
        self.args = _split_cmdline(args) if args is not None else []
        self.ros_args = _split_cmdline(ros_args) if ros_args is not None else None
        self.name = e.template('name')
        self.exec_name = e.template('exec_name')
        self.package = e.template('pkg')
        self.executable = e.template('exec', False)
        self.namespace = e.template('namespace')
        self.remaps = []
        for remap in e.attr('remap', 'entities') or []:
            self.remaps.append((remap.template('from', False), remap.template('to', False)))
            remap.assert_parsed()
        self.params = []   # ('file', template) or ('value', name template, value)
        for param in e.attr('param', 'entities') or []:
            param.refuse('allow_substs', 'substitutions inside parameter files')
            param.refuse('param', 'nested parameters; use dotted names (a.b) instead')
            source, name = param.template('from'), param.template('name')
            if source is not None and name is not None:
                raise param.error('name and from attributes are mutually exclusive')
            if source is not None:
                self.params.append(('file', source))
            elif name is not None:
                self.params.append(('value', name, _param_value(param)))
            else:
                raise param.error('param entity should have a name or a from attribute')
            param.assert_parsed()

    def execute(self, ctx):
        executable = ctx.perform(self.executable)
        if self.package is not None:
            path = _find_executable(ctx.perform(self.package), executable, ctx.env)
        else:
            path = executable
        # The order Node.__init__ and Node._perform_substitutions build.
        cmd = [path] + [ctx.perform(a) for a in self.args]
        if self.ros_args is not None:
            cmd += ['--ros-args'] + [ctx.perform(a) for a in self.ros_args]
        cmd.append('--ros-args')
        name = None
        if self.name is not None:
            name = ctx.perform(self.name)
            _validate_node_name(name)
            cmd += ['-r', f'__node:={name}']
        namespace = ctx.perform(self.namespace) if self.namespace is not None else None
        namespace = _absolute(_prefix_namespace(ctx.configs.get('ros_namespace'), namespace))
        if namespace is not None:
            _validate_namespace(namespace)
            cmd += ['-r', f'__ns:={namespace}']
        # Parameters go to the fully qualified node when launch knows it, else to every node
        # of the process ('/**').
        full_name = _prefix_namespace(namespace, name) if None not in (namespace, name) else None
        params = {}
        for param in self.params:
            if param[0] == 'file':
                file = ctx.perform(param[1])
                if not os.path.isfile(file):
                    # launch_ros warns and leaves the file out; so do we, loudly.
                    ctx.warn(f'Parameter file path is not a file: {file}')
                    continue
                cmd += ['--params-file', file]
            else:
                pname = ctx.perform(param[1])
                content = {full_name or '/**': {'ros__parameters': {
                    pname: _evaluate_param(ctx, param[2], pname)}}}
                # Each name/value param becomes its own temporary file, as launch_ros does.
                with tempfile.NamedTemporaryFile(mode='w', prefix='launch_params_',
                                                 delete=False, dir=ctx.params_dir) as handle:
                    yaml.dump(content, handle, default_flow_style=False)
                params[handle.name] = content
                cmd += ['--params-file', handle.name]
        for source, target in self.remaps:
            cmd += ['-r', f'{ctx.perform(source)}:={ctx.perform(target)}']
        label = (ctx.perform(self.exec_name) if self.exec_name is not None
                 else os.path.basename(path))
        self.make_spec(ctx, label, cmd, node_name=full_name, params=params)


@dataclasses.dataclass
class _Template:
    parts: list


def _param_value(param: _Entity):
    # parse_if_substitutions: literal YAML scalars are kept as they are (so '3' stays a
    # string), strings with substitutions are typed by YAML rules once performed.
    raw = param.attr('value', 'value', optional=False)

    def one(x):
        if not isinstance(x, str):
            return x
        try:
            parts = _parse_template(x)
        except LaunchError as exc:
            raise param.error(exc.message) from None
        return ''.join(parts) if _is_plain(parts) else _Template(parts)
    if isinstance(raw, list):
        items = [one(x) for x in raw]
        kinds = {type(x) for x in items if not isinstance(x, _Template)}
        if len(kinds) > 1:
            raise param.error(f'parameter value {raw!r} is a non-uniform list')
        return items
    return one(raw)


def _evaluate_param(ctx: _Context, value, name: str):
    def typed(text: str):
        if not text:
            return text
        try:
            result = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise LaunchError(f"parameter '{name}': {text!r} is not valid YAML: {exc}")
        if isinstance(result, list):
            if result and not all(isinstance(x, type(result[0])) for x in result):
                raise LaunchError(f"parameter '{name}': {text!r} is a non-uniform list")
            if all(isinstance(x, (str, bool, int, float)) for x in result):
                return result
        elif isinstance(result, (str, bool, int, float)):
            return result
        raise LaunchError(f"parameter '{name}': {text!r} gives a {type(result).__name__}; "
                          'parameters are scalars or uniform lists')
    if isinstance(value, _Template):
        return typed(ctx.perform(value.parts))
    if isinstance(value, list):
        items = [typed(ctx.perform(x.parts)) if isinstance(x, _Template) else x for x in value]
        if items and not all(isinstance(x, type(items[0])) for x in items):
            raise LaunchError(f"parameter '{name}': {items!r} is a non-uniform list")
        return items
    return value


def _to_bool(text: str, what: str) -> bool:
    # coerce_to_type(..., bool): '1'/'0' and YAML booleans.
    text = {'1': 'true', '0': 'false'}.get(text, text)
    try:
        value = yaml.safe_load(text) if text else None
    except yaml.YAMLError:
        value = None
    if not isinstance(value, bool):
        raise LaunchError(f'{what}: cannot convert {text!r} to a boolean')
    return value


def _unescape(text: str) -> str:
    return re.sub(r'\\(.)', r'\1', text)


# launch_ros's namespace_utils, and rmw's name rules.

def _prefix_namespace(base: Optional[str], ns: Optional[str]) -> Optional[str]:
    if base is None and ns is None:
        return None
    if ns is None:
        combined = base
    elif not base or ns.startswith('/'):
        combined = ns
    else:
        combined = ('' if base == '/' else base) + '/' + ns
    return combined if combined == '/' else combined.rstrip('/')


def _absolute(ns: Optional[str]) -> Optional[str]:
    if ns is None or ns.startswith('/'):
        return ns
    return '/' + ns


_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')


def _validate_node_name(name: str):
    if not _TOKEN.fullmatch(name) or len(name) > 255:
        raise LaunchError(f"invalid node name {name!r}: letters, digits and '_' only, not "
                          'starting with a digit')


def _validate_namespace(ns: str):
    if ns == '/':
        return
    if not ns.startswith('/') or ns.endswith('/') or not all(
            _TOKEN.fullmatch(t) for t in ns[1:].split('/')):
        raise LaunchError(f"invalid namespace {ns!r}: '/'-separated tokens of letters, digits "
                          "and '_', none starting with a digit")


# ----------------------------------------------------------------------------------------
# The file.

_HINTS = {'required': "to end the launch when this process exits, use on_exit: shutdown "
                      "(ROS 2's 'required')",
          'parameters': "parameters are given as a 'param' list",
          'remappings': "remappings are given as a 'remap' list",
          'executable': "the executable is 'exec'",
          'package': "the package is 'pkg'"}

_ACTIONS = {'arg': _Arg, 'let': _Let, 'set_env': _SetEnv, 'unset_env': _UnsetEnv,
            'push-ros-namespace': _PushNamespace, 'push_ros_namespace': _PushNamespace,
            'group': _Group, 'executable': _Executable, 'node': _Node}

_UNSUPPORTED = {
    'for': "the 'for' loop is not in ROS 2 Jazzy's launch (ForLoop/ForEach came after Jazzy, "
           "in Kilted); write one group per instance guarded by if: $(eval ...)",
    'for_each': "'for_each' is not in ROS 2 Jazzy's launch (it came after Jazzy, in Kilted); "
                'write one group per instance guarded by if: $(eval ...)',
    'include': 'including other launch files is not supported by this runner',
}


class LaunchDescription:
    """A parsed YAML launch file: its declared arguments, and its processes once resolved."""

    # Launch configurations that ExecuteProcess reads although no file declares them.
    BUILTIN_ARGUMENTS = ('sigterm_timeout', 'sigkill_timeout')

    def __init__(self, path: str):
        self.path = os.path.abspath(path)
        try:
            with open(self.path) as handle:
                tree = yaml.load(handle, Loader=_Loader)  # noqa: S506 - a SafeLoader
        except OSError as exc:
            raise LaunchError(f'cannot read launch file: {exc.strerror}', path=path) from None
        except yaml.YAMLError as exc:
            raise LaunchError(f'not valid YAML: {exc}', path=path) from None
        if not isinstance(tree, dict) or list(tree) != ['launch']:
            raise LaunchError("expected exactly one top-level key, 'launch'", path=self.path,
                              line=getattr(tree, 'line', 1))
        root = _Entity('launch', tree['launch'], tree.line, self.path)
        deprecated = root.attr('deprecated')
        if deprecated is not None:
            print(f'[WARNING] [launch]: {self.path} is deprecated: {deprecated}', file=sys.stderr)
        self.actions = self._parse_children(root)
        root.assert_parsed()
        self.arguments = self._collect_arguments(self.actions, False, {})

    def _parse_children(self, entity: _Entity) -> list[_Action]:
        actions = []
        for child in entity.children():
            if child.type_name in _UNSUPPORTED:
                raise child.error(_UNSUPPORTED[child.type_name])
            cls = _ACTIONS.get(child.type_name)
            if cls is None:
                raise child.error(f'unsupported or unknown action; this runner supports '
                                  f'{sorted(_ACTIONS)}')
            try:
                action = cls(child, self._parse_children) if cls is _Group else cls(child)
                action.condition = _condition(child)
            except LaunchError as exc:
                if exc.line is None:
                    exc.path, exc.line = self.path, child.line
                raise
            action.line = child.line
            child.assert_parsed(_HINTS)
            actions.append(action)
        return actions

    def _collect_arguments(self, actions, conditional, seen) -> list[LaunchArgument]:
        # Like LaunchDescription.get_launch_arguments(): every arg in the tree, first wins.
        for action in actions:
            under_condition = conditional or action.condition is not None
            if isinstance(action, _Arg) and action.name not in seen:
                seen[action.name] = LaunchArgument(
                    action.name, None if action.default is None else _describe(action.default),
                    action.description, action.choices, under_condition, action.line)
            elif isinstance(action, _Group):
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
        """Evaluate the file with ``arguments`` (a mapping, or 'name:=value' strings)."""
        configs = _parse_arguments(arguments)
        known = {a.name for a in self.arguments} | set(self.BUILTIN_ARGUMENTS)
        unknown = sorted(set(configs) - known)
        if unknown:
            raise LaunchError(f"unknown launch argument(s) {', '.join(unknown)} for "
                              f'{os.path.basename(self.path)}\n' + self.format_arguments())
        if warn is None:
            def warn(message):
                print(f'[WARNING] [launch_ros]: {message}', file=sys.stderr)
        ctx = _Context(self.path, configs, dict(os.environ if environ is None else environ),
                       params_dir, warn)
        try:
            for action in self.actions:
                action.visit(ctx)
        except LaunchError:
            _remove_params_files(ctx.specs)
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


def _remove_params_files(specs: Iterable[ProcessSpec]):
    for spec in specs:
        for path in spec.params:
            try:
                os.unlink(path)
            except FileNotFoundError:
                pass


# ----------------------------------------------------------------------------------------
# Supervision: start, stream output, shut down the way launch's ExecuteLocal does.

_POLL_S = 0.05


def _die_with_us():
    """Return a preexec_fn that has the kernel SIGKILL the child if the runner dies.

    Children live in sessions of their own (see _Supervisor.start), so a SIGKILL of the
    runner's process group no longer reaches them; this keeps them from being orphaned then.
    Linux only; elsewhere None.
    """
    if not sys.platform.startswith('linux'):
        return None
    import ctypes
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent, pr_set_pdeathsig = os.getpid(), 1

    def preexec():
        prctl(pr_set_pdeathsig, signal.SIGKILL)
        if os.getppid() != parent:   # the runner died before prctl: die now
            os._exit(1)
    return preexec
# (stdout to screen, stdout to log, stderr to screen, stderr to log), as launch.logging's
# get_output_loggers() routes each output mode.
_ROUTES = {'screen': (True, False, True, False), 'log': (False, True, True, True),
           'both': (True, True, True, True)}


class _Running:
    def __init__(self, spec: ProcessSpec):
        self.spec = spec
        self.popen: Optional[subprocess.Popen] = None
        self.readers: list[threading.Thread] = []
        self.sigint_at: Optional[float] = None
        self.term_sent = self.kill_sent = False
        self.respawns = 0
        self.respawn_at: Optional[float] = None


class _Supervisor:
    def __init__(self, specs: list[ProcessSpec], out, err):
        self.procs = [_Running(s) for s in specs]
        self.out, self.err = out, err
        self.lock = threading.Lock()
        self.shutting_down = False
        self.failed = False
        self.signals: list[int] = []
        self.interrupted = False
        self.log_file = None
        self.preexec = _die_with_us()

    def write(self, stream, text: str):
        with self.lock:
            if stream is not None:
                stream.write(text + '\n')
                stream.flush()

    def log(self, level: str, who: str, message: str):
        text = f'[{level}] [{who}]: {message}'
        self.write(self.err, text)
        if self.log_file is not None:
            self.write(self.log_file, text)

    def open_log(self):
        # Only when a process logs to file; the directory launch would use.
        base = os.environ.get('ROS_LOG_DIR') or os.path.join(
            os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros'), 'log')
        stamp = datetime.datetime.now().strftime('%Y-%m-%d-%H-%M-%S-%f')
        directory = os.path.join(base, f'{stamp}-{socket.gethostname()}-{os.getpid()}')
        os.makedirs(directory, exist_ok=True)
        self.log_file = open(os.path.join(directory, 'launch.log'), 'a')
        self.log('INFO', 'launch', f'All log files can be found below {directory}')

    def pump(self, pipe, name: str, screen, to_log: bool):
        with pipe:
            for raw in iter(pipe.readline, b''):
                text = f"[{name}] {raw.decode(errors='replace').rstrip(os.linesep)}"
                self.write(screen, text)
                if to_log:
                    self.write(self.log_file, text)

    def start(self, r: _Running):
        spec = r.spec
        try:
            # Own session: a terminal's Ctrl-C reaches only us, and we forward it once, so
            # a node never sees two SIGINTs; and a signal to the group reaches its children.
            # (The preexec_fn only calls prctl, so forking with reader threads running is safe.)
            r.popen = subprocess.Popen(spec.cmd, env=spec.env, cwd=spec.cwd,
                                       stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, start_new_session=True,
                                       preexec_fn=self.preexec)
        except OSError as exc:
            self.log('ERROR', spec.name, f'cannot start {spec.cmd[0]}: {exc}')
            self.failed = True
            self.shutdown()
            return
        r.sigint_at, r.term_sent, r.kill_sent = None, False, False
        self.log('INFO', spec.name, f'process started with pid [{r.popen.pid}]')
        out_screen, out_log, err_screen, err_log = _ROUTES[spec.output]
        r.readers = [
            threading.Thread(target=self.pump, daemon=True, args=(
                r.popen.stdout, spec.name, self.out if out_screen else None, out_log)),
            threading.Thread(target=self.pump, daemon=True, args=(
                r.popen.stderr, spec.name, self.err if err_screen else None, err_log))]
        for reader in r.readers:
            reader.start()

    def send(self, r: _Running, sig: int):
        try:
            os.killpg(r.popen.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def shutdown(self):
        if self.shutting_down:
            return
        self.shutting_down = True
        now = time.monotonic()
        for r in self.procs:
            r.respawn_at = None
            if r.popen is not None and r.popen.poll() is None:
                self.log('INFO', r.spec.name,
                         f"sending signal 'SIGINT' to process[{r.spec.name}]")
                self.send(r, signal.SIGINT)
                r.sigint_at = now

    def escalate(self, r: _Running, now: float):
        if r.sigint_at is None:
            return
        spec, waited = r.spec, now - r.sigint_at
        message = "process[{}] failed to terminate '{:g}' seconds after receiving '{}', " \
                  "escalating to '{}'"
        if not r.term_sent and waited >= spec.sigterm_timeout:
            self.log('ERROR', spec.name, message.format(spec.name, spec.sigterm_timeout,
                                                        'SIGINT', 'SIGTERM'))
            self.send(r, signal.SIGTERM)
            r.term_sent = True
        total = spec.sigterm_timeout + spec.sigkill_timeout
        if not r.kill_sent and waited >= total:
            self.log('ERROR', spec.name, message.format(spec.name, total, 'SIGTERM', 'SIGKILL'))
            self.send(r, signal.SIGKILL)
            r.kill_sent = True

    def exited(self, r: _Running, code: int):
        spec, pid = r.spec, r.popen.pid
        for reader in r.readers:  # the last lines come before the exit notice, as in launch
            reader.join(timeout=1.0)
        r.popen = None
        if code == 0:
            self.log('INFO', spec.name, f'process has finished cleanly [pid {pid}]')
        else:
            self.log('ERROR', spec.name, f'process has died [pid {pid}, exit code {code}, '
                                         f"cmd '{' '.join(spec.cmd)}'].")
        # A failure is a required process failing, or any process not ending cleanly on our
        # SIGINT. Another process dying on its own is logged only, as ros2 launch does: the
        # mission copes with a lost drone.
        clean = code == 0 or (r.sigint_at is not None and not r.term_sent
                              and code in (-signal.SIGINT, 128 + signal.SIGINT))
        if not clean and (spec.required or r.sigint_at is not None):
            self.failed = True
        if self.shutting_down:
            return
        if spec.required:
            self.log('INFO', 'launch',
                     f'process[{spec.name}] was required: shutting down launched system')
            self.shutdown()
        elif spec.respawn and (spec.respawn_max_retries < 0
                               or r.respawns < spec.respawn_max_retries):
            r.respawns += 1
            r.respawn_at = time.monotonic() + spec.respawn_delay

    def on_signal(self, signum, frame):
        self.signals.append(signum)  # handled in the loop, outside the signal handler

    def handle_signals(self):
        while self.signals:
            signum = self.signals.pop(0)
            name = signal.Signals(signum).name
            if self.interrupted:
                self.log('WARNING', 'launch', f'user interrupted with {name} again, ignoring...')
                continue
            self.interrupted = True
            self.log('WARNING', 'launch', 'user interrupted with ctrl-c (SIGINT)'
                     if signum == signal.SIGINT else f'received {name}, shutting down')
            self.shutdown()

    def run(self, handle_signals: bool) -> int:
        previous = {}
        if handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                previous[sig] = signal.signal(sig, self.on_signal)
        try:
            if any(_ROUTES[r.spec.output][1] for r in self.procs):
                self.open_log()
            for r in self.procs:
                self.handle_signals()
                if self.shutting_down:
                    break
                self.start(r)
            while True:
                self.handle_signals()
                now, busy = time.monotonic(), False
                for r in self.procs:
                    if r.popen is not None:
                        code = r.popen.poll()
                        if code is None:
                            self.escalate(r, now)
                            busy = True
                            continue
                        self.exited(r, code)
                    if r.respawn_at is not None and not self.shutting_down:
                        if time.monotonic() >= r.respawn_at:
                            r.respawn_at = None
                            self.start(r)
                        busy = True
                if not busy:
                    break
                time.sleep(_POLL_S)
        finally:
            for r in self.procs:   # only on an exception: never leave orphans behind
                if r.popen is not None and r.popen.poll() is None:
                    self.send(r, signal.SIGKILL)
                    r.popen.wait()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            if self.log_file is not None:
                self.log_file.close()
            _remove_params_files(r.spec for r in self.procs)
        return 1 if self.failed else 0


def run(specs: Iterable[ProcessSpec], *, stdout=None, stderr=None,
        handle_signals: bool = True) -> int:
    """Start ``specs``, stream their output as ``[name-N] line``, and supervise them.

    Ends when every process has exited; SIGINT/SIGTERM/SIGHUP, or the exit of a process with
    on_exit: shutdown, shut all down (SIGINT, then SIGTERM and SIGKILL after the timeouts).
    Returns 1 when a required (on_exit: shutdown) process failed, or when a process did not
    end cleanly on our SIGINT (it needed SIGTERM/SIGKILL, or exited non-zero), or could not
    be started; else 0. A process that is not required dying on its own is logged but, as
    with ros2 launch, does not fail the launch. Removes the params files resolving wrote.
    """
    supervisor = _Supervisor(list(specs), stdout or sys.stdout, stderr or sys.stderr)
    return supervisor.run(handle_signals)
