"""SmogParallelEnv: PettingZoo's own API tests, the mission rules, and the metrics."""
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils.conversions import parallel_to_aec

from smog_assimilator.assimilation import Assimilation, AssimilationConfig
from smog_drone_sim.kinematics import Fleet
from smog_planner.env import MissionConfig, SmogParallelEnv


def test_parallel_api():
    parallel_api_test(SmogParallelEnv(), num_cycles=60)


def test_aec_api():
    api_test(parallel_to_aec(SmogParallelEnv(n_drones=2)), num_cycles=60)


def test_seed():
    parallel_seed_test(lambda: SmogParallelEnv(n_drones=2))


def test_defaults_are_the_paper_mission():
    env = SmogParallelEnv()
    assert env.possible_agents == ['drone_0', 'drone_1', 'drone_2']
    assert env.action_space('drone_0').n == 101
    assert env.config == MissionConfig(n_drones=3, budgets=2000.0, alpha=0.3, bias='over',
                                       scheme='difference')
    assert env.observation_space('drone_0')['observation'].shape == (112,)


def _random_episode(env, seed, legal=True):
    rng = np.random.default_rng(seed)
    obs, infos = env.reset(seed=seed)
    log = []
    while env.agents:
        acts = {}
        for a in env.agents:
            m = obs[a]['action_mask'].astype(bool)
            acts[a] = int(rng.choice(np.flatnonzero(m) if legal else np.arange(m.size)))
        obs, rew, term, trunc, infos = env.step(acts)
        log.append((acts, rew, term, infos))
    return log


def test_episode_ends_when_all_landed_and_budgets_hold():
    env = SmogParallelEnv(budgets=(500.0, 1000.0, 1500.0))
    log = _random_episode(env, 3)
    assert not env.agents
    last_info = {}
    for *_, infos in log:
        last_info.update(infos)
    for i, a in enumerate(env.possible_agents):
        flown = last_info[a]['distance_flown']
        assert flown <= (500.0, 1000.0, 1500.0)[i] + 1e-9
        assert flown + last_info[a]['budget'] == pytest.approx((500.0, 1000.0, 1500.0)[i])
        assert last_info[a]['illegal_actions'] == 0
    # Land is legal only when no move is: every drone's final action was land.
    for a in env.possible_agents:
        final = [acts[a] for acts, _, term, _ in log if a in term][-1]
        assert final == 100


def test_illegal_actions_land_and_are_counted():
    env = SmogParallelEnv(n_drones=1, start_cells=[0])
    env.reset(seed=0)
    _, rew, term, _, infos = env.step({'drone_0': 0})  # staying is not a move
    assert term == {'drone_0': True} and rew == {'drone_0': 0.0}
    assert infos['drone_0']['illegal_actions'] == 1 and infos['drone_0']['distance_flown'] == 0
    assert env.agents == []


def test_rewards_are_the_core_assimilation():
    """The env adds nothing to the science: replay its readings through the core classes."""
    env = SmogParallelEnv(start_cells=[0, 55, 99])
    log = _random_episode(env, 7)
    fleet = Fleet(env.grid, env.config.budget_array())
    fleet.reset([0, 55, 99])
    core = Assimilation(env.x_b, env.grid.coords, 3, AssimilationConfig.from_mission(env.config),
                        truth=env.scenario.truth)
    truth = env.scenario.truth
    core.assimilate(0, fleet.cells, truth[fleet.cells], np.ones(3, bool))
    for t, (acts, rew, _, infos) in enumerate(log, start=1):
        targets = [acts.get(a, 100) for a in env.possible_agents]
        res = fleet.step([-1 if c == 100 else c for c in targets])
        slot = core.assimilate(t, res.cells, truth[res.cells], res.moved)
        for i, a in enumerate(env.possible_agents):
            if a in rew:
                assert rew[a] == slot.rewards[i]
        assert next(iter(infos.values()))['mae_analysis'] == slot.mae_analysis


def test_assimilation_improves_the_map():
    env = SmogParallelEnv()
    log = _random_episode(env, 11)
    final = next(iter(log[-1][3].values()))
    assert final['mae_analysis'] < final['mae_background']


@pytest.mark.parametrize('scheme', ['equal_split', 'difference', 'gt_equal_split', 'gt_difference'])
def test_every_scheme_runs_and_splits(scheme):
    env = SmogParallelEnv(scheme=scheme)
    log = _random_episode(env, 5)
    acts, rew, term, infos = log[0]
    team = next(iter(infos.values()))['team_reward']
    if scheme in ('equal_split', 'difference'):
        assert sum(rew.values()) == pytest.approx(team)
    assert all(np.isfinite(list(rew.values())))


def test_start_cells_option_and_random_distinct_starts():
    env = SmogParallelEnv()
    env.reset(seed=0, options={'start_cells': [5, 6, 7]})
    assert list(env.fleet.cells) == [5, 6, 7]
    for seed in range(5):
        env.reset(seed=seed)
        assert len(set(env.fleet.cells.tolist())) == 3
    with pytest.raises(ValueError, match='start_cells'):
        env.reset(options={'start_cells': [5, 6]})


def test_each_seeded_episode_draws_its_own_sensor_noise():
    """Evaluation episodes reset with seeds of their own read noise of their own (the same
    for the same seed); unseeded, episodes count from the mission seed as the drones do."""
    from smog_drone_sim.sensor import Sensor, drone_sensor_seeds
    env = SmogParallelEnv(sensor_noise=1.0, v0=1.0, seed=7)
    start = {'start_cells': [5, 6, 7]}
    x_a = []
    for seed in (1, 2, 1):
        env.reset(seed=seed, options=start)
        x_a.append(env.assimilation.x_a.copy())
    assert not np.allclose(x_a[0], x_a[1])
    np.testing.assert_array_equal(x_a[0], x_a[2])
    fresh = SmogParallelEnv(sensor_noise=1.0, v0=1.0, seed=7)
    for episode in range(2):
        fresh.reset(options=start)
        drone = Sensor(fresh.scenario.truth, 1.0, drone_sensor_seeds(7, 3, episode)[2])
        drone.read(7)   # its reading at the start cell, which the env has taken
        assert fresh.sensors[2].read(42) == drone.read(42)


def test_a_scenario_per_episode_and_by_option():
    from smog_drone_sim.family import episode_plumes, family_plume
    from smog_drone_sim.scenario import mission_background
    plumes = episode_plumes('plume:train', 0)
    env = SmogParallelEnv(scenarios=plumes, scenario=plumes(0))
    for episode in range(3):
        env.reset(seed=None if episode else 0)
        assert env.scenario is plumes(episode)
        np.testing.assert_array_equal(env.x_b, mission_background(plumes(episode), env.config))
        np.testing.assert_array_equal(env.assimilation.truth, plumes(episode).truth)
        assert env.assimilation.result.mae_analysis is not None
    held = family_plume('heldout', 4)
    env.reset(seed=1, options={'scenario': held})
    assert env.scenario is held and env.assimilation.mae_background == pytest.approx(
        np.abs(held.truth - mission_background(held, env.config)).mean())
    from smog_common.grid import Grid
    from smog_drone_sim.plume import Scenario
    with pytest.raises(ValueError, match='grid'):
        env.reset(options={'scenario': Scenario(Grid(5, 5, 50.0), np.zeros(25))})
