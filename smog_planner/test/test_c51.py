"""Tests of the batched independent C51 learners (smog_planner.learning.c51)."""

import dataclasses
import math
import os

import numpy as np
import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F

from smog_planner.learning.c51 import BatchedC51, CheckpointError, categorical_projection
from smog_planner.learning.c51_checkpoint import write_checkpoint
from smog_planner.learning.c51_config import (
    C51Config,
    agent_init_seed,
    linear_epsilon,
    support_bounds,
)
from smog_planner.learning.replay_buffer import MultiAgentReplayBuffer

torch.set_num_threads(1)

N, D, A = 3, 7, 5  # small shapes keep the tests fast


def gens(seed, n=N):
    """One Generator per agent."""
    return [np.random.default_rng([seed, i]) for i in range(n)]


def random_batch(rng, n=N, b=16, d=D, a=A, p_done=0.2, p_legal=0.7):
    masks = rng.random((n, b, a)) < p_legal
    masks[..., 0] = True  # at least one legal action everywhere
    return {
        "obs": rng.normal(size=(n, b, d)).astype(np.float32),
        "actions": rng.integers(0, a, (n, b)).astype(np.int32),
        "rewards": rng.normal(size=(n, b)).astype(np.float32) * 3,
        "next_obs": rng.normal(size=(n, b, d)).astype(np.float32),
        "next_masks": masks,
        "dones": np.broadcast_to(rng.random(b) < p_done, (n, b)).copy(),
    }


def dense_projection(tz, p, z):
    """TF-Agents / Dopamine project_distribution (eq. 7 with the triangular kernel)."""
    dz = z[1] - z[0]
    clipped = tz.clamp(z[0], z[-1])[:, None, :]          # (B, 1, Kj)
    quot = (1 - (clipped - z[None, :, None]).abs() / dz).clamp(0, 1)  # (B, Ki, Kj)
    return (quot * p[:, None, :]).sum(-1)


# ---------------------------------------------------------------------------- reference learner
def stacked_to_sequential(model, i, target=False):
    """Build agent i's nn.Sequential by hand from the stacked tensors (independent of
    BatchedC51.agent_network)."""
    src = model.target_params if target else model.params
    sizes = model.layer_sizes
    layers = []
    for li in range(len(sizes) - 1):
        lin = nn.Linear(sizes[li], sizes[li + 1], dtype=model.dtype)
        w, b = src[2 * li][i], src[2 * li + 1][i]
        with torch.no_grad():
            if li < len(sizes) - 2 or w.dim() == 2:
                lin.weight.copy_(w.T)
                lin.bias.copy_(b.reshape(-1))
            else:  # online output layer (A, H, K)
                a_, h_, k_ = w.shape
                lin.weight.copy_(torch.stack([w[a, :, k] for a in range(a_) for k in range(k_)]))
                lin.bias.copy_(b.reshape(-1))
        layers.append(lin)
        if li < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class RefAgent:
    """One plain CleanRL/TF-Agents style C51 learner: its own nets, its own Adam."""

    def __init__(self, model, i):
        self.cfg = model.config
        self.net = stacked_to_sequential(model, i)
        self.tgt = stacked_to_sequential(model, i, target=True)
        c = self.cfg
        self.opt = torch.optim.Adam(self.net.parameters(), lr=c.lr, betas=c.adam_betas,
                                    eps=c.adam_eps, foreach=False)
        self.z = torch.linspace(c.v_min, c.v_max, c.n_atoms, dtype=model.dtype)
        self.a = model.n_actions
        self.steps = 0

    def step(self, obs, act, rew, next_obs, next_mask, done):
        c, k = self.cfg, self.cfg.n_atoms
        bsz = obs.shape[0]
        with torch.no_grad():
            p_next = torch.softmax(self.tgt(next_obs).view(bsz, self.a, k), -1)
            q = (p_next * self.z).sum(-1).masked_fill(~next_mask, -math.inf)
            p_star = p_next[torch.arange(bsz), q.argmax(-1)]
            tz = c.reward_scale * rew[:, None] + c.gamma * (~done).to(obs.dtype)[:, None] * self.z
            target = dense_projection(tz, p_star, self.z)
        logits = self.net(obs).view(bsz, self.a, k)[torch.arange(bsz), act]
        loss = -(target * F.log_softmax(logits, -1)).sum(-1).mean()
        self.opt.zero_grad()
        loss.backward()
        if c.gradient_clipping is not None:
            ps = list(self.net.parameters())
            if c.gradient_clipping_mode == "per_agent_global":
                torch.nn.utils.clip_grad_norm_(ps, c.gradient_clipping)
            else:  # tf.clip_by_norm per variable
                for p in ps:
                    clip = c.gradient_clipping
                    p.grad.mul_(clip / max(p.grad.norm().item(), clip))
        self.opt.step()
        self.steps += 1
        if self.steps % c.target_update_period == 0:
            self.tgt.load_state_dict(self.net.state_dict())
        return loss.item()


def agent_slice(batch, i, dtype):
    t = lambda x, dt=dtype: torch.as_tensor(np.asarray(x[i])).to(dt)
    return (t(batch["obs"]), t(batch["actions"], torch.int64), t(batch["rewards"]),
            t(batch["next_obs"]), t(batch["next_masks"], torch.bool), t(batch["dones"], torch.bool))


