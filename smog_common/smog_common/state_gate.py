"""The one judge of global states (and of the background map), without ROS, for every node that
takes them (the policy, the simulated drone before it takes up the assimilator's record):
everything a state carries is checked before it changes anything, so a forged, stale or
malformed state leaves the node as it was and the genuine state that follows is still taken.

A state is refused when
- it is malformed ('invalid'): its shape or values, as state_form.state_problem judges them
  on the known grid (the background's or the first accepted state's), or this drone is not
  among its drones;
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

import numpy as np

from .convert import max_message_bytes
from .diagnostics import Verdict
from .grid import Grid
from .state_form import StateIn, grid_text, state_problem

_OK = Verdict('accepted')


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
        return self._verdict(s, self._form(s) or self._order(s) or self._plausible(s))

    def judge_form(self, s: StateIn) -> Verdict:
        """Whether s is well formed (its shape and values), whatever states came before it:
        for a node that takes only some states (the drone, those ahead of it)."""
        return self._verdict(s, self._form(s))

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

    def _form(self, s: StateIn) -> Verdict | None:
        """state_form's check on the known grid, then whether s is this drone's."""
        why = state_problem(s, self.grid)
        if why is None and self.drone_id not in s.drone_ids:
            why = f'{self.drone_id} is not among {list(s.drone_ids)}'
        return None if why is None else Verdict('invalid', why)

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
            return Verdict('invalid', f'a {grid_text(grid)}, not the {grid_text(self.grid)} '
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
