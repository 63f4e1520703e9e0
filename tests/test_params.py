"""Node parameters have one source: the parameter classes (their mission defaults
MissionConfig's). The installed configs, the docs' tables and the launch file's argument
defaults must agree with them."""
import collections
import dataclasses
import importlib.util
import os
import pathlib
import re

import pytest
import yaml

from smog_bringup.launcher import LaunchDescription
from smog_bringup.preflight import hosted
from smog_common.mission import MissionConfig
from smog_common.params import build
from smog_planner.params import PolicyParams

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _gen_params():
    spec = importlib.util.spec_from_file_location('gen_params', ROOT / 'tools' / 'gen_params.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_generated_files_are_current():
    stale = [str(p.relative_to(ROOT)) for p, content in _gen_params().generated_files(ROOT).items()
             if p.read_text() != content]
    assert not stale, f'run `make params`: {stale} differ from the parameter classes'


def test_configs_load_as_the_classes_defaults():
    gen = _gen_params()
    for (_, node), ref in gen.SPECS.items():
        cls = gen._resolve(ref)
        doc = yaml.safe_load((ROOT / 'smog_bringup' / 'config' / f'{node}.yaml').read_text())
        (values,) = [v['ros__parameters'] for v in doc.values()]
        loaded = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        assert cls(**loaded) == cls(), node


# The launch file's arguments, each set to its default, feed the nodes' parameters: those must
# be the parameter classes' defaults, and the missions the nodes make of them MissionConfig's.
# Which argument feeds which parameter is read from the file's `$(var ...)`s.
LAUNCH = ROOT / 'smog_bringup' / 'launch' / 'mission.launch.yaml'
# Launch arguments that feed no node parameter (sitl_instance_base: only per-drone ones), so
# have no node's default to agree with: what they choose instead.
NOT_PARAMETERS = {
    'fleet': 'how the drones run: a process per node, or all in one composed fleet process',
    'vehicle': "a drone's vehicle node: the simulated drone, or mavlink_bridge and SITL",
    'views': 'whether the views node runs at all',
    'sitl_binary': "the SITL executable's command line",
    'sitl_speedup': "the SITL executable's command line",
    'sitl_instance_base': "each drone's SITL instance, and so its bridge's port: per drone",
}
# Launch arguments that set a node parameter to another value than its default, on purpose.
NOT_THE_DEFAULT = {
    'map_origin': "SITL's default home (ArduPilot's CMAC field) for every bridge; a bridge's "
                  "own default [0.0] puts its vehicle's home at the centre of cell 0",
}
# The processes of each form of the mission: a process per node, the composed fleet (the
# drones' and policies' parameters in one process), and SITL vehicles (the bridges').
FORMS = {'processes': [], 'composed': ['fleet:=composed'], 'sitl': ['vehicle:=sitl']}


def _entries(actions):
    """(kind, body) of every action of the launch file, inside groups too."""
    for action in actions:
        ((kind, body),) = action.items()
        yield kind, body
        if kind == 'group':
            yield from _entries(body['children'])


def _launch():
    """The arguments' defaults, the lets' names, and per node (package, executable) the
    launch arguments and lets each parameter it sets reads."""
    actions = list(_entries(yaml.safe_load(LAUNCH.read_text())['launch']))
    defaults = {body['name']: body['default'] for kind, body in actions if kind == 'arg'}
    lets = {body['name'] for kind, body in actions if kind == 'let'}
    reads = collections.defaultdict(dict)
    for kind, body in actions:
        for p in body.get('param', []) if kind == 'node' else ():
            if 'name' in p:
                reads[body['pkg'], body['exec']][p['name']] = set(
                    re.findall(r'\$\(var (\w+)\)', str(p['value'])))
    return defaults, lets, reads


def _not_compared(lets, reads) -> dict:
    """Per node, the parameters set per drone (from a let: drone_id, drone_index) or on
    purpose not to their default (NOT_THE_DEFAULT)."""
    return {node: {name for name, read in params.items() if read & (lets | set(NOT_THE_DEFAULT))}
            for node, params in reads.items()}


def test_every_launch_argument_is_checked_or_says_why_not():
    defaults, lets, reads = _launch()
    skipped = _not_compared(lets, reads)
    compared = {arg for node, params in reads.items() for name, read in params.items()
                if name not in skipped[node] for arg in read}
    assert set(defaults) - compared == set(NOT_PARAMETERS) | set(NOT_THE_DEFAULT)
    assert all(any(arg in read for params in reads.values() for read in params.values())
               for arg in NOT_THE_DEFAULT)


def _resolved(form, tmp_path):
    """(process, its parameters set by the launch file) of the mission at its defaults, with
    no keystore from the environment (the keystore argument's default reads SMOG_KEYSTORE)."""
    environ = {k: v for k, v in os.environ.items() if k != 'SMOG_KEYSTORE'}
    specs = LaunchDescription(str(LAUNCH)).resolve(FORMS[form], environ=environ,
                                                  params_dir=str(tmp_path))
    return [(spec, {k: v for content in spec.params.values() for entry in content.values()
                    for k, v in entry['ros__parameters'].items()}) for spec in specs]


@pytest.mark.parametrize('form', FORMS)
def test_launch_argument_defaults_are_the_nodes(form, tmp_path):
    skipped = _not_compared(*_launch()[1:])
    for spec, given in _resolved(form, tmp_path):
        node = tuple(pathlib.Path(spec.cmd[0]).parts[-2:])   # <prefix>/lib/<package>/<exe>
        given = {k: v for k, v in given.items() if k not in skipped.get(node, ())}
        classes = [cls for cls, _ in hosted(spec)]
        declared = {f.name for cls in classes for f in dataclasses.fields(cls)}
        assert set(given) <= declared, (spec.name, 'sets undeclared', set(given) - declared)
        for cls in classes:
            at_launch, default = build(cls, given), cls()
            wrong = {k: (getattr(at_launch, k), getattr(default, k)) for k in given
                     if hasattr(default, k) and getattr(at_launch, k) != getattr(default, k)}
            assert not wrong, (spec.name, cls.__name__, wrong)


def test_the_nodes_missions_at_the_launch_defaults_are_missionconfig(tmp_path):
    checked = set()
    for spec, given in _resolved('processes', tmp_path):
        for cls, _ in hosted(spec):
            p = build(cls, given)
            if hasattr(p, 'mission'):   # a policy's mission takes the fleet size
                mission = p.mission(p.n_drones) if isinstance(p, PolicyParams) else p.mission()
                assert mission == MissionConfig(), spec.name
                checked.add(cls)
    assert checked


class _FakeNode:
    def __init__(self, overrides):
        self.overrides, self.declared = overrides, {}

    def declare_parameter(self, name, default, descriptor=None):
        self.declared[name] = default
        value = self.overrides.get(name, default)
        return type('P', (), {'value': value})()


def test_declare_types_and_round_trips_arrays():
    from smog_assimilator.params import AssimilatorParams
    from smog_common.params import declare
    node = _FakeNode({'budgets': [500.0, 700.0], 'n_drones': 2})
    p = declare(node, AssimilatorParams)
    assert node.declared['budgets'] == [2000.0]  # ROS arrays are declared as lists
    assert p.budgets == (500.0, 700.0) and p.n_drones == 2
    assert p.mission().budget_array().tolist() == [500.0, 700.0]
    assert declare(_FakeNode({}), AssimilatorParams) == AssimilatorParams()


def test_drone_params_refuse_bad_values():
    from smog_drone_sim.params import DroneParams
    with pytest.raises(ValueError, match='time_scale'):
        DroneParams(time_scale=-1.0)


def test_real_parameters_take_integers_and_refuse_words():
    from smog_common.params import declare
    from smog_drone_sim.params import BridgeParams
    p = declare(_FakeNode({'altitude_m': 15, 'map_origin': [-35, 149, 584]}), BridgeParams)
    assert p.altitude_m == 15.0 and isinstance(p.altitude_m, float)
    assert p.origin() == (-35.0, 149.0, 584.0)
    with pytest.raises(ValueError, match='altitude_m must be a number'):
        declare(_FakeNode({'altitude_m': 'high'}), BridgeParams)


def test_declared_on_a_real_node_with_descriptions():
    import rclpy
    from rclpy.parameter import Parameter

    from smog_common.params import declare
    from smog_drone_sim.params import BridgeParams
    context = rclpy.Context()  # its own: other tests of this process share the default one
    rclpy.init(args=['--ros-args', '-p', 'altitude_m:=15', '-p', 'speed_m_s:=7'],
               context=context)
    try:
        node = rclpy.create_node('params_probe', context=context)
        p = declare(node, BridgeParams)
        assert (p.altitude_m, p.speed_m_s) == (15.0, 7.0)
        d = node.describe_parameter('altitude_m')
        assert 'altitude' in d.description
        assert node.get_parameter('connection').type_ == Parameter.Type.STRING
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
