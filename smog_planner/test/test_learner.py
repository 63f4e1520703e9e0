"""Tests of the per-step learning schedule (smog_planner.learning.learner): warm-up, train_every,
RNG states, and the property online training over ROS 2 relies on: the learner of all N
agents and N 1-agent learners (one per drone process) are the same computation."""

import numpy as np
import pytest
import torch

from smog_planner.learning.c51 import BatchedC51, CheckpointError
from smog_planner.learning.c51_config import C51Config
from smog_planner.learning.learner import Learner, agent_streams
from smog_planner.learning.replay_buffer import MultiAgentReplayBuffer

torch.set_num_threads(1)

N, D, A = 3, 7, 5


def _transition(rng, n=N):
    masks = np.ones((n, A), bool)
    return (rng.normal(size=(n, D)), rng.integers(0, A, n), rng.normal(size=n),
            rng.normal(size=(n, D)), masks, rng.random() < 0.2)


def test_agent_streams_are_per_agent_and_seeded():
    e0, r0 = agent_streams(3, 0)
    e0b, r0b = agent_streams(3, 0)
    draws = [g.random(4).tolist() for g in (e0, r0, *agent_streams(3, 1), *agent_streams(4, 0))]
    assert e0b.random(4).tolist() == draws[0] and r0b.random(4).tolist() == draws[1]
    assert len({tuple(d) for d in draws}) == len(draws)


def test_learner_schedule_warm_up_train_every_and_target_updates():
    cfg = C51Config(hidden=(16,), n_atoms=11, batch_size=8, buffer_capacity=100,
                    learning_starts=5, train_every=2, target_update_period=2,
                    epsilon_start=0.5, epsilon_end=0.1, epsilon_decay_steps=10)
    lr = Learner.create(D, A, cfg, 0, range(N))
    assert lr.net.agents == (0, 1, 2) and lr.replay.capacity == 100
    rng = np.random.default_rng(2)
    eps, updated, targets = [], [], []
    for _ in range(12):
        actions, e = lr.act(rng.normal(size=(N, D)), np.ones((N, A), bool))
        assert actions.shape == (N,)
        eps.append(e)
        u = lr.observe(*_transition(rng))
        updated.append(u is not None)
        if u is not None:
            targets.append(u["target_updated"])
    # epsilon 1 for the first learning_starts steps, then the config's schedule at that step
    assert eps == [1.0] * 5 + [cfg.epsilon(s) for s in range(5, 12)]
    # an update after steps 6, 8, 10, 12 (every train_every once 5 transitions are stored)
    assert [i + 1 for i, u in enumerate(updated) if u] == [6, 8, 10, 12]
    assert targets == [False, True, False, True] and lr.net.train_step == 4
    assert lr.steps == lr.net.env_step == lr.replay.total_added == 12


def test_learner_resumed_with_an_empty_buffer_pauses_updates():
    cfg = C51Config(hidden=(16,), n_atoms=11, batch_size=8, learning_starts=3)
    net = BatchedC51(N, D, A, cfg, seed=0)
    net.env_step = 50  # as loaded from a checkpoint without its replay buffer
    explore = [agent_streams(0, i)[0] for i in range(N)]
    lr = Learner(net, MultiAgentReplayBuffer(N, D, A, 100, [agent_streams(0, i)[1]
                                                            for i in range(N)]), explore)
    rng = np.random.default_rng(3)
    assert lr.epsilon() == cfg.epsilon(50)  # no second warm-up of exploration
    assert [lr.observe(*_transition(rng)) is None for _ in range(4)] == [True, True, False, False]
    with pytest.raises(ValueError, match="replay buffer"):
        Learner(net, MultiAgentReplayBuffer(N, D + 1, A, 10, explore), explore)
    with pytest.raises(ValueError, match="explore Generator per agent"):
        Learner(net, lr.replay, explore[:2])


def test_rng_states_round_trip():
    cfg = C51Config(hidden=(8,), n_atoms=11, buffer_capacity=10)
    a = Learner.create(D, A, cfg, 5, [0, 2])
    obs, masks = np.zeros((2, D)), np.ones((2, A), bool)
    a.act(obs, masks)
    b = Learner.create(D, A, cfg, 5, [0, 2])
    b.restore_rngs(a.rng_states(), "state.json")
    for _ in range(5):
        assert np.array_equal(a.act(obs, masks)[0], b.act(obs, masks)[0])
    with pytest.raises(CheckpointError, match="state.json: need 2 explore RNG states"):
        b.restore_rngs(a.rng_states()[:1], "state.json")
    with pytest.raises(CheckpointError, match="bad RNG state"):
        b.restore_rngs([{"bit_generator": "Nope"}] * 2, "state.json")


