"""The assimilator's side of the slot protocol (docs/architecture.md), without ROS.

Keeps the episode/step clock, takes observations keyed by (episode, step, drone) -- an exact
repeat is a duplicate, stale/future/unknown/invalid/implausible ones are refused with a reason
and counted, and a refused reading never takes the place of the genuine one --, skips a drone
that misses the slot deadline (lost after `max_missed` misses in a row), marks silent drones
lost, and closes each slot through Assimilation (BLUE, reward, split); a restarted
assimilator replays its journal (journal.py) through it. The assimilator node adds only
parameters, messages and timers.
"""
from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from smog_common.diagnostics import Verdict
from smog_common.grid import Grid
from smog_common.mission import random_start_cells

from .assimilation import Assimilation, SlotResult
from .journal import Journal, JournalError
from .params import AssimilatorParams

_P = AssimilatorParams()   # the node's parameter defaults are the coordinator's

# A reading above 100 % by volume is not a concentration (and would overflow the maps).
MAX_PPM = 1e6


@dataclass(frozen=True)
class Plausibility:
    """Limits beyond which a well-formed reading is refused as implausible (a faulty sensor or
    a forged message), not assimilated: a single 5e5 ppm reading would cost the map 5e3 ppm MAE.

    ppm_max: the sensor's range. max_ppm_per_m: the largest change between a drone's two
    consecutive readings per metre between their cells; the steepest plume of the benchmark
    family changes by 9.9 ppm/m (0 = no limit).
    """

    ppm_max: float = 1e4
    max_ppm_per_m: float = 100.0

    def __post_init__(self):
        if not 0 < self.ppm_max <= MAX_PPM:
            raise ValueError(f'ppm_max must be in (0, {MAX_PPM:g}], got {self.ppm_max!r}')
        if not (math.isfinite(self.max_ppm_per_m) and self.max_ppm_per_m >= 0):
            raise ValueError(f'max_ppm_per_m must be >= 0, got {self.max_ppm_per_m!r}')


@dataclass(frozen=True)
class ObservationIn:
    """The fields of an Observation message the coordinator uses."""

    drone_id: str
    episode: int
    step: int
    cell: int
    ppm: float
    budget_remaining: float
    landed: bool


@dataclass(frozen=True)
class EpisodePlan:
    episode: int
    drone_ids: tuple
    start_cells: np.ndarray
    budgets: np.ndarray


@dataclass(frozen=True)
class SlotOutcome:
    """A closed slot: what the global state and the reward split report."""

    episode: int
    step: int
    result: SlotResult
    cells: np.ndarray
    budgets: np.ndarray
    active: np.ndarray
    done: bool


