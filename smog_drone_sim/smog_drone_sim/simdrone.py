"""One simulated drone's side of the slot protocol, without ROS: episode starts, keyed
waypoints, the flight (Fleet of one: same budget rule as the env) and the reading.

The drone node adds only timers and messages around this class.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smog_common.grid import Grid

from .kinematics import LAND, Fleet
from .sensor import Sensor, drone_sensor_seeds


@dataclass(frozen=True)
class Reading:
    """What the drone reports at the end of a slot (an Observation message)."""

    episode: int
    step: int
    cell: int
    x: float
    y: float
    ppm: float            # NaN once landed: a landed drone senses nothing
    budget_remaining: float
    landed: bool
    flight_s: float       # time in the air this slot (move + hover), before any time scaling
    illegal: bool = False  # the waypoint was not a legal move (current cell, off the grid)


@dataclass(frozen=True)
class Rejection:
    """A waypoint the drone did not fly, or an arrival the bridge did not sense, and why
    (logged and counted by the node)."""

    # 'duplicate', 'stale', 'future', 'not_started', 'landed', 'invalid', 'busy'; arrivals:
    # 'stale_sample', 'no_position', 'off_map' (bridge.BridgeDrone.arrived)
    kind: str
    reason: str


def _order(cell: int, land: bool):
    """A waypoint's content, for telling an exact repeat from another waypoint of its key."""
    return 'land' if land else int(cell)


