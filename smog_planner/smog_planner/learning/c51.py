"""Independent C51 learners for N drones, trained as one batched computation (torch, no rclpy).

Paper: "Navigating the smog", section III.C and Table I.  Every drone i has its own
categorical DQN (C51, Bellemare et al. 2017): obs -> 128 -> 64 -> A*51 logits (ReLU), its
own target network, its own Adam moments and is trained only on its own reward column.
The N networks are stored *stacked* (c51_network.py; the output layer's layouts: "Speed"
below) and run with batched matrix products (`torch.baddbmm` / `bmm`), so one update of all
N agents is a handful of batched kernels rather than a Python loop over agents.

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

Where each hyper-parameter's default and each choice the paper leaves open (loss, target
action, initialisation, ...) come from: c51_config.py, which holds C51Config.

Checkpoints: `save(path)` / `BatchedC51.load(path, device)`; `load(..., agents=[i])` keeps
row i only (a drone's own learner from the team's checkpoint).  The file's bytes and their
checks: c51_checkpoint.py.

`learner.Learner` is the per-step schedule around the networks and a replay buffer (warm-up
exploration, storing transitions, an update every `train_every` steps): the offline trainer
drives it from its env loop, and anything that builds transitions itself can drive it alike.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any, Optional

import numpy as np
import torch
import torch.nn.functional as F

from .c51_checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    check_tensors,
    inconsistent_is_error,
    read_checkpoint,
    write_checkpoint,
)
from .c51_config import C51Config
from .c51_network import StackedQNetworks
from .checkpoint import CheckpointError
from .replay_buffer import as_bool_mask

__all__ = ["BatchedC51", "CheckpointError", "categorical_projection"]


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
class BatchedC51(StackedQNetworks):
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
    saved with the model); the networks' (`params`, `target_params`, ...): StackedQNetworks.
    """

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int,
                 config: Optional[C51Config] = None, device="cpu", seed: int = 0,
                 dtype: torch.dtype = torch.float32, agents: Optional[Sequence[int]] = None):
        super().__init__(n_agents, obs_dim, n_actions,
                         config if config is not None else C51Config(), device, seed, dtype,
                         agents)
        cfg = self.config
        self.optimizer = _make_adam(self.params, cfg, self.device)
        self.support = torch.linspace(cfg.v_min, cfg.v_max, cfg.n_atoms, dtype=torch.float64).to(
            device=self.device, dtype=dtype)
        self._z_one = torch.stack([self.support, torch.ones_like(self.support)], dim=1)  # (K, 2)
        self._tiny = torch.finfo(dtype).tiny * 2.0 ** 24
        self.train_step = 0
        self.env_step = 0
        self.metadata: dict[str, Any] = {}

    # ---------------------------------------------------------------- helpers
    def _t(self, x, dtype=None) -> torch.Tensor:
        dtype = self.dtype if dtype is None else dtype
        if isinstance(x, torch.Tensor):
            return x.to(device=self.device, dtype=dtype)
        return torch.as_tensor(np.asarray(x), device=self.device).to(dtype)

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
    def q_values(self, obs, target: bool = False, rows=None) -> np.ndarray:
        """Expected Q (sum_k z_k p_k) of every action.

        obs: (N, obs_dim) -> (N, A), or (N, B, obs_dim) -> (N, B, A).  float32 numpy.
        rows: only these agents' (online networks; the result has len(rows) rows), each
        exactly as in the whole team's: a drone choosing in turn needs its own only.
        """
        x = self._t(obs)
        single = x.dim() == 2
        if single:
            x = x.unsqueeze(1)
        self._check_obs(x)
        params = self.target_params if target else self.params
        if rows is not None:
            if target:  # its folded output layer is one matrix for all agents
                raise ValueError("q_values: rows are for the online networks only")
            idx = torch.as_tensor(np.asarray(rows, np.int64), device=self.device)
            x, params = x[idx], [p[idx] for p in params]
        logits = self._logits(params, x)                                   # (N, B, A, K)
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
        greedy = np.flatnonzero(live & ~explore)
        if greedy.size:
            q = np.where(masks[greedy], self.q_values(
                obs, rows=greedy if greedy.size < n else None), -np.inf)
            actions[greedy] = np.argmax(q, axis=1)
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
        shapes, agent indices, format version and `metadata` (the file: c51_checkpoint.py)."""
        write_checkpoint(path, self.state_dict())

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
        state, cfg, dtype = read_checkpoint(path, n_agents=n_agents, obs_dim=obs_dim,
                                            n_actions=n_actions, config=config, agents=agents)
        with inconsistent_is_error(path):
            obj = cls(int(state["n_agents"]), int(state["obs_dim"]), int(state["n_actions"]),
                      cfg, device=device, seed=int(state["seed"]), dtype=dtype,
                      agents=state["agents"])
            obj._load_tensors(state, path)
            obj.train_step = int(state["train_step"])
            obj.env_step = int(state["env_step"])
            obj.metadata = dict(state["metadata"])
        return obj

    def _load_tensors(self, state: dict[str, Any], path: str) -> None:
        check_tensors(state, self.param_names, self.params, self.target_params, path)
        with torch.no_grad():
            for key, dst in (("params", self.params), ("target_params", self.target_params)):
                for name, p in zip(self.param_names, dst):
                    p.copy_(state[key][name])
        # The Adam implementation is this device's choice (_make_adam), not the saving one's.
        opt, mine = state["optimizer"], self.optimizer.param_groups[0]
        self.optimizer.load_state_dict(dict(opt, param_groups=[
            dict(opt["param_groups"][0], fused=mine["fused"], foreach=mine["foreach"])]))


def _make_adam(params, cfg: C51Config, device: torch.device) -> torch.optim.Adam:
    """Adam over the stacked parameters: fused on CUDA (one pass over memory instead of
    ~10), foreach on CPU, where the fused kernel's rounding depends on an element's position
    (module doc, "Speed")."""
    kw = dict(lr=cfg.lr, betas=cfg.adam_betas, eps=cfg.adam_eps)
    if device.type == "cuda":
        return torch.optim.Adam(params, fused=True, **kw)
    return torch.optim.Adam(params, foreach=True, **kw)

