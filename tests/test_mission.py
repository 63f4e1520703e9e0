"""The mission over ROS 2: launch-runner bring-up, slot order, equivalence with the in-process
env, clean SIGINT, and a drone killed mid-episode."""
import os
import signal
import time

import numpy as np
import pytest
from mission_harness import Mission, Observer

from smog_common.convert import map_values
from smog_planner.env import SmogParallelEnv
from smog_planner.planners.policies import make_policy
from smog_planner.planners.team_view import view_from_env

N = 3


@pytest.fixture
def observer():
    obs = Observer(N)
    yield obs
    obs.close()


def _cmdline(pid):
    with open(f'/proc/{pid}/cmdline', 'rb') as f:
        return f.read().replace(b'\0', b' ').decode()


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _done(o):
    return any(s.done for s in o.get('/smog/global_state'))


@pytest.fixture(scope='module')
def checkpoint(tmp_path_factory):
    """An (untrained) C51 learner for the greedy mode: what matters here is that the nodes
    and the env act identically with it."""
    from smog_planner.learning.c51 import BatchedC51
    env = SmogParallelEnv(n_drones=N)
    path = tmp_path_factory.mktemp('c51') / 'checkpoint.pt'
    BatchedC51(N, env.observation_space('drone_0')['observation'].shape[0], env.n_actions,
               seed=5).save(path)
    return str(path)


SHIPPED = os.path.join(os.path.dirname(__file__), '..', 'smog_planner', 'checkpoints',
                       'da-iql-cells-3x2000.pt')
DISTILLED = os.path.join(os.path.dirname(SHIPPED), 'da-iql-distill-3x500.pt')


@pytest.mark.parametrize('mode', ['random', 'greedy_variance', 'greedy_variance_per_m',
                                  'rollout_variance', 'greedy', 'greedy-shipped',
                                  'greedy-distilled'])
def test_episode_in_order_and_equal_to_the_env(observer, mode, checkpoint):
    """greedy-shipped: the committed DA-IQL-Cells checkpoint (per-action features, drones
    choosing in turn), computed by each node from the messages as by the team in-process;
    greedy-distilled: the committed DA-IQL-Distill checkpoint on the budget it was made for."""
    budget = 2000.0
    if mode == 'greedy-shipped':
        mode, checkpoint = 'greedy', SHIPPED
    elif mode == 'greedy-distilled':
        mode, checkpoint, budget = 'greedy', DISTILLED, 500.0
    _flown_as_in_the_env(observer, mode, checkpoint if mode == 'greedy' else None, budget)


def test_a_mission_on_another_grid_equals_the_env(observer):
    """20 x 15 cells of 30 m (neither square nor the paper's), the shipped per-action-feature
    learner on it, short budgets: every node builds the same grid from its launch arguments."""
    _flown_as_in_the_env(observer, 'greedy', SHIPPED, budget=300.0, grid_width=20,
                         grid_height=15, resolution=30.0)


def test_a_composed_fleet_of_16_equals_the_env():
    """Over 8 drones the launch file composes the fleet: the 16 drones and their policies in
    one process, the same nodes and topics as a process per node."""
    observer = Observer(16)
    try:
        _flown_as_in_the_env(observer, 'greedy_variance_per_m', budget=400.0, n_drones=16,
                             processes={'assimilator', 'views', 'fleet'})
    finally:
        observer.close()


def test_a_50_by_50_mission_equals_the_env(observer):
    _flown_as_in_the_env(observer, 'greedy_variance_per_m', budget=300.0, grid_width=50,
                         grid_height=50, resolution=20.0)


