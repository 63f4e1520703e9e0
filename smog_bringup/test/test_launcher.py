"""Tests of the YAML launch runner (smog_bringup.launcher, smog_bringup.launch_main).

Resolution is checked against what launch/launch_ros (Jazzy) would build; supervision with
tiny Python executables in a fake ament prefix under tmp_path (conftest.py).
"""

import io
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest
import yaml

from smog_bringup import launch_main
from smog_bringup.launcher import LaunchDescription, LaunchError, format_specs, run

MISSION = pathlib.Path(__file__).resolve().parents[1] / 'launch' / 'mission.launch.yaml'


def resolve(path, args=None, **kwargs):
    kwargs.setdefault('params_dir', os.path.dirname(path))
    return LaunchDescription.from_file(path, args, **kwargs)


# --------------------------------------------------------------------------------------
# Substitutions and conditions

def test_substitutions_evaluate_like_launch(prefix, launch_file, monkeypatch):
    monkeypatch.setenv('SMOG_TEST_ENV', 'from-env')
    path = launch_file("""
        launch:
        - arg: {name: count, default: '2'}
        - let: {name: word, value: "a $(var count) b"}
        - executable:
            cmd: >-
              echo $(var word) $(var missing fallback) $(env SMOG_TEST_ENV)
              $(env SMOG_UNSET_VAR 'no env') $(eval '$(var count) * 2') $(eval 'ceil(pi)')
              $(eval 'floor(2.5)' math) $(find-pkg-share fakepkg) $(find-pkg-prefix otherpkg)
              $(dirname) [$(var count)] x\\$(var count)
    """)
    cmd = resolve(path)[0].cmd
    assert cmd[1:] == ['a 2 b', 'fallback', 'from-env', 'no env', '4', '4', '2',
                       str(prefix / 'share' / 'fakepkg'), str(prefix), os.path.dirname(path),
                       "[2]", 'x$(var', 'count)']


@pytest.mark.parametrize('expression, message', [
    ('$(var nope)', "launch configuration 'nope' does not exist"),
    ('$(env SMOG_SURELY_UNSET)', "environment variable 'SMOG_SURELY_UNSET' does not exist"),
    ("$(eval '1/0')", 'ZeroDivisionError'),
    ('$(find-pkg-share nopkg)', "package 'nopkg' not found"),
])
def test_substitution_failures_name_the_line(prefix, launch_file, expression, message):
    path = launch_file(f"""
        launch:
        - arg: {{name: a, default: x}}
        - executable: {{cmd: "echo {expression}"}}
    """)
    with pytest.raises(LaunchError, match=message) as info:
        resolve(path)
    assert info.value.line == 4


@pytest.mark.parametrize('value, started', [
    ('true', True), ('True', True), ('1', True), (' TRUE ', True),
    ('false', False), ('0', False), ('FALSE', False),
])
def test_if_and_unless_take_launch_booleans(prefix, launch_file, value, started):
    path = launch_file(f"""
        launch:
        - arg: {{name: flag, default: '{value}'}}
        - executable: {{cmd: echo if, if: $(var flag)}}
        - executable: {{cmd: echo unless, unless: $(var flag)}}
    """)
    words = [s.cmd[1] for s in resolve(path)]
    assert words == (['if'] if started else ['unless'])


def test_eval_results_are_valid_conditions(prefix, launch_file):
    path = launch_file("""
        launch:
        - arg: {name: n, default: '2'}
        - executable: {cmd: echo one, if: "$(eval '$(var n) > 1')"}
        - executable: {cmd: echo two, if: "$(eval '$(var n) > 2')"}
    """)
    assert [s.cmd[1] for s in resolve(path)] == ['one']


@pytest.mark.parametrize('condition', ['yes', '', '2', 'on'])
def test_invalid_condition_is_an_error(prefix, launch_file, condition):
    path = launch_file(f"""
        launch:
        - executable: {{cmd: echo x, if: '{condition}'}}
    """)
    with pytest.raises(LaunchError, match="expected one of 'true', '1', 'false', '0'"):
        resolve(path)


# --------------------------------------------------------------------------------------
# Nodes: command lines as launch_ros builds them