# ---------------------------------------------------------------------------- config
def test_config_defaults_follow_paper_and_tf_agents():
    c = C51Config()
    assert c.hidden == (128, 64) and c.n_atoms == 51
    assert (c.lr, c.batch_size, c.buffer_capacity, c.gamma, c.target_update_period) == \
        (1e-5, 128, 300_000, 0.99, 3)
    assert (c.v_min, c.v_max) == (-10.0, 10.0)          # TF-Agents min_q_value / max_q_value
    assert c.gradient_clipping is None and c.target_update_tau == 1.0
    assert c.epsilon(0) == c.epsilon(10**6) == 0.1       # TF-Agents epsilon_greedy=0.1
    assert c.adam_eps == 1e-8 and c.adam_betas == (0.9, 0.999)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.lr = 1.0
    assert C51Config.from_dict(c.to_dict()) == c


@pytest.mark.parametrize("bad", [dict(n_atoms=1), dict(v_min=1.0, v_max=1.0), dict(lr=0.0),
                                 dict(gamma=1.5), dict(target_update_period=0),
                                 dict(gradient_clipping=-1.0), dict(gradient_clipping_mode="x"),
                                 dict(epsilon_start=2.0), dict(hidden=()), dict(train_every=0)])
def test_config_rejects_bad_values(bad):
    with pytest.raises(ValueError):
        C51Config(**bad)


def test_config_from_dict_rejects_unknown_fields():
    with pytest.raises(ValueError, match="unknown"):
        C51Config.from_dict({**C51Config().to_dict(), "nope": 1})


def test_epsilon_schedule_linear_then_constant():
    c = C51Config(epsilon_start=1.0, epsilon_end=0.1, epsilon_decay_steps=100)
    assert c.epsilon(0) == 1.0
    assert c.epsilon(50) == pytest.approx(0.55)
    assert c.epsilon(100) == c.epsilon(10_000) == 0.1
    assert linear_epsilon(1.0, 0.0, 0, 5) == 0.0


def test_support_bounds():
    lo, hi = support_bounds(-1.0, 1.0, 0.99, horizon=10)
    g = (1 - 0.99 ** 10) / (1 - 0.99)
    assert (lo, hi) == pytest.approx((-g, g))
    assert support_bounds(0.5, 2.0, 0.5) == pytest.approx((0.0, 4.0))
    lo, hi = support_bounds(0.0, 1.0, 1.0, horizon=4, margin=0.25)
    assert (lo, hi) == pytest.approx((-1.0, 5.0))
    with pytest.raises(ValueError):
        support_bounds(0, 1, 1.0)


# ---------------------------------------------------------------------------- projection
def test_projection_conserves_mass_and_matches_dense_kernel():
    g = torch.Generator().manual_seed(0)
    z = torch.linspace(-10, 10, 51, dtype=torch.float64)
    p = torch.softmax(torch.randn(64, 51, generator=g, dtype=torch.float64), -1)
    tz = torch.randn(64, 1, generator=g, dtype=torch.float64) * 8 + 0.97 * z  # some clipped
    out = categorical_projection(tz, p, -10.0, 10.0)
    assert torch.allclose(out.sum(-1), torch.ones(64, dtype=torch.float64), atol=1e-12)
    assert (out >= 0).all()
    assert torch.allclose(out, dense_projection(tz, p, z), atol=1e-12)


def test_projection_exact_atoms_keep_their_mass():
    # support 0,1,2,3,4 (dz = 1); every shifted atom lands exactly on an atom (b integer)
    p = torch.tensor([[0.1, 0.2, 0.3, 0.25, 0.15]])
    tz = torch.tensor([[1.0, 2.0, 3.0, 4.0, 0.0]])
    out = categorical_projection(tz, p, 0.0, 4.0)
    assert torch.allclose(out, torch.tensor([[0.15, 0.1, 0.2, 0.3, 0.25]]))
    assert out.sum().item() == pytest.approx(1.0, abs=1e-7)
    # the two end atoms exactly
    out = categorical_projection(torch.tensor([[0.0, 0.0, 4.0, 4.0, 4.0]]), p, 0.0, 4.0)
    assert torch.allclose(out, torch.tensor([[0.3, 0.0, 0.0, 0.0, 0.7]]))


def test_projection_splits_between_neighbours_and_clips():
    p = torch.tensor([[0.5, 0.5, 0.0, 0.0, 0.0]])
    # 1.25 -> 75% on atom 1, 25% on atom 2; -7 (below v_min) -> all on atom 0
    out = categorical_projection(torch.tensor([[1.25, -7.0, 2.0, 3.0, 9.0]]), p, 0.0, 4.0)
    assert torch.allclose(out, torch.tensor([[0.5, 0.375, 0.125, 0.0, 0.0]]))
    # everything above v_max ends on the last atom
    out = categorical_projection(torch.full((1, 5), 100.0), torch.full((1, 5), 0.2), 0.0, 4.0)
    assert torch.allclose(out, torch.tensor([[0.0, 0.0, 0.0, 0.0, 1.0]]))


def test_projection_of_float32_support_conserves_mass():
    z = torch.linspace(-10, 10, 51)
    p = torch.full((3, 51), 1 / 51)
    tz = torch.stack([z, 0.99 * z + 0.4, z * 0 + 10.0])  # exact, shifted, top edge
    out = categorical_projection(tz, p, -10.0, 10.0)
    assert torch.allclose(out.sum(-1), torch.ones(3), atol=1e-6)


