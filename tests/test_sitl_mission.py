"""The mission on three ArduPilot Copter SITL instances (speedup 10) through the launch file:
vehicle:=sitl starts a SITL and a mavlink_bridge per drone instead of the simulated drone."""
import math
import time

import numpy as np
import pytest
from mission_harness import Mission, Observer
from sitl import find_binary, free_instances

from smog_common.grid import Grid
from smog_common.mission import MissionConfig
from smog_drone_sim.plume import fft07_surrogate
from smog_drone_sim.scenario import mission_background

BINARY, WHY = find_binary()
# SITL instances of one worker at a time (make test's workers: tools/run_tests.sh)
pytestmark = [pytest.mark.skipif(BINARY is None, reason=f'no ArduPilot SITL: {WHY}'),
              pytest.mark.xdist_group('sitl')]
N, RADIUS = 3, 2.0


def test_three_drone_mission_on_sitl_completes_and_beats_the_background():
    base = free_instances(N)
    assert base == list(range(base[0], base[0] + N)), f'need {N} consecutive instances: {base}'
    obs = Observer(N)
    t0 = time.monotonic()
    mission = Mission(n_drones=N, vehicle='sitl', sitl_binary=str(BINARY), sitl_speedup=10,
                      sitl_instance_base=base[0], budget=500.0, mode='greedy_variance',
                      silence_s=20.0)
    try:
        assert mission.wait(170, stall_s=60) == 0, mission.tail(80)
    finally:
        mission.stop()
        obs.close()
    wall = time.monotonic() - t0
    assert wall < 120, f'the 3-drone SITL mission took {wall:.0f} s (goal: under 2 minutes)'
    states = obs.get('/smog/global_state')
    assert states and states[-1].done, mission.tail(80)
    grid = Grid()
    for i in range(N):
        readings = obs.get(f'/drone_{i}/observation')
        sensed = [o for o in readings if not o.landed]
        assert len(sensed) >= 3, (i, mission.tail(80))
        for o in sensed:
            cx, cy = grid.centre(o.cell)
            # The vehicle's own reported position, inside the arrival radius of its cell.
            assert math.hypot(o.position.x - cx, o.position.y - cy) <= RADIUS, (i, o)
        budgets = [o.budget_remaining for o in readings]
        assert budgets[0] == 500.0 and np.all(np.diff(budgets) <= 0), budgets
    assert not any(states[-1].active)
    # The map beats the background: the mission's x_b is the default one, made as the env does.
    scenario = fft07_surrogate()
    x_b = mission_background(scenario, MissionConfig())
    x_a = np.frombuffer(states[-1].analysis.data, dtype=np.float32)
    mae_a, mae_b = (float(np.mean(np.abs(m - scenario.truth))) for m in (x_a, x_b))
    assert mae_a < mae_b, (mae_a, mae_b)
    lost = [line for line in mission.output.splitlines() if 'marked lost' in line]
    assert not lost, lost
    print(f'3-drone SITL mission: {wall:.1f} s wall, {states[-1].step} slots, MAE(x_a) '
          f'{mae_a:.3f} vs MAE(x_b) {mae_b:.3f} ppm')