def _flown_as_in_the_env(observer, mode, checkpoint=None, budget=2000.0, n_drones=N,
                         processes=None, **grid):
    """Fly one episode of `mode` (seed 3) over ROS 2, then the same start cells and actions in
    one process: the same maps and rewards slot by slot, and the policy nodes, each deciding
    alone from the messages, chose what the same policy chooses for the whole team.
    processes: the executables the mission must run, if given."""
    seed = 3
    extra = {'checkpoint': checkpoint} if checkpoint else {}
    mission = Mission(n_drones=n_drones, mode=mode, seed=seed, episodes=1, budget=budget,
                      **extra, **grid)
    try:
        if processes is not None:
            observer.wait_for(lambda o: o.get('/smog/global_state'), 120, 'the first state')
            ran = {_cmdline(pid).split()[1].rsplit('/', 1)[-1] for pid in mission.children()}
            assert ran == processes, ran
        assert mission.wait(180) == 0, mission.output[-4000:]
        observer.wait_for(_done, 10, 'the final global state')
    finally:
        mission.kill()
    assert 'Traceback' not in mission.output, mission.output[-4000:]

    states = observer.get('/smog/global_state')
    rewards = observer.get('/smog/rewards')
    steps = [s.step for s in states]
    assert steps == list(range(len(states))) and states[-1].done and len(states) > 3
    assert [r.step for r in rewards] == list(range(1, len(states)))
    assert all(s.episode == 0 for s in states + rewards)

    env = SmogParallelEnv(n_drones=n_drones, seed=seed, budgets=budget, **grid)
    assert all((s.analysis.width, s.analysis.height) == (env.grid.width, env.grid.height)
               for s in states)
    start = observer.get('/smog/episode_start')[0]
    actions = {}
    for i in range(n_drones):
        for w in observer.get(f'/drone_{i}/waypoint'):
            actions[(w.step, f'drone_{i}')] = env.grid.n if w.land else w.cell
    env.reset(options={'start_cells': list(start.start_cells)})
    # The policy nodes, each deciding alone from the messages, chose what the same policy
    # chooses for the whole team in one process.
    policy = make_policy(mode, **({'seed': seed} if mode == 'random' else
                                  {'checkpoint': checkpoint} if mode == 'greedy' else
                                  {'alpha': 0.3, 'delta': 0.014}))
    if mode == 'greedy':
        policy.learner.fit_grid(env.grid)
    np.testing.assert_array_equal(map_values(states[0].analysis),
                                  env.assimilation.x_a.astype(np.float32))
    for state, split in zip(states[1:], rewards):
        t = state.step
        joint = policy.joint_actions(view_from_env(env, episode=0))
        assert {a: actions[(t, a)] for a in env.agents} == \
            {a: int(joint[i]) for i, a in enumerate(env.possible_agents) if a in env.agents}
        _, rew, _, _, _ = env.step({a: actions[(t, a)] for a in env.agents})
        np.testing.assert_array_equal(map_values(state.analysis),
                                      env.assimilation.x_a.astype(np.float32))
        np.testing.assert_array_equal(map_values(state.variance),
                                      env.assimilation.result.variance.astype(np.float32))
        assert split.team_reward == pytest.approx(env.assimilation.result.team_reward,
                                                  rel=1e-9, abs=1e-12)
        for i, a in enumerate(split.drone_ids):
            assert split.rewards[i] == pytest.approx(rew.get(a, 0.0), rel=1e-9, abs=1e-12)
        assert list(state.active) == [a in env.agents for a in env.possible_agents]
        np.testing.assert_allclose(state.budgets, env.fleet.budgets, rtol=1e-12)
    assert not env.agents


def test_sigint_stops_every_node_cleanly(observer):
    # Real time: after step 0 the drones are in flight for tens of seconds.
    mission = Mission(n_drones=N, mode='lawnmower', time_scale=1.0)
    try:
        observer.wait_for(lambda o: o.get('/smog/global_state'), 60, 'the first global state')
        time.sleep(0.5)
        children = mission.children()
        assert len(children) == 2 + 2 * N, children  # assimilator, views, N drones, N policies
        mission.interrupt()
        rc = mission.wait(60)
    finally:
        mission.kill()
    assert rc == 0, mission.output[-4000:]
    assert 'Traceback' not in mission.output, mission.output[-4000:]
    assert not [p for p in children if _alive(p)]  # nothing left behind
    # Every node itself exited 0 (the runner also forgives a node killed by our SIGINT).
    clean = [line for line in mission.lines if 'process has finished cleanly' in line]
    assert len(clean) == 2 + 2 * N, mission.output[-4000:]
    assert not _done(observer)


