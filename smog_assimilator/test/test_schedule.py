import numpy as np
import pytest

from smog_assimilator.schedule import Schedule, ScheduleConfig
from smog_common.mission import random_start_cells


def _fly(schedule, lengths):
    """Fly episodes of the given lengths (training ones) until the schedule ends; returns
    the kinds flown and the rows."""
    kinds, lengths = [], iter(lengths)
    while (nxt := schedule.next()) is not None:
        kinds.append('eval' if nxt.evaluation else 'train')
        schedule.finished(1 if nxt.evaluation else next(lengths), 0.5)
    return kinds


def test_plain_episodes_by_count_or_steps():
    assert _fly(Schedule(ScheduleConfig(episodes=3), 100, 2), [5] * 9) == ['train'] * 3
    s = Schedule(ScheduleConfig(episodes=1, steps=12), 100, 2)  # steps rule
    assert _fly(s, [5] * 9) == ['train'] * 3 and s.steps == 15
    assert not s.training and s.rows == []


def test_evaluation_first_when_a_multiple_is_passed_and_last():
    s = Schedule(ScheduleConfig(steps=25, eval_every=10, eval_episodes=2), 100, 3)
    kinds = _fly(s, [4, 4, 4, 4, 4, 4, 4])
    # 0 | 4 8 12 -> eval at 12 | 16 20 -> eval at 20 | 24 28 -> eval at 28 (end)
    assert kinds == ['eval'] * 2 + ['train'] * 3 + ['eval'] * 2 + ['train'] * 2 + \
        ['eval'] * 2 + ['train'] * 2 + ['eval'] * 2
    assert [(r.step, r.episodes) for r in s.rows] == [(0, 0), (12, 3), (20, 5), (28, 7)]
    assert s.rows[0].mean == 0.5 and s.rows[0].std == 0.0


def test_no_second_final_evaluation_at_a_multiple():
    s = Schedule(ScheduleConfig(steps=20, eval_every=10, eval_episodes=1), 100, 2)
    _fly(s, [10, 10])
    assert [r.step for r in s.rows] == [0, 10, 20]


def test_evaluation_starts_are_the_envs_reset_seeds():
    from smog_planner.env import SmogParallelEnv
    env = SmogParallelEnv(n_drones=3)
    s = Schedule(ScheduleConfig(steps=5, eval_every=5, eval_episodes=3, eval_seed=7),
                 env.grid.n, 3)
    for k, start in enumerate(s.eval_starts):
        env.reset(seed=7 + k)
        np.testing.assert_array_equal(start, env.fleet.cells)
        np.testing.assert_array_equal(
            start, random_start_cells(np.random.default_rng(7 + k), env.grid.n, 3))
    # Every block repeats the same held-out cells.
    first = [s.next().start_cells for _ in range(1)]
    np.testing.assert_array_equal(first[0], s.eval_starts[0])


def test_bad_configs_refused():
    with pytest.raises(ValueError, match='steps'):
        ScheduleConfig(steps=-1)
    with pytest.raises(ValueError, match='eval_episodes'):
        ScheduleConfig(eval_every=5, eval_episodes=0)
