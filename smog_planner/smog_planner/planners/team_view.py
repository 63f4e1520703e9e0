"""What a policy sees and what it answers: the TeamView of one slot and the Policy interface.

The in-process env and every per-drone ROS policy node build the same TeamView (from the env,
or from the global state a node receives), so one policy, a pure function of (view,
constructor arguments), gives every one of them the same joint action (policies.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smog_common.grid import Grid
from smog_drone_sim.kinematics import Fleet

from ..observation import encode_observations, encode_state

__all__ = ['TeamView', 'view_from_state', 'view_observations', 'view_from_env', 'Policy']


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
    """Maps a TeamView to the team's joint action (N,) int64; see policies.py's module doc."""

    name = 'policy'
    needs_background = False  # plans with x_b (the policy node waits for /smog/background)

    def joint_actions(self, view: TeamView) -> np.ndarray:
        raise NotImplementedError

    def action(self, view: TeamView, drone: int) -> int:
        """One drone's entry of the joint action (what a per-drone node publishes)."""
        return int(self.joint_actions(view)[drone])

    def _rng(self, view: TeamView) -> np.random.Generator:
        return np.random.default_rng([self.seed, view.episode, view.step])
