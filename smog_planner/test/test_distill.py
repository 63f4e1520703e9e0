"""The rollout planner distilled into a cell-feature C51 (learning/distill.py): the teacher's
values per drone in turn, its targets, and a tiny distillation that learns something."""
import numpy as np
import pytest

from smog_common.mission import MissionConfig
from smog_planner.env import SmogParallelEnv
from smog_planner.learning.c51 import BatchedC51
from smog_planner.learning.distill import SEED0, DistillConfig, distil, teacher_target
from smog_planner.planners.features import CellFeatures
from smog_planner.planners.policies import LearnedPolicy, RandomNavigation, run_episode
from smog_planner.planners.rollout import RolloutVariance
from smog_planner.planners.team_view import view_from_env

# RolloutVariance.joint_actions before in_turn existed, on the views of a random flight
BEFORE = {
    (3, 500.0, 1.0, 3): [[34, 53, 78], [31, 11, 33], [100, 100, 43], [100, 100, 100]],
    (2, 800.0, 0.0, 7): [[51, 42], [23, 42], [100, 42], [100, 100]],
    (4, 400.0, 0.5, 11): [[11, 54, 42, 77], [43, 67, 82, 35], [42, 46, 100, 100],
                          [54, 18, 100, 100], [100, 100, 100, 100]],
}


@pytest.mark.parametrize('case', list(BEFORE))
def test_in_turn_keeps_the_rollouts_actions(case):
    n_drones, budget, noise, seed = case
    env = SmogParallelEnv(n_drones=n_drones, budgets=budget, sensor_noise=noise, v0=noise ** 2)
    env.reset(seed=seed)
    cfg = env.config
    rollout, rnd = RolloutVariance(cfg.alpha, cfg.delta, cfg.v0), RandomNavigation(seed)
    got = []
    while env.agents:
        view = view_from_env(env, seed)
        acts, scored = rollout.in_turn(view)
        got.append(rollout.joint_actions(view).tolist())
        assert acts.tolist() == got[-1]
        for i, cand, values in scored:  # each drone's pick: its candidates' least variance
            assert acts[i] == cand[np.argmin(values)] and view.action_mask[i, cand].all()
        # valued after the same picks, whoever made them: the same numbers
        again = rollout.in_turn(view, picks=acts)[1]
        for (i, c, v), (j, c2, v2) in zip(scored, again):
            assert i == j and (c == c2).all() and np.array_equal(v, v2)
        acts = rnd.joint_actions(view)
        env.step({a: int(acts[i]) for i, a in enumerate(env.possible_agents) if a in env.agents})
    assert got == BEFORE[case]


def test_teacher_targets():
    cand, values = np.array([7, 2, 5]), np.array([3.0, 1.0, 2.0])
    soft = teacher_target(cand, values, 10, DistillConfig(tau=0.5))
    assert soft.sum() == pytest.approx(1.0) and np.argmax(soft) == 2
    assert soft[5] / soft[2] == pytest.approx(np.exp(-1.0), rel=1e-6)   # (2 - 1) / (0.5 * 2)
    assert np.count_nonzero(soft) == 3
    hard = teacher_target(cand, values, 10, DistillConfig(target='onehot'))
    assert hard.tolist() == [0, 0, 1] + [0] * 7
    assert teacher_target(np.array([4]), np.zeros(1), 10, DistillConfig())[4] == 1.0


def _agreement_on_teacher_states(net, mission, episodes):
    """Share of (slot, drone) decisions of the teacher's own flights where the network's
    greedy legal action is the teacher's."""
    env = SmogParallelEnv(mission)
    teacher = RolloutVariance(mission.alpha, mission.delta, mission.v0)
    feats = CellFeatures(mission.alpha, mission.delta, mission.v0)
    hits = []
    for k in range(episodes):
        env.reset(seed=SEED0 + k)
        while env.agents:
            view = view_from_env(env, k)
            acts, scored = teacher.in_turn(view)
            for i, _, _ in scored:
                q = net.q_values(feats(view, acts[:i]))[i]
                hits.append(np.argmax(np.where(view.action_mask[i], q, -np.inf)) == acts[i])
            env.step({a: int(acts[i]) for i, a in enumerate(env.possible_agents)
                      if a in env.agents})
    return float(np.mean(hits))


def test_a_tiny_distillation_flies_and_agrees_with_its_teacher(tmp_path):
    mission = MissionConfig(n_drones=2, budgets=400.0, sensor_noise=1.0, v0=1.0,
                            scheme='difference_bounded')
    cfg = DistillConfig(episodes=12, dagger=0, epochs=12)
    net, summary = distil(mission, '', cfg, seed=0, log=lambda s: None)
    path = str(tmp_path / 'distilled.pt')
    net.save(path)
    loaded = BatchedC51.load(path)
    assert loaded.config.cell_features and loaded.metadata['mission']['v0'] == 1.0
    env = SmogParallelEnv(mission)
    m = run_episode(env, LearnedPolicy(loaded), seed=10_000)
    assert m['illegal_actions'] == 0 and m['steps'] > 0
    untrained = BatchedC51(2, net.obs_dim, net.n_actions, net.config, seed=0)
    before = _agreement_on_teacher_states(untrained, mission, cfg.episodes)
    after = _agreement_on_teacher_states(loaded, mission, cfg.episodes)
    assert after > before + 0.05, (before, after, summary)


def test_dagger_labels_the_students_states():
    mission = MissionConfig(n_drones=2, budgets=300.0, scheme='difference_bounded')
    logs = []
    _, summary = distil(mission, '', DistillConfig(episodes=3, dagger=1, epochs=1, beta=0.5),
                        seed=1, log=logs.append)
    assert any('iteration 1 (student flying)' in s for s in logs)
    assert summary['samples'] > 0 and 0.0 <= summary['agreement_train'] <= 1.0
    with pytest.raises(ValueError):
        DistillConfig(target='argmax')


def test_a_drone_a_student_lands_early_reads_nothing_in_the_futures_after():
    env = SmogParallelEnv(n_drones=2, budgets=500.0)
    env.reset(seed=5)
    cfg, view = env.config, view_from_env(env, 5)
    rollout, n = RolloutVariance(cfg.alpha, cfg.delta, cfg.v0), view.grid.n
    flown, scored = rollout.in_turn(view)
    landed, scored_landed = rollout.in_turn(view, picks=np.array([n, flown[1]]))
    assert landed.tolist() == [n, flown[1]]
    v, v2 = scored[1][2], scored_landed[1][2]
    assert np.isfinite(v2).all() and v2.min() > v.min()   # drone 0's readings are missing
