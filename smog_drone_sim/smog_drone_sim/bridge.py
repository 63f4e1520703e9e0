"""A real vehicle's side of the slot protocol, without ROS: what to fly, and what to report.

SimDrone's checks and budget rule decide each order (the same keys, refusals and land rule
as the simulated drone and the env); the vehicle flies it (mavlink_vehicle); the reading,
the cell and the budget come from where the vehicle really went, never from the target, and
only from a fresh position (`arrived`).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from smog_common.grid import Grid

from .simdrone import Reading, Rejection, SimDrone

# A sensor source: (cell, east, north, up) of the vehicle's reported position -> ppm.
SensorSource = Callable[[int, float, float, float], float]


@dataclass(frozen=True)
class Order:
    """What the vehicle must do for slot (episode, step): fly to `cell`, or land."""

    episode: int
    step: int
    cell: int
    land: bool
    illegal: bool = False


class BridgeDrone:
    """One vehicle's protocol state: orders from starts and waypoints, readings on arrival."""

    def __init__(self, drone_id: str, grid: Grid, truth, speed: float, noise_std: float = 0.0,
                 seed: int = 0, sensor: SensorSource | None = None,
                 max_sample_age_s: float = 1.0):
        self.grid = grid
        self.max_sample_age_s = max_sample_age_s
        # hover 0: the vehicle hovers for real; SimDrone's flight time is not used.
        self.plan = SimDrone(drone_id, grid, truth, speed, 0.0, noise_std, seed)
        # Default: the scenario's field in the cell where the vehicle reports itself.
        self.sensor = sensor or (lambda cell, e, n, u: float(self.plan.sensor.read(cell)))
        self.pending: Order | None = None
        self.grounded = False  # landed by the link policy: every waypoint is a land order
        self.unpaid_m = 0.0  # flown to arrivals that were not sensed (see arrived)

    def force_land(self) -> Order | None:
        """The vehicle lands on its own (the link came back, policy 'land'): the pending
        order, if any, becomes a land order, and so does every waypoint of this episode."""
        self.grounded = True
        o, self.pending = self.pending, None
        return None if o is None else Order(o.episode, o.step, o.cell, True)

    def start(self, episode: int, drone_ids, start_cells, budgets) -> Order | Rejection:
        r = self.plan.start(episode, drone_ids, start_cells, budgets)
        if isinstance(r, Rejection):
            return r
        self.grounded, self.unpaid_m = False, 0.0
        self.pending = Order(episode, 0, r.cell, False)
        return self.pending

    def waypoint(self, episode: int, step: int, cell: int, land: bool) -> Order | Rejection:
        if self.pending is not None:
            return self.plan.check(episode, step, cell, land) or \
                Rejection('busy', f'still flying step {self.pending.step}')
        budget = self.plan.fleet.budgets[0] if self.plan.fleet is not None else 0.0
        r = self.plan.fly(episode, step, cell, land or self.grounded)
        if isinstance(r, Rejection):
            return r
        if r.landed:
            self.pending = None
            return Order(episode, step, r.cell, True, r.illegal)
        # Charged on arrival with the distance really flown (the rule above used the plan's).
        self.plan.fleet.budgets[0] = budget
        self.pending = Order(episode, step, r.cell, False, r.illegal)
        return self.pending

    def arrived(self, position, leg_m: float, age_s: float, link_ok: bool) -> Reading | Rejection:
        """The reading of the pending order, the vehicle at `position` (map ENU) after
        flying `leg_m` metres since its previous arrival (the flight to the start is free).

        Only a fresh position is sensed: an arrival older than max_sample_age_s, or seen
        while the link is down, is refused ('stale_sample'), as is one without a position
        ('no_position'); the order stays pending for the caller to fly again, and the
        distance is paid with the next arrival's. An arrival off the map ('off_map') drops
        the order: no reading is better than a wrong one.
        """
        o = self.pending
        self.unpaid_m += float(leg_m)
        e, n, u = (float(v) for v in position)
        if not all(math.isfinite(v) for v in (e, n, u)):
            return Rejection('no_position', f'step {o.step}: the vehicle\'s position is unknown')
        if not link_ok or age_s > self.max_sample_age_s:
            return Rejection('stale_sample', f'step {o.step}: arrival {age_s:.2f} s old, link '
                                             f'{"ok" if link_ok else "down"}')
        try:
            cell = int(self.grid.cell_of(np.array([e]), np.array([n]))[0])
        except ValueError as err:
            self.pending = None
            return Rejection('off_map', f'step {o.step}: {err}')
        self.pending = None
        fleet = self.plan.fleet
        if o.step > 0:
            fleet.budgets[0] = max(0.0, fleet.budgets[0] - self.unpaid_m)
        self.unpaid_m = 0.0
        fleet.cells[0] = cell
        ppm = float(self.sensor(cell, e, n, u))
        self.plan.last = Reading(o.episode, o.step, cell, e, n, ppm, float(fleet.budgets[0]),
                                 False, 0.0)
        return self.plan.last

    def landed_reading(self, order: Order, position) -> Reading:
        """The reading of a land order: nothing sensed (ppm NaN), the cell of the last
        reading, the budget as it is, and the vehicle's position as reported (NaN where
        unknown: a landing is reported even then, or the slot would wait for it)."""
        e, n, _ = (float(v) for v in position)
        last = self.plan.last
        self.plan.last = Reading(order.episode, order.step, last.cell, e, n, float('nan'),
                                 float(self.plan.fleet.budgets[0]), True, 0.0, order.illegal)
        return self.plan.last