def _run_side_by_side(dtype, tol, steps=150, **c51):
    """The team's learner and one 1-agent learner per drone on the same stream of joint
    transitions (random obs, masks, rewards; drones land at random and then store absorbing
    rows, as the trainer does), checking every step's actions and update stats.  Returns
    (team, singles)."""
    cfg = C51Config(hidden=(16,), n_atoms=11, v_min=-3.0, v_max=3.0, lr=1e-3, batch_size=8,
                    buffer_capacity=200, learning_starts=20, train_every=1,
                    epsilon_start=1.0, epsilon_end=0.1, epsilon_decay_steps=100, **c51)
    seed = 17
    team = Learner.create(D, A, cfg, seed, range(N))
    singles = [Learner.create(D, A, cfg, seed, [j]) for j in range(N)]
    if dtype == torch.float64:  # same streams, float64 networks
        for lr in (team, *singles):
            lr.net = BatchedC51(lr.net.n_agents, D, A, cfg, seed=seed, dtype=dtype,
                                agents=lr.net.agents)
    rng = np.random.default_rng(18)
    land = A - 1
    obs = rng.normal(size=(N, D)).astype(np.float32)
    live = np.ones(N, bool)
    for _ in range(steps):
        masks = rng.random((N, A)) < 0.6
        masks[:, 0] = True
        actions, eps = team.act(obs, masks, live)
        alone = [lr.act(obs[j:j + 1], masks[j:j + 1], live[j:j + 1]) for j, lr in
                 enumerate(singles)]
        assert actions.tolist() == [int(a[0][0]) for a in alone]
        assert all(e == eps for _, e in alone)
        assert (actions[~live] == land).all()
        # the slot: live drones land with their land action or at random; landed rows absorb
        landing = live & ((actions == land) | (rng.random(N) < 0.1))
        rewards = np.where(live, rng.normal(size=N), 0.0).astype(np.float32)
        next_obs = np.where(live[:, None], rng.normal(size=(N, D)), obs).astype(np.float32)
        next_masks = np.where((landing | ~live)[:, None], np.eye(A, dtype=bool)[land],
                              rng.random((N, A)) < 0.6)
        next_masks[~(landing | ~live), 0] = True
        dones = landing | ~live
        ut = team.observe(obs, actions, rewards, next_obs, next_masks, dones)
        for j, lr in enumerate(singles):
            uj = lr.observe(obs[j:j + 1], actions[j:j + 1], rewards[j:j + 1], next_obs[j:j + 1],
                            next_masks[j:j + 1], dones[j:j + 1])
            assert (ut is None) == (uj is None)
            if ut is not None:
                for k in ("loss", "grad_norm", "q_taken"):
                    assert np.allclose(ut[k][j], uj[k][0], rtol=0, atol=tol), k
        live = live & ~landing
        obs = next_obs
        if not live.any():  # next episode
            live[:] = True
            obs = rng.normal(size=(N, D)).astype(np.float32)
    assert team.net.train_step == steps - cfg.learning_starts + 1
    return team, singles


@pytest.mark.parametrize("dtype,clip", [(torch.float32, None), (torch.float64, None),
                                        (torch.float64, "per_variable"),
                                        (torch.float64, "per_agent_global")])
def test_team_learner_equals_one_learner_per_drone(dtype, clip):
    """Same actions every step; same update stats, networks, targets, Adam state and RNG
    states (1e-5 asked for in float32, exact in float64; measured: bit-identical on CPU in
    both dtypes, with or without clipping)."""
    tol = 1e-5 if dtype == torch.float32 else 0.0
    kw = {} if clip is None else dict(gradient_clipping=0.5, gradient_clipping_mode=clip)
    team, singles = _run_side_by_side(dtype, tol, **kw)
    for j, lr in enumerate(singles):
        for p, q in zip(team.net.params + team.net.target_params,
                        lr.net.params + lr.net.target_params):
            assert torch.allclose(p[j:j + 1], q, rtol=0, atol=tol), float((p[j] - q[0]).abs().max())
        for p, q in zip(team.net.params, lr.net.params):
            st, so = team.net.optimizer.state[p], lr.net.optimizer.state[q]
            for k in ("exp_avg", "exp_avg_sq"):
                assert torch.allclose(st[k][j:j + 1], so[k], rtol=0, atol=tol)
        assert team.rng_states()[j] == lr.rng_states()[0]
        assert team.replay.rngs[j].bit_generator.state == lr.replay.rngs[0].bit_generator.state
        for k in ("obs", "actions", "rewards", "dones", "next_masks"):
            np.testing.assert_array_equal(team.replay.get(k)[j:j + 1], lr.replay.get(k))