# ---------------------------------------------------------------------------- target
def test_terminal_transitions_do_not_bootstrap():
    m = BatchedC51(N, D, A, seed=1, dtype=torch.float64)
    rng = np.random.default_rng(0)
    b = random_batch(rng, b=8)
    r = torch.tensor(np.full((N, 8), 0.37))
    dones = torch.ones(N, 8, dtype=torch.bool)
    t1 = m.target_distribution(r, torch.tensor(b["next_obs"], dtype=torch.float64),
                               torch.tensor(b["next_masks"]), dones)
    for p in m.target_params:  # changing the target network must not matter
        p.add_(torch.randn_like(p))
    t2 = m.target_distribution(r, torch.randn(N, 8, D, dtype=torch.float64),
                               torch.tensor(b["next_masks"]), dones)
    assert torch.allclose(t1, t2, atol=1e-12)  # only r matters (up to summing p to 1)
    assert torch.allclose(t1.sum(-1), torch.ones(N, 8, dtype=torch.float64))
    assert torch.allclose(t1 @ m.support, torch.full((N, 8), 0.37, dtype=torch.float64))
    assert (t1 > 0).sum(-1).max() <= 2  # all mass on the neighbours of r


def test_target_argmax_uses_next_legal_mask_only():
    cfg = C51Config(hidden=(4,), n_atoms=11, v_min=-1.0, v_max=1.0, gamma=1.0)
    m = BatchedC51(2, 3, 3, cfg, seed=0)
    with torch.no_grad():
        m.target_params[-2].zero_()
        bias = m.target_params[-1].view(2, 3, 11)
        bias.fill_(-30.0)
        bias[:, 0, -1] = 30.0   # action 0: all mass at v_max (best, but illegal below)
        bias[:, 1, 5] = 30.0    # action 1: mass at 0
        bias[:, 2, 0] = 30.0    # action 2: mass at v_min
    mask = torch.tensor([[False, True, True]] * 4).expand(2, 4, 3)
    t = m.target_distribution(torch.zeros(2, 4), torch.randn(2, 4, 3), mask,
                              torch.zeros(2, 4, dtype=torch.bool))
    assert torch.allclose(t @ m.support, torch.zeros(2, 4), atol=1e-5)   # action 1 chosen
    t_all = m.target_distribution(torch.zeros(2, 4), torch.randn(2, 4, 3),
                                  torch.ones(2, 4, 3, dtype=torch.bool),
                                  torch.zeros(2, 4, dtype=torch.bool))
    assert torch.allclose(t_all @ m.support, torch.ones(2, 4), atol=1e-5)  # action 0 chosen


def _exact_target(m, rewards, next_obs, next_masks, dones):
    """Straightforward target: per-action softmax, masked argmax, projection."""
    logits = m._logits(m.target_params, next_obs)
    p = torch.softmax(logits, -1)
    q = (p @ m.support).masked_fill(~next_masks, -math.inf)
    n, b, _, k = p.shape
    p_star = p.gather(2, q.argmax(-1)[..., None, None].expand(n, b, 1, k)).squeeze(2)
    tz = rewards[..., None] + m.config.gamma * (~dones).to(m.dtype)[..., None] * m.support
    return categorical_projection(tz, p_star, m.config.v_min, m.config.v_max)


@pytest.mark.parametrize("dtype,shift,tol", [
    (torch.float64, 0.0, 1e-12),       # the one-exp fast path
    (torch.float64, -5000.0, 1e-12),   # exp underflows for one action -> exact fallback
    (torch.float32, 0.0, 1e-6),
    (torch.float32, 120.0, 1e-6),      # exp overflows in float32 -> exact fallback
])
def test_target_fast_path_and_fallback_match_exact_softmax(dtype, shift, tol):
    m = BatchedC51(N, D, A, C51Config(hidden=(8,), n_atoms=11), seed=3, dtype=dtype)
    rng = np.random.default_rng(1)
    b = random_batch(rng, b=6)
    args = (torch.tensor(b["rewards"], dtype=dtype), torch.tensor(b["next_obs"], dtype=dtype),
            torch.tensor(b["next_masks"]), torch.tensor(b["dones"]))
    with torch.no_grad():
        m.target_params[-1].view(N, A, 11)[:, 2, :] += shift
        m.target_params[-1].view(N, A, 11)[:, 3, 4] += 3.0
    got = m.target_distribution(*args)
    assert torch.allclose(got, _exact_target(m, *args), atol=tol)
    assert torch.allclose(got.sum(-1), torch.ones(N, 6, dtype=dtype), atol=tol)


def test_target_fallback_is_chosen_per_agent():
    """Only the agent whose exp overflows takes the exact softmax; the others' rows are what
    they compute alone (a 1-agent learner of the same weights)."""
    m = BatchedC51(N, D, A, C51Config(hidden=(8,), n_atoms=11), seed=3)
    with torch.no_grad():
        m.target_params[-1].view(N, A, 11)[1, 2, :] += 120.0  # agent 1 overflows in float32
    b = random_batch(np.random.default_rng(2), b=6)
    args = [torch.tensor(b[k]) for k in ("rewards", "next_obs", "next_masks", "dones")]
    got = m.target_distribution(*args)
    assert torch.allclose(got, _exact_target(m, *args), atol=1e-6)
    for j in range(N):
        one = BatchedC51(1, D, A, m.config, agents=[j])
        for dst, src in zip(one.target_params, m.target_params):
            dst.copy_(src[j:j + 1])
        assert torch.equal(one.target_distribution(*(t[j:j + 1] for t in args)), got[j:j + 1])


