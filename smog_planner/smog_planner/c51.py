"""Independent C51 learners for N drones, trained as one batched computation (torch, no rclpy).

Paper: "Navigating the smog", section III.C and Table I.  Every drone i has its own
categorical DQN (C51, Bellemare et al. 2017): obs -> 128 -> 64 -> A*51 logits (ReLU), its
own target network, its own Adam moments and is trained only on its own reward column.
The N networks are stored *stacked* (hidden layers: weights (N, in, out), biases (N, 1, out);
output layer: see "Speed" below) and run with batched matrix products (`torch.baddbmm` /
`bmm`), so one update of all N agents is a handful of batched kernels rather than a Python
loop over agents.

Why this is exactly N independent learners
------------------------------------------
* Forward: agent i's slice of every bmm only touches agent i's weights and agent i's input.
* Loss: the scalar that is differentiated is  sum_i L_i  (each L_i = mean over the batch of
  agent i's cross-entropy).  d(sum_j L_j)/d(theta_i) = dL_i/d(theta_i): a SUM leaves every
  agent's gradient exactly what a separate learner would get.  (A mean over agents would
  scale each gradient by 1/N; Adam is almost invariant to that, but not through its eps, and
  gradient clipping thresholds would change — so we sum.)
* Optimiser: Adam is elementwise (m, v, bias correction per element, one shared step count
  that every agent advances together), so one Adam over the stacked tensors is the same
  arithmetic as N Adams with the same hyper-parameters.
* Gradient clipping, when enabled, is computed per agent (norms over each agent's slice),
  never over the stacked tensor: a global norm would couple the agents.
* Target networks are stacked copies, refreshed for all agents at the same training steps.
* Randomness is per agent too: row j's initial weights come from its own generator
  (`agent_init_seed(seed, agents[j])`), `act` draws row j's exploration from its own
  Generator, and `learner.Learner` gives each agent its own replay-sampling stream.  So row
  j of an N-agent learner evolves as a 1-agent learner of agent agents[j] fed the same
  transitions: one drone's policy node training alone reproduces its row of the team.
`test/test_c51.py` checks all of this against N separately built `nn.Sequential` learners,
and against 1-agent `BatchedC51`s.

Speed, same maths (benchmarks/bench_train.py):
* The C51 loss only needs the logits of the action actually taken, so the online network's
  output layer is evaluated only for those (an index_select of the (H, K) weight block of
  each sample's action; the layer is stored action-major (N, A, H, K) for that) instead of
  all A*K outputs.  The other columns' gradient is exactly zero either way; a test compares
  both paths (`BatchedC51.chosen_logits_only = False` selects the full-logit one).
* The target network needs all A*K logits; its output layer is stored as one (N, H+1, A*K)
  tensor with the bias as last row, so the forward is a single bmm, and the expected Q of
  all actions comes from one exp pass (exp(l) @ [z, 1] gives numerators and normalisers),
  with an exact max-shifted softmax as fallback when exp over/underflows.
* Adam uses torch's fused kernel on CUDA (same update rule).  Not on CPU: there it rounds
  the last elements of a tensor (its scalar tail) differently from the vectorised rest, so
  an agent's row would depend on its place in the stack (measured: ulp-level differences in
  exp_avg_sq between a team's learner and 1-agent learners); the foreach implementation
  (~0.5 ms more per update at the paper's sizes) rounds every element alike.

Choices the paper leaves open (paper: TF-Agents C51 with Table I values; where the paper is
silent, TF-Agents' C51 defaults):

=====================  ============================  =========================================
parameter              value here                    source
=====================  ============================  =========================================
hidden layers          (128, 64), ReLU               paper III.C
n_atoms                51                            TF-Agents CategoricalQNetwork num_atoms=51
v_min / v_max          -10 / +10                     TF-Agents CategoricalDqnAgent min_q_value/
                                                     max_q_value defaults; see "support" below
lr / optimiser         1e-5, Adam(0.9, 0.999)        paper Table I / III.C; betas = TF defaults
Adam eps               1e-8                          tf.compat.v1.train.AdamOptimizer default (the
                                                     TF-Agents C51 tutorial's optimiser).  TF v1
                                                     adds eps to sqrt(v) before bias correction,
                                                     torch after; the two agree up to a factor
                                                     sqrt(1-beta2^t) on eps (irrelevant after the
                                                     first few hundred steps).  CleanRL uses
                                                     0.01/batch instead.
batch / buffer         128 / 3e5                     paper Table I
gamma                  0.99                          paper Table I
target update          hard copy (tau=1) every 3     paper Table I "target network update
                       TRAINING steps, after the     frequency 3"; semantics of TF-Agents
                       3rd, 6th, ... update; target  target_update_period (common.Periodically)
                       starts as a copy of online    and target_update_tau=1.0 defaults
loss                   softmax cross-entropy of the  TF-Agents CategoricalDqnAgent._loss (the
                       projected target vs chosen    td_errors_loss_fn argument is ignored by
                       action logits, mean over the  C51 in TF-Agents; the tutorial's
                       batch                         element_wise_squared_loss has no effect)
target action          argmax of the TARGET net's    TF-Agents _next_q_distribution (target
                       expected Q over the next      greedy policy with the observation/action
                       state's legal actions         constraint splitter); no double-DQN
n-step                 1                             TF-Agents n_step_update=1 default (tutorial
                                                     uses 2; not in the paper)
reward_scale           1.0                           TF-Agents reward_scale_factor default
gradient clipping      None                          TF-Agents gradient_clipping=None default.
                                                     When set: 'per_variable' = TF-Agents
                                                     eager_utils.clip_gradient_norms (clip_by_norm
                                                     of each variable, here each agent's slice);
                                                     'per_agent_global' = torch clip_grad_norm_
                                                     over one agent's parameters (CleanRL style)
epsilon-greedy         constant 0.1                  TF-Agents epsilon_greedy=0.1 default; set
                       (start=end=0.1)               epsilon_start/epsilon_end/decay_steps for a
                                                     linear decay (TF-Agents Atari example and
                                                     CleanRL decay 1.0 -> 0.01/0.05)
exploration            uniform over LEGAL actions    TF-Agents EpsilonGreedyPolicy with action
                                                     constraints
learning_starts        1000 env steps                TF-Agents C51 tutorial initial_collect_steps
train_every            1 env step                    TF-Agents tutorial collect_steps_per_iteration
init                   hidden: truncated normal,     TF-Agents EncodingNetwork default
                       std sqrt(2/fan_in)/.8796,     (variance_scaling scale=2, fan_in) and
                       cut at 2 std, bias 0; output: QNetwork output layer; gives near-uniform
                       U(-0.03, 0.03), bias -0.2     initial return distributions
terminal               no bootstrap (r only);        TF-Agents multiplies gamma by the time
                       truncated bootstraps          step's discount (0 only at termination)
=====================  ============================  =========================================

Support (v_min, v_max) and the reward scale
-------------------------------------------
The atoms must cover the per-agent *discounted return*, not the per-step reward.
* DA reward (paper eq. 5, ppm): the team return telescopes, sum_t R_t = mean(x_a_0 - x_a_T),
  i.e. at most the background's mean over-estimate, and each agent gets a share of it (equal
  split: R_t/N; difference rewards: R_t * c_i with c_i around 1/N).  On the default
  surrogate (mean field ~14 ppm, alpha 0.1..0.7) that is a few ppm, so TF-Agents' +-10 covers
  it with room for negative (deteriorating) steps.
* GT reward (paper eq. 10): each step is <= 1 and can be negative; returns grow with the
  number of slots T per episode: use `support_bounds(r_min, r_max, gamma, horizon=T)` and
  `config.replace(v_min=..., v_max=...)`, or rescale rewards with `reward_scale`.
Returns outside [v_min, v_max] are clipped onto the end atoms (biased, never unstable).

Checkpoints: `save(path)` / `BatchedC51.load(path, device)` (see `save`); `load(...,
agents=[i])` keeps row i only (a drone's own learner from the team's checkpoint).

`learner.Learner` is the per-step schedule around the networks and a replay buffer (warm-up
exploration, storing transitions, an update every `train_every` steps): the offline trainer
drives it from its env loop, and anything that builds transitions itself can drive it alike.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import io
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .checkpoint import CheckpointError, check_format, write_atomic
from .replay import as_bool_mask

__all__ = [
    "C51Config", "BatchedC51", "CheckpointError", "categorical_projection",
    "support_bounds", "linear_epsilon", "agent_init_seed",
]

CHECKPOINT_FORMAT = "smog_planner.c51.BatchedC51"
CHECKPOINT_VERSION = 1
_MAGIC = b"SMOGC51\x00"
_HEADER = struct.Struct("<8sQ32s")  # magic, payload length, sha256(payload)
_CLIP_MODES = ("per_variable", "per_agent_global")
_ADAM_MOMENTS = ("exp_avg", "exp_avg_sq")  # per-element Adam state; its "step" is shared


# ============================================================================ config
@dataclass(frozen=True)
class C51Config:
    """Hyper-parameters of the independent C51 learners (see the module docstring for sources).

    cell_features: 0 = the paper's network (the flat observation -> A*K logits); F > 0 = one
    network shared by the actions, applied to each action's own F features (the observation
    is the (A, F) table, flattened): features -> hidden -> K logits of that action.
    """

    hidden: tuple[int, ...] = (128, 64)
    n_atoms: int = 51
    v_min: float = -10.0
    v_max: float = 10.0
    lr: float = 1e-5
    adam_betas: tuple[float, float] = (0.9, 0.999)
    adam_eps: float = 1e-8
    batch_size: int = 128
    buffer_capacity: int = 300_000
    gamma: float = 0.99
    reward_scale: float = 1.0
    target_update_period: int = 3
    target_update_tau: float = 1.0
    gradient_clipping: Optional[float] = None
    gradient_clipping_mode: str = "per_variable"
    epsilon_start: float = 0.1
    epsilon_end: float = 0.1
    epsilon_decay_steps: int = 0
    learning_starts: int = 1000
    train_every: int = 1
    cell_features: int = 0

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "adam_betas", tuple(float(b) for b in self.adam_betas))
        errs = []
        if len(self.hidden) < 1 or any(h < 1 for h in self.hidden):
            errs.append(f"hidden must be non-empty positive sizes, got {self.hidden}")
        if self.n_atoms < 2:
            errs.append(f"n_atoms must be >= 2, got {self.n_atoms}")
        if not (math.isfinite(self.v_min) and math.isfinite(self.v_max)
                and self.v_max > self.v_min):
            errs.append(f"need finite v_min < v_max, got {self.v_min}, {self.v_max}")
        if not self.lr > 0:
            errs.append(f"lr must be > 0, got {self.lr}")
        if len(self.adam_betas) != 2 or not all(0 <= b < 1 for b in self.adam_betas):
            errs.append(f"adam_betas must be two numbers in [0, 1), got {self.adam_betas}")
        if not self.adam_eps > 0:
            errs.append(f"adam_eps must be > 0, got {self.adam_eps}")
        if self.batch_size < 1 or self.buffer_capacity < 1:
            errs.append("batch_size and buffer_capacity must be >= 1")
        if not 0 <= self.gamma <= 1:
            errs.append(f"gamma must be in [0, 1], got {self.gamma}")
        if self.target_update_period < 1:
            errs.append(f"target_update_period must be >= 1, got {self.target_update_period}")
        if not 0 < self.target_update_tau <= 1:
            errs.append(f"target_update_tau must be in (0, 1], got {self.target_update_tau}")
        if self.gradient_clipping is not None and not self.gradient_clipping > 0:
            errs.append(f"gradient_clipping must be None or > 0, got {self.gradient_clipping}")
        if self.gradient_clipping_mode not in _CLIP_MODES:
            errs.append(f"gradient_clipping_mode must be one of {_CLIP_MODES}")
        for name in ("epsilon_start", "epsilon_end"):
            if not 0 <= getattr(self, name) <= 1:
                errs.append(f"{name} must be in [0, 1]")
        if self.epsilon_decay_steps < 0 or self.learning_starts < 0 or self.train_every < 1:
            errs.append("epsilon_decay_steps, learning_starts must be >= 0 and train_every >= 1")
        if isinstance(self.cell_features, bool) or int(self.cell_features) != self.cell_features \
                or self.cell_features < 0:
            errs.append(f"cell_features must be an integer >= 0, got {self.cell_features!r}")
        if errs:
            raise ValueError("invalid C51Config: " + "; ".join(errs))

    def replace(self, **changes) -> C51Config:
        return dataclasses.replace(self, **changes)

    def epsilon(self, env_step: int) -> float:
        """Exploration rate after `env_step` environment steps (linear decay, then constant)."""
        return linear_epsilon(self.epsilon_start, self.epsilon_end, self.epsilon_decay_steps,
                              env_step)

    @property
    def delta_z(self) -> float:
        return (self.v_max - self.v_min) / (self.n_atoms - 1)

    def support(self) -> np.ndarray:
        """The atoms z_0..z_{K-1} (float32), equally spaced on [v_min, v_max]."""
        z = np.linspace(self.v_min, self.v_max, self.n_atoms, dtype=np.float64)
        return z.astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> C51Config:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown C51Config fields {sorted(unknown)}")
        return cls(**d)


def linear_epsilon(start: float, end: float, decay_steps: int, step: int) -> float:
    """Linear schedule from `start` to `end` over `decay_steps` steps (constant `end` after;
    constant `end` if decay_steps == 0).  Same shape as CleanRL's linear_schedule and TF's
    polynomial_decay(power=1) used by TF-Agents' Atari example."""
    if decay_steps <= 0 or step >= decay_steps:
        return float(end)
    return float(start + (end - start) * (max(step, 0) / decay_steps))


