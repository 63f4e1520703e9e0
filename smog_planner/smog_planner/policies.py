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
- GreedyVariance: classical sensor placement, sequential greedy on the BLUE posterior variance.
- LearnedPolicy: the trained independent C51 learners, greedy (or epsilon-greedy).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from smog_assimilator.blue import BlueParams
from smog_common.grid import Grid
from smog_drone_sim.kinematics import Fleet

from .observation import encode_observations, encode_state
from .params import MODE_PARAMS
from .posterior import GridPosterior

__all__ = [
    'TeamView', 'view_from_state', 'view_from_env', 'Policy', 'RandomNavigation', 'Lawnmower',
    'GreedyVariance', 'GreedyVariancePerMetre', 'LearnedPolicy', 'POLICY_NAMES', 'make_policy',
    'run_episode',
]

POLICY_NAMES = tuple(MODE_PARAMS)   # the modes of the policy node that are policies here

# The most cells a greedy drone re-scores exactly when rounding leaves them close to its
# best (one pass over the posterior's factor each); 2 on average on the default grid.
GREEDY_EXACT_MAX = 64


def _frozen(a, dtype, name, shape=None):
    arr = np.array(a, dtype=dtype)
    if shape is not None and arr.shape != shape:
        raise ValueError(f'TeamView.{name} must have shape {shape}, got {arr.shape}')
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class TeamView:
    """Everything a policy may look at in one slot (the same in the env and in every node).

    cells, budgets (m), active: (N,) per drone. action_mask: (N, n + 1) bool, the env's
    legal actions (build it with `view_from_state`, which applies the Fleet's budget rule).
    x_a, variance: (n,) current analysis and its posterior variance; x_b: (n,) background,
    or None when the caller has none (GreedyVariance needs it). observed_cells: every cell
    sensed so far this episode, repeats included, in order. Arrays are read-only copies.
    """

    grid: Grid
    episode: int
    step: int
    cells: np.ndarray
    budgets: np.ndarray
    active: np.ndarray
    action_mask: np.ndarray
    x_a: np.ndarray
    variance: np.ndarray
    x_b: np.ndarray | None = None
    observed_cells: np.ndarray = ()

    def __post_init__(self):
        if not isinstance(self.grid, Grid):
            raise TypeError(f'grid must be a Grid, got {type(self.grid).__name__}')
        for name in ('episode', 'step'):
            v = getattr(self, name)
            # They seed the policies' rng (SeedSequence entropy): non-negative integers only.
            if isinstance(v, bool) or int(v) != v or v < 0:
                raise ValueError(f'TeamView.{name} must be an integer >= 0, got {v!r}')
            object.__setattr__(self, name, int(v))
        cells = np.asarray(self.cells).reshape(-1)
        N, n = cells.size, self.grid.n
        if N == 0:
            raise ValueError('TeamView needs at least one drone')
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_('cells', _frozen(self.grid._check_cells(cells), np.int64, 'cells'))
        set_('budgets', _frozen(self.budgets, np.float64, 'budgets', (N,)))
        set_('active', _frozen(self.active, bool, 'active', (N,)))
        set_('action_mask', _frozen(self.action_mask, bool, 'action_mask', (N, n + 1)))
        if not self.action_mask.any(axis=1).all():
            raise ValueError('every row of action_mask needs a legal action')
        set_('x_a', _frozen(self.x_a, np.float64, 'x_a', (n,)))
        set_('variance', _frozen(self.variance, np.float64, 'variance', (n,)))
        if self.x_b is not None:
            set_('x_b', _frozen(self.x_b, np.float64, 'x_b', (n,)))
        obs = np.asarray(self.observed_cells).reshape(-1)
        set_('observed_cells', _frozen(self.grid._check_cells(obs) if obs.size
                                       else np.zeros(0, np.int64), np.int64, 'observed_cells'))

    @property
    def n_drones(self) -> int:
        return self.cells.size

    @property
    def land(self) -> int:
        """The land action's index (n)."""
        return self.grid.n