# ---------------------------------------------------------------------------- acting
def test_act_greedy_never_picks_illegal_and_matches_masked_argmax():
    m = BatchedC51(N, D, A, seed=2)
    rng = np.random.default_rng(3)
    for _ in range(50):
        obs = rng.normal(size=(N, D)).astype(np.float32)
        masks = rng.random((N, A)) < 0.4
        masks[np.arange(N), rng.integers(0, A, N)] = True
        acts = m.act(obs, masks, 0.0, gens(0))
        assert acts.shape == (N,) and acts.dtype == np.int64
        assert masks[np.arange(N), acts].all()
        q = np.where(masks, m.q_values(obs), -np.inf)
        assert (acts == q.argmax(1)).all()


@pytest.mark.parametrize("cells", [0, 4])
def test_q_values_of_some_rows_equal_those_rows_of_the_whole_team(cells):
    # a drone choosing in turn computes its own row only: it must be bit for bit the team's
    a = 6
    d = a * cells if cells else D
    m = BatchedC51(4, d, a, C51Config(cell_features=cells, hidden=(16, 8)), seed=5)
    obs = np.random.default_rng(1).normal(size=(4, 7, d)).astype(np.float32)
    whole = m.q_values(obs)
    for rows in ([0], [2], [1, 3], [3, 0]):
        np.testing.assert_array_equal(m.q_values(obs, rows=rows), whole[rows])
    with pytest.raises(ValueError, match="online"):
        m.q_values(obs, target=True, rows=[0])


def test_act_explores_uniformly_over_legal_actions_only():
    m = BatchedC51(N, D, A, seed=2)
    masks = np.zeros((N, A), bool)
    masks[:, [1, 3]] = True
    masks[2, 4] = True
    counts = np.zeros((N, A))
    rngs = gens(4)
    for _ in range(600):
        a = m.act(np.zeros((N, D)), masks, 1.0, rngs)
        counts[np.arange(N), a] += 1
    assert counts[~masks].sum() == 0
    assert counts[0, 1] == pytest.approx(300, abs=60) and counts[2, 4] == pytest.approx(200, abs=50)


def test_act_rng_use_is_reproducible_and_errors_are_clear():
    m = BatchedC51(N, D, A, seed=2)
    obs, masks = np.zeros((N, D)), np.ones((N, A), bool)
    a1 = [m.act(obs, masks, 0.5, gens(7)) for _ in range(2)]
    assert np.array_equal(*a1)
    masks[1] = False
    with pytest.raises(ValueError, match="no legal action"):
        m.act(obs, masks, 0.1, gens(0))
    with pytest.raises(ValueError, match="masks"):
        m.act(obs, np.ones((N, A + 1), bool), 0.1, gens(0))
    with pytest.raises(ValueError, match="masks"):
        m.act(obs, np.full((N, A), 3, np.int8), 0.1, gens(0))
    int_masks = np.ones((N, A), np.int8)  # the env's action_mask dtype
    assert m.act(obs, int_masks, 0.0, gens(0)).shape == (N,)
    with pytest.raises(ValueError, match="obs"):
        m.act(np.zeros((N, D + 1)), np.ones((N, A), bool), 0.0, gens(0))
    with pytest.raises(ValueError, match="one Generator per agent"):
        m.act(obs, int_masks, 0.1, gens(0, N - 1))
    with pytest.raises(ValueError, match="live"):
        m.act(obs, int_masks, 0.1, gens(0), live=np.ones(N, np.int8))


def test_act_rows_not_live_land_without_drawing_and_masks_unchecked():
    m = BatchedC51(N, D, A, seed=2)
    rng = np.random.default_rng(8)
    masks = np.ones((N, A), bool)
    masks[1] = False  # a landed drone's row: no legal action needed
    live = np.array([True, False, True])
    for eps in (0.0, 0.5, 1.0):
        rngs, ref = gens(9), gens(9)
        obs = rng.normal(size=(N, D)).astype(np.float32)
        acts = m.act(obs, masks, eps, rngs, live)
        assert acts[1] == A - 1
        # row 1's Generator is untouched; the live rows drew one uniform, and one integer
        # exactly when they explored
        assert rngs[1].bit_generator.state == ref[1].bit_generator.state
        for j in (0, 2):
            explored = ref[j].random() < eps
            if explored:
                assert acts[j] == ref[j].integers(A)
            assert rngs[j].bit_generator.state == ref[j].bit_generator.state


def test_each_row_acts_as_a_one_agent_learner_of_its_agent():
    """Row j of BatchedC51(agents=(0, 1, 2)) starts with the weights of the 1-agent learner
    of agent j and draws its exploration only from rngs[j]."""
    team = BatchedC51(N, D, A, seed=5)
    singles = [BatchedC51(1, D, A, seed=5, agents=[j]) for j in range(N)]
    for j, one in enumerate(singles):
        assert one.agents == (j,)
        for p, q in zip(team.params + team.target_params, one.params + one.target_params):
            assert torch.equal(p[j:j + 1], q)
    rng = np.random.default_rng(10)
    rngs, own = gens(11), gens(11)
    for _ in range(40):
        obs = rng.normal(size=(N, D)).astype(np.float32)
        masks = rng.random((N, A)) < 0.5
        masks[:, -1] = True
        live = rng.random(N) < 0.8
        acts = team.act(obs, masks, 0.3, rngs, live)
        alone = [one.act(obs[j:j + 1], masks[j:j + 1], 0.3, [own[j]], live[j:j + 1])[0]
                 for j, one in enumerate(singles)]
        assert acts.tolist() == alone
    with pytest.raises(ValueError, match="agents"):
        BatchedC51(2, D, A, agents=[0])
    with pytest.raises(ValueError, match="agents"):
        BatchedC51(1, D, A, agents=[-1])


