"""The actions of the supported subset, parsed from entities and executed in a Context.

Every action is parsed (built) for the whole file before anything executes, so an unsupported
construct is refused even inside a group whose condition is false, as launch does. Executing
``node`` and ``executable`` resolves a ProcessSpec: the command line launch_ros would build.
"""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
from collections.abc import Iterable
from typing import Optional

import yaml

from .frontend import Entity, LaunchError, describe, split_cmdline, unescape
from .parameters import Param
from .substitutions import Context, find_executable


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


def remove_params_files(specs: Iterable[ProcessSpec]):
    for spec in specs:
        for path in spec.params:
            try:
                os.unlink(path)
            except FileNotFoundError:
                pass


# ----------------------------------------------------------------------------------------
# Conditions: Action.parse lets every action carry one of if/unless.

def _parse_condition(entity: Entity):
    if_, unless = entity.template('if'), entity.template('unless')
    if if_ is not None and unless is not None:
        raise entity.error("if and unless conditions can't be used simultaneously")
    if if_ is not None:
        return ('if', if_)
    if unless is not None:
        return ('unless', unless)
    return None


def _holds(ctx: Context, condition) -> bool:
    if condition is None:
        return True
    kind, parts = condition
    text = ctx.perform(parts).strip().lower()
    if text not in ('true', '1', 'false', '0'):
        raise LaunchError(f"'{kind}' condition {describe(parts)} evaluated to {text!r}; "
                          "expected one of 'true', '1', 'false', '0' (any case)")
    return (text in ('true', '1')) == (kind == 'if')


class Action:
    line = 0
    condition = None

    def visit(self, ctx: Context):
        try:
            if _holds(ctx, self.condition):
                self.execute(ctx)
        except LaunchError as exc:
            if exc.line is None:
                exc.path, exc.line = ctx.path, self.line
            raise

    def execute(self, ctx: Context):
        raise NotImplementedError


# ----------------------------------------------------------------------------------------
# Launch configurations, environment, namespaces, groups.

class Arg(Action):
    def __init__(self, e: Entity):
        self.name = unescape(e.attr('name', optional=False))
        self.default = e.template('default')
        choices = e.attr('choice', 'entities')
        self.choices = None
        if choices is not None:
            self.choices = []
            for c in choices:
                self.choices.append(unescape(c.attr('value', optional=False)))
                c.assert_parsed()
        # DeclareLaunchArgument's wording, so --show-args reads like ros2 launch's.
        description = e.attr('description')
        if description is None:
            description = ('no description given' if self.choices is None
                           else f'One of: {self.choices}')
        else:
            description = unescape(description)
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


class Let(Action):
    def __init__(self, e: Entity):
        self.name, self.value = e.template('name', False), e.template('value', False)

    def execute(self, ctx):
        ctx.configs[ctx.perform(self.name)] = ctx.perform(self.value)


class SetEnv(Action):
    def __init__(self, e: Entity):
        self.name, self.value = e.template('name', False), e.template('value', False)

    def execute(self, ctx):
        ctx.env[ctx.perform(self.name)] = ctx.perform(self.value)


class UnsetEnv(Action):
    def __init__(self, e: Entity):
        self.name = e.template('name', False)

    def execute(self, ctx):
        ctx.env.pop(ctx.perform(self.name), None)


class PushNamespace(Action):
    def __init__(self, e: Entity):
        self.namespace = e.template('namespace', False)

    def execute(self, ctx):
        pushed = ctx.perform(self.namespace)
        namespace = _absolute(_prefix_namespace(ctx.configs.get('ros_namespace'), pushed))
        _validate_namespace(namespace)
        # Kept where launch_ros keeps it, so $(var ros_namespace) works as it does there.
        ctx.configs['ros_namespace'] = namespace


class Group(Action):
    def __init__(self, e: Entity):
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
# Processes.

_OUTPUTS = ('screen', 'log', 'both')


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


class Process(Action):
    """What ExecuteProcess.parse reads; shared by `executable` and `node`."""

    def __init__(self, e: Entity):
        e.refuse('launch-prefix', 'prefixes (gdb, valgrind) would change what is started')
        for flag in ('shell', 'emulate_tty'):
            if e.attr(flag, bool):
                raise e.error(f"attribute '{flag}: true' is not supported by this runner")
        self.cwd, self.output = e.template('cwd'), e.template('output')
        on_exit = e.attr('on_exit')
        if on_exit is not None and on_exit != 'shutdown':
            raise e.error(f"attribute on_exit expected to be 'shutdown', got {on_exit!r} "
                          '(other on_exit actions are not supported by launch frontends)')
        self.required = on_exit == 'shutdown'
        self.respawn = e.template('respawn')
        self.respawn_max_retries = e.attr('respawn_max_retries', int)
        self.delays = {}   # respawn_delay, sigterm_timeout, sigkill_timeout: when given
        for what in ('respawn_delay', 'sigterm_timeout', 'sigkill_timeout'):
            value = e.attr(what, float)
            if value is not None and value < 0:
                raise e.error(f"attribute {what} must be non-negative, got {value}")
            if value is not None:
                self.delays[what] = value
        self.env_entries = []
        for entry in e.attr('env', 'entities') or []:
            self.env_entries.append((entry.template('name', False),
                                     entry.template('value', False)))
            entry.assert_parsed()

    def _timeout(self, ctx: Context, what: str) -> float:
        if what in self.delays:
            return self.delays[what]
        # Like ExecuteProcess's default LaunchConfiguration('sigterm_timeout', default=5).
        text = ctx.configs.get(what, '5')
        try:
            return float(text)
        except ValueError:
            raise LaunchError(f'launch configuration {what}={text!r} is not a number') from None

    def make_spec(self, ctx: Context, label: str, cmd: list[str], **extra) -> ProcessSpec:
        env = dict(ctx.env)
        for name, value in self.env_entries:
            env[ctx.perform(name)] = ctx.perform(value)
        output = ctx.perform(self.output) if self.output is not None else 'log'
        if output not in _OUTPUTS:
            raise LaunchError(f"output {output!r} is not supported (use one of {_OUTPUTS})")
        respawn = self.respawn is not None and _to_bool(ctx.perform(self.respawn), 'respawn')
        spec = ProcessSpec(
            name=f'{label}-{len(ctx.specs) + 1}', cmd=cmd, env=env,
            cwd=ctx.perform(self.cwd) if self.cwd is not None else None,
            required=self.required, respawn=respawn,
            respawn_delay=self.delays.get('respawn_delay', 0.0),
            respawn_max_retries=-1 if self.respawn_max_retries is None
            else self.respawn_max_retries,
            sigterm_timeout=self._timeout(ctx, 'sigterm_timeout'),
            sigkill_timeout=self._timeout(ctx, 'sigkill_timeout'),
            output=output, line=self.line, **extra)
        ctx.specs.append(spec)
        return spec