def test_node_command_line_follows_launch_ros(prefix, launch_file):
    path = launch_file("""
        launch:
        - arg: {name: rate, default: '2.5'}
        - node:
            pkg: fakepkg
            exec: talker
            name: chatter
            namespace: ns1
            args: --verbose "two words"
            ros_args: --log-level debug
            remap:
            - {from: in, to: /other/in}
            - {from: out, to: "$(var rate)"}
            param:
            - from: $(find-pkg-share fakepkg)/config/params.yaml
            - {name: rate, value: $(var rate)}
            - {name: label, value: '3'}
            - {name: count, value: 3}
            - {name: names, value: [a, b]}
    """)
    spec, = resolve(path)
    exe = str(prefix / 'lib' / 'fakepkg' / 'talker')
    files = [spec.cmd[i + 1] for i, word in enumerate(spec.cmd) if word == '--params-file']
    assert spec.cmd == [
        exe, '--verbose', 'two words', '--ros-args', '--log-level', 'debug', '--ros-args',
        '-r', '__node:=chatter', '-r', '__ns:=/ns1',
        '--params-file', str(prefix / 'share' / 'fakepkg' / 'config' / 'params.yaml'),
        '--params-file', files[1], '--params-file', files[2], '--params-file', files[3],
        '--params-file', files[4], '-r', 'in:=/other/in', '-r', 'out:=2.5']
    assert spec.name == 'talker-1' and spec.node_name == '/ns1/chatter'
    # One temporary file per name/value param, keyed to the node (its name is fully known).
    contents = [yaml.safe_load(open(f)) for f in files[1:]]
    assert contents == [{'/ns1/chatter': {'ros__parameters': p}} for p in (
        {'rate': 2.5}, {'label': '3'}, {'count': 3}, {'names': ['a', 'b']})]
    assert os.path.basename(files[1]).startswith('launch_params_')
    assert list(spec.params) == files[1:]
    assert f'    # {files[1]}: {{/ns1/chatter: {{ros__parameters: {{rate: 2.5}}}}}}' in \
        format_specs([spec]).splitlines()


def test_parameter_values_are_typed_like_launch_ros(prefix, launch_file):
    path = launch_file("""
        launch:
        - arg: {name: empty, default: ''}
        - arg: {name: word, default: 'on'}
        - node:
            pkg: fakepkg
            exec: talker
            param:
            - {name: empty, value: $(var empty)}
            - {name: yaml_bool, value: $(var word)}
            - {name: kept_string, value: "'$(var word)'"}
            - {name: double, value: "$(eval 'float(1)')"}
            - {name: flag, value: true}
    """)
    spec, = resolve(path)
    # No name and no namespace: launch_ros cannot know the node's name, so '/**'.
    assert [c['/**']['ros__parameters'] for c in spec.params.values()] == [
        {'empty': ''}, {'yaml_bool': True}, {'kept_string': 'on'}, {'double': 1.0},
        {'flag': True}]
    assert spec.node_name is None and '__ns:=' not in ' '.join(spec.cmd)


def test_namespaces_push_and_pop_with_groups(prefix, launch_file):
    path = launch_file("""
        launch:
        - group:
            children:
            - push-ros-namespace: {namespace: outer}
            - node: {pkg: fakepkg, exec: talker, name: a}
            - group:
                children:
                - push_ros_namespace: {namespace: inner}
                - node: {pkg: fakepkg, exec: talker, name: b}
                - node: {pkg: fakepkg, exec: talker, name: c, namespace: /abs}
                - node: {pkg: fakepkg, exec: talker, name: d, namespace: rel}
            - node: {pkg: fakepkg, exec: talker, name: e}
        - node: {pkg: fakepkg, exec: talker, name: f}
        - group:
            scoped: false
            children:
            - push-ros-namespace: {namespace: leaks}
        - node: {pkg: fakepkg, exec: talker, name: g, exec_name: gee}
        - node: {pkg: fakepkg, exec: talker, name: h, namespace: /}
    """)
    specs = resolve(path)
    assert [s.node_name for s in specs] == [
        '/outer/a', '/outer/inner/b', '/abs/c', '/outer/inner/rel/d', '/outer/e', None,
        '/leaks/g', '/h']
    assert [s.name for s in specs] == [f'talker-{i}' for i in range(1, 7)] + ['gee-7',
                                                                              'talker-8']