# ------------------------------------------------------------------------ batching = independence
def test_batched_forward_equals_separate_sequential_networks():
    m = BatchedC51(N, D, A, seed=5)
    x = torch.randn(N, 9, D)
    for target in (False, True):
        logits = m._logits(m.target_params if target else m.params, x)   # (N, B, A, K)
        for i in range(N):
            ref = stacked_to_sequential(m, i, target)(x[i]).view(9, A, -1)
            assert torch.allclose(logits[i], ref, atol=1e-6)
            exp = m.agent_network(i, target)(x[i]).view(9, A, -1)
            assert torch.allclose(exp, ref, atol=1e-6)
    q = m.q_values(x.numpy())
    for i in range(N):
        p = torch.softmax(stacked_to_sequential(m, i)(x[i]).view(9, A, -1), -1)
        assert np.allclose(q[i], (p @ m.support).detach().numpy(), atol=1e-6)
    assert m.q_values(x[:, 0].numpy()).shape == (N, A)


def test_initial_weights_differ_between_agents_and_follow_tf_agents_init():
    m = BatchedC51(4, 50, 10, seed=0)
    w0 = m.params[0]
    assert not torch.equal(w0[0], w0[1])
    std = math.sqrt(2 / 50)
    assert w0.std().item() == pytest.approx(std, rel=0.1)
    assert w0.abs().max().item() <= 2 * std / 0.87962566103423978 + 1e-6
    assert m.params[-2].abs().max().item() <= 0.03 and torch.all(m.params[-1] == -0.2)
    assert torch.equal(BatchedC51(4, 50, 10, seed=0).params[0], w0)  # seeded
    assert not torch.equal(BatchedC51(4, 50, 10, seed=1).params[0], w0)
    # row j is drawn from its agent's own generator, whatever the other rows
    assert torch.equal(BatchedC51(2, 50, 10, seed=0, agents=[3, 1]).params[0][1], w0[1])
    assert agent_init_seed(0, 1) != agent_init_seed(0, 2) and 0 <= agent_init_seed(7, 0) < 2**63


def test_chosen_logits_path_equals_full_logits_path():
    rng = np.random.default_rng(6)
    b = random_batch(rng)
    losses, grads = [], []
    for chosen in (True, False):
        m = BatchedC51(N, D, A, seed=7, dtype=torch.float64)
        m.chosen_logits_only = chosen
        loss = m.loss(b)
        loss.sum().backward()
        losses.append(loss.detach())
        grads.append([p.grad.clone() for p in m.params])
    assert torch.allclose(losses[0], losses[1], atol=1e-12)
    for g1, g2 in zip(*grads):
        assert torch.allclose(g1, g2, atol=1e-12)


def test_cell_network_is_one_network_applied_to_each_actions_features():
    f = 4
    cfg = C51Config(cell_features=f, hidden=(8, 6))
    m = BatchedC51(N, A * f, A, cfg, seed=3)
    x = torch.randn(N, 5, A * f)
    for target in (False, True):
        logits = m._logits(m.target_params if target else m.params, x)     # (N, B, A, K)
        for i in range(N):
            net = m.agent_network(i, target)                                  # F -> K
            ref = net(x[i].view(5 * A, f)).view(5, A, -1)
            assert torch.allclose(logits[i], ref, atol=1e-6)
    # an action's logits depend on its own features only
    y = x.clone()
    y.view(N, 5, A, f)[:, :, 2] += 1.0
    d = (m._logits(m.params, y) - m._logits(m.params, x)).abs().sum(-1)
    others = [a for a in range(A) if a != 2]
    assert d[:, :, 2].sum() > 0 and (d[:, :, others] == 0).all()
    with pytest.raises(ValueError, match="obs_dim"):
        BatchedC51(N, A * f + 1, A, cfg)


def test_cell_network_chosen_path_and_learning_equal_the_full_path(tmp_path):
    f = 3
    rng = np.random.default_rng(8)
    b = random_batch(rng, d=A * f)
    out = []
    for chosen in (True, False):
        m = BatchedC51(N, A * f, A, C51Config(cell_features=f, hidden=(8,)), seed=2,
                       dtype=torch.float64)
        m.chosen_logits_only = chosen
        loss = m.loss(b)
        loss.sum().backward()
        out.append((loss.detach(), [p.grad.clone() for p in m.params]))
    assert torch.allclose(out[0][0], out[1][0], atol=1e-12)
    for g1, g2 in zip(out[0][1], out[1][1]):
        assert torch.allclose(g1, g2, atol=1e-12)
    m = BatchedC51(N, A * f, A, C51Config(cell_features=f, hidden=(8,)), seed=2)
    for _ in range(3):
        m.update(random_batch(rng, d=A * f))
    m.save(str(tmp_path / "c.pt"))
    back = BatchedC51.load(str(tmp_path / "c.pt"))
    assert back.config.cell_features == f
    x = rng.normal(size=(N, A * f)).astype(np.float32)
    np.testing.assert_array_equal(back.q_values(x), m.q_values(x))


