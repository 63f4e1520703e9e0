"""The one judge of global states (and of the background map), without ROS, for every node that
takes them (the policy, the simulated drone before it takes up the assimilator's record):
everything a state carries is checked before it changes anything, so a forged, stale or
malformed state leaves the node as it was and the genuine state that follows is still taken.

A state is refused when
- its shape is wrong ('invalid'): not one id, position, budget and active flag per drone,
  ids not distinct, this drone not among them, analysis and variance not of one grid, or not
  of the known grid (the background's or the first accepted state's), a position off it;
- its values are ('invalid'): an analysis, variance or budget not finite, a variance or
  budget below 0, `done` while a drone is active or not done while none is;
- it is out of order. The assimilator publishes every state of an episode, one step after
  the other, and starts the next episode, at step 0, only after the done state. So an older
  episode or step is 'stale'; the current key again is a 'duplicate' (a re-send: the same
  content) or a 'conflict' (other content: the first one stays); a step beyond the next, a
  new episode before the current one is done, more than one ahead or not from step 0, is
  'future' (stricter than any bound from the budgets: no budget skips a published slot);
- it is 'implausible' after the previous state of its episode: another fleet, a budget that
  grew, a stopped drone flying again, or a drone that moved farther than the budget it spent
  (plus a cell's diagonal: a vehicle's budget is what it flew between its own positions,
  not between cell centres).
The first state the node sees (it may have joined late) starts the bookkeeping where it is.

Maps are checked for size before they are converted (`max_bytes`, `max_cells_now`): the
known grid bounds them, or `max_cells` before any grid is known.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .convert import map_grid, map_values, max_message_bytes, xy
from .diagnostics import Verdict
from .grid import Grid


@dataclass(frozen=True)
class StateIn:
    """The fields of a GlobalState message the nodes use (from_msg)."""

    episode: int
    step: int
    drone_ids: tuple
    xy: np.ndarray        # (N, 2) positions, ENU m
    budgets: np.ndarray   # (N,) m
    active: np.ndarray    # (N,) bool
    grid: Grid            # the analysis map's
    variance_grid: Grid
    x_a: np.ndarray       # (n,) ppm
    variance: np.ndarray  # (n,) ppm^2
    done: bool

    @classmethod
    def from_msg(cls, m, max_cells: int) -> StateIn:
        """The fields of a smog_msgs/GlobalState; ValueError for maps it cannot convert."""
        return cls(int(m.episode), int(m.step), tuple(m.drone_ids), xy(m.positions),
                   np.asarray(m.budgets, np.float64), np.asarray(m.active, bool),
                   map_grid(m.analysis), map_grid(m.variance),
                   map_values(m.analysis, max_cells), map_values(m.variance, max_cells),
                   bool(m.done))

    @property
    def key(self) -> tuple[int, int]:
        return (self.episode, self.step)

    @cached_property
    def cells(self) -> np.ndarray:
        """(N,) the drones' cells (of a judged state: on the grid)."""
        return np.asarray(self.grid.cell_of(self.xy[:, 0], self.xy[:, 1]),
                          np.int64).reshape(-1)

    def same_as(self, other: StateIn) -> bool:
        return (self.key == other.key and self.drone_ids == other.drone_ids
                and self.done == other.done and self.grid == other.grid
                and self.variance_grid == other.variance_grid
                and all(np.array_equal(getattr(self, f), getattr(other, f))
                        for f in ('xy', 'budgets', 'active', 'x_a', 'variance')))


_OK = Verdict('accepted')


def _grid_text(g: Grid) -> str:
    return f'{g.width} x {g.height} grid of {g.resolution:g} m at {g.origin}'