def support_bounds(r_min: float, r_max: float, gamma: float, horizon: Optional[int] = None,
                   margin: float = 0.0) -> tuple[float, float]:
    """Support bounds that cover every discounted return of per-step rewards in [r_min, r_max]
    over at most `horizon` steps (infinite horizon if None; needs gamma < 1 then).

    Returns (v_min, v_max), widened by `margin` (a fraction of the range).  v_min <= 0 <= v_max
    always (a terminal transition's return can be a single step).
    """
    if horizon is None:
        if gamma >= 1:
            raise ValueError("an infinite horizon needs gamma < 1")
        g = 1.0 / (1.0 - gamma)
    else:
        g = float(horizon) if gamma == 1 else (1.0 - gamma ** horizon) / (1.0 - gamma)
    lo, hi = min(0.0, r_min) * g, max(0.0, r_max) * g
    if hi == lo:
        hi = lo + 1.0
    pad = margin * (hi - lo)
    return lo - pad, hi + pad


def agent_init_seed(seed: int, agent: int) -> int:
    """Seed of agent `agent`'s initial weights in a run seeded `seed` (63 bits, valid for
    torch.Generator.manual_seed): the same whichever learner holds that agent's row."""
    return int(np.random.SeedSequence([seed, 0xC51, agent]).generate_state(1, np.uint64)[0] >> 1)