@pytest.mark.parametrize("clip", [None, ("per_variable", 0.05), ("per_agent_global", 0.1)])
def test_batched_update_equals_independent_learners(clip):
    kw = {} if clip is None else dict(gradient_clipping=clip[1], gradient_clipping_mode=clip[0])
    cfg = C51Config(hidden=(16, 8), n_atoms=11, v_min=-5.0, v_max=5.0, lr=1e-3, **kw)
    m = BatchedC51(N, D, A, cfg, seed=11, dtype=torch.float64)
    refs = [RefAgent(m, i) for i in range(N)]
    rng = np.random.default_rng(12)
    for step in range(7):  # crosses two target refreshes (after steps 3 and 6)
        batch = random_batch(rng, b=32)
        out = m.update(batch)
        ref_losses = [refs[i].step(*agent_slice(batch, i, torch.float64)) for i in range(N)]
        assert np.allclose(out["loss"], ref_losses, atol=1e-10)
        assert out["target_updated"] == ((step + 1) % 3 == 0)
    for i in range(N):
        mine = m.agent_network(i)
        for p, q in zip(mine.parameters(), refs[i].net.parameters()):
            assert torch.allclose(p, q, atol=1e-6), float((p - q).abs().max())
        for p, q in zip(m.agent_network(i, target=True).parameters(), refs[i].tgt.parameters()):
            assert torch.allclose(p, q, atol=1e-6)
    if clip is not None:  # clipping really was active
        assert (out["grad_norm"] > clip[1]).any()


def test_batched_update_equals_independent_learners_float32_default_lr():
    cfg = C51Config(hidden=(32, 16), n_atoms=21)
    m = BatchedC51(N, D, A, cfg, seed=13)
    refs = [RefAgent(m, i) for i in range(N)]
    rng = np.random.default_rng(14)
    for _ in range(4):
        batch = random_batch(rng, b=32)
        m.update(batch)
        for i in range(N):
            refs[i].step(*agent_slice(batch, i, torch.float32))
    for i in range(N):
        for p, q in zip(m.agent_network(i).parameters(), refs[i].net.parameters()):
            assert torch.allclose(p, q, atol=1e-6)


def test_each_agent_learns_only_from_its_own_reward_column():
    rng = np.random.default_rng(15)
    b1 = random_batch(rng)
    b2 = {k: v.copy() for k, v in b1.items()}
    b2["rewards"][1] += 5.0  # only agent 1's rewards change
    ms = []
    for b in (b1, b2):
        m = BatchedC51(N, D, A, C51Config(lr=1e-3), seed=16)
        m.update(b)
        ms.append(m)
    for p1, p2 in zip(ms[0].params, ms[1].params):
        assert torch.equal(p1[0], p2[0]) and torch.equal(p1[2], p2[2])
    assert not torch.equal(ms[0].params[-2][1], ms[1].params[-2][1])


def test_update_rejects_bad_batches():
    m = BatchedC51(N, D, A, seed=0)
    rng = np.random.default_rng(0)
    b = random_batch(rng)
    with pytest.raises(ValueError, match="missing"):
        m.update({k: v for k, v in b.items() if k != "dones"})
    with pytest.raises(ValueError, match="obs"):
        m.update({**b, "obs": b["obs"][:, :, :-1], "next_obs": b["next_obs"][:, :, :-1]})
    with pytest.raises(ValueError, match="range"):
        m.update({**b, "actions": np.full_like(b["actions"], A)})
    masks = b["next_masks"].copy()
    masks[:, 0] = False
    dones = np.zeros_like(b["dones"])
    with pytest.raises(ValueError, match="no legal next action"):
        m.update({**b, "next_masks": masks, "dones": dones})
    nan_r = b["rewards"].copy()
    nan_r[2, 3] = np.nan
    with pytest.raises(ValueError, match="rewards contain NaN"):
        m.update({**b, "rewards": nan_r})
    nan_obs = b["obs"].copy()
    nan_obs[2, 3, 0] = np.nan
    before = [p.detach().clone() for p in m.params]
    with pytest.raises(FloatingPointError, match=r"agents \[2\]"):
        m.update({**b, "obs": nan_obs})
    assert all(torch.equal(p, q) for p, q in zip(before, m.params))
    assert m.train_step == 0
    dones[:, 0] = True  # terminal rows may have no legal action
    assert m.update({**b, "next_masks": masks, "dones": dones})["train_step"] == 1


def test_replay_batch_feeds_update():
    rb = MultiAgentReplayBuffer(N, D, A, 100, gens(0))
    rng = np.random.default_rng(1)
    for _ in range(40):
        masks = np.ones((N, A), bool)
        rb.add(rng.normal(size=(N, D)), rng.integers(0, A, N), rng.normal(size=N),
               rng.normal(size=(N, D)), masks, rng.random() < 0.1)
    m = BatchedC51(N, D, A, C51Config(batch_size=16), seed=0)
    out = m.update(rb.sample(16))
    assert out["loss"].shape == (N,) and np.isfinite(out["loss"]).all()
    assert out["grad_norm"].shape == (N,) and out["q_taken"].shape == (N,)



# ---------------------------------------------------------------------------- checkpoints
def make_trained(tmp_path=None, steps=4, dtype=torch.float32):
    cfg = C51Config(hidden=(16, 8), n_atoms=11, lr=1e-3, gradient_clipping=1.0)
    m = BatchedC51(N, D, A, cfg, seed=21, dtype=dtype, agents=[4, 0, 7])
    rng = np.random.default_rng(22)
    for _ in range(steps):
        m.update(random_batch(rng))
    m.env_step = 1234
    m.metadata = {"scheme": "difference", "alpha": 0.3, "tags": ["a", "b"]}
    return m, rng


