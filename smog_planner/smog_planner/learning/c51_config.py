"""The hyper-parameters of the C51 learners (c51.py), `C51Config`, and the small rules
they use: the exploration schedule, the atoms' support for a reward range, each agent's
initial-weight seed (numpy only, no torch, no rclpy).

Choices the paper leaves open, the defaults here and the algorithm's alike (paper:
TF-Agents C51 with Table I values; where the paper is silent, TF-Agents' C51 defaults):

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
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

__all__ = ["C51Config", "support_bounds", "linear_epsilon", "agent_init_seed"]

_CLIP_MODES = ("per_variable", "per_agent_global")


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

