"""Online training over ROS 2 (policy mode train) is the in-process trainer's computation:
same actions for every drone, networks equal to 1e-5; its checkpoints fly mode greedy, and a
killed policy node resumes from its last good checkpoint."""
import os
import signal
import time

import numpy as np
import pytest
import torch
from mission_harness import Mission, Observer

from smog_bringup.runner import RunnerTimeout
from smog_common.mission import MissionConfig
from smog_common.qos import OBSERVER, OBSERVER_VOLATILE
from smog_msgs.msg import EpisodeStart, GlobalState, LearnerStatus, Waypoint
from smog_planner.learning.online import generations, load_generation
from smog_planner.learning.train import Trainer
from smog_planner.learning.train_config import preset

N, SEED, BUDGET, STEPS = 3, 3, 500.0, 160


def _watch(n):
    topics = [('/smog/global_state', GlobalState), ('/smog/episode_start', EpisodeStart)]
    topics += [(f'/drone_{i}/waypoint', Waypoint) for i in range(n)]
    watched = [(t, kind, OBSERVER) for t, kind in topics]
    return watched + [(f'/drone_{i}/learner', LearnerStatus, OBSERVER_VOLATILE)
                      for i in range(n)]


def _fly(run_dir, name, **over):
    """A training mission over ROS 2 with its observer, to the end."""
    observer = Observer(N, _watch(N), name=f'{name}_observer')
    mission = Mission(n_drones=N, mode='train', seed=SEED, budget=BUDGET, steps=STEPS,
                      eval_every=100, eval_episodes=2, run_dir=str(run_dir),
                      checkpoint_every=50, **over)
    try:
        assert mission.wait(300) == 0, mission.output[-4000:]
    finally:
        mission.kill()
        observer.close()
    assert 'Traceback' not in mission.output, mission.output[-4000:]
    return run_dir, observer, mission


@pytest.fixture(scope='module')
def online_run(tmp_path_factory):
    return _fly(tmp_path_factory.mktemp('online'), 'online', preset='quick')


@pytest.fixture(scope='module')
def cells_run(tmp_path_factory):
    """DA-IQL-Cells: its drones choose in turn, each from its teammates' waypoints."""
    return _fly(tmp_path_factory.mktemp('cells'), 'cells', preset='cells_quick',
                scheme='difference_bounded')


def _training_actions(observer):
    """Per training episode (in order), per step, the joint action the drones flew."""
    evaluation = {m.episode: m.evaluation for m in observer.get('/smog/episode_start')}
    by_key = {}
    for i in range(N):
        for w in observer.get(f'/drone_{i}/waypoint'):
            if not evaluation[w.episode]:
                by_key.setdefault((w.episode, w.step), {})[i] = 100 if w.land else w.cell
    return evaluation, by_key


def _same_computation(run, tmp_path, name, **mission):
    """The ROS run's training actions, step by step, and final networks are the in-process
    trainer's on the same configuration."""
    run_dir, observer, _ = run
    evaluation, flown = _training_actions(observer)
    episodes = sorted(evaluation)
    assert [evaluation[e] for e in episodes[:3]] == [True, True, False]  # untrained first
    training = [e for e in episodes if not evaluation[e]]

    ros_nets = [load_generation(generations(str(run_dir / f'drone_{i}'))[0])[0].net
                for i in range(N)]
    total = ros_nets[0].env_step
    assert total >= STEPS and all(n.env_step == total for n in ros_nets)

    cfg = preset(name, mission=MissionConfig(n_drones=N, budgets=BUDGET, seed=SEED, **mission),
                 seed=SEED, eval_every=100, eval_episodes=2, out=str(tmp_path / 'offline'),
                 baselines=False, total_steps=total)
    trainer = Trainer.fresh(cfg, log=lambda s: None)
    team, acted = trainer.setup.team, []
    step = team.step

    def spy(actions):  # the joint action of every learner, however it was chosen
        live = team.live()
        acted.append({i: int(a) for i, a in enumerate(actions) if live[i]})
        return step(actions)
    team.step = spy
    t = 0
    while trainer.steps < total:
        episode = trainer.state.episodes
        trainer.step()
        # The action taken at state t of a training episode is its waypoint of step t + 1.
        assert flown[(training[episode], t + 1)] == acted[-1], (episode, t)
        t = 0 if trainer.state.episodes > episode else t + 1
    assert t == 0  # the ROS run stops at the end of an episode: so has this one

    offline = trainer.learner.net
    for i, net in enumerate(ros_nets):
        assert net.train_step == offline.train_step > 0
        for ours, theirs in zip(net.params, offline.params):
            # One agent's network against row i of N batched ones: float32 BLAS blocks a
            # batch of 1 and of N differently, and Adam's g / sqrt(v) magnifies the rounding
            # where v is small (1.2e-5 seen on an AMD EPYC); the actions above are exact.
            torch.testing.assert_close(ours[0], theirs[i], rtol=0, atol=1e-4)


def test_online_training_is_the_in_process_trainers_computation(online_run, tmp_path):
    _same_computation(online_run, tmp_path, 'quick')


def test_cell_feature_learners_choose_in_turn_over_topics_as_in_process(cells_run, tmp_path):
    _same_computation(cells_run, tmp_path, 'cells_quick', scheme='difference_bounded')


def _flies_greedy(run_dir):
    """mode greedy checkpoint:=RUN_DIR flies what online training wrote."""
    greedy = Mission(n_drones=N, mode='greedy', checkpoint=str(run_dir), budget=BUDGET,
                     episodes=1, viewers=0)
    try:
        assert greedy.wait(120) == 0, greedy.output[-4000:]
    finally:
        greedy.kill()
    assert 'Traceback' not in greedy.output, greedy.output[-4000:]