def test_killed_drone_is_marked_lost_and_the_episode_finishes(observer):
    mission = Mission(n_drones=N, mode='random', time_scale=0.05, silence_s=1.0, seed=1)
    try:
        observer.wait_for(lambda o: any(s.step >= 1 for s in o.get('/smog/global_state')), 60,
                          'the first slot')
        victims = [p for p in mission.children()
                   if '__ns:=/drone_1' in _cmdline(p) and 'smog_drone_sim' in _cmdline(p)]
        assert len(victims) == 1, victims
        os.kill(victims[0], signal.SIGKILL)
        killed_at = max(s.step for s in observer.get('/smog/global_state'))
        assert mission.wait(120) == 0, mission.output[-4000:]
        observer.wait_for(_done, 10, 'the final global state')
    finally:
        mission.kill()
    states = observer.get('/smog/global_state')
    assert [s.step for s in states] == list(range(len(states)))
    lost_from = min(s.step for s in states if not s.active[1])
    assert lost_from <= killed_at + 2
    assert all(not s.active[1] for s in states[lost_from:])
    # Only drone_1 was lost: the others went inactive exactly when they reported landing.
    lost_lines = [line for line in mission.output.splitlines() if 'marked lost' in line]
    assert lost_lines and all("['drone_1']" in line for line in lost_lines), lost_lines
    for j in (0, 2):  # a drone re-sends its last reading until the protocol moves on
        landed = sorted({o.step for o in observer.get(f'/drone_{j}/observation') if o.landed})
        first_inactive = min(s.step for s in states if not s.active[j])
        assert landed == [first_inactive], (j, landed, first_inactive)


def test_episodes_follow_each_other_with_fresh_random_starts(observer):
    from smog_common.mission import random_start_cells
    # Not at full speed: the episode start is latched with depth 1, and under load a start
    # replaced within a few ms could be gone before the observer has taken it.
    mission = Mission(n_drones=N, mode='lawnmower', seed=8, episodes=2, time_scale=0.005)
    try:
        assert mission.wait(180) == 0, mission.output[-4000:]
        observer.wait_for(lambda o: sum(s.done for s in o.get('/smog/global_state')) == 2, 10,
                          'two finished episodes')
    finally:
        mission.kill()
    states = observer.get('/smog/global_state')
    assert [s.episode for s in states] == sorted(s.episode for s in states)
    for e in (0, 1):
        steps = [s.step for s in states if s.episode == e]
        assert steps == list(range(len(steps))) and steps[-1] > 1
    rng = np.random.default_rng(8)  # the env's reset(seed=8) stream, episode after episode
    starts = [list(m.start_cells) for m in observer.get('/smog/episode_start')]
    assert starts == [random_start_cells(rng, 100, N).tolist() for _ in range(2)]