class Coordinator:
    """One assimilation run over episodes of a fixed fleet.

    start_cells: fixed start cells for every episode, or None for random distinct cells drawn
    from `seed` (the same stream as SmogParallelEnv.reset(seed) then plain resets).
    silence_s: a drone expected in the current slot that has not been heard of (observation
    or status) for this long is marked lost; the slot then closes without it.
    slot_timeout_s: a drone alive but not reporting (heartbeats do not count) this long after
    its slot opened misses the slot: it closes without it (nothing sensed, position and budget
    unchanged); after max_missed misses in a row the drone is lost for the episode.
    """

    def __init__(self, grid: Grid, assimilation: Assimilation, drone_ids, budgets,
                 start_cells=None, seed: int = 0, silence_s: float = _P.silence_s,
                 slot_timeout_s: float = _P.slot_timeout_s, max_missed: int = _P.max_missed,
                 plausibility: Plausibility = Plausibility()):
        self.grid = grid
        self.assimilation = assimilation
        self.drone_ids = tuple(drone_ids)
        if len(set(self.drone_ids)) != len(self.drone_ids) or not self.drone_ids:
            raise ValueError(f'drone ids must be distinct and non-empty: {self.drone_ids}')
        if len(self.drone_ids) != assimilation.n_drones:
            raise ValueError(f'{len(self.drone_ids)} drone ids for an assimilation of '
                             f'{assimilation.n_drones} drones')
        N = len(self.drone_ids)
        self.b_max = np.broadcast_to(np.asarray(budgets, dtype=np.float64), (N,)).copy()
        if not np.all(np.isfinite(self.b_max)) or np.any(self.b_max < 0):
            raise ValueError(f'budgets must be finite and >= 0 m, got {budgets!r}')
        self.fixed_start = None if start_cells is None else np.asarray(start_cells, np.int64)
        if self.fixed_start is not None and (self.fixed_start.shape != (N,) or np.any(
                (self.fixed_start < 0) | (self.fixed_start >= grid.n))):
            raise ValueError(f'start_cells must be {N} cells in [0, {grid.n})')
        for name, value in (('silence_s', silence_s), ('slot_timeout_s', slot_timeout_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be > 0, got {value!r}')
        if max_missed < 1:
            raise ValueError(f'max_missed must be >= 1, got {max_missed!r}')
        self.silence_s, self.slot_timeout_s, self.max_missed = silence_s, slot_timeout_s, max_missed
        self.plausibility = plausibility
        self._rng = np.random.default_rng(seed)
        self._index = {d: i for i, d in enumerate(self.drone_ids)}
        self.counters = Counter()
        self.episode = -1
        self.step = -1
        self.lost = np.zeros(N, dtype=bool)
        self.active = np.zeros(N, dtype=bool)
        self._heard = np.full(N, -math.inf)
        self._opened = -math.inf

    # ------------------------------------------------------------------ episodes
    def begin_episode(self, now: float, start_cells=None) -> EpisodePlan:
        """The next episode, from start_cells if given (an evaluation episode: the random
        stream is not drawn from), else the fixed or random start cells."""
        N = len(self.drone_ids)
        if start_cells is not None:
            start = np.asarray(start_cells, np.int64)
            if start.shape != (N,) or np.any((start < 0) | (start >= self.grid.n)):
                raise ValueError(f'start_cells must be {N} cells in [0, {self.grid.n})')
        else:
            start = (self.fixed_start if self.fixed_start is not None
                     else random_start_cells(self._rng, self.grid.n, N))
        self.episode += 1
        self.step = 0
        self.assimilation.reset()
        self.cells = start.copy()
        self.budgets = self.b_max.copy()
        self.active = np.ones(N, dtype=bool)
        self.lost = np.zeros(N, dtype=bool)
        self.missed = np.zeros(N, dtype=np.int64)  # slots missed in a row
        self.ppm = np.full(N, np.nan)              # each drone's last accepted reading
        self._received: dict[int, ObservationIn] = {}
        self._skipped: set[int] = set()
        self._assimilated: dict[tuple, ObservationIn] = {}  # (drone, step): what was used
        self._heard = np.full(N, now)  # starts the silence clock for everyone
        self._opened = now
        return EpisodePlan(self.episode, self.drone_ids, start.copy(), self.b_max.copy())

    @property
    def expected(self) -> np.ndarray:
        """Drones whose observation of the current step is awaited."""
        return self.active & ~self.lost

    # -------------------------------------------------------------- observations
    def heard(self, drone_id: str, now: float) -> None:
        """Any sign of life (a status message) resets that drone's silence clock."""
        i = self._index.get(drone_id)
        if i is not None:
            self._heard[i] = max(self._heard[i], now)

    def offer(self, obs: ObservationIn, now: float) -> Verdict:
        v = self._judge(obs)
        self.counters[v.kind] += 1
        if v.accepted:
            i = self._index[obs.drone_id]
            self._received[i] = obs
            self._heard[i] = max(self._heard[i], now)
        return v

    def _judge(self, o: ObservationIn) -> Verdict:
        i = self._index.get(o.drone_id)
        if i is None:
            return Verdict('unknown', f'unknown drone {o.drone_id!r}')
        key = f'{o.drone_id} (episode {o.episode}, step {o.step})'
        if self.episode < 0:
            return Verdict('future', f'{key}: no episode started')
        if o.episode != self.episode:
            return Verdict('stale' if o.episode < self.episode else 'future',
                           f'{key}: current episode is {self.episode}')
        if o.step != self.step:
            if _same(self._assimilated.get((i, o.step)), o):  # a re-send that came late
                return Verdict('duplicate', f'{key}: already assimilated')
            return Verdict('stale' if o.step < self.step else 'future',
                           f'{key}: current step is {self.step}')
        if self.lost[i]:
            return Verdict('stale', f'{key}: drone was marked lost')
        if i in self._skipped:
            return Verdict('stale', f'{key}: past the slot deadline, the slot goes on without it')
        if i in self._received:
            same = _same(self._received[i], o)
            return Verdict('duplicate' if same else 'conflict',
                           f'{key}: already received' + ('' if same else ' a different reading'))
        if not self.active[i]:
            return Verdict('invalid', f'{key}: drone has landed')
        if not 0 <= o.cell < self.grid.n:
            return Verdict('invalid', f'{key}: cell {o.cell} outside the {self.grid.n}-cell grid')
        if self.step == 0 and o.cell != self.cells[i]:
            return Verdict('invalid', f'{key}: start cell {o.cell}, planned {self.cells[i]}')
        if self.step > 0 and not o.landed and o.cell == self.cells[i]:
            return Verdict('invalid', f'{key}: a reading at the cell it was already in')
        if o.landed and (o.cell != self.cells[i] or not math.isnan(o.ppm)
                         or o.budget_remaining != self.budgets[i]):
            # A landing senses nothing, where the drone is, and flies no budget.
            return Verdict('invalid', f'{key}: a landing at cell {o.cell} with {o.ppm!r} ppm and '
                                      f'{o.budget_remaining!r} m left; the drone is at cell '
                                      f'{self.cells[i]} with {float(self.budgets[i])!r} m')
        if not o.landed and not (math.isfinite(o.ppm) and 0 <= o.ppm <= MAX_PPM):
            return Verdict('invalid', f'{key}: reading {o.ppm!r} ppm is not a concentration')
        if not (math.isfinite(o.budget_remaining)
                and 0 <= o.budget_remaining <= self.budgets[i] * (1 + 1e-9)):
            return Verdict('invalid', f'{key}: budget {o.budget_remaining!r} m after '
                                      f'{float(self.budgets[i])!r} m')
        return self._plausible(i, o, key)

    def _plausible(self, i: int, o: ObservationIn, key: str) -> Verdict:
        if o.landed:
            return Verdict('accepted')
        # The budget is the distance flown; a real vehicle senses anywhere in its cell, so
        # up to a cell's diagonal of slack.
        d = float(self.grid.distance(self.cells[i], o.cell))
        spent = self.budgets[i] - o.budget_remaining
        if self.step > 0 and d > spent + self.grid.resolution * math.sqrt(2):
            return Verdict('implausible', f'{key}: {d:g} m from cell {self.cells[i]} to '
                                          f'{o.cell} on {spent:g} m of budget')
        limits = self.plausibility
        if o.ppm > limits.ppm_max:
            return Verdict('implausible', f'{key}: {o.ppm:g} ppm is above the sensor range '
                                          f'{limits.ppm_max:g} ppm')
        if limits.max_ppm_per_m and np.isfinite(self.ppm[i]):
            if abs(o.ppm - self.ppm[i]) > limits.max_ppm_per_m * d:
                return Verdict('implausible', f'{key}: {self.ppm[i]:g} -> {o.ppm:g} ppm over '
                                              f'{d:g} m, more than {limits.max_ppm_per_m:g} '
                                              'ppm/m')
        return Verdict('accepted')

    def ready(self) -> bool:
        """Every awaited drone has reported for the current step, or missed its deadline."""
        return self.episode >= 0 and all(i in self._received or i in self._skipped
                                          for i in np.flatnonzero(self.expected))

    def overdue(self, now: float) -> list:
        """Awaited drones that have not reported within slot_timeout_s of the slot opening."""
        if now - self._opened <= self.slot_timeout_s:
            return []
        return [self.drone_ids[i] for i in np.flatnonzero(self.expected)
                if i not in self._received and i not in self._skipped]

    def skip(self, drone_ids) -> list:
        """Close the slot without these (overdue) drones; returns those now lost, having
        missed max_missed slots in a row."""
        lost = []
        self.counters['missed_slot'] += len(drone_ids)
        for d in drone_ids:
            i = self._index[d]
            self._skipped.add(i)
            self.missed[i] += 1
            if self.missed[i] >= self.max_missed:
                lost.append(d)
        self.mark_lost(lost)
        return lost

    def silent(self, now: float) -> list:
        """Awaited drones silent for longer than silence_s (to be marked lost)."""
        return [self.drone_ids[i] for i in np.flatnonzero(self.expected)
                if i not in self._received and now - self._heard[i] > self.silence_s]

    def mark_lost(self, drone_ids) -> None:
        """Stop waiting for these drones, for good; the others' slot goes on."""
        for d in drone_ids:
            i = self._index[d]
            self.lost[i] = True
            self.active[i] = False

    # --------------------------------------------------------------------- slots
    def close_slot(self, now: float) -> SlotOutcome:
        """Assimilate the current step, once ready() (every awaited drone has reported)."""
        if not self.ready():
            raise RuntimeError(f'step {self.step} closed before every awaited drone reported')
        N = len(self.drone_ids)
        sensed = np.zeros(N, dtype=bool)
        ppm = np.full(N, np.nan)
        for i, o in self._received.items():
            self._assimilated[i, o.step] = o
            self.cells[i], self.budgets[i] = o.cell, o.budget_remaining
            self.missed[i] = 0
            if o.landed:
                self.active[i] = False
            else:
                sensed[i], ppm[i] = True, o.ppm
        self.ppm[sensed] = ppm[sensed]
        result = self.assimilation.assimilate(self.step, self.cells, ppm, sensed)
        outcome = SlotOutcome(self.episode, self.step, result, self.cells.copy(),
                              self.budgets.copy(), self.active.copy(), not self.active.any())
        self.step += 1
        self._received, self._skipped = {}, set()
        self._heard = np.maximum(self._heard, now)  # a new slot: flight time starts now
        self._opened = now
        return outcome

    # ------------------------------------------------------------------- journal
    def replay(self, journal: Journal, now: float, begin: Callable[[], bool],
               close: Callable[[], None]) -> None:
        """Rebuild the state the journal's records (journal.py) left, through the live path:
        begin() starts the next episode as the node does (begin_episode with the rest) and
        returns whether it is an evaluation, close() closes the slot as the node does
        (close_slot with the rest); observations are offered at `now`. JournalError where
        an episode of the journal began otherwise than this mission's."""
        for r in journal.recovered.records:
            kind = r['k']
            if kind == 'begin':
                evaluation = begin()
                if [self.episode, self.cells.tolist(), evaluation] != \
                        [r['episode'], r['start'], r['evaluation']]:
                    raise JournalError(f'journal {journal.path} is not this mission\'s: its '
                                       f'episode {r["episode"]} starts at {r["start"]}, this '
                                       f'one {self.episode} at {self.cells.tolist()}')
            elif kind == 'obs':
                self.offer(ObservationIn(*r['o']), now)
            elif kind == 'skip':
                self.skip(r['drones'])
            elif kind == 'lost':
                self.mark_lost(r['drones'])
            elif kind == 'close':
                close()


def _same(a: ObservationIn | None, b: ObservationIn) -> bool:
    """The same report: equal fields, or both a landing (which senses nothing: ppm NaN)."""
    return a is not None and (a == b or (a.landed and b.landed))


def position_mismatch(grid: Grid, cell: int, x: float, y: float, landed: bool) -> str | None:
    """Why a reading's position does not fit the cell it names, or None. A vehicle senses in
    the cell it reports (the bridge names the cell of its measured position); a landing may
    not know where it is (NaN), its cell being the one it was in."""
    if landed and not (math.isfinite(x) and math.isfinite(y)):
        return None
    try:
        at = grid.cell_of(x, y)
    except ValueError as e:  # off the map, or NaN
        return f'position ({x}, {y}) m: {e}'
    if at != cell:
        return f'position ({x:.1f}, {y:.1f}) m is in cell {at}, not in cell {cell}'
    return None


# A status farther than this many map diagonals from the map is no vehicle of this mission
# (take-off and home may lie off the map, kilometres is a fault or a forgery).
STATUS_RANGE_DIAGONALS = 10.0


def status_position_refusal(grid: Grid, x: float, y: float) -> str | None:
    """Why a vehicle's reported position cannot be its own, or None; NaN is unknown."""
    if math.isnan(x) and math.isnan(y):
        return None
    x0, x1, y0, y1 = grid.extent
    reach = STATUS_RANGE_DIAGONALS * math.hypot(x1 - x0, y1 - y0)
    if not (x0 - reach <= x <= x1 + reach and y0 - reach <= y <= y1 + reach):
        return f'position ({x:g}, {y:g}) m is more than {reach:g} m off the map'
    return None