def test_executable_and_environment(prefix, launch_file, tmp_path):
    path = launch_file(f"""
        launch:
        - set_env: {{name: SMOG_A, value: one}}
        - group:
            children:
            - set_env: {{name: SMOG_B, value: two}}
            - executable: {{cmd: env, name: inside}}
        - unset_env: {{name: SMOG_A}}
        - executable:
            cmd: env
            cwd: {tmp_path}
            env: [{{name: SMOG_C, value: three}}]
            on_exit: shutdown
            output: log
    """)
    inside, outside = resolve(path)
    assert (inside.env['SMOG_A'], inside.env['SMOG_B'], inside.name) == ('one', 'two',
                                                                         'inside-1')
    assert 'SMOG_A' not in outside.env and 'SMOG_B' not in outside.env
    assert (outside.env['SMOG_C'], outside.cwd, outside.required, outside.output) == (
        'three', str(tmp_path), True, 'log')
    assert (inside.required, inside.output) == (False, 'log')   # launch's defaults


def test_missing_parameter_file_is_left_out_with_a_warning(prefix, launch_file):
    path = launch_file("""
        launch:
        - node:
            pkg: fakepkg
            exec: talker
            param: [{from: /no/such/params.yaml}]
    """)
    warnings = []
    spec, = resolve(path, warn=warnings.append)
    assert '--params-file' not in spec.cmd
    assert warnings == ['Parameter file path is not a file: /no/such/params.yaml']


@pytest.mark.parametrize('node, message', [
    ('{pkg: nopkg, exec: talker}', "package 'nopkg' not found"),
    ('{pkg: fakepkg, exec: nope}', "executable 'nope' not found on the libexec directory"),
    ('{pkg: otherpkg, exec: talker}', "executable 'talker' not found"),
    ('{pkg: fakepkg, exec: talker, name: bad-name}', 'invalid node name'),
    ('{pkg: fakepkg, exec: talker, namespace: /1x}', 'invalid namespace'),
])
def test_executable_and_name_errors(prefix, launch_file, node, message):
    path = launch_file(f"""
        launch:
        - node: {node}
    """)
    with pytest.raises(LaunchError, match=message):
        resolve(path)


# --------------------------------------------------------------------------------------
# Refusals: what launch rejects, and what this runner does not support, say where

@pytest.mark.parametrize('entity, message', [
    ("include: {file: other.launch.yaml}", 'including other launch files is not supported'),
    ("for: {len: '2', name: i, children: []}", 'not in ROS 2 Jazzy'),
    ("for_each: {values: 'a', children: []}", 'not in ROS 2 Jazzy'),
    ("timer: {period: 1.0, children: []}", 'unsupported or unknown action'),
    ("node: {pkg: fakepkg, exec: talker, required: true}", 'on_exit: shutdown'),
    ("node: {pkg: fakepkg, exec: talker, launch-prefix: gdb}", 'not supported by this runner'),
    ("node: {pkg: fakepkg, exec: talker, respawn: true}", "quote it: respawn: 'True'"),
    ("node: {pkg: fakepkg, exec: talker, sigterm_timeout: 3}", 'must be a YAML float'),
    ("node: {pkg: fakepkg, exec: talker, on_exit: restart}", "expected to be 'shutdown'"),
    ("node: {pkg: fakepkg, exec: talker, param: [{name: a, value: {b: 1}}]}",
     'must be a scalar or a list'),
    ("node: {pkg: fakepkg, exec: talker, param: [{name: a, param: [{name: b, value: 1}]}]}",
     'nested parameters'),
    ("node: {pkg: fakepkg, exec: talker, param: [{from: x.yaml, allow_substs: true}]}",
     'allow_substs'),
    ("node: {pkg: fakepkg, exec: talker, param: [{name: a, value: 1, type: str}]}",
     "unexpected key"),
    ("arg: {name: n, default: 3}", "must be a string, got int 3 (quote it: default: '3')"),
    ("arg: {name: n, default: }", "write '' for an empty string"),
    ("executable: {cmd: 'echo $(command ls)'}", "unsupported substitution '$(command"),
    ("executable: {cmd: 'echo $(var)'}", 'var substitution expects 1 or 2 argument'),
    ("executable: {cmd: 'echo $(var a'}", 'is not closed'),
    ("executable: {cmd: 'echo $(filename)'}", "unsupported substitution '$(filename"),
    ("executable: {cmd: echo, if: 'true', unless: 'false'}", "can't be used simultaneously"),
    ("group: {scoped: 'false', children: []}", 'must be a YAML boolean'),
    ("group: {forwarding: false, children: []}", 'forwarding'),
])
def test_refusals_name_the_line_and_construct(prefix, launch_file, entity, message):
    # Refused at parse time, like launch: even under a false condition.
    path = launch_file(f"""
        launch:
        - arg: {{name: a, default: x}}
        - group:
            if: 'false'
            children:
            - {entity}
    """)
    with pytest.raises(LaunchError) as info:
        LaunchDescription(path)
    assert message in str(info.value)
    assert str(info.value).startswith(f'{path}:7: ')