# ============================================================================ projection
def categorical_projection(target_support: torch.Tensor, probs: torch.Tensor,
                           v_min: float, v_max: float) -> torch.Tensor:
    """Project the distribution (target_support, probs) onto the fixed support
    linspace(v_min, v_max, K) (Bellemare et al. 2017, eq. 7).

    target_support, probs: (..., K).  The shifted atoms Tz are clipped to [v_min, v_max], each
    atom's mass is split between its two neighbours in proportion to closeness; when Tz falls
    exactly on an atom (b integer, l == u) the whole mass goes to that atom (CleanRL's
    `(l == u)` term; Dopamine/TF-Agents' triangular kernel gives the same).  Mass is conserved.
    Vectorised with scatter_add (no loop over the batch).
    """
    k = probs.shape[-1]
    dz = (v_max - v_min) / (k - 1)
    tz = target_support.clamp(v_min, v_max)
    b = ((tz - v_min) / dz).clamp(0, k - 1)
    lo = b.floor()
    up = b.ceil()
    m_lo = (up + (lo == up).to(probs.dtype) - b) * probs
    m_up = (b - lo) * probs
    flat_shape = (-1, k)
    out = torch.zeros_like(probs).reshape(flat_shape)
    out.scatter_add_(1, lo.long().reshape(flat_shape), m_lo.reshape(flat_shape))
    out.scatter_add_(1, up.long().reshape(flat_shape), m_up.reshape(flat_shape))
    return out.reshape(probs.shape)