class SimDrone:
    def __init__(self, drone_id: str, grid: Grid, truth, speed: float = 5.0, hover: float = 5.0,
                 noise_std: float = 0.0, seed: int = 0):
        self.drone_id = drone_id
        self.grid = grid
        self.truth = np.asarray(truth, dtype=np.float64)
        self.speed, self.hover = speed, hover
        self.noise_std, self.seed = noise_std, seed
        Fleet(grid, [0.0], speed, hover)  # validates speed and hover now, not at the first flight
        Sensor(self.truth, noise_std)
        self.fleet: Fleet | None = None
        self.episode = -1
        self.step = -1
        self.plan = None   # (drone_ids, start_cells, budgets) of the episode
        self.order = None  # the waypoint flown at the current step (_order); None at step 0,
        # 'resumed' when the step was taken from the assimilator's record (resume)
        self.last: Reading | None = None

    def start(self, episode: int, drone_ids, start_cells, budgets) -> Reading | Rejection:
        """Place the drone for an episode and sense at its start cell (step 0)."""
        ids = list(drone_ids)
        if self.drone_id not in ids:
            return Rejection('invalid', f'{self.drone_id} is not in episode {episode}: {ids}')
        plan = (tuple(ids), tuple(int(c) for c in start_cells), tuple(float(b) for b in budgets))
        if episode < self.episode:
            return Rejection('stale', f'episode {episode} already over (current {self.episode})')
        if episode == self.episode:
            if plan == self.plan:
                return Rejection('duplicate', f'episode {episode} already started')
            return Rejection('conflict', f'episode {episode} already started with another plan')
        i = ids.index(self.drone_id)
        if not len(ids) == len(start_cells) == len(budgets):
            return Rejection('invalid', f'episode {episode}: {len(ids)} drones, '
                                        f'{len(start_cells)} start cells, {len(budgets)} budgets')
        if len(set(ids)) != len(ids):  # two drones of one name: neither could be heard
            return Rejection('invalid', f'episode {episode}: drone ids {ids} are not distinct')
        if len(set(start_cells)) != len(start_cells):  # the env's starts are distinct
            return Rejection('invalid', f'episode {episode}: start cells {list(start_cells)} '
                                        'are not distinct')
        try:  # the whole fleet's plan, built aside: a bad start leaves the current episode as is
            fleet = Fleet(self.grid, list(budgets), self.speed, self.hover)
            fleet.reset(list(start_cells))
            fleet = Fleet(self.grid, [budgets[i]], self.speed, self.hover)
            fleet.reset([start_cells[i]])
        except (ValueError, TypeError) as e:
            return Rejection('invalid', f'episode {episode}: {e}')
        self.fleet, self.plan, self.order = fleet, plan, None
        seeds = drone_sensor_seeds(self.seed, len(ids), episode)
        self.sensor = Sensor(self.truth, self.noise_std, seeds[i])
        self.episode, self.step = episode, 0
        return self._report(moved=True, flight_s=0.0)

    def behind(self, episode: int, step: int) -> bool:
        """Whether the assimilator's record at (episode, step) is ahead of this drone (one that
        has landed is done with the episode: the slots after its landing are not its own)."""
        return (self.fleet is not None and episode == self.episode and step > self.step
                and not (self.last is not None and self.last.landed))

    def resume(self, episode: int, step: int, cell: int, budget: float, landed: bool) -> None:
        """Take up the assimilator's record of this drone at (episode, step) when the drone
        is behind it: restarted mid-episode (the re-sent start put it back at step 0) or
        skipped for slots whose waypoints it never got. Without it such a drone refuses every
        later waypoint as 'future' and the slot waits for it until its deadline. A record it
        cannot take is ValueError.

        The record is the authority: a simulated drone that lost its memory is put where the
        assimilator last accepted it, with that budget. Sensor noise restarts its stream.
        """
        if not self.behind(episode, step):
            raise ValueError(f'episode {episode} step {step} is not ahead of the drone '
                             f'(episode {self.episode} step {self.step})')
        if not 0 <= cell < self.grid.n:
            raise ValueError(f'cell {cell} is off the {self.grid.n}-cell grid')
        if not 0.0 <= budget <= self.fleet.b_max[0]:
            raise ValueError(f'budget {budget} m is outside [0, {self.fleet.b_max[0]}]')
        self.fleet.cells[0], self.fleet.budgets[0] = cell, budget
        self.fleet.landed[0] = self.fleet.landed[0] or landed
        self.step, self.order = step, 'resumed'
        self._report(moved=False, flight_s=0.0)

    def check(self, episode: int, step: int, cell: int, land: bool) -> Rejection | None:
        """Why waypoint (episode, step) cannot be flown now, or None if it can."""
        if self.fleet is None:
            return Rejection('not_started', 'no episode started yet')
        if episode != self.episode:
            kind = 'stale' if episode < self.episode else 'future'
            return Rejection(kind, f'waypoint for episode {episode}, flying episode {self.episode}')
        if step == self.step:
            if self.order is None:
                return Rejection('invalid', f'step {step} is the episode start, not a waypoint')
            if self.order == _order(cell, land):
                return Rejection('duplicate', f'step {step} already flown')
            if self.order == 'resumed':
                return Rejection('stale', f'step {step} taken from the assimilator\'s record')
            # A refused waypoint never displaces the one flown with its key.
            return Rejection('conflict', f'step {step} already flown to another waypoint')
        if step != self.step + 1:
            kind = 'stale' if step < self.step else 'future'
            return Rejection(kind, f'waypoint for step {step}, next step is {self.step + 1}')
        if self.fleet.landed[0]:
            return Rejection('landed', f'landed at step {self.last.step}')
        if not land and not 0 <= cell < self.grid.n:  # no action at all: not flown
            return Rejection('invalid', f'cell {cell} is off the {self.grid.n}-cell grid')
        return None

    def fly(self, episode: int, step: int, cell: int, land: bool) -> Reading | Rejection:
        """Fly waypoint (episode, step): move at speed V, hover, sense; or land."""
        refused = self.check(episode, step, cell, land)
        if refused is not None:
            return refused
        # Staying put lands the drone, as the env treats illegal actions and the budget rule
        # treats unaffordable ones: the slot protocol goes on, the mistake is reported.
        illegal = not land and cell == self.fleet.cells[0]
        res = self.fleet.step([LAND if land or illegal else int(cell)])
        self.step, self.order = step, _order(cell, land)
        return self._report(moved=bool(res.moved[0]), flight_s=res.slot_duration,
                            illegal=illegal)

    def _report(self, moved: bool, flight_s: float, illegal: bool = False) -> Reading:
        cell = int(self.fleet.cells[0])
        x, y = self.grid.centre(cell)
        ppm = float(self.sensor.read(cell)) if moved else float('nan')
        self.last = Reading(self.episode, self.step, cell, float(x), float(y), ppm,
                            float(self.fleet.budgets[0]), bool(self.fleet.landed[0]), flight_s,
                            illegal)
        return self.last