def test_root_must_be_launch(launch_file):
    with pytest.raises(LaunchError, match="exactly one top-level key, 'launch'"):
        LaunchDescription(launch_file('nodes: []\n'))
    with pytest.raises(LaunchError, match="'deprecated' is valid launch but not supported"):
        LaunchDescription(launch_file('launch: {deprecated: old, children: []}\n'))


# --------------------------------------------------------------------------------------
# Launch arguments

ARGS_FILE = """
    launch:
    - arg: {name: speed, default: '1.0', description: How fast}
    - arg: {name: color, description: Which colour, choice: [{value: red}, {value: blue}]}
    - group:
        if: 'true'
        scoped: false   # else 'extra' would end with the group
        children:
        - arg: {name: extra, default: $(var speed)}
    - executable: {cmd: echo $(var speed) $(var color) $(var extra)}
"""


def test_arguments_override_defaults_and_choices_are_checked(prefix, launch_file):
    path = launch_file(ARGS_FILE)
    assert resolve(path, ['color:=red', 'speed:=2'])[0].cmd[1:] == ['2', 'red', '2']
    assert resolve(path, {'color': 'blue', 'extra': 'e'})[0].cmd[1:] == ['1.0', 'blue', 'e']
    with pytest.raises(LaunchError, match="provided value 'green' is not valid"):
        resolve(path, ['color:=green'])
    with pytest.raises(LaunchError, match="required launch argument 'color'"):
        resolve(path)


def test_unknown_arguments_list_the_valid_ones(prefix, launch_file):
    path = launch_file(ARGS_FILE)
    with pytest.raises(LaunchError) as info:
        resolve(path, ['colour:=red', 'speed:=2'])
    text = str(info.value)
    assert 'unknown launch argument(s) colour' in text
    assert "'speed':\n        How fast\n        (default: '1.0')" in text
    assert "'color':\n        Which colour. Valid choices are: ['red', 'blue']" in text
    assert "'extra'*:" in text and 'only used if specific conditions occur' in text
    with pytest.raises(LaunchError, match="malformed launch argument 'speed=2'"):
        resolve(path, ['speed=2'])
    # ExecuteProcess's own launch configurations are accepted without a declaration.
    spec = resolve(path, ['color:=red', 'sigterm_timeout:=0.5'])[0]
    assert (spec.sigterm_timeout, spec.sigkill_timeout) == (0.5, 5.0)


def test_cli_show_args_and_dry_run(prefix, launch_file, capsys, monkeypatch, tmp_path):
    monkeypatch.setenv('SMOG_LAUNCH_PARAMS_DIR', str(tmp_path))   # the files --dry-run keeps
    path = launch_file(ARGS_FILE)
    assert launch_main.main([path, '--show-args']) == 0
    assert capsys.readouterr().out.startswith(
        "Arguments (pass arguments as '<name>:=<value>'):\n\n    'speed':")
    assert launch_main.main([path, 'color:=red', '--dry-run']) == 0
    assert capsys.readouterr().out == '[echo-1] echo 1.0 red 1.0\n'
    assert launch_main.main([path, 'nope:=1']) == 2
    assert 'unknown launch argument(s) nope' in capsys.readouterr().err
    assert launch_main.main(['fakepkg', 'missing.launch.yaml']) == 2
    assert "file 'missing.launch.yaml' was not found" in capsys.readouterr().err


# --------------------------------------------------------------------------------------
# The mission file

