"""The smog mission in one process: a PettingZoo ParallelEnv over the science core.

It composes the same classes the ROS nodes run (scenario, background, Fleet kinematics and
budget rule, Sensor, Assimilation = BLUE + team reward + credit), so that an episode here and
over ROS 2 give the same numbers for the same seed and actions.

Actions: 0..n-1 fly to that cell, n = land. `action_mask` marks the legal ones: affordable
cells other than the current one, and land only once no move is (the paper's dummy action).
Illegal actions (masked, out of range) are treated as land -- the budget rule's answer to a
move the drone cannot make -- and counted in infos['illegal_actions']. A drone that lands is
terminated (its later rewards would be 0 under every scheme); the episode ends when every
drone has landed. There is no truncation: every move costs at least one cell spacing.
"""
from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from smog_assimilator.assimilation import Assimilation, AssimilationConfig
from smog_common.mission import MissionConfig, check_grid, drone_ids, random_start_cells
from smog_drone_sim.kinematics import LAND, Fleet
from smog_drone_sim.plume import Scenario, fft07_surrogate
from smog_drone_sim.scenario import mission_background
from smog_drone_sim.sensor import Sensor, drone_sensor_seeds

from .observation import encode_observations, encode_state, obs_dim


class SmogParallelEnv(ParallelEnv):
    metadata = {'name': 'smog_v0', 'render_modes': []}

    def __init__(self, config: MissionConfig | None = None, scenario: Scenario | None = None,
                 start_cells=None, x_b=None, scenarios=None, **overrides):
        """config: a MissionConfig; keyword overrides replace its fields (n_drones=2, ...).

        start_cells: fixed start cells for every episode (default: random distinct cells per
        episode). x_b: a background to use instead of generating one. scenarios: a function
        episode -> Scenario for a plume per episode (e.g. family.episode_plumes), applied at
        every reset; reset(options={'scenario': s}) flies s instead. A scenario's x_b is
        made from it as the mission says (mission_background). The grid is the mission's
        (config.grid): the default scenario, the FFT07 surrogate, is made on it, and a given
        one must be on it (a field file's origin may differ).
        """
        self.config = MissionConfig(**{**(config or MissionConfig()).__dict__, **overrides})
        self.scenarios = scenarios
        self.scenario = scenario or fft07_surrogate(grid=self.config.grid)
        check_grid(self.scenario.grid, self.config.grid, f'scenario {self.scenario.name!r}')
        self.grid = self.scenario.grid
        n, N = self.grid.n, self.config.n_drones
        self.x_b = (mission_background(self.scenario, self.config) if x_b is None
                    else np.asarray(x_b, dtype=np.float64))
        if self.x_b.shape != (n,):
            raise ValueError(f'x_b must have shape ({n},), got {self.x_b.shape}')
        self.fixed_start = None if start_cells is None else self._check_start(start_cells)
        self.fleet = Fleet(self.grid, self.config.budget_array(), self.config.speed,
                           self.config.hover)
        self._assimilation_for_scenario()
        self.possible_agents = drone_ids(N)
        self.agents = []
        self.n_actions = n + 1
        dim = obs_dim(n, N)
        self._obs_space = spaces.Dict({
            'observation': spaces.Box(-np.inf, np.inf, (dim,), np.float32),
            'action_mask': spaces.Box(0, 1, (self.n_actions,), np.int8)})
        self._act_space = spaces.Discrete(self.n_actions)
        self._np_random, _ = seeding.np_random(None)
        self._stream = self.config.seed
        self.episode = -1

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def _check_start(self, cells):
        c = np.asarray(cells, dtype=np.int64).reshape(-1)
        if c.size != self.config.n_drones or np.any((c < 0) | (c >= self.grid.n)):
            raise ValueError(f'start_cells must be {self.config.n_drones} cells in '
                             f'[0, {self.grid.n}), got {cells!r}')
        return c

    # --------------------------------------------------------------------------- API
    def reset(self, seed=None, options=None):
        if seed is not None:
            self._np_random, _ = seeding.np_random(seed)
            self._stream = seed
        # Episodes count from a seeded reset, as the assimilator's do from its start (and
        # from the mission seed, as its drones' noise does, until a reset is seeded).
        self.episode = 0 if seed is not None else self.episode + 1
        options = options or {}
        if 'scenario' in options:
            self.set_scenario(options['scenario'])
        elif self.scenarios is not None:
            self.set_scenario(self.scenarios(self.episode))
        if 'start_cells' in options:
            start = self._check_start(options['start_cells'])
        elif self.fixed_start is not None:
            start = self.fixed_start
        else:
            start = random_start_cells(self._np_random, self.grid.n, self.config.n_drones)
        self.fleet.reset(start)
        seeds = drone_sensor_seeds(self.config.seed, self.config.n_drones, self.episode,
                                   self._stream)
        self.sensors = [Sensor(self.scenario.truth, self.config.sensor_noise, s) for s in seeds]
        self.assimilation.reset()
        self.agents = list(self.possible_agents)
        self.step_count = 0
        self.illegal = np.zeros(self.config.n_drones, dtype=np.int64)
        self.distance = np.zeros(self.config.n_drones)
        self.slot_time = 0.0
        self._assimilate(self.fleet.cells, np.ones(self.config.n_drones, dtype=bool))
        return self._observations(), self._infos()

    def step(self, actions):
        if not self.agents:
            raise RuntimeError('step() after the episode ended: call reset()')
        mask = self.fleet.action_mask()
        targets = np.full(self.config.n_drones, LAND, dtype=np.int64)
        for i, agent in enumerate(self.possible_agents):
            if agent not in self.agents:
                continue
            if agent not in actions:
                raise KeyError(f'no action for live agent {agent}')
            a = int(actions[agent])
            if not (0 <= a < self.n_actions and mask[i, a]):
                self.illegal[i] += 1
                continue  # treated as land
            targets[i] = a if a < self.grid.n else LAND
        res = self.fleet.step(targets)
        self.distance += res.distances
        self.slot_time += res.slot_duration
        self.step_count += 1
        slot = self._assimilate(res.cells, res.moved)
        live = self.agents
        rewards = {a: float(slot.rewards[i]) for i, a in enumerate(self.possible_agents)
                   if a in live}
        terminations = {a: bool(res.landed[i]) for i, a in enumerate(self.possible_agents)
                        if a in live}
        truncations = {a: False for a in live}
        observations, infos = self._observations(live), self._infos(live)
        self.agents = [a for a in live if not terminations[a]]
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        return encode_state(self.grid, self.assimilation.x_a, self.fleet.positions,
                            self.fleet.budgets)

    def set_scenario(self, scenario: Scenario) -> None:
        """Fly `scenario` (same grid), with the x_b made from it: between episodes (reset
        calls it), as it starts a new assimilation."""
        if scenario is self.scenario:
            return
        if not isinstance(scenario, Scenario) or scenario.grid != self.grid:
            raise ValueError(f'a scenario on the env\'s grid {self.grid} is needed, got '
                             f'{getattr(scenario, "grid", scenario)!r}')
        self.scenario = scenario
        self.x_b = mission_background(scenario, self.config)
        self._assimilation_for_scenario()

    # ----------------------------------------------------------------------- helpers
    def _assimilation_for_scenario(self):
        self.assimilation = Assimilation(self.x_b, self.grid.coords, self.config.n_drones,
                                         AssimilationConfig.from_mission(self.config),
                                         truth=self.scenario.truth)

    def _assimilate(self, cells, sensed):
        ppm = np.array([s.read(int(c)) if ok else np.nan
                        for s, c, ok in zip(self.sensors, cells, sensed)])
        self.last_readings = ppm
        return self.assimilation.assimilate(self.step_count, cells, ppm, sensed)

    def _observations(self, agents=None):
        agents = self.agents if agents is None else agents
        obs = encode_observations(self.state(), self.config.n_drones)
        mask = self.fleet.action_mask().astype(np.int8)
        return {a: {'observation': obs[i], 'action_mask': mask[i]}
                for i, a in enumerate(self.possible_agents) if a in agents}

    def _infos(self, agents=None):
        agents = self.agents if agents is None else agents
        slot = self.assimilation.result
        common = {'step': self.step_count, 'team_reward': slot.team_reward,
                  'mae_analysis': slot.mae_analysis,
                  'mae_background': self.assimilation.mae_background,
                  'slot_time_s': self.slot_time}
        return {a: {**common, 'illegal_actions': int(self.illegal[i]),
                    'distance_flown': float(self.distance[i]),
                    'budget': float(self.fleet.budgets[i])}
                for i, a in enumerate(self.possible_agents) if a in agents}