def test_bad_messages_are_refused_and_the_mission_goes_on(observer):
    from geometry_msgs.msg import Point

    from smog_common import qos
    from smog_msgs.msg import EpisodeStart, GlobalState, Observation, PollutionMap, Waypoint
    node = observer.node
    pubs = {}
    mission = Mission(n_drones=N, mode='greedy_variance', time_scale=0.05, seed=2)
    try:
        observer.wait_for(lambda o: any(s.step >= 1 for s in o.get('/smog/global_state')), 60,
                          'the first slot')
        bad = [
            ('/drone_0/observation', Observation(drone_id='drone_9', episode=0, step=2, ppm=1.0)),
            ('/drone_1/observation', Observation(drone_id='drone_1', episode=0, step=40)),
            # An awaited drone's reading, refused (not a concentration): the slot must go on
            # without it (its step is filled in below, just before publishing).
            ('/drone_0/observation', Observation(drone_id='drone_0', episode=0, cell=99,
                                                 ppm=-7.0, budget_remaining=1.0)),
            ('/drone_2/waypoint', Waypoint(drone_id='drone_2', episode=0, step=500, cell=7)),
            ('/drone_2/waypoint', Waypoint(drone_id='drone_0', episode=0, step=2, cell=7)),
            ('/smog/episode_start', EpisodeStart(episode=7, drone_ids=['drone_0', 'drone_1',
                                                                        'drone_2'],
                                                 start_cells=[1, 2, 999],
                                                 budgets=[-5.0, 1.0, 1.0])),
            ('/smog/global_state', GlobalState(
                episode=0, step=99, drone_ids=['drone_0', 'drone_1', 'drone_2'],
                positions=[Point(x=25.0, y=25.0)] * 3, budgets=[1.0], active=[True] * 3,
                analysis=PollutionMap(width=10, height=10, resolution=50.0, data=[1.0, 2.0]),
                variance=PollutionMap(width=10, height=10, resolution=50.0))),
        ]
        for topic, msg in bad:
            if topic not in pubs:
                profile = qos.LATEST if topic.startswith('/smog/') else qos.EVENTS
                pubs[topic] = node.create_publisher(type(msg), topic, profile)
        time.sleep(1.0)  # discovery of the test's publishers
        awaited = max(s.step for s in observer.get('/smog/global_state')) + 1
        bad[2][1].step = awaited
        for topic, msg in bad:
            pubs[topic].publish(msg)
        # Gone once sent, as `ros2 topic pub --once`. Unsigned, each is refused as
        # unauthenticated by its listeners (docs/security.md), the genuine ones beside it not.
        time.sleep(1.0)
        for topic in list(pubs):
            node.destroy_publisher(pubs.pop(topic))
        assert mission.wait(180) == 0, mission.output[-4000:]
        observer.wait_for(_done, 10, 'the final global state')
    finally:
        mission.kill()
        # Transient-local: left alive, they would replay the bad messages to later tests.
        for pub in pubs.values():
            node.destroy_publisher(pub)
    out = mission.output
    assert 'Traceback' not in out and 'marked lost' not in out, out[-4000:]
    for who in ('assimilator', 'drone_0.drone', 'drone_1.drone', 'drone_2.drone',
                'drone_0.policy'):
        assert any(who in line and 'refused' in line for line in out.splitlines()), who
    states = [s for s in observer.get('/smog/global_state') if s.step != 99]
    assert [s.step for s in states] == list(range(len(states))) and states[-1].done


def test_the_plume_changes_between_episodes(observer):
    from smog_drone_sim.scenario import scenario_from
    changed = 'fft07:wind_from=300'
    mission = Mission(n_drones=N, mode='lawnmower', episodes=2, seed=1,
                      next_scenario=changed, switch_episode=1)
    try:
        assert mission.wait(120) == 0, mission.output[-4000:]
    finally:
        mission.kill()
    assert any(f"episode 1: scenario '{changed}'" in line for line in mission.lines)
    truth = {0: scenario_from('').truth, 1: scenario_from(changed).truth}
    read, telling = {0: 0, 1: 0}, 0
    for i in range(N):
        for o in observer.get(f'/drone_{i}/observation'):
            if np.isfinite(o.ppm):
                assert o.ppm == pytest.approx(truth[o.episode][o.cell]), (o.episode, o.cell)
                read[o.episode] += 1
                telling += abs(truth[0][o.cell] - truth[1][o.cell]) > 1.0
    assert read[0] > N and read[1] > N
    assert telling > N  # readings where the two plumes differ: the check tells them apart