@pytest.fixture
def smog_prefix(tmp_path, monkeypatch):
    """A prefix with the smog nodes' executables and smog_bringup's config files."""
    root = tmp_path / 'smog'
    for pkg in ('smog_assimilator', 'smog_drone_sim', 'smog_planner', 'smog_bringup'):
        marker = root / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text('')
    (root / 'share' / 'smog_bringup' / 'config').mkdir(parents=True)
    for config in ('assimilator.yaml', 'drone.yaml', 'policy.yaml', 'mavlink_bridge.yaml'):
        (root / 'share' / 'smog_bringup' / 'config' / config).write_text(
            '/**:\n  ros__parameters: {}\n')
    for pkg, exe in (('smog_assimilator', 'assimilator'), ('smog_drone_sim', 'drone'),
                     ('smog_drone_sim', 'mavlink_bridge'), ('smog_drone_sim', 'sitl'),
                     ('smog_planner', 'policy'), ('smog_bringup', 'views'),
                     ('smog_bringup', 'fleet')):
        (root / 'lib' / pkg).mkdir(parents=True, exist_ok=True)
        (root / 'lib' / pkg / exe).write_text('#!/bin/sh\n')
        (root / 'lib' / pkg / exe).chmod(0o755)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(root))
    return root


def test_mission_resolves_per_drone_groups(smog_prefix, tmp_path):
    specs = LaunchDescription.from_file(str(MISSION), ['n_drones:=2', 'time_scale:=2',
                                                       'checkpoint:=123', 'seed:=7'],
                                        params_dir=str(tmp_path))
    assert [s.name for s in specs] == ['assimilator-1', 'views-2', 'drone_0_sim-3',
                                       'drone_0_policy-4', 'drone_1_sim-5', 'drone_1_policy-6']
    assert [s.node_name for s in specs] == ['/assimilator', '/views', '/drone_0/drone',
                                            '/drone_0/policy', '/drone_1/drone', '/drone_1/policy']
    # on_exit: shutdown for the assimilator and the policies
    assert [s.required for s in specs] == [True, False, False, True, False, True]
    assert all(s.output == 'screen' for s in specs)

    def params(spec):
        merged = {}
        for content in spec.params.values():
            (key, value), = content.items()
            assert key == spec.node_name
            merged.update(value['ros__parameters'])
        return merged
    assert params(specs[0]) == {'n_drones': 2, 'budgets': [2000.0], 'scheme': 'difference',
                                'episodes': 1, 'seed': 7,
                                'steps': 0, 'eval_every': 0, 'eval_episodes': 10,
                                'run_dir': '', 'scenario': '', 'next_scenario': '',
                                'switch_episode': 0, 'silence_s': 10.0,
                                'slot_timeout_s': 120.0, 'journal': '', 'viewers': 0,
                                'alpha': 0.3, 'delta': 0.014, 'security': True, 'keystore': '',
                                'grid_width': 10, 'grid_height': 10, 'resolution': 50.0}
    assert params(specs[4]) == {'drone_id': 'drone_1', 'time_scale': 2.0, 'scenario': '',
                                'next_scenario': '', 'switch_episode': 0, 'seed': 7,
                                'security': True, 'keystore': '', 'grid_width': 10,
                                'grid_height': 10, 'resolution': 50.0}
    assert params(specs[5]) == {'drone_id': 'drone_1', 'mode': 'greedy_variance_per_m',
                                'checkpoint': '123', 'n_drones': 2, 'seed': 7, 'alpha': 0.3,
                                'delta': 0.014, 'horizon': 10, 'candidates': 16,
                                'budget': 2000.0, 'preset': 'quick', 'scheme': 'difference',
                                'run_dir': '',
                                'checkpoint_every': 1000, 'init_checkpoint': '',
                                'security': True, 'keystore': '', 'grid_width': 10,
                                'grid_height': 10, 'resolution': 50.0}
    assert specs[4].cmd[1:8] == ['--ros-args', '-r', '__node:=drone', '-r', '__ns:=/drone_1',
                                 '--params-file',
                                 str(smog_prefix / 'share/smog_bringup/config/drone.yaml')]


