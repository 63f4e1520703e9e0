"""The N agents' categorical Q-networks of c51.BatchedC51, online and target, stored
*stacked* (torch, no rclpy): their layouts, initialisation, forward passes, the target
refresh and the export of one agent's network as an nn.Sequential.

Hidden layer l: weight (N, in, out), bias (N, 1, out), run with `torch.baddbmm`.  The online
output layer is stored action-major, (N, A, H, K) and (N, A, K), so that the logits of the
taken actions only are a cheap index_select; the target's is one (N, H+1, A*K) tensor with
the bias as last row, so that its full forward is a single bmm (c51.py's "Speed").  Agent
i's slice of every product only touches agent i's weights and input.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Optional

import torch
import torch.nn as nn

from .c51_config import C51Config, agent_init_seed

__all__ = ["StackedQNetworks"]


class StackedQNetworks:
    """The online and target networks of N agents, one row each (arguments: BatchedC51's;
    `config` is needed here).

    Attributes: `agents`, `config`, `n_agents`, `obs_dim`, `n_actions`, `device`, `dtype`,
    `seed`, `cells` (per-action networks: config.cell_features > 0), `layer_sizes`,
    `params` (online, trained) and `target_params`, in the order of `param_names`.
    """

    #: evaluate the online last layer only for the taken actions (same maths, much cheaper).
    chosen_logits_only: bool = True

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int, config: C51Config,
                 device="cpu", seed: int = 0, dtype: torch.dtype = torch.float32,
                 agents: Optional[Sequence[int]] = None):
        self.agents = _checked_agents(n_agents, obs_dim, n_actions, dtype, agents)
        self.config = config
        self.n_agents, self.obs_dim, self.n_actions = int(n_agents), int(obs_dim), int(n_actions)
        self.device = torch.device(device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise RuntimeError("device='cuda' requested but torch.cuda.is_available() is False")
        self.dtype = dtype
        self.seed = int(seed)
        cfg = self.config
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
        self.layer_sizes = (in_dim, *cfg.hidden, self.out_actions * cfg.n_atoms)
        self.params = [nn.Parameter(p.to(device=self.device, dtype=dtype))
                       for p in self._initial_params()]
        self._init_targets()

    def _initial_params(self) -> list[torch.Tensor]:
        """The initial weights and biases (c51_config.py, "init"), float64 on CPU with one
        private generator per row: the same weights on every device, and for an agent
        whatever the other rows are.

        Hidden layer l: weight (N, in, out), bias (N, 1, out) for baddbmm.  Output layer,
        stored action-major: weight (N, A, H, K), bias (N, A, K), so that the (H, K) block of
        one action is contiguous (cheap index_select of the taken actions)."""
        n, k, sizes = self.n_agents, self.config.n_atoms, self.layer_sizes[:-1]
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
        return params + [w_out, torch.full((n, self.out_actions, k), -0.2, dtype=torch.float64)]

    def _init_targets(self) -> None:
        """Target networks, copies of the online ones: the same tensors except the output
        layer, kept in the plain (N, H, A*K) / (N, 1, A*K) layout, both views of ONE tensor
        (N, H+1, A*K) whose last row is the bias, so that the full target forward is a single
        bmm with a ones column appended to the input (no separate bias pass over the N*B*A*K
        logits)."""
        hdim = self.layer_sizes[-2]
        self._target_out = torch.empty(self.n_agents, hdim + 1, self.layer_sizes[-1],
                                       device=self.device, dtype=self.dtype)
        self.target_params = [p.detach().clone() for p in self.params[:-2]] + [
            self._target_out[:, :hdim], self._target_out[:, hdim:]]
        self.update_target(tau=1.0)

    # ---------------------------------------------------------------- forward
    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(f"{kind}{i}" for i in range(len(self.layer_sizes) - 1) for kind in ("w", "b"))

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

    # ---------------------------------------------------------------- target, export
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


def _checked_agents(n_agents: int, obs_dim: int, n_actions: int, dtype: torch.dtype,
                    agents: Optional[Sequence[int]]) -> tuple[int, ...]:
    """The rows' agent indices (default 0..N-1), once BatchedC51's arguments are checked."""
    for name, v in (("n_agents", n_agents), ("obs_dim", obs_dim), ("n_actions", n_actions)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    agents = tuple(range(int(n_agents))) if agents is None else tuple(agents)
    if len(agents) != n_agents or any(isinstance(x, bool) or int(x) != x or x < 0
                                      for x in agents):
        raise ValueError(f"agents must be {n_agents} integers >= 0, got {agents!r}")
    return tuple(int(x) for x in agents)