class Executable(Process):
    def __init__(self, e: Entity):
        super().__init__(e)
        self.cmd = split_cmdline(e.template('cmd', False))
        self.label = e.template('name')

    def execute(self, ctx):
        cmd = [ctx.perform(arg) for arg in self.cmd]
        if not cmd or not cmd[0]:
            raise LaunchError("'executable' has an empty cmd")
        if shutil.which(cmd[0], path=ctx.env.get('PATH')) is None:
            raise LaunchError(f"executable '{cmd[0]}' not found (PATH and file checked)")
        label = ctx.perform(self.label) if self.label is not None else os.path.basename(cmd[0])
        self.make_spec(ctx, label, cmd)


class Node(Process):
    """launch_ros's Node: the executable from the ament index, then the ROS arguments."""

    def __init__(self, e: Entity):
        super().__init__(e)
        e.refuse('node-name', 'use name')
        args, ros_args = e.template('args'), e.template('ros_args')
        self.args = split_cmdline(args) if args is not None else []
        self.ros_args = split_cmdline(ros_args) if ros_args is not None else None
        self.name, self.exec_name = e.template('name'), e.template('exec_name')
        self.package, self.executable = e.template('pkg'), e.template('exec', False)
        self.namespace = e.template('namespace')
        self.remaps = []
        for remap in e.attr('remap', 'entities') or []:
            self.remaps.append((remap.template('from', False), remap.template('to', False)))
            remap.assert_parsed()
        self.params = [Param(p) for p in e.attr('param', 'entities') or []]

    def execute(self, ctx):
        executable = ctx.perform(self.executable)
        path = executable if self.package is None else \
            find_executable(ctx.perform(self.package), executable, ctx.env)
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
        written = {}
        for param in self.params:
            cmd += param.arguments(ctx, full_name or '/**', written)
        for source, target in self.remaps:
            cmd += ['-r', f'{ctx.perform(source)}:={ctx.perform(target)}']
        label = (ctx.perform(self.exec_name) if self.exec_name is not None
                 else os.path.basename(path))
        self.make_spec(ctx, label, cmd, node_name=full_name, params=written)


# ----------------------------------------------------------------------------------------
# Entity type -> action.

ACTIONS = {'arg': Arg, 'let': Let, 'set_env': SetEnv, 'unset_env': UnsetEnv,
           'push-ros-namespace': PushNamespace, 'push_ros_namespace': PushNamespace,
           'group': Group, 'executable': Executable, 'node': Node}

_UNSUPPORTED = {
    'for': "the 'for' loop is not in ROS 2 Jazzy's launch (ForLoop/ForEach came after Jazzy, "
           "in Kilted); write one group per instance guarded by if: $(eval ...)",
    'for_each': "'for_each' is not in ROS 2 Jazzy's launch (it came after Jazzy, in Kilted); "
                'write one group per instance guarded by if: $(eval ...)',
    'include': 'including other launch files is not supported by this runner',
}

# Keys people carry over from Python launch files or ROS 1.
_HINTS = {'required': "to end the launch when this process exits, use on_exit: shutdown "
                      "(ROS 2's 'required')",
          'parameters': "parameters are given as a 'param' list",
          'remappings': "remappings are given as a 'remap' list",
          'executable': "the executable is 'exec'",
          'package': "the package is 'pkg'"}


def parse_children(entity: Entity) -> list[Action]:
    """The actions of an entity's children (the root's, a group's), each checked whole."""
    actions = []
    for child in entity.children():
        if child.type_name in _UNSUPPORTED:
            raise child.error(_UNSUPPORTED[child.type_name])
        cls = ACTIONS.get(child.type_name)
        if cls is None:
            raise child.error(f'unsupported or unknown action; this runner supports '
                              f'{sorted(ACTIONS)}')
        try:
            action = cls(child)
            action.condition = _parse_condition(child)
        except LaunchError as exc:
            if exc.line is None:
                exc.path, exc.line = entity.path, child.line
            raise
        action.line = child.line
        child.assert_parsed(_HINTS)
        actions.append(action)
    return actions
