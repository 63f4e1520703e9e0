"""Navigation policies: the baselines a user would pick instead of the MARL, and the learned one.

One policy serves the whole team: `joint_actions(view) -> (N,) int` in the env's action
encoding (0..n-1 fly to that cell, n = land). The in-process env calls it once per slot; each
per-drone ROS policy node builds the same `TeamView` from the global state it receives, calls
the same policy and keeps its own entry. That only works if a policy is a pure function of
(view, constructor arguments): randomness comes from
`np.random.default_rng([seed, view.episode, view.step])`, never from state kept between
calls, so N nodes agree on the joint action (e.g. "no two drones pick the same cell") without
talking to each other.

Policies (the baselines a user would pick instead of the learned one):
- RandomNavigation: the paper's baseline (V.A): uniform over legal moves, distinct targets.
- Lawnmower: the boustrophedon survey practitioners fly, one row strip per drone.
- GreedyVariance: classical sensor placement, sequential greedy on the BLUE posterior variance
  (greedy.py; rollout.py looks ahead with its per-metre variant).
- LearnedPolicy: the trained independent C51 learners, greedy (or epsilon-greedy).

`make_policy` picks any of them by name, so this module sits above the planners (greedy.py,
rollout.py) and the learned policy's features (features.py), which build on team_view.py.
The TeamView and greedy names in `__all__` stay importable from here, the public API; they
live in team_view.py and greedy.py.
"""
from __future__ import annotations

import os
import time

import numpy as np

from smog_common.grid import Grid

from ..params import MODE_PARAMS
from .features import act_in_turn, features_for
from .greedy import GreedyVariance, GreedyVariancePerMetre
from .rollout import RolloutVariance
from .team_view import Policy, TeamView, view_from_env, view_from_state, view_observations

__all__ = [
    'TeamView', 'view_from_state', 'view_from_env', 'Policy', 'RandomNavigation', 'Lawnmower',
    'GreedyVariance', 'GreedyVariancePerMetre', 'LearnedPolicy', 'POLICY_NAMES', 'make_policy',
    'run_episode',
]

POLICY_NAMES = tuple(MODE_PARAMS)   # the modes of the policy node that are policies here


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f'seed must be an integer >= 0, got {seed!r}')
    return int(seed)


# --------------------------------------------------------------------------------- random
class RandomNavigation(Policy):
    """Paper V.A: each drone picks uniformly among its legal moves, no two on the same cell.

    Drones choose in drone order. Drone i draws from its legal moves minus the cells picked by
    drones 0..i-1 this slot and minus its teammates' current cells; if that leaves nothing it
    drops the current-cell exclusion (those drones are leaving, or landed where they are).
    Only if every legal move is already a teammate's pick does it share one: landing is not a
    legal action while a move is (the env would count it as illegal), and in practice this
    needs an almost spent budget in a corner. A drone lands when only land is legal.
    """

    name = 'random'

    def __init__(self, seed: int = 0):
        self.seed = _check_seed(seed)

    def joint_actions(self, view: TeamView) -> np.ndarray:
        n, N = view.grid.n, view.n_drones
        rng = self._rng(view)
        out = np.full(N, n, dtype=np.int64)
        picked = np.zeros(n, dtype=bool)
        for i in range(N):
            moves = view.action_mask[i, :n].copy()
            if not moves.any():
                continue
            if (moves & ~picked).any():
                moves &= ~picked
            others = np.zeros(n, dtype=bool)
            others[np.delete(view.cells, i)] = True
            if (moves & ~others).any():
                moves &= ~others
            legal = np.flatnonzero(moves)
            out[i] = legal[rng.integers(legal.size)]
            picked[out[i]] = True
        return out


