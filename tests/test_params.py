"""Node parameters have one source: the parameter classes. The installed configs, the docs'
tables and the launch file's argument defaults must agree with them."""
import importlib.util
import pathlib

import pytest
import yaml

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


def _launch_defaults():
    text = (ROOT / 'smog_bringup' / 'launch' / 'mission.launch.yaml').read_text()
    return {e['arg']['name']: e['arg']['default'] for e in yaml.safe_load(text)['launch']
            if 'arg' in e}


@pytest.mark.parametrize('name', ['n_drones', 'episodes', 'seed', 'silence_s', 'alpha', 'delta',
                                  'time_scale', 'mode', 'checkpoint', 'horizon',
                                  'candidates'])
def test_launch_argument_defaults_are_the_nodes(name):
    gen = _gen_params()
    defaults = [getattr(gen._resolve(ref)(), name) for ref in gen.SPECS.values()
                if hasattr(gen._resolve(ref)(), name)]
    assert defaults, f'launch argument {name} feeds no node parameter'
    arg = _launch_defaults()[name]
    assert all(str(d) == arg for d in defaults), (name, arg, defaults)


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