def test_mission_defaults_and_bounds(smog_prefix, tmp_path):
    description = LaunchDescription(str(MISSION))
    assert [a.name for a in description.arguments] == [
        'n_drones', 'fleet', 'mode', 'checkpoint', 'time_scale', 'episodes', 'seed', 'silence_s',
        'slot_timeout_s', 'journal', 'alpha', 'delta', 'horizon', 'candidates', 'viewers',
        'vehicle', 'budget',
        'sitl_binary', 'sitl_speedup',
        'sitl_instance_base', 'map_origin', 'scenario', 'next_scenario', 'switch_episode',
        'grid_width', 'grid_height', 'resolution',
        'steps', 'eval_every', 'eval_episodes', 'run_dir', 'preset', 'scheme',
        'checkpoint_every', 'init_checkpoint', 'views', 'security', 'keystore']
    specs = description.resolve(params_dir=str(tmp_path))
    assert len(specs) == 8
    assert len(description.resolve(['n_drones:=8'], params_dir=str(tmp_path))) == 18
    # Online training evaluates every 1000 steps unless told otherwise; other modes never.
    def eval_every(args):
        (content,) = [c for c in description.resolve(args, params_dir=str(tmp_path))[0]
                      .params.values() if 'eval_every' in str(c)]
        return content['/assimilator']['ros__parameters']['eval_every']
    assert (eval_every([]), eval_every(['mode:=train']),
            eval_every(['mode:=train', 'eval_every:=250'])) == (0, 1000, 250)
    assert len(description.resolve(['views:=false'], params_dir=str(tmp_path))) == 7
    # Over 8 drones the fleet is composed: one process for all drones and policies.
    composed = description.resolve(['n_drones:=9'], params_dir=str(tmp_path))
    assert [s.name for s in composed] == ['assimilator-1', 'views-2', 'fleet-3']
    assert composed[2].cmd[1:3] == ['--drones', '9']
    with pytest.raises(LaunchError, match="'fleet' provided value 'one' is not valid"):
        description.resolve(['fleet:=one'])


def test_mission_with_sitl_vehicles(smog_prefix, tmp_path):
    # Per drone an executable (the SITL instance) built from substitutions, and its bridge.
    specs = LaunchDescription.from_file(str(MISSION), ['n_drones:=2', 'vehicle:=sitl',
                                                       'sitl_instance_base:=3'],
                                        params_dir=str(tmp_path))
    assert [s.name for s in specs] == [
        'assimilator-1', 'views-2', 'drone_0_sitl-3', 'drone_0_bridge-4', 'drone_0_policy-5',
        'drone_1_sitl-6', 'drone_1_bridge-7', 'drone_1_policy-8']
    assert specs[5].cmd == [str(smog_prefix / 'lib/smog_drone_sim/sitl'), '--instance', '4',
                            '--home-cell', '1', '--speedup', '10', '--map-origin',
                            '[-35.363261,149.16523,584.0]', '--binary=', '--grid-width', '10',
                            '--grid-height', '10', '--resolution', '50.0']
    assert (specs[5].output, specs[5].node_name) == ('log', None)
    bridge = {k: v for c in specs[6].params.values()
              for k, v in c['/drone_1/drone']['ros__parameters'].items()}
    assert (bridge['connection'], bridge['altitude_m']) == ('tcp:127.0.0.1:5800', 13.0)


# --------------------------------------------------------------------------------------
# Supervision with real processes

def node(exe, **attrs):
    extra = ''.join(f', {k}: {v}' for k, v in attrs.items())
    return f'- node: {{pkg: fakepkg, exec: {exe}, output: screen{extra}}}'


def test_sigint_reaches_every_child_and_the_runner_exits_0(prefix, launch_file):
    path = launch_file('launch:\n' + node('talker') + '\n' + node('talker', exec_name='second')
                       + '\n')
    runner = subprocess.Popen([sys.executable, '-m', 'smog_bringup.launch_main', path],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = []
    while not {'[talker-1] ready', '[second-2] ready'} <= set(seen):
        line = runner.stdout.readline()
        assert line, 'runner ended early: ' + runner.stderr.read()
        seen.append(line.rstrip('\n'))
    runner.send_signal(signal.SIGINT)
    out, err = runner.communicate(timeout=10)
    assert runner.returncode == 0, err
    lines = seen + out.splitlines()
    assert '[talker-1] got SIGINT' in lines and '[second-2] got SIGINT' in lines
    assert '[talker-1] to stderr' in err   # stderr is streamed too, on stderr
    assert "sending signal 'SIGINT' to process[second-2]" in err
    assert err.count('process has finished cleanly') == 2


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='PR_SET_PDEATHSIG is Linux')
def test_children_do_not_outlive_a_killed_runner(prefix, launch_file, gone, tmp_path):
    # The children are in sessions of their own; SIGKILL of the runner must still end them.
    # Its parameter files go where its supervisor (here: this test) cleans up.
    path = launch_file('launch:\n' + node('talker') + '\n')
    runner = subprocess.Popen([sys.executable, '-m', 'smog_bringup.launch_main', path],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=dict(os.environ, SMOG_LAUNCH_PARAMS_DIR=str(tmp_path)))
    assert runner.stdout.readline() == '[talker-1] ready\n'
    pid = int(next(line for line in iter(runner.stderr.readline, '')
                   if 'process started with pid' in line).split('[')[-1].rstrip(']\n'))
    runner.kill()
    runner.communicate(timeout=10)
    assert gone(pid)