def test_checkpoint_round_trip_is_bit_exact(tmp_path):
    m, rng = make_trained()
    path = str(tmp_path / "c51.pt")
    m.save(path)
    assert not os.path.exists(path + ".tmp")
    m2 = BatchedC51.load(path)
    assert m2.config == m.config and (m2.n_agents, m2.obs_dim, m2.n_actions) == (N, D, A)
    assert m2.agents == m.agents == (4, 0, 7)
    assert (m2.train_step, m2.env_step, m2.metadata) == (m.train_step, m.env_step, m.metadata)
    obs = rng.normal(size=(N, 5, D)).astype(np.float32)
    assert np.array_equal(m.q_values(obs), m2.q_values(obs))
    assert np.array_equal(m.q_values(obs, target=True), m2.q_values(obs, target=True))
    for _ in range(3):  # continued runs stay identical (Adam state, step counter, target timing)
        b = random_batch(rng)
        o1, o2 = m.update(b), m2.update(b)
        assert np.array_equal(o1["loss"], o2["loss"])
        assert o1["target_updated"] == o2["target_updated"]
    for p1, p2 in zip(m.params + m.target_params, m2.params + m2.target_params):
        assert torch.equal(p1, p2)


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 0.0), (torch.float32, 1e-6)])
def test_checkpoint_rows_load_as_one_agent_learners(tmp_path, dtype, tol):
    """load(agents=[j]): row j of a team's checkpoint as its own learner (a drone's node
    starting online training from a shipped checkpoint), continuing as that row would."""
    m, rng = make_trained(steps=5, dtype=dtype)  # mid target period, Adam moments non-zero
    path = str(tmp_path / "c51.pt")
    m.save(path)
    obs = rng.normal(size=(N, 4, D)).astype(np.float32)
    batch = random_batch(rng)
    for j in range(N):
        one = BatchedC51.load(path, agents=[j], n_agents=N, config=m.config)
        assert (one.n_agents, one.agents, one.seed) == (1, (m.agents[j],), m.seed)
        assert (one.train_step, one.env_step, one.metadata) == (m.train_step, m.env_step,
                                                                m.metadata)
        for p, q in zip(m.params + m.target_params, one.params + one.target_params):
            assert torch.equal(p[j:j + 1], q)
        for t in (False, True):
            assert np.array_equal(m.q_values(obs, target=t)[j:j + 1],
                                  one.q_values(obs[j:j + 1], target=t))
        # one update: the 1-agent learner on row j's batch = row j of the team's update
        team = BatchedC51.load(path)
        mine = {k: v[j:j + 1] for k, v in batch.items()}
        uo, ut = one.update(mine), team.update(batch)
        assert uo["target_updated"] == ut["target_updated"]
        assert np.allclose(uo["loss"], ut["loss"][j:j + 1], rtol=0, atol=tol)
        for p, q in zip(team.params + team.target_params, one.params + one.target_params):
            assert torch.allclose(p[j:j + 1], q, rtol=0, atol=tol), float((p[j] - q[0]).abs().max())
    two = BatchedC51.load(path, agents=[2, 0])
    assert two.agents == (7, 4) and torch.equal(two.params[0], m.params[0][[2, 0]])
    for rows in ([3], [0, 0], []):
        with pytest.raises(CheckpointError, match="cannot select rows"):
            BatchedC51.load(path, agents=rows)


def test_checkpoint_without_agent_indices_loads_as_agents_0_to_n(tmp_path):
    m, _ = make_trained(steps=1)
    state = m.state_dict()
    del state["agents"]
    group = state["optimizer"]["param_groups"][0]
    group["fused"], group["foreach"] = True, None  # as saved before CPU used foreach Adam
    _resave(str(tmp_path / "old.pt"), state)
    old = BatchedC51.load(str(tmp_path / "old.pt"))
    assert old.agents == (0, 1, 2)
    assert torch.equal(old.params[0], m.params[0])
    assert old.optimizer.param_groups[0]["foreach"] and not old.optimizer.param_groups[0]["fused"]


def test_checkpoint_expectations_and_config_mismatch(tmp_path):
    m, _ = make_trained(steps=1)
    path = str(tmp_path / "c51.pt")
    m.save(path)
    BatchedC51.load(path, n_agents=N, obs_dim=D, n_actions=A, config=m.config)
    with pytest.raises(CheckpointError, match="n_actions mismatch"):
        BatchedC51.load(path, n_actions=A + 1)
    with pytest.raises(CheckpointError, match="obs_dim mismatch"):
        BatchedC51.load(path, obs_dim=D + 1)
    with pytest.raises(CheckpointError, match="config mismatch.*gamma"):
        BatchedC51.load(path, config=m.config.replace(gamma=0.9))


def _resave(path, state):
    """Write a (deliberately inconsistent) state with a valid container."""
    write_checkpoint(path, state)