# ============================================================================ learner
class BatchedC51:
    """N independent C51 learners with stacked weights.

    Args:
        n_agents: N (one network per drone).
        obs_dim: length of one agent's observation.
        n_actions: A (cells + the dummy land action).
        config: C51Config.
        device: 'cpu' or 'cuda' (all tensors live there).
        seed: seed (>= 0) of the weight initialisation of the run.
        dtype: torch.float32 (default) or torch.float64 (for exactness checks).
        agents: the agent index of each row (default 0..N-1).  Row j's initial weights come
            from its own generator, seeded agent_init_seed(seed, agents[j]), so a 1-agent
            learner for agent i (a drone's policy node) starts exactly as row i of the
            N-agent one; every later step of a row only involves that row (module doc).

    Attributes: `agents`, `train_step` (updates done), `env_step` (transitions seen, counted
    by `Learner` for its schedule; saved in checkpoints), `metadata` (a dict of plain values
    saved with the model).
    """

    #: evaluate the online last layer only for the taken actions (same maths, much cheaper).
    chosen_logits_only: bool = True

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int,
                 config: Optional[C51Config] = None, device="cpu", seed: int = 0,
                 dtype: torch.dtype = torch.float32, agents: Optional[Sequence[int]] = None):
        for name, v in (("n_agents", n_agents), ("obs_dim", obs_dim), ("n_actions", n_actions)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be float32 or float64, got {dtype}")
        agents = tuple(range(int(n_agents))) if agents is None else tuple(agents)
        if len(agents) != n_agents or any(isinstance(x, bool) or int(x) != x or x < 0
                                          for x in agents):
            raise ValueError(f"agents must be {n_agents} integers >= 0, got {agents!r}")
        self.agents = tuple(int(x) for x in agents)
        self.config = config if config is not None else C51Config()
        self.n_agents, self.obs_dim, self.n_actions = int(n_agents), int(obs_dim), int(n_actions)
        self.device = torch.device(device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise RuntimeError("device='cuda' requested but torch.cuda.is_available() is False")
        self.dtype = dtype
        self.seed = int(seed)
        cfg = self.config
        k, n = cfg.n_atoms, self.n_agents
        # Per-action networks: the rows of the trunk are (sample, action) pairs, and the output
        # layer is the action-major layout of ONE shared action (out_actions = 1).
        self.cells = cfg.cell_features > 0
        if self.cells and self.obs_dim != self.n_actions * cfg.cell_features:
            raise ValueError(f"with cell_features={cfg.cell_features} the observation is "
                             f"{self.n_actions} x {cfg.cell_features} = "
                             f"{self.n_actions * cfg.cell_features} values, got obs_dim "
                             f"{self.obs_dim}")
        self.out_actions = 1 if self.cells else self.n_actions
        in_dim = cfg.cell_features if self.cells else self.obs_dim
        self.layer_sizes = (in_dim, *cfg.hidden, self.out_actions * k)

        # --- initialisation on CPU with one private generator per row (same weights on every
        # device, and for an agent whatever the other rows are).
        # Hidden layer l: weight (N, in, out), bias (N, 1, out) for baddbmm.
        # Output layer, stored action-major: weight (N, A, H, K), bias (N, A, K), so that the
        # (H, K) block of one action is contiguous (cheap index_select of the taken actions).
        sizes = (in_dim, *cfg.hidden)
        weights = [torch.empty(n, fi, fo, dtype=torch.float64)
                   for fi, fo in zip(sizes[:-1], sizes[1:])]
        w_out = torch.empty(n, self.out_actions, sizes[-1], k, dtype=torch.float64)
        for j, agent in enumerate(self.agents):
            g = torch.Generator().manual_seed(agent_init_seed(self.seed, agent))
            for w in weights:
                std = math.sqrt(2.0 / w.shape[1]) / 0.87962566103423978
                nn.init.trunc_normal_(w[j], 0.0, std, -2 * std, 2 * std, generator=g)
            w_out[j].uniform_(-0.03, 0.03, generator=g)
        params = []
        for w in weights:
            params += [w, torch.zeros(n, 1, w.shape[2], dtype=torch.float64)]
        params += [w_out, torch.full((n, self.out_actions, k), -0.2, dtype=torch.float64)]
        self.params = [nn.Parameter(p.to(device=self.device, dtype=dtype)) for p in params]
        # Target networks: same tensors except the output layer, kept in the plain
        # (N, H, A*K) / (N, 1, A*K) layout, both views of ONE tensor (N, H+1, A*K) whose last
        # row is the bias, so that the full target forward is a single bmm with a ones column
        # appended to the input (no separate bias pass over the N*B*A*K logits).
        hdim = sizes[-1]
        self._target_out = torch.empty(n, hdim + 1, self.out_actions * k, device=self.device,
                                       dtype=dtype)
        self.target_params = [p.detach().clone() for p in self.params[:-2]] + [
            self._target_out[:, :hdim], self._target_out[:, hdim:]]
        self.update_target(tau=1.0)
        self.optimizer = _make_adam(self.params, cfg, self.device)
        self.support = torch.linspace(cfg.v_min, cfg.v_max, k, dtype=torch.float64).to(
            device=self.device, dtype=dtype)
        self._z_one = torch.stack([self.support, torch.ones_like(self.support)], dim=1)  # (K, 2)
        self._tiny = torch.finfo(dtype).tiny * 2.0 ** 24
        self.train_step = 0
        self.env_step = 0
        self.metadata: dict[str, Any] = {}

    # ---------------------------------------------------------------- helpers
    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(f"{kind}{i}" for i in range(len(self.layer_sizes) - 1) for kind in ("w", "b"))

    def _t(self, x, dtype=None) -> torch.Tensor:
        dtype = self.dtype if dtype is None else dtype
        if isinstance(x, torch.Tensor):
            return x.to(device=self.device, dtype=dtype)
        return torch.as_tensor(np.asarray(x), device=self.device).to(dtype)

    def _trunk(self, params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        """Hidden layers: x (N, B, obs_dim) -> last hidden activation (N, B, H)."""
        h = x
        for li in range(len(self.layer_sizes) - 2):
            h = torch.baddbmm(params[2 * li + 1], h, params[2 * li]).relu_()  # in place: no copy
        return h

    def _rows(self, x: torch.Tensor) -> torch.Tensor:
        """The trunk's input rows: x itself, or (N, B*A, F), one row per (sample, action)."""
        if not self.cells:
            return x
        return x.reshape(x.shape[0], -1, self.config.cell_features)

    def _logits(self, params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        """All logits: x (N, B, obs_dim) -> (N, B, A, K), for online or target parameters."""
        n, bsz = x.shape[:2]
        shape = (n, bsz, self.n_actions, self.config.n_atoms)
        h = self._trunk(params, self._rows(x))                        # (N, B', H)
        rows = h.shape[1]
        if params is self.target_params:  # (N, B', H+1) @ (N, H+1, A'*K), bias folded in
            h1 = torch.cat([h, torch.ones(n, rows, 1, device=h.device, dtype=h.dtype)], dim=-1)
            return torch.bmm(h1, self._target_out).view(shape)
        if params[-2].dim() == 3:  # plain layout (N, H, A'*K)
            return torch.baddbmm(params[-1], h, params[-2]).view(shape)
        # online layout (N, A', H, K): (N, 1, B', H) @ (N, A', H, K) -> (N, A', B', K)
        out = (torch.matmul(h.unsqueeze(1), params[-2]) + params[-1].unsqueeze(2)).transpose(1, 2)
        return out.reshape(shape) if self.cells else out

    def _chosen_logits(self, params: Sequence[torch.Tensor], x: torch.Tensor,
                       actions: torch.Tensor) -> torch.Tensor:
        """Logits of the taken actions only: (N, B, K)."""
        n, bsz = actions.shape
        k = self.config.n_atoms
        if not self.chosen_logits_only:
            full = self._logits(params, x)                            # (N, B, A, K)
            return full.gather(2, actions[:, :, None, None].expand(n, bsz, 1, k)).squeeze(2)
        if self.cells:  # the taken action's features through the shared network
            f = self.config.cell_features
            x = x.view(n, bsz, self.n_actions, f).gather(
                2, actions[:, :, None, None].expand(n, bsz, 1, f)).squeeze(2)
            h = self._trunk(params, x)                                # (N, B, H)
            return torch.baddbmm(params[-1], h, params[-2].squeeze(1))
        h = self._trunk(params, x)                                    # (N, B, H)
        hdim = h.shape[-1]
        rows = (torch.arange(n, device=x.device)[:, None] * self.n_actions + actions).reshape(-1)
        w_sel = params[-2].reshape(n * self.n_actions, hdim, k).index_select(0, rows)  # (N*B, H, K)
        b_sel = params[-1].reshape(n * self.n_actions, k).index_select(0, rows)        # (N*B, K)
        out = torch.baddbmm(b_sel.unsqueeze(1), h.reshape(n * bsz, 1, hdim), w_sel)
        return out.view(n, bsz, k)

    def _expected(self, p: torch.Tensor) -> torch.Tensor:
        """sum_k z_k p_k over the last axis.  A product and a sum per row, not `p @ z`: a
        matrix-vector product rounds a row differently depending on its place among the
        others (measured: ulp-level differences between the rows of N agents and the same
        rows alone), and row j must come out as it does in a 1-agent learner.  (The matrix
        product e @ [z, 1] of target_distribution was measured to round every row alike.)"""
        return (p * self.support).sum(-1)

    def _check_obs(self, obs: torch.Tensor, what: str = "obs") -> None:
        if obs.dim() != 3 or obs.shape[0] != self.n_agents or obs.shape[2] != self.obs_dim:
            raise ValueError(f"{what} must have shape ({self.n_agents}, B, {self.obs_dim}), "
                             f"got {tuple(obs.shape)}")

    # ---------------------------------------------------------------- acting
    @torch.no_grad()
    def q_values(self, obs, target: bool = False) -> np.ndarray:
        """Expected Q (sum_k z_k p_k) of every action.

        obs: (N, obs_dim) -> (N, A), or (N, B, obs_dim) -> (N, B, A).  float32 numpy.
        """
        x = self._t(obs)
        single = x.dim() == 2
        if single:
            x = x.unsqueeze(1)
        self._check_obs(x)
        logits = self._logits(self.target_params if target else self.params, x)  # (N, B, A, K)
        q = self._expected(torch.softmax(logits, dim=-1))                         # (N, B, A)
        q = q.squeeze(1) if single else q
        return q.to(torch.float32).cpu().numpy()

    def act(self, obs, masks, epsilon: float, rngs: Sequence[np.random.Generator],
            live=None) -> np.ndarray:
        """Epsilon-greedy joint action.

        obs (N, obs_dim); masks (N, A) bool (or the env's int8 0/1), True = legal; rngs: one
        Generator per row (agent); live: (N,) bool, default all True.  Each live agent j
        independently explores with probability epsilon (uniform over its legal actions) or
        takes the argmax of its expected Q over its legal actions (ties: lowest index).  Rows
        not live (landed drones) take the land action A - 1, their masks unchecked.
        Returns (N,) int64.
        RNG use is fixed: per live agent, one uniform, then one integer if it explores.
        (Only rngs[j] serves row j, so agent j acting alone in a 1-agent learner with the
        same Generator draws the same.)
        """
        masks = as_bool_mask(masks, "masks")
        n, a = self.n_agents, self.n_actions
        if masks.shape != (n, a):
            raise ValueError(f"masks must have shape ({n}, {a}), got {masks.shape}")
        live = np.ones(n, np.bool_) if live is None else np.asarray(live)
        if live.shape != (n,) or live.dtype != np.bool_:
            raise ValueError(f"live must be a ({n},) bool array, got {live.dtype} {live.shape}")
        if len(rngs) != n:
            raise ValueError(f"need one Generator per agent ({n}), got {len(rngs)}")
        counts = masks.sum(axis=1)
        if np.any((counts == 0) & live):
            raise ValueError(f"agents {np.flatnonzero((counts == 0) & live).tolist()} have no "
                             f"legal action")
        if not 0 <= epsilon <= 1:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
        explore = np.zeros(n, np.bool_)
        for j in np.flatnonzero(live):
            explore[j] = rngs[j].random() < epsilon
        actions = np.full(n, a - 1, np.int64)
        greedy = live & ~explore
        if greedy.any():
            q = np.where(masks, self.q_values(obs), -np.inf)
            actions[greedy] = np.argmax(q, axis=1)[greedy]
        else:
            x = np.asarray(obs)
            if x.shape != (n, self.obs_dim):
                raise ValueError(f"obs must have shape ({n}, {self.obs_dim}), got {x.shape}")
        for j in np.flatnonzero(explore):
            legal = np.flatnonzero(masks[j])
            actions[j] = legal[rngs[j].integers(len(legal))]
        return actions

    # ---------------------------------------------------------------- learning
    @torch.no_grad()
    def target_distribution(self, rewards: torch.Tensor, next_obs: torch.Tensor,
                            next_masks: torch.Tensor, dones: torch.Tensor) -> torch.Tensor:
        """Projected Bellman target (N, B, K) of each agent from its own reward column.

        a* = argmax over the next state's LEGAL actions of the target network's expected Q;
        Tz = reward_scale * r + gamma * (1 - done) * z, projected onto the support.
        A terminated transition therefore puts all its mass at r (no bootstrap).
        """
        cfg = self.config
        n, bsz = rewards.shape
        k = cfg.n_atoms
        logits = self._logits(self.target_params, next_obs)           # (N, B, A, K)
        if self.cells:  # logits far below 0 are common here: exp would underflow (slowly)
            p = torch.softmax(logits, dim=-1)
            a_star = self._expected(p).masked_fill(~next_masks, float("-inf")).argmax(dim=-1)
            p_star = p.gather(2, a_star[:, :, None, None].expand(n, bsz, 1, k)).squeeze(2)
            return self._project(rewards, p_star, dones)
        # softmax(logits) @ z for all actions from ONE exp pass: e = exp(logits), then
        # e @ [z, 1] gives numerator and normaliser of every action together (softmax needs
        # no max-subtraction while exp neither overflows nor underflows to a tiny sum).  An
        # agent for which anything came out non-finite or tiny falls back to the exact
        # per-action softmax; the choice is per agent, so that a row is computed as it would
        # be alone in a 1-agent learner.
        e = logits.exp_()                                             # in place: logits is scratch
        num_den = e @ self._z_one                                     # (N, B, A, 2)
        den = num_den[..., 1]
        q = num_den[..., 0] / den
        bad = ~(torch.isfinite(num_den).flatten(1).all(1) & (den > self._tiny).flatten(1).all(1))
        if bool(bad.any()):  # rare: recompute the logits, exact (max-shifted) softmax there
            exact = torch.softmax(self._logits(self.target_params, next_obs), dim=-1)
            row = bad.view(n, 1, 1)
            e = torch.where(row[..., None], exact, e)
            den = torch.where(row, torch.ones_like(den), den)
            q = torch.where(row, self._expected(exact), q)
        a_star = q.masked_fill(~next_masks, float("-inf")).argmax(dim=-1)  # (N, B)
        e_star = e.gather(2, a_star[:, :, None, None].expand(n, bsz, 1, k)).squeeze(2)
        p_star = e_star / den.gather(2, a_star[:, :, None])          # (N, B, K), sums to 1
        return self._project(rewards, p_star, dones)

    def _project(self, rewards, p_star, dones) -> torch.Tensor:
        cfg = self.config
        discount = cfg.gamma * (~dones).to(self.dtype)
        tz = cfg.reward_scale * rewards[..., None] + discount[..., None] * self.support
        return categorical_projection(tz, p_star, cfg.v_min, cfg.v_max)

    def _batch(self, batch: dict[str, Any]):
        n, a = self.n_agents, self.n_actions
        try:
            obs, next_obs = self._t(batch["obs"]), self._t(batch["next_obs"])
            actions = self._t(batch["actions"], torch.int64)
            rewards = self._t(batch["rewards"])
            next_masks = self._t(batch["next_masks"], torch.bool)
            dones = self._t(batch["dones"], torch.bool)
        except KeyError as e:
            raise ValueError(f"batch is missing key {e}") from None
        self._check_obs(obs)
        bsz = obs.shape[1]
        if next_obs.shape != obs.shape:
            raise ValueError(f"next_obs shape {tuple(next_obs.shape)} != obs shape "
                             f"{tuple(obs.shape)}")
        for name, t, shp in (("actions", actions, (n, bsz)), ("rewards", rewards, (n, bsz)),
                             ("next_masks", next_masks, (n, bsz, a)), ("dones", dones, (n, bsz))):
            if tuple(t.shape) != shp:
                raise ValueError(f"{name} must have shape {shp}, got {tuple(t.shape)}")
        if bool(((actions < 0) | (actions >= a)).any()):
            raise ValueError(f"actions out of range [0, {a})")
        if not bool(torch.isfinite(rewards).all()):  # they index the projection
            raise ValueError("rewards contain NaN or inf")
        if bool((~next_masks.any(-1) & ~dones).any()):
            raise ValueError("a non-terminal transition has no legal next action")
        return obs, actions, rewards, next_obs, next_masks, dones

    def loss(self, batch: dict[str, Any]) -> torch.Tensor:
        """Per-agent C51 loss (N,) with graph (cross-entropy, mean over the batch)."""
        obs, actions, rewards, next_obs, next_masks, dones = self._batch(batch)
        target = self.target_distribution(rewards, next_obs, next_masks, dones)
        logp = F.log_softmax(self._chosen_logits(self.params, obs, actions), dim=-1)
        return -(target * logp).sum(-1).mean(-1)

    def update(self, batch: dict[str, Any]) -> dict[str, Any]:
        """One training step of all N agents on an agent-major batch.

        batch: dict with obs (N, B, obs_dim), actions (N, B) int, rewards (N, B),
        next_obs (N, B, obs_dim), next_masks (N, B, A) bool, dones (N, B) bool — numpy
        arrays (as `MultiAgentReplayBuffer.sample` returns them) or torch tensors.
        Returns numpy: loss (N,), grad_norm (N,) (per agent, before clipping), q_taken (N,)
        (mean expected Q of the taken actions), plus train_step and target_updated.
        A non-finite loss raises FloatingPointError before anything is changed.
        """
        obs, actions, rewards, next_obs, next_masks, dones = self._batch(batch)
        target = self.target_distribution(rewards, next_obs, next_masks, dones)
        logits = self._chosen_logits(self.params, obs, actions)
        logp = F.log_softmax(logits, dim=-1)
        loss = -(target * logp).sum(-1).mean(-1)                     # (N,)
        if not bool(torch.isfinite(loss).all()):  # as TF-Agents' check_numerics: refuse, no step
            raise FloatingPointError(f"C51 loss is not finite for agents "
                                     f"{torch.nonzero(~torch.isfinite(loss)).flatten().tolist()}")
        self.optimizer.zero_grad(set_to_none=True)
        loss.sum().backward()                          # SUM over agents: see module doc
        grad_norm = self._clip_gradients()
        self.optimizer.step()
        self.train_step += 1
        target_updated = self.train_step % self.config.target_update_period == 0
        if target_updated:
            self.update_target()
        with torch.no_grad():
            q_taken = self._expected(logp.exp()).mean(-1)
        return {
            "loss": loss.detach().to(torch.float32).cpu().numpy(),
            "grad_norm": grad_norm.to(torch.float32).cpu().numpy(),
            "q_taken": q_taken.to(torch.float32).cpu().numpy(),
            "train_step": self.train_step,
            "target_updated": bool(target_updated),
        }

    @torch.no_grad()
    def _clip_gradients(self) -> torch.Tensor:
        """Per-agent gradient norms (N,), and clipping of each agent's own gradients."""
        n = self.n_agents
        grads = [p.grad for p in self.params]
        # (N, P), reduced along each agent's contiguous row: torch rounds that alike for any
        # N (a reduction across rows, dim 0 of (P, N), did not for N = 1)
        norms = torch.stack([torch.linalg.vector_norm(g.reshape(n, -1), dim=1)
                             for g in grads], dim=1)
        total = torch.linalg.vector_norm(norms, dim=1)           # (N,)
        clip = self.config.gradient_clipping
        if clip is not None:
            if self.config.gradient_clipping_mode == "per_variable":
                # tf.clip_by_norm(g, c) = g * c / max(||g||, c), for each agent's slice of
                # each variable
                for g, nv in zip(grads, norms.T):
                    scale = clip / torch.clamp(nv, min=clip)
                    g.mul_(scale.view(n, *([1] * (g.dim() - 1))))
            else:
                # torch.nn.utils.clip_grad_norm_ applied to one agent's parameters
                scale = torch.clamp(clip / (total + 1e-6), max=1.0)
                for g in grads:
                    g.mul_(scale.view(n, *([1] * (g.dim() - 1))))
        return total

    @torch.no_grad()
    def update_target(self, tau: Optional[float] = None) -> None:
        """Refresh all target networks: hard copy (tau = 1) or Polyak average."""
        tau = self.config.target_update_tau if tau is None else tau
        n, a, hdim, k = self.params[-2].shape
        pairs = list(zip(self.target_params[:-2], self.params[:-2])) + [
            (self.target_params[-2].view(n, hdim, a, k), self.params[-2].permute(0, 2, 1, 3)),
            (self.target_params[-1].view(n, a, k), self.params[-1])]
        for t, p in pairs:
            if tau == 1.0:
                t.copy_(p)
            else:
                t.lerp_(p, tau)

    # ---------------------------------------------------------------- another grid
    def fit_grid(self, grid, path: str = "") -> None:
        """Act on `grid` (a smog_common Grid: its n cells and land) from now on, to fly it.

        A cell-feature network scores each action with one network shared by the actions:
        the same weights fly any grid, only the action count changes (here, in place). A
        fixed-action network (the paper's: an output per cell of the grid it learnt on) flies
        that grid only; another one (other cells, or, where its metadata names the mission's
        grid, another width, height or resolution) is refused with a CheckpointError naming
        `path` and both grids."""
        n_actions = grid.n + 1
        if self.cells:
            self.n_actions, self.obs_dim = n_actions, n_actions * self.config.cell_features
            return
        m = self.metadata.get("mission") or {}
        shape = tuple(m.get(k) for k in ("grid_width", "grid_height", "resolution"))
        known = None not in shape
        if n_actions == self.n_actions and (not known or (shape[0], shape[1]) == (
                grid.width, grid.height) and math.isclose(shape[2], grid.resolution)):
            return
        trained = (f"{shape[0]} x {shape[1]} cells of {shape[2]:g} m" if known
                   else f"{self.n_actions - 1} cells")
        raise CheckpointError(f"{path or 'the checkpoint'}: a fixed-action C51 network (an "
                              f"output per cell) for a grid of {trained} cannot fly this "
                              f"mission's grid of {grid.describe()}: train one on this grid, "
                              "or fly a per-action-feature learner (train preset cells)")

    # ---------------------------------------------------------------- export
    def agent_network(self, i: int, target: bool = False) -> nn.Sequential:
        """A standalone copy of agent i's network as nn.Sequential (Linear/ReLU), e.g. for a
        per-drone policy node.  Output: (B, A*K) logits; view as (B, A, K)."""
        if not 0 <= i < self.n_agents:
            raise IndexError(f"agent {i} out of range")
        src = self.target_params if target else self.params
        layers = []
        n_layers = len(self.layer_sizes) - 1
        for li, (fi, fo) in enumerate(zip(self.layer_sizes[:-1], self.layer_sizes[1:])):
            lin = nn.Linear(fi, fo, device=self.device, dtype=self.dtype)
            with torch.no_grad():
                if li < n_layers - 1:
                    lin.weight.copy_(src[2 * li][i].T)
                    lin.bias.copy_(src[2 * li + 1][i, 0])
                elif src[-2].dim() == 3:  # target layout (H, A*K)
                    lin.weight.copy_(src[-2][i].T)
                    lin.bias.copy_(src[-1][i, 0])
                else:  # online layout (A, H, K) -> Linear's (A*K, H), output index a*K + k
                    lin.weight.copy_(src[-2][i].permute(0, 2, 1).reshape(fo, fi))
                    lin.bias.copy_(src[-1][i].reshape(fo))
            layers.append(lin)
            if li < n_layers - 1:
                layers.append(nn.ReLU())
        return nn.Sequential(*layers)

    # ---------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-exactly, as plain tensors/containers (CPU)."""
        def cpu(x):
            if isinstance(x, torch.Tensor):
                return x.detach().cpu().clone()
            if isinstance(x, dict):
                return {k: cpu(v) for k, v in x.items()}
            if isinstance(x, (list, tuple)):
                return type(x)(cpu(v) for v in x)
            return x
        return {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "n_agents": self.n_agents, "obs_dim": self.obs_dim, "n_actions": self.n_actions,
            "dtype": str(self.dtype).replace("torch.", ""),
            "seed": self.seed,
            "agents": list(self.agents),
            "config": self.config.to_dict(),
            "params": {k: cpu(p) for k, p in zip(self.param_names, self.params)},
            "target_params": {k: cpu(p) for k, p in zip(self.param_names, self.target_params)},
            "optimizer": cpu(self.optimizer.state_dict()),
            "train_step": self.train_step,
            "env_step": self.env_step,
            "metadata": copy.deepcopy(self.metadata),
        }

    def save(self, path: str) -> None:
        """Write a checkpoint: networks, target networks, Adam state, config, counters,
        shapes, agent indices, format version and `metadata`.

        File = 8-byte magic, payload length, SHA-256 of the payload, then a `torch.save`
        payload of plain tensors/dicts (loadable with weights_only=True), written with
        `checkpoint.write_atomic`.
        """
        buf = io.BytesIO()
        torch.save(self.state_dict(), buf)
        payload = buf.getvalue()
        write_atomic(path, _HEADER.pack(_MAGIC, len(payload), hashlib.sha256(payload).digest())
                     + payload)

    @classmethod
    def load(cls, path: str, device="cpu", *, n_agents: Optional[int] = None,
             obs_dim: Optional[int] = None, n_actions: Optional[int] = None,
             config: Optional[C51Config] = None,
             agents: Optional[Sequence[int]] = None) -> BatchedC51:
        """Read a checkpoint written by `save` onto `device`.

        n_agents / obs_dim / n_actions / config: optional expectations of the caller about the
        file; any mismatch raises CheckpointError naming the field.  agents: rows of the
        checkpoint to keep (row indices, distinct), e.g. [i] for drone i's policy node
        starting from a team's checkpoint: the learner gets those rows' networks, targets and
        Adam moments (the step counts are shared) and the checkpoint's agent indices of
        them, so it continues exactly as those rows of the whole team would.  Files written
        before agent indices were saved load with agents 0..N-1.  Missing, truncated,
        corrupted (checksum), foreign or inconsistent files raise CheckpointError with the
        reason.
        """
        state = _read_checkpoint(path)
        try:
            check_format(state, path, CHECKPOINT_FORMAT, CHECKPOINT_VERSION,
                         "BatchedC51 checkpoint")
            try:
                cfg = C51Config.from_dict(dict(state["config"]))
            except (ValueError, TypeError) as e:
                raise CheckpointError(f"{path}: bad config in checkpoint ({e})") from e
            for name, want in (("n_agents", n_agents), ("obs_dim", obs_dim),
                               ("n_actions", n_actions)):
                if want is not None and int(state[name]) != int(want):
                    raise CheckpointError(f"{path}: {name} mismatch: checkpoint has {state[name]}, "
                                          f"expected {want}")
            if config is not None and config != cfg:
                diff = {f.name: (getattr(cfg, f.name), getattr(config, f.name))
                        for f in dataclasses.fields(C51Config)
                        if getattr(cfg, f.name) != getattr(config, f.name)}
                raise CheckpointError(f"{path}: config mismatch (checkpoint, expected): {diff}")
            dtype = {"float32": torch.float32, "float64": torch.float64}.get(state["dtype"])
            if dtype is None:
                raise CheckpointError(f"{path}: unsupported dtype {state['dtype']!r}")
            state = dict(state, agents=state.get("agents", range(int(state["n_agents"]))))
            if agents is not None:
                state = _select_rows(state, agents, path)
            obj = cls(int(state["n_agents"]), int(state["obs_dim"]), int(state["n_actions"]),
                      cfg, device=device, seed=int(state["seed"]), dtype=dtype,
                      agents=state["agents"])
            obj._load_tensors(state, path)
            obj.train_step = int(state["train_step"])
            obj.env_step = int(state["env_step"])
            obj.metadata = dict(state["metadata"])
        except CheckpointError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as e:
            raise CheckpointError(f"{path}: inconsistent checkpoint "
                                  f"({type(e).__name__}: {e})") from e
        return obj

    def _load_tensors(self, state: dict[str, Any], path: str) -> None:
        for key, dst in (("params", self.params), ("target_params", self.target_params)):
            src = state[key]
            if set(src) != set(self.param_names):
                raise CheckpointError(f"{path}: {key} has tensors {sorted(src)}, "
                                      f"expected {list(self.param_names)}")
            for name, p in zip(self.param_names, dst):
                t = src[name]
                if (not isinstance(t, torch.Tensor) or tuple(t.shape) != tuple(p.shape)
                        or t.dtype != p.dtype):
                    raise CheckpointError(
                        f"{path}: {key}.{name} is {getattr(t, 'dtype', type(t))} "
                        f"{tuple(getattr(t, 'shape', ()))}, expected {p.dtype} {tuple(p.shape)}")
                with torch.no_grad():
                    p.copy_(t)
        opt = state["optimizer"]
        st = opt.get("state", {})
        groups = opt.get("param_groups", [])
        if len(groups) != 1 or len(groups[0]["params"]) != len(self.params):
            raise CheckpointError(f"{path}: optimizer state does not match the network")
        for idx, s in st.items():
            p = self.params[int(idx)]
            for k in _ADAM_MOMENTS:
                if k in s and tuple(s[k].shape) != tuple(p.shape):
                    raise CheckpointError(f"{path}: optimizer {k} of parameter {idx} has shape "
                                          f"{tuple(s[k].shape)}, expected {tuple(p.shape)}")
        # The Adam implementation is this device's choice (_make_adam), not the saving one's.
        mine = self.optimizer.param_groups[0]
        self.optimizer.load_state_dict(dict(opt, param_groups=[
            dict(groups[0], fused=mine["fused"], foreach=mine["foreach"])]))


def _select_rows(state: dict[str, Any], rows: Sequence[int], path: str) -> dict[str, Any]:
    """The checkpoint state of rows `rows` of a checkpoint's learners only (BatchedC51.load)."""
    n = int(state["n_agents"])
    rows = [int(r) for r in rows]
    if not rows or len(set(rows)) != len(rows) or not all(0 <= r < n for r in rows):
        raise CheckpointError(f"{path}: cannot select rows {rows} of a checkpoint of {n} "
                              f"agents (need distinct rows in [0, {n}))")
    idx = torch.tensor(rows)
    opt = state["optimizer"]
    return dict(
        state, n_agents=len(rows), agents=[int(state["agents"][r]) for r in rows],
        params={k: t[idx] for k, t in state["params"].items()},
        target_params={k: t[idx] for k, t in state["target_params"].items()},
        optimizer=dict(opt, state={i: {k: v[idx] if k in _ADAM_MOMENTS else v
                                       for k, v in s.items()}
                                   for i, s in opt.get("state", {}).items()}))


def _make_adam(params, cfg: C51Config, device: torch.device) -> torch.optim.Adam:
    """Adam over the stacked parameters: fused on CUDA (one pass over memory instead of
    ~10), foreach on CPU, where the fused kernel's rounding depends on an element's position
    (module doc, "Speed")."""
    kw = dict(lr=cfg.lr, betas=cfg.adam_betas, eps=cfg.adam_eps)
    if device.type == "cuda":
        return torch.optim.Adam(params, fused=True, **kw)
    return torch.optim.Adam(params, foreach=True, **kw)


def _read_checkpoint(path: str) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such file") from None
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read ({e})") from e
    if len(data) < _HEADER.size:
        raise CheckpointError(f"{path}: truncated ({len(data)} bytes, shorter than the header)")
    magic, length, digest = _HEADER.unpack_from(data)
    if magic != _MAGIC:
        raise CheckpointError(f"{path}: not a BatchedC51 checkpoint (bad magic bytes)")
    payload = data[_HEADER.size:]
    if len(payload) != length:
        raise CheckpointError(f"{path}: truncated or padded: payload is {len(payload)} bytes, "
                              f"header says {length}")
    if hashlib.sha256(payload).digest() != digest:
        raise CheckpointError(f"{path}: corrupt (SHA-256 of the payload does not match)")
    try:
        state = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for unreadable payloads
        raise CheckpointError(f"{path}: payload cannot be loaded ({type(e).__name__}: {e})") from e
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: payload is not a dict")
    return state