def test_required_child_dying_stops_the_others(prefix, launch_file):
    path = launch_file('launch:\n' + node('talker') + '\n'
                       + node('crasher', on_exit='shutdown') + '\n')
    out, err = io.StringIO(), io.StringIO()
    started = time.monotonic()
    assert run(resolve(path), stdout=out, stderr=err, handle_signals=False) == 1
    assert time.monotonic() - started < 5
    assert sorted(out.getvalue().splitlines()) == ['[crasher-2] crashing',
                                                   '[talker-1] got SIGINT', '[talker-1] ready']
    assert "sending signal 'SIGINT' to process[talker-1]" in err.getvalue()
    assert 'process has died [pid' in err.getvalue() and 'exit code 3' in err.getvalue()
    assert 'process[crasher-2] was required: shutting down launched system' in err.getvalue()


def test_a_child_that_is_not_required_dying_is_only_logged(prefix, launch_file):
    path = launch_file('launch:\n' + node('crasher') + '\n' + node('slow_finisher') + '\n')
    out, err = io.StringIO(), io.StringIO()
    assert run(resolve(path), stdout=out, stderr=err, handle_signals=False) == 0
    assert sorted(out.getvalue().splitlines()) == ['[crasher-1] crashing',
                                                   '[slow_finisher-2] done']
    assert 'exit code 3' in err.getvalue()


def test_required_child_finishing_is_a_clean_shutdown(prefix, launch_file):
    path = launch_file('launch:\n' + node('talker') + '\n'
                       + node('slow_finisher', on_exit='shutdown') + '\n')
    out, err = io.StringIO(), io.StringIO()
    assert run(resolve(path), stdout=out, stderr=err, handle_signals=False) == 0
    assert sorted(out.getvalue().splitlines()) == ['[slow_finisher-2] done',
                                                   '[talker-1] got SIGINT', '[talker-1] ready']
    assert err.getvalue().count('process has finished cleanly') == 2


def test_everything_finishing_ends_the_launch(prefix, launch_file, tmp_path, monkeypatch):
    monkeypatch.setenv('ROS_LOG_DIR', str(tmp_path / 'logs'))
    path = launch_file('launch:\n' + node('finisher') + '\n'
                       + node('finisher', output='log') + '\n')
    out, err = io.StringIO(), io.StringIO()
    assert run(resolve(path), stdout=out, stderr=err, handle_signals=False) == 0
    # output: log sends stdout to the launch log file, not the screen, as launch does.
    assert out.getvalue() == '[finisher-1] done\n'
    log, = (tmp_path / 'logs').glob('*/launch.log')
    assert '[finisher-2] done' in log.read_text()


def test_a_child_ignoring_sigint_gets_sigterm(prefix, launch_file):
    path = launch_file('launch:\n' + node('stubborn', sigterm_timeout=0.3) + '\n'
                       + node('crasher', on_exit='shutdown') + '\n')
    out, err = io.StringIO(), io.StringIO()
    assert run(resolve(path), stdout=out, stderr=err, handle_signals=False) == 1
    assert ("process[stubborn-1] failed to terminate '0.3' seconds after receiving 'SIGINT', "
            "escalating to 'SIGTERM'") in err.getvalue()
    assert f'exit code {-signal.SIGTERM}' in err.getvalue()