def test_checkpoint_errors_are_clear(tmp_path):
    m, _ = make_trained(steps=1)
    path = str(tmp_path / "c51.pt")
    m.save(path)
    data = open(path, "rb").read()
    cases = {
        "missing": (None, "no such file"),
        "truncated": (data[: len(data) // 2], "truncated"),
        "tiny": (data[:10], "truncated"),
        "corrupt": (data[:-100] + bytes([data[-100] ^ 0xFF]) + data[-99:], "corrupt"),
        "foreign": (b"hello world, definitely not a checkpoint" * 3, "bad magic"),
    }
    for name, (content, msg) in cases.items():
        p = str(tmp_path / f"{name}.pt")
        if content is not None:
            open(p, "wb").write(content)
        with pytest.raises(CheckpointError, match=msg):
            BatchedC51.load(p)
    state = m.state_dict()
    bad = dict(state, version=99)
    _resave(str(tmp_path / "v.pt"), bad)
    with pytest.raises(CheckpointError, match="version 99"):
        BatchedC51.load(str(tmp_path / "v.pt"))
    bad = dict(state, params=dict(state["params"], w0=torch.zeros(N, D + 1, 16)))
    _resave(str(tmp_path / "s.pt"), bad)
    with pytest.raises(CheckpointError, match="params.w0"):
        BatchedC51.load(str(tmp_path / "s.pt"))
    bad = dict(state, config=dict(state["config"], n_atoms=1))
    _resave(str(tmp_path / "c.pt"), bad)
    with pytest.raises(CheckpointError, match="bad config"):
        BatchedC51.load(str(tmp_path / "c.pt"))
    bad = dict(state, format="something.else")
    _resave(str(tmp_path / "f.pt"), bad)
    with pytest.raises(CheckpointError, match="not a BatchedC51"):
        BatchedC51.load(str(tmp_path / "f.pt"))
    bad = {k: v for k, v in state.items() if k != "optimizer"}
    _resave(str(tmp_path / "o.pt"), bad)
    with pytest.raises(CheckpointError, match="optimizer"):
        BatchedC51.load(str(tmp_path / "o.pt"))


# ---------------------------------------------------------------------------- learning sanity
def test_learns_two_agent_chain_with_masks():
    """S0 --a0--> SA (only action 0 legal) ; S0 --a1/a2--> SB (actions 1, 2 legal).
    Agent 0: r(SA,0)=1.0, r(SB,1)=0.2, r(SB,2)=0.5  -> best: S0 a0, then a0.
    Agent 1: r(SA,0)=0.0, r(SB,1)=0.8, r(SB,2)=0.3  -> best: S0 a1|a2, then SB a1.
    Rewards only at the second step, so the first-step choice needs the bootstrapped,
    mask-restricted target."""
    n, a = 2, 3
    cfg = C51Config(hidden=(32, 32), n_atoms=21, v_min=-1.0, v_max=2.0, lr=3e-3, batch_size=64)
    m = BatchedC51(n, 5, a, cfg, seed=0)
    rb = MultiAgentReplayBuffer(n, 5, a, 5000, gens(1, n))
    rng = np.random.default_rng(2)
    eye = np.eye(3, dtype=np.float32)

    def obs(state):
        return np.stack([np.concatenate([eye[state], np.eye(2, dtype=np.float32)[i]])
                         for i in range(n)])

    legal = {0: [True, True, True], 1: [True, False, False], 2: [False, True, True]}
    r2 = {(1, 0): [1.0, 0.0], (2, 1): [0.2, 0.8], (2, 2): [0.5, 0.3]}
    for _ in range(300):  # random legal behaviour policy; each agent runs its own chain
        a0 = rng.integers(0, a, n)
        s1 = np.where(a0 == 0, 1, 2)
        next1 = np.stack([obs(s)[i] for i, s in enumerate(s1)])
        masks1 = np.array([legal[s] for s in s1])
        rb.add(obs(0), a0, np.zeros(n), next1, masks1, False)
        a1 = np.array([rng.choice(np.flatnonzero(legal[s])) for s in s1])
        rew = np.array([r2[(s, act)][i] for i, (s, act) in enumerate(zip(s1, a1))])
        rb.add(next1, a1, rew, next1, np.ones((n, a), bool), True)
    for _ in range(400):
        m.update(rb.sample(cfg.batch_size))
    q0 = m.q_values(obs(0))
    assert q0[0].argmax() == 0 and q0[1].argmax() in (1, 2)
    assert q0[0, 0] == pytest.approx(0.99 * 1.0, abs=0.15)
    assert q0[1, 1] == pytest.approx(0.99 * 0.8, abs=0.15)
    sb = obs(2)
    acts = m.act(sb, np.array([legal[2]] * n), 0.0, gens(3, n))
    assert acts.tolist() == [2, 1]


# ---------------------------------------------------------------------------- CUDA (when present)
@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu_and_checkpoints_cross_devices(tmp_path):
    rng = np.random.default_rng(30)
    cpu = BatchedC51(N, D, A, C51Config(lr=1e-3), seed=31)
    gpu = BatchedC51(N, D, A, C51Config(lr=1e-3), device="cuda", seed=31)
    assert all(p.device.type == "cuda" for p in gpu.params + gpu.target_params)
    for _ in range(3):
        b = random_batch(rng)
        lc, lg = cpu.update(b)["loss"], gpu.update(b)["loss"]
        assert np.allclose(lc, lg, atol=1e-5)
    obs = rng.normal(size=(N, D)).astype(np.float32)
    assert np.allclose(cpu.q_values(obs), gpu.q_values(obs), atol=1e-4)
    path = str(tmp_path / "g.pt")
    gpu.save(path)
    back = BatchedC51.load(path, device="cpu")
    assert np.allclose(back.q_values(obs), gpu.q_values(obs), atol=1e-5)
    again = BatchedC51.load(path, device="cuda")
    assert np.array_equal(again.q_values(obs), gpu.q_values(obs))
    masks = np.ones((N, A), bool)
    assert gpu.act(obs, masks, 0.0, gens(0)).shape == (N,)