def view_from_state(grid: Grid, episode: int, step: int, cells, budgets, active, x_a, variance,
                    x_b=None, observed_cells=(), speed: float = 5.0,
                    hover: float = 5.0) -> TeamView:
    """A TeamView from what a global-state message carries; the mask comes from the Fleet.

    The legal-action mask is computed by smog_drone_sim.kinematics.Fleet itself (reset to the
    given cells and budgets, inactive drones marked landed), so a node and the env can never
    disagree on the budget rule. speed/hover do not change the mask today; they are passed
    so that a rule that comes to depend on them is applied with the mission's values.
    """
    cells = np.asarray(cells).reshape(-1)
    budgets = np.asarray(budgets, dtype=np.float64).reshape(-1)
    active = np.asarray(active, dtype=bool).reshape(-1)
    if not (cells.size == budgets.size == active.size):
        raise ValueError(f'cells, budgets and active must have one entry per drone, got '
                         f'{cells.size}, {budgets.size}, {active.size}')
    fleet = Fleet(grid, budgets, speed=speed, hover=hover)
    fleet.reset(cells, budgets)
    fleet.landed = ~active
    return TeamView(grid=grid, episode=episode, step=step, cells=cells, budgets=budgets,
                    active=active, action_mask=fleet.action_mask(), x_a=x_a,
                    variance=variance, x_b=x_b, observed_cells=observed_cells)


def view_observations(view: TeamView) -> np.ndarray:
    """(N, obs_dim) float32, the same vectors the env hands its agents (observation.py, with
    positions = cell centres): what the learners see, in every mode that uses them."""
    state = encode_state(view.grid, view.x_a, view.grid.centre(view.cells), view.budgets)
    return encode_observations(state, view.n_drones)


def view_from_env(env, episode: int = 0) -> TeamView:
    """The TeamView of a SmogParallelEnv's current slot. `episode` keys the policy's
    randomness; env.episode (resets since the last seeded one) is not used, so that an
    evaluation episode played alone draws what it draws in a sequence (run_episode passes
    the reset seed)."""
    asm = env.assimilation
    if asm.result is None:
        raise RuntimeError('view_from_env before env.reset()')
    fleet = env.fleet
    return view_from_state(env.grid, episode, env.step_count, fleet.cells, fleet.budgets,
                           fleet.active, asm.x_a, asm.result.variance, x_b=env.x_b,
                           observed_cells=asm.observed_cells, speed=fleet.speed, hover=fleet.hover)


class Policy:
    """Maps a TeamView to the team's joint action (N,) int64; see the module docstring."""

    name = 'policy'
    needs_background = False  # plans with x_b (the policy node waits for /smog/background)

    def joint_actions(self, view: TeamView) -> np.ndarray:
        raise NotImplementedError

    def action(self, view: TeamView, drone: int) -> int:
        """One drone's entry of the joint action (what a per-drone node publishes)."""
        return int(self.joint_actions(view)[drone])

    def _rng(self, view: TeamView) -> np.random.Generator:
        return np.random.default_rng([self.seed, view.episode, view.step])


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