def test_respawn_restarts_up_to_the_retries(prefix, launch_file):
    path = launch_file('launch:\n' + node('finisher', respawn="'true'", respawn_delay=0.05,
                                          respawn_max_retries=2) + '\n')
    out, err = io.StringIO(), io.StringIO()
    assert run(resolve(path), stdout=out, stderr=err, handle_signals=False) == 0
    assert out.getvalue().splitlines() == ['[finisher-1] done'] * 3


def test_a_process_failing_at_start_up_ends_the_launch_with_its_reason(prefix, launch_file):
    # A process that is not required, exiting 1 after a FATAL line (as a smog node whose
    # parameters are bad): the launch ends at once, status 1, and says which and why.
    path = launch_file('launch:\n' + node('talker') + '\n' + node('fatal') + '\n')
    started = time.monotonic()
    runner = subprocess.run([sys.executable, '-m', 'smog_bringup.launch_main', path],
                            capture_output=True, text=True, timeout=30)
    assert runner.returncode == 1, runner.stderr
    assert time.monotonic() - started < 10
    assert ('[ERROR] [launch]: process[fatal-2] failed: [FATAL] [FakeNode]: time_scale must be '
            '>= 0, got -1.0') in runner.stderr.splitlines()
    assert 'process[fatal-2] failed to start: shutting down launched system' in runner.stderr
    assert '[talker-1] got SIGINT' in runner.stdout


def test_a_process_failing_at_start_up_is_not_respawned(prefix, launch_file):
    path = launch_file('launch:\n' + node('fatal', respawn="'true'") + '\n')
    err = io.StringIO()
    assert run(resolve(path), stdout=io.StringIO(), stderr=err, handle_signals=False) == 1
    assert err.getvalue().count('process started with pid') == 1


def test_a_required_process_with_respawn_comes_back_and_ends_the_launch_when_done(
        prefix, launch_file, tmp_path):
    # The assimilator with a journal: a crash respawns it, its finishing ends the launch.
    path = launch_file('launch:\n' + node('talker') + '\n' + node(
        'crash_once', on_exit='shutdown', respawn="'true'", respawn_max_retries=2,
        env=f"[{{name: SMOG_MARK, value: '{tmp_path / 'mark'}'}}]") + '\n')
    out, err = io.StringIO(), io.StringIO()
    assert run(resolve(path), stdout=out, stderr=err, handle_signals=False) == 0, err.getvalue()
    assert sorted(out.getvalue().splitlines()) == [
        '[crash_once-2] crashing', '[crash_once-2] done', '[talker-1] got SIGINT',
        '[talker-1] ready']
    assert 'process[crash_once-2] was required: shutting down launched system' in err.getvalue()
    # Its retries spent, a required process's crash ends the launch as a failure.
    (tmp_path / 'mark').unlink()
    spent = launch_file('launch:\n' + node('talker') + '\n' + node(
        'crash_once', on_exit='shutdown', respawn="'true'", respawn_max_retries=0,
        env=f"[{{name: SMOG_MARK, value: '{tmp_path / 'mark'}'}}]") + '\n', name='spent.yaml')
    assert run(resolve(spent), stdout=io.StringIO(), stderr=io.StringIO(),
               handle_signals=False) == 1


def test_a_secured_mission_gets_a_fresh_keystore_unless_one_is_named(tmp_path, monkeypatch):
    from smog_bringup.launch_main import with_keystore
    from smog_common import keystore
    monkeypatch.delenv(keystore.KEYSTORE_ENV, raising=False)
    description = LaunchDescription(str(MISSION))
    lines = []
    got = with_keystore(description, ['n_drones:=2'], str(tmp_path / 'a'), lines.append)
    root = str(tmp_path / 'a' / 'keystore')
    assert got == ['n_drones:=2', f'keystore:={root}'] and root in lines[0]
    trust = keystore.load_trust(root)
    assert '/drone_1/policy' in trust.keys and '/drone_2/policy' not in trust.keys
    # Named, from the environment, or security off: nothing is made.
    for words in (['keystore:=/k'], ['security:=false']):
        assert with_keystore(description, words, str(tmp_path / 'b')) == words
    monkeypatch.setenv(keystore.KEYSTORE_ENV, '/k')
    assert with_keystore(description, [], str(tmp_path / 'c')) == []
    assert not (tmp_path / 'b').exists() and not (tmp_path / 'c').exists()