# ------------------------------------------------------------------------------ lawnmower
class Lawnmower(Policy):
    """Boustrophedon sweep, one contiguous strip of rows per drone (what practitioners fly).

    The team's sweep is the grid's serpentine: row 0 west to east, row 1 east to west, ...
    Its rows are split into N contiguous strips (numpy.array_split: the first strips get the
    extra row); with more drones than rows the serpentine itself is cut into N runs. Drone i
    sweeps strip i. The policy is stateless; from the drone's current cell:

    - in its strip at sweep position p: the next cell of the strip's order, taken as a cycle
      (after the last cell comes the first). The cycle means a drone that starts mid-strip
      still covers the whole strip in one lap, and the sweep never runs out of moves; a drone
      with budget left after a full lap repeats it (a simple baseline, not a clever one).
      If that cell is unaffordable it skips ahead to the first affordable cell of the cycle
      not yet passed in this lap;
    - outside its strip (random start cells): the nearest cell of its strip (ties: earliest in
      the sweep), which wastes the least budget on the transit, then the cycle from there;
    - when no strip cell is affordable but a move is: the legal cell closest to the strip
      (then cheapest, then lowest index), so the drone never lands while a move is legal
      (landing then is not a legal action in the env's encoding);
    - land when only land is legal.
    Teammates are not consulted: strips are disjoint, so in-strip targets never collide.
    `seed` is accepted for a uniform interface; the sweep uses no randomness.
    """

    name = 'lawnmower'

    def __init__(self, seed: int = 0):
        self.seed = _check_seed(seed)
        self._cache: dict = {}

    @staticmethod
    def serpentine(grid: Grid) -> np.ndarray:
        """(n,) cells of the grid in boustrophedon order, starting at the south-west cell."""
        order = np.arange(grid.n).reshape(grid.shape).copy()
        order[1::2] = order[1::2, ::-1]
        return order.reshape(-1)

    @classmethod
    def strips(cls, grid: Grid, n_drones: int) -> list[np.ndarray]:
        """The N strips, each (L_i,) cells in its sweep order; disjoint, together the grid."""
        if n_drones > grid.n:
            raise ValueError(f'{n_drones} drones cannot each get a strip of a {grid.n}-cell grid')
        order = cls.serpentine(grid)
        if n_drones <= grid.height:
            rows = np.array_split(np.arange(grid.height), n_drones)
            return [order[r[0] * grid.width:(r[-1] + 1) * grid.width] for r in rows]
        return np.array_split(order, n_drones)

    def _plan(self, grid, N):
        key = (grid, N)
        if key not in self._cache:
            strips = self.strips(grid, N)
            pos = []
            for s in strips:
                p = np.full(grid.n, -1, dtype=np.int64)
                p[s] = np.arange(s.size)
                pos.append(p)
            self._cache[key] = (strips, pos)
        return self._cache[key]

    def joint_actions(self, view: TeamView) -> np.ndarray:
        grid, n, N = view.grid, view.grid.n, view.n_drones
        strips, pos = self._plan(grid, N)
        out = np.full(N, n, dtype=np.int64)
        for i in range(N):
            legal = view.action_mask[i, :n]
            if not legal.any():
                continue
            strip, here = strips[i], int(view.cells[i])
            p = pos[i][here]
            if p >= 0:
                # The rest of this lap: p+1, ..., L-1, 0, ..., p-1.
                ahead = strip[(p + 1 + np.arange(strip.size - 1)) % strip.size]
            else:
                d = grid.distances_from(here)[strip]
                ahead = strip[np.argsort(d, kind='stable')]
            ok = ahead[legal[ahead]]
            if ok.size:
                out[i] = ok[0]
                continue
            cand = np.flatnonzero(legal)
            to_strip = grid.distances_from(strip).reshape(strip.size, n).min(axis=0)[cand]
            cost = grid.distances_from(here)[cand]
            out[i] = cand[np.lexsort((cand, cost, to_strip))[0]]
        return out


# -------------------------------------------------------------------------------- learned
class LearnedPolicy(Policy):
    """The trained independent C51 learners (smog_planner.learning.c51.BatchedC51), one per drone.

    Observations are encoded exactly as the env encodes them (observation.encode_state with
    positions = cell centres), or, for learners with cell features (C51Config.cell_features),
    as features.CellFeatures computes them, the drones choosing in turn (those plan with
    x_b); epsilon = 0 is the greedy evaluation policy.  Each drone explores from its own
    Generator, default_rng([seed, episode, step, agent index]); inactive drones land.
    """

    name = 'greedy'

    def __init__(self, learner, epsilon: float = 0.0, seed: int = 0):
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f'epsilon must be in [0, 1], got {epsilon!r}')
        self.learner = learner
        self.epsilon = float(epsilon)
        self.seed = _check_seed(seed)
        self.features = None
        if learner.config.cell_features:
            self.features = features_for(learner)
            self.needs_background = True

    def observations(self, view: TeamView) -> np.ndarray:
        return view_observations(view) if self.features is None else self.features(view)

    def joint_actions(self, view: TeamView) -> np.ndarray:
        lr = self.learner
        if lr.n_agents != view.n_drones or lr.n_actions != view.grid.n + 1:
            raise ValueError(f'learner is for {lr.n_agents} drones and {lr.n_actions} actions; '
                             f'the view has {view.n_drones} drones and {view.grid.n + 1} actions')
        rngs = [np.random.default_rng([self.seed, view.episode, view.step, a])
                for a in lr.agents]
        if self.features is not None:  # drones choose in turn (features.act_in_turn)
            return act_in_turn(lr, lambda picks: self.features(view, picks, (len(picks),)),
                               view.action_mask, self.epsilon, rngs, view.active)[0]
        return np.asarray(lr.act(self.observations(view), view.action_mask, self.epsilon, rngs,
                                 view.active), dtype=np.int64)


