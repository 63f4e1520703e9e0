"""A real vehicle's side of the slot protocol, without ROS: what to fly, and what to report.

SimDrone's checks and budget rule decide each order (the same keys, refusals and land rule
as the simulated drone and the env); the vehicle flies it (mavlink_vehicle); the reading,
the cell and the budget come from where the vehicle really went, never from the target.
"""
from __future__ import annotations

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
                 seed: int = 0, sensor: SensorSource | None = None):
        self.grid = grid
        # hover 0: the vehicle hovers for real; SimDrone's flight time is not used.
        self.plan = SimDrone(drone_id, grid, truth, speed, 0.0, noise_std, seed)
        # Default: the scenario's field in the cell where the vehicle reports itself.
        self.sensor = sensor or (lambda cell, e, n, u: float(self.plan.sensor.read(cell)))
        self.pending: Order | None = None
        self.grounded = False  # landed by the link policy: every waypoint is a land order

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
        self.grounded = False
        self.pending = Order(episode, 0, r.cell, False)
        return self.pending

    def waypoint(self, episode: int, step: int, cell: int, land: bool) -> Order | Rejection:
        if self.pending is not None and (episode, step) != (self.pending.episode,
                                                            self.pending.step):
            return Rejection('busy', f'still flying step {self.pending.step}')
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

    def arrived(self, position, leg_m: float) -> Reading:
        """The reading of the pending order, the vehicle at `position` (map ENU) after
        flying `leg_m` metres since it last sensed (the flight to the start is free)."""
        o, self.pending = self.pending, None
        e, n, u = (float(v) for v in position)
        cell = int(self.grid.cell_of(np.array([e]), np.array([n]))[0])
        fleet = self.plan.fleet
        if o.step > 0:
            fleet.budgets[0] = max(0.0, fleet.budgets[0] - float(leg_m))
        fleet.cells[0] = cell
        ppm = float(self.sensor(cell, e, n, u))
        self.plan.last = Reading(o.episode, o.step, cell, e, n, ppm, float(fleet.budgets[0]),
                                 False, 0.0)
        return self.plan.last

    def landed_reading(self, order: Order, position) -> Reading:
        """The reading of a land order: no sensing, the budget as it is."""
        e, n, _ = (float(v) for v in position)
        last = self.plan.last
        self.plan.last = Reading(order.episode, order.step, last.cell, e, n, float('nan'),
                                 float(self.plan.fleet.budgets[0]), True, 0.0, order.illegal)
        return self.plan.last