class StateGate:
    """One node's judge of states (`judge`, then `admit` the accepted ones) and of the
    background map (`judge_background`, `admit_background`), and the bookkeeping they keep:
    the grid, the current episode, its latest state and the cells sensed at each step."""

    def __init__(self, drone_id: str, max_cells: int = 1_000_000, grid: Grid | None = None):
        """grid: the mission's, where the node knows it (else the first state's or map's)."""
        if isinstance(max_cells, bool) or int(max_cells) != max_cells or max_cells < 1:
            raise ValueError(f'max_cells must be an integer >= 1, got {max_cells!r}')
        self.drone_id, self.max_cells = drone_id, int(max_cells)
        self.grid: Grid | None = grid
        self.background: np.ndarray | None = None
        self.last: StateIn | None = None             # the latest accepted state
        self.observed: dict[int, np.ndarray] = {}   # step -> cells sensed then, this episode

    @property
    def key(self) -> tuple[int, int] | None:
        """(episode, step) of the latest accepted state."""
        return None if self.last is None else self.last.key

    @property
    def max_cells_now(self) -> int:
        return self.max_cells if self.grid is None else self.grid.n

    def max_bytes(self, maps: int) -> int:
        """The most bytes a serialized message of `maps` maps of the known grid can take."""
        return max_message_bytes(self.max_cells_now, maps)

    # ------------------------------------------------------------------------ states
    def judge(self, s: StateIn) -> Verdict:
        """Whether s may be answered; changes nothing."""
        return self._verdict(s, self._shape(s) or self._values(s) or self._order(s)
                             or self._plausible(s))

    def judge_form(self, s: StateIn) -> Verdict:
        """Whether s is well formed (its shape and values), whatever states came before it:
        for a node that takes only some states (the drone, those ahead of it)."""
        return self._verdict(s, self._shape(s) or self._values(s))

    @staticmethod
    def _verdict(s: StateIn, v: Verdict | None) -> Verdict:
        return _OK if v is None else Verdict(v.kind, f'episode {s.episode} step {s.step}: '
                                                     f'{v.reason}')

    def admit(self, s: StateIn) -> np.ndarray:
        """Record an accepted state (a newer key); returns every cell sensed so far this
        episode, repeats included, in order, this state's last (TeamView.observed_cells)."""
        if self.last is None or s.episode != self.last.episode:
            self.observed = {}
        # Who sensed at step t: the drones still active in state t (landing senses nothing).
        self.observed[s.step] = s.cells[s.active]
        self.last = s
        if self.grid is None:
            self.grid = s.grid
        return np.concatenate([self.observed[t] for t in sorted(self.observed)])

    def _shape(self, s: StateIn) -> Verdict | None:
        for name in ('episode', 'step'):
            v = getattr(s, name)
            if isinstance(v, bool) or int(v) != v or v < 0:
                return Verdict('invalid', f'{name} {v!r} is not an integer >= 0')
        n = len(s.drone_ids)
        lengths = (s.xy.shape, s.budgets.shape, s.active.shape)
        if n == 0 or lengths != ((n, 2), (n,), (n,)):
            return Verdict('invalid', f'{n} drone ids, {len(s.xy)} positions, '
                                      f'{s.budgets.size} budgets, {s.active.size} active flags')
        if len(set(s.drone_ids)) != n:
            return Verdict('invalid', f'drone ids not distinct: {list(s.drone_ids)}')
        if self.drone_id not in s.drone_ids:
            return Verdict('invalid', f'{self.drone_id} is not among {list(s.drone_ids)}')
        if s.variance_grid != s.grid:
            return Verdict('invalid', f'analysis on a {_grid_text(s.grid)}, variance on a '
                                      f'{_grid_text(s.variance_grid)}')
        if self.grid is not None and s.grid != self.grid:
            return Verdict('invalid', f'maps on a {_grid_text(s.grid)}, not the '
                                      f'{_grid_text(self.grid)} of this mission')
        if s.x_a.shape != (s.grid.n,) or s.variance.shape != (s.grid.n,):
            return Verdict('invalid', f'{s.x_a.size} analysis and {s.variance.size} variance '
                                      f'values for {s.grid.n} cells')
        try:
            s.grid.cell_of(s.xy[:, 0], s.xy[:, 1])
        except ValueError as e:
            return Verdict('invalid', f'a drone off the map: {e}')
        return None

    def _values(self, s: StateIn) -> Verdict | None:
        for name, v in (('analysis', s.x_a), ('variance', s.variance), ('budget', s.budgets)):
            if not np.all(np.isfinite(v)):
                return Verdict('invalid', f'{np.count_nonzero(~np.isfinite(v))} {name} values '
                                          'not finite')
            if name != 'analysis' and np.any(v < 0):
                return Verdict('invalid', f'{name} below 0: {v[v < 0][:3].tolist()}')
        if bool(s.done) == bool(s.active.any()):
            return Verdict('invalid', f'done {s.done} with {np.count_nonzero(s.active)} of '
                                      f'{s.active.size} drones active')
        return None

    def _order(self, s: StateIn) -> Verdict | None:
        last = self.last
        if last is None:
            return None
        if s.episode < last.episode or (s.episode == last.episode and s.step < last.step):
            return Verdict('stale', f'the latest is episode {last.episode} step '
                                    f'{last.step}')
        if s.key == last.key:
            return Verdict('duplicate', 'already accepted') if s.same_as(last) else \
                Verdict('conflict', 'another state of this key was accepted')
        if s.episode == last.episode:
            if s.step > last.step + 1:
                return Verdict('future', f'the next is step {last.step + 1}')
            return None
        if not last.done:
            return Verdict('future', f'episode {last.episode} is not done '
                                     f'(at step {last.step})')
        if s.episode > last.episode + 1 or s.step != 0:
            return Verdict('future', f'the next episode is {last.episode + 1}, from '
                                     'step 0')
        return None

    def _plausible(self, s: StateIn) -> Verdict | None:
        last = self.last
        if last is None or s.episode != last.episode:
            return None
        if s.drone_ids != last.drone_ids:
            return Verdict('implausible', f'drones {list(s.drone_ids)}, step '
                                          f'{last.step} had {list(last.drone_ids)}')
        if last.done:
            return Verdict('implausible', f'the episode ended at step {last.step}')
        spent = last.budgets - s.budgets
        if np.any(spent < -1e-9 * np.maximum(1.0, last.budgets)):
            i = int(np.argmin(spent))
            return Verdict('implausible', f'{s.drone_ids[i]} budget grew '
                                          f'{last.budgets[i]:g} -> {s.budgets[i]:g} m')
        if np.any(s.active & ~last.active):
            i = int(np.flatnonzero(s.active & ~last.active)[0])
            return Verdict('implausible', f'{s.drone_ids[i]} active again')
        moved = np.hypot(*(s.xy - last.xy).T)
        far = moved > spent + math.sqrt(2.0) * s.grid.resolution * (1 + 1e-9)
        if np.any(far):
            i = int(np.flatnonzero(far)[0])
            return Verdict('implausible', f'{s.drone_ids[i]} moved {moved[i]:g} m on '
                                          f'{spent[i]:g} m of budget')
        return None

    # -------------------------------------------------------------------- background
    def judge_background(self, grid: Grid, values: np.ndarray) -> Verdict:
        """Whether a background map x_b may replace the current one; changes nothing."""
        if self.grid is not None and grid != self.grid:
            return Verdict('invalid', f'a {_grid_text(grid)}, not the {_grid_text(self.grid)} '
                                      'of this mission')
        if values.shape != (grid.n,):
            return Verdict('invalid', f'{values.size} values for {grid.n} cells')
        if not np.all(np.isfinite(values)):
            return Verdict('invalid', f'{np.count_nonzero(~np.isfinite(values))} values not '
                                      'finite')
        if np.any(values < 0):
            return Verdict('invalid', f'{np.count_nonzero(values < 0)} values below 0 ppm')
        if self.background is not None and np.array_equal(values, self.background):
            return Verdict('duplicate', 'the background in use')
        return _OK

    def admit_background(self, grid: Grid, values: np.ndarray) -> None:
        """Use an accepted background (it also fixes the grid if no state has)."""
        self.background = values
        if self.grid is None:
            self.grid = grid