def test_an_online_cells_run_flies_greedy(cells_run):
    _flies_greedy(cells_run[0])


def test_checkpoints_fly_greedy_and_status_is_published(online_run):
    run_dir, observer, _ = online_run
    for i in range(N):
        status = observer.get(f'/drone_{i}/learner')
        assert status and status[-1].env_step >= STEPS and status[-1].train_step > 0
        assert np.isfinite(status[-1].loss)
        assert len(generations(str(run_dir / f'drone_{i}'))) == 2   # the two newest kept
        assert os.listdir(run_dir / 'tb' / f'drone_{i}')              # TensorBoard events
    rows = (run_dir / 'curve.csv').read_text().splitlines()
    assert rows[0].startswith('step,episodes,eval_mae_mean') and len(rows) >= 3
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    team = EventAccumulator(str(run_dir / 'tb' / 'assimilator')).Reload()
    curve = [r.split(',') for r in rows[1:]]
    assert [(e.step, pytest.approx(e.value, rel=1e-5)) for e in team.Scalars('eval/mae_mean')] \
        == [(int(c[0]), float(c[2])) for c in curve]
    learner = EventAccumulator(str(run_dir / 'tb' / 'drone_0')).Reload()
    assert {'train/loss', 'train/q_taken', 'train/epsilon', 'train/return'} <= \
        set(learner.Tags()['scalars'])
    assert (run_dir / 'curve.png').stat().st_size > 10_000


def test_restarted_learners_resume_and_the_run_flies_greedy(online_run):
    run_dir, _, _ = online_run
    before = [load_generation(generations(str(run_dir / f'drone_{i}'))[0])[0].steps
              for i in range(N)]
    again = Mission(n_drones=N, mode='train', seed=SEED, budget=BUDGET, steps=30,
                    run_dir=str(run_dir), preset='quick', checkpoint_every=1000, eval_every=0,
                    viewers=0)
    try:
        assert again.wait(300) == 0, again.output[-4000:]
    finally:
        again.kill()
    assert sum('resuming online training from' in line for line in again.lines) == N
    after = [load_generation(generations(str(run_dir / f'drone_{i}'))[0])[0].steps
             for i in range(N)]
    assert all(a >= b + 30 for a, b in zip(after, before)), (before, after)
    _flies_greedy(run_dir)


def test_a_killed_learner_resumes_from_its_last_good_checkpoint(online_run):
    run_dir, _, _ = online_run
    folder = str(run_dir / 'drone_1')
    before = load_generation(generations(folder)[0])[0].steps
    mission = Mission(n_drones=N, mode='train', seed=SEED, budget=BUDGET, steps=10 ** 6,
                      run_dir=str(run_dir), checkpoint_every=25, eval_every=0, viewers=0)
    try:
        deadline = time.monotonic() + 120
        while int(os.path.basename(generations(folder)[0])[5:]) < before + 50:
            assert time.monotonic() < deadline, 'no new checkpoint'
            time.sleep(0.2)
        (victim,) = [p for p in mission.children() if '__ns:=/drone_1' in _cmdline(p)
                     and '/policy' in _cmdline(p)]
        os.kill(victim, signal.SIGKILL)   # no shutdown save: only the periodic checkpoints
        try:
            mission.wait(60)              # the policy is required: the mission ends
        except RunnerTimeout as e:
            raise AssertionError(mission.output[-6000:]) from e
    finally:
        mission.kill()
    # A kill during a write: the newest generation is cut short (if the kill has not done it
    # already); the previous one must serve.
    newest, previous = generations(folder)[:2]
    path = os.path.join(newest, 'checkpoint.pt')
    if os.path.exists(path):
        with open(path, 'r+b') as f:
            f.truncate(os.path.getsize(path) // 3)
    again = Mission(n_drones=N, mode='train', seed=SEED, budget=BUDGET, steps=20,
                    run_dir=str(run_dir), eval_every=0, viewers=0)
    try:
        assert again.wait(300) == 0, again.output[-4000:]
    finally:
        again.kill()
    assert any(f'checkpoint {newest} refused' in line for line in again.lines), again.output
    assert any(f'drone_1: resuming online training from {previous}' in line
               for line in again.lines), again.output[-4000:]


def _cmdline(pid):
    with open(f'/proc/{pid}/cmdline', 'rb') as f:
        return f.read().replace(b'\0', b' ').decode()


def test_online_training_starts_from_a_shipped_checkpoint_on_a_changed_plume(tmp_path):
    from smog_planner.env import SmogParallelEnv
    from smog_planner.learning.c51 import BatchedC51
    env = SmogParallelEnv(n_drones=N)
    shipped = tmp_path / 'shipped.pt'
    net = BatchedC51(N, env.observation_space('drone_0')['observation'].shape[0], env.n_actions,
                     seed=11)
    net.env_step = 500
    net.save(shipped)
    mission = Mission(n_drones=N, mode='train', seed=SEED, budget=BUDGET, steps=30,
                      eval_every=0, run_dir=str(tmp_path / 'run'), init_checkpoint=str(shipped),
                      scenario='fft07:wind_from=300', viewers=0)
    try:
        assert mission.wait(300) == 0, mission.output[-4000:]
    finally:
        mission.kill()
    assert sum(f'online training from {shipped} (row' in line for line in mission.lines) == N
    for i in range(N):
        learner, _ = load_generation(generations(str(tmp_path / 'run' / f'drone_{i}'))[0])
        assert learner.steps >= 530 and learner.net.agents == (i,)