# ------------------------------------------------------------------------------- factory
def make_policy(name: str, **kwargs) -> Policy:
    """A policy by the name the ROS policy node's `mode` parameter uses.

    'random' (seed), 'lawnmower' (seed), 'greedy_variance' and 'greedy_variance_per_m' (alpha,
    delta, v0, sigma_floor),
    'greedy' (checkpoint: path of a BatchedC51 checkpoint, or of an online training run;
    device='cpu', epsilon, seed; n_drones: the mission's fleet, which the checkpoint must fit,
    0 = not checked).
    """
    if name == 'random':
        return RandomNavigation(**kwargs)
    if name == 'lawnmower':
        return Lawnmower(**kwargs)
    if name == 'greedy_variance':
        return GreedyVariance(**kwargs)
    if name == 'greedy_variance_per_m':
        return GreedyVariancePerMetre(**kwargs)
    if name == 'rollout_variance':
        return RolloutVariance(**kwargs)
    if name == 'greedy':
        kw = dict(kwargs)
        path = kw.pop('checkpoint', None)
        if not path:
            raise ValueError("policy 'greedy' (learned C51) needs checkpoint=<path>")
        device, n_drones = kw.pop('device', 'cpu'), kw.pop('n_drones', 0)
        if os.path.isdir(path):  # an online training run: its drones' newest checkpoints
            from ..learning.online import team_net
            learner = team_net(path)
        else:
            from ..learning.c51 import BatchedC51  # torch only when a learned policy is asked for
            learner = BatchedC51.load(path, device)
        if n_drones and learner.n_agents != n_drones:
            raise ValueError(f'checkpoint {path} holds a team of {learner.n_agents} drone(s) '
                             f'({learner.n_actions - 1} cells); this mission flies {n_drones}')
        return LearnedPolicy(learner, **kw)
    raise ValueError(f'unknown policy {name!r}; choose one of {POLICY_NAMES}')


def run_episode(env, policy: Policy, seed: int, episode: int | None = None,
                options: dict | None = None) -> dict:
    """Play one SmogParallelEnv episode with the policy's joint actions.

    seed: env.reset seed (start cells). episode: the view's episode number (what keys the
    policy's randomness; default: seed). Returns the episode's metrics: final MAE of x_a and
    of x_b (ppm), distance flown (m, team total and per drone), steps (slots after step 0),
    team_return (sum of the team rewards R_t, t >= 1), illegal_actions (should be 0) and
    decide_ms (mean wall-clock ms of a slot's joint_actions).
    """
    env.reset(seed=seed, options=options)
    episode = seed if episode is None else episode
    team_return, decide = 0.0, []
    infos = None
    while env.agents:
        view = view_from_env(env, episode)
        started = time.perf_counter()
        acts = policy.joint_actions(view)
        decide.append(time.perf_counter() - started)
        _, _, _, _, infos = env.step({a: int(acts[i]) for i, a in enumerate(env.possible_agents)
                                      if a in env.agents})
        team_return += next(iter(infos.values()))['team_reward']
    res = env.assimilation.result
    return {'mae_analysis': res.mae_analysis,
            'mae_background': env.assimilation.mae_background,
            'distance_flown': float(env.distance.sum()),
            'distance_per_drone': env.distance.tolist(),
            'steps': int(env.step_count),
            'team_return': float(team_return),
            'illegal_actions': int(env.illegal.sum()),
            'decide_ms': 1e3 * float(np.mean(decide))}