# ------------------------------------------------------------------------ greedy variance
class GreedyVariance(Policy):
    """Sequential greedy sensor placement on the BLUE posterior variance.

    Each slot, drones in drone order pick the legal cell c that most reduces the total
    posterior variance sum_i P_ii of the BLUE analysis, given every observation so far and
    the picks of the drones before them this slot. For a Gaussian posterior P, a reading at c
    with noise v0 removes sum_i P_ic^2 / (P_cc + v0). After each pick P gets the matching
    rank-1 update, so the next drone sees it. The posterior does not depend on the readings,
    only on where they were taken: the policy needs x_b (for sigma), not x_a.

    Same model as smog_assimilator.blue: B = S C S with S = diag(BlueParams.sigma(x_b)),
    C = exp(-delta d), observations of one cell merged (noise v0 / count, floored at the
    jitter, which is raised where blue.factor would raise it), so a v0 = 0 reading is scored
    exactly as blue_analysis would assimilate it.
    Distances flown do not enter the score (classical greedy); budgets only act through the
    legal-action mask. Ties go to the lowest cell index.

    Cost (posterior.GridPosterior, on the grid's structure): the posterior is C - U^T U
    with one row per reading, kept between the slots of an episode, so a reading costs two
    passes over U and one FFT convolution, O(m n + n log n) for m readings so far, and a
    slot's picks that the next slot reads are not computed again. Memory 2 m n + 2 m^2
    floats, never n^2 (over posterior.POSTERIOR_MAX_BYTES a mission is refused). The
    scores are running sums, good to ~1e-6 of themselves late in an episode where sigma
    spans orders of magnitude; the cells their rounding bound leaves close to a drone's
    best (up to GREEDY_EXACT_MAX) are re-scored as sums of squares, as exact as the dense
    posterior was. The picks are the dense greedy's, except where its own rounding decided
    (between cells already read when v0 = 0, whose gains it had to ~1e-3 only).
    """

    name = 'greedy_variance'
    needs_background = True

    def __init__(self, alpha: float, delta: float, v0: float = 0.0,
                 sigma_floor: float = BlueParams.sigma_floor):
        self.params = BlueParams(alpha=alpha, delta=delta, v0=v0, sigma_floor=sigma_floor)
        self._post: GridPosterior | None = None

    def _sigma(self, view: TeamView) -> np.ndarray:
        if view.x_b is None:
            raise ValueError('GreedyVariance needs the background x_b in the TeamView')
        # x_b as a policy node receives it (float32), so both paths score the same numbers.
        return self.params.sigma(np.asarray(view.x_b, dtype=np.float32).astype(np.float64))

    def _observed(self, view: TeamView, extra_cells=()) -> GridPosterior:
        """The posterior after view.observed_cells then extra_cells, all merged."""
        sigma = self._sigma(view)
        post = self._post
        # One posterior per background (an episode's x_b), its rows reused across slots.
        if post is None or post.grid != view.grid or not np.array_equal(post.sigma, sigma):
            post = self._post = GridPosterior(view.grid, self.params, sigma)
        cells = np.concatenate([view.observed_cells, np.asarray(extra_cells, np.int64)])
        post.observe(cells, view.observed_cells.size)
        return post

    def variance_reductions(self, view: TeamView, extra_cells=()) -> np.ndarray:
        """(n,) drop of the total posterior variance (units of x_b squared) from one more
        reading at each cell, given view.observed_cells plus extra_cells (the fast scores:
        to ~1e-13 of the episode's largest, the class doc says where that is coarse)."""
        return self._observed(view, extra_cells).gains()

    def joint_actions(self, view: TeamView) -> np.ndarray:
        n, N = view.grid.n, view.n_drones
        out = np.full(N, n, dtype=np.int64)
        movers = [i for i in range(N) if view.action_mask[i, :n].any()]
        if not movers:
            return out
        post = self._observed(view)
        for i in movers:
            legal, per = view.action_mask[i, :n], self._per(view, i)
            score = np.where(legal, post.gains() / per, -np.inf)
            c = int(np.argmax(score))
            # The cells that may beat c within the scores' rounding: decided exactly.
            slack = post.gain_errors() / per
            close = np.flatnonzero(legal & (score + slack >= score[c] - slack[c]))
            if close.size > GREEDY_EXACT_MAX:
                close = np.sort(close[np.argsort(-score[close], kind='stable')]
                                [:GREEDY_EXACT_MAX])
            if close.size > 1:
                exact = post.exact_gains(close) / (per if np.isscalar(per) else per[close])
                c = int(close[np.argmax(exact)])
            out[i] = c
            post.pick(c)
        return out

    def _per(self, view: TeamView, drone: int):
        """What a drone's gains are divided by to score its moves (1: the gain itself)."""
        return 1.0

    def _score(self, view: TeamView, drone: int, gain: np.ndarray) -> np.ndarray:
        return gain / self._per(view, drone)


class GreedyVariancePerMetre(GreedyVariance):
    """Cost-aware greedy sensor placement: as GreedyVariance, but each drone picks the cell
    with the largest variance reduction per metre of the flight there, gain / max(d, res),
    where d is the distance from its cell and res the grid step (one move's least cost).

    The budget is metres of flight (paper eq. 3), so information per metre is what a budget
    buys; the classical greedy spends it on long hops. Same model, posterior updates and ties
    as GreedyVariance.
    """

    name = 'greedy_variance_per_m'

    def _per(self, view: TeamView, drone: int) -> np.ndarray:
        d = view.grid.distances_from(int(view.cells[drone]))
        return np.maximum(d, view.grid.resolution)


# -------------------------------------------------------------------------------- learned
class LearnedPolicy(Policy):
    """The trained independent C51 learners (smog_planner.c51.BatchedC51), one per drone.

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
            from .features import features_for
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
            from .features import act_in_turn
            return act_in_turn(lr, lambda picks: self.features(view, picks), view.action_mask,
                               self.epsilon, rngs, view.active)[0]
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
        from .rollout import RolloutVariance
        return RolloutVariance(**kwargs)
    if name == 'greedy':
        kw = dict(kwargs)
        path = kw.pop('checkpoint', None)
        if not path:
            raise ValueError("policy 'greedy' (learned C51) needs checkpoint=<path>")
        device, n_drones = kw.pop('device', 'cpu'), kw.pop('n_drones', 0)
        if os.path.isdir(path):  # an online training run: its drones' newest checkpoints
            from .online import team_net
            learner = team_net(path)
        else:
            from .c51 import BatchedC51  # torch only when a learned policy is asked for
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
