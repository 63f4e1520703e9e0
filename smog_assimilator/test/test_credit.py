"""Team reward and credit assignment: hand-computed cases of paper eq. 5, 6, 10, 11."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smog_assimilator.blue import blue_analysis, newest_groups
from smog_assimilator.credit import (
    difference_contributions,
    difference_rewards,
    equal_split,
    gt_difference_contributions,
    gt_difference_rewards,
    gt_team_reward,
    team_reward,
    team_reward_from_means,
)

NAN = float('nan')


# ---------------------------------------------------------------------------- eq. 5
def test_team_reward_eq5_by_hand():
    prev = np.array([3.0, 5.0, 7.0])
    now = np.array([2.0, 5.0, 4.0])  # decreases 1, 0, 3 -> mean 4/3
    assert team_reward(prev, now) == pytest.approx(4 / 3)
    assert team_reward(prev, now, bias='over') == pytest.approx(4 / 3)
    assert team_reward(prev, now, bias='under') == pytest.approx(-4 / 3)
    assert team_reward(prev, now, bias='none') == pytest.approx(4 / 3)  # documented choice
    assert team_reward(now, prev) == pytest.approx(-4 / 3)  # the map went up: negative
    assert isinstance(team_reward(prev, now), float)


def test_team_reward_of_counterfactual_stack_and_from_means():
    prev = np.array([3.0, 5.0, 7.0])
    stack = np.array([[2.0, 5.0, 4.0], [3.0, 5.0, 7.0], [4.0, 6.0, 8.0]])
    assert_allclose(team_reward(prev, stack), [4 / 3, 0.0, -1.0])
    assert_allclose(team_reward_from_means(prev.mean(), stack.mean(axis=1)), [4 / 3, 0.0, -1.0])
    assert team_reward_from_means(5.0, 4.0, bias='under') == pytest.approx(-1.0)


def test_team_reward_validation():
    with pytest.raises(ValueError, match='bias'):
        team_reward([1.0], [1.0], bias='over-ish')
    with pytest.raises(ValueError, match='cells'):
        team_reward([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match='NaN'):
        team_reward([1.0, NAN], [1.0, 2.0])
    with pytest.raises(ValueError, match='empty'):
        team_reward([], [])
    with pytest.raises(ValueError, match='scalar'):
        team_reward_from_means([1.0, 2.0], 1.0)


# ------------------------------------------------------------------------ equal split
def test_equal_split():
    assert_allclose(equal_split(6.0, [True, False, True]), [3.0, 0.0, 3.0])
    assert_allclose(equal_split(6.0, 3), [2.0, 2.0, 2.0])
    assert_allclose(equal_split(-3.0, np.array([1, 1, 0])), [-1.5, -1.5, 0.0])
    assert_allclose(equal_split(5.0, [False, False]), [0.0, 0.0])
    assert_allclose(equal_split(5.0, [True]), [5.0])
    with pytest.raises(ValueError, match='boolean'):
        equal_split(1.0, [0, 2])
    with pytest.raises(ValueError, match='finite'):
        equal_split(NAN, [True])


# ---------------------------------------------------------------------------- eq. 6
def test_difference_rewards_eq6_by_hand():
    r_minus = np.array([1.0, 2.0, 4.0])  # mean 7/3, max - min = 3
    # gamma = 1/N = 1/3: c_i = 1/3 - 3 (r_i - 7/3) / 3 = 1/3 - (r_i - 7/3)
    c = difference_contributions(0.6, r_minus)
    assert_allclose(c, [5 / 3, 2 / 3, -4 / 3])
    assert c.sum() == pytest.approx(1.0)
    assert_allclose(difference_rewards(0.6, r_minus), [1.0, 0.4, -0.8])
    # gamma = 1: c_i = 1/3 - (r_i - 7/3) / 3
    assert_allclose(difference_rewards(0.9, r_minus, gamma=1.0), 0.9 * np.array([7, 4, -2]) / 9)
    # Negative team reward: the same shares of a loss.
    assert_allclose(difference_rewards(-0.6, r_minus), [-1.0, -0.4, 0.8])
    # The drone whose removal costs the team most (smallest r_minus) gets the largest share.
    assert np.argmax(c) == np.argmin(r_minus)


def test_difference_rewards_bounded_reading_by_hand():
    r_minus = np.array([1.0, 2.0, 4.0])  # mean 7/3, spread 3
    # bounded: c_i = 1/3 - (1/3) (r_i - 7/3) / 3
    c = difference_contributions(0.6, r_minus, bounded=True)
    assert_allclose(c, [13 / 27, 10 / 27, 4 / 27])
    assert c.sum() == pytest.approx(1.0)
    assert_allclose(difference_rewards(0.6, r_minus, bounded=True), 0.6 * c)
    # in (0, 2/N) for any counterfactuals; the literal reading leaves [0, 1] for these
    rng = np.random.default_rng(0)
    for n in (2, 3, 5, 8):
        r = rng.normal(size=(200, n))
        cb = np.array([difference_contributions(1.0, x, bounded=True) for x in r])
        assert (cb > 0).all() and (cb < 2 / n).all()
        assert_allclose(cb.sum(axis=1), 1.0)
    literal = np.array([difference_contributions(1.0, x) for x in rng.normal(size=(200, 3))])
    assert literal.min() < -0.6 and literal.max() > 1.0


def test_difference_rewards_degenerate_cases():
    assert_allclose(difference_rewards(2.0, [0.7]), [2.0])                       # one drone
    assert_allclose(difference_rewards(3.0, [0.5, 0.5, 0.5]), [1.0, 1.0, 1.0])   # all equal
    assert_allclose(difference_rewards(3.0, [1.0, 1.0 + 1e-15, 1.0]), [1.0, 1.0, 1.0])  # noise
    assert_allclose(difference_rewards(3.0, [-2.0, -1.0]), 3.0 * np.array([1.5, -0.5]))
    assert_allclose(difference_rewards(1.0, [NAN, NAN], active=[False, False]), [0.0, 0.0])


def test_difference_rewards_inactive_drones_excluded():
    r_minus = [1.0, NAN, 2.0, 4.0]  # a landed drone has no counterfactual
    active = [True, False, True, True]
    assert_allclose(difference_contributions(0.6, r_minus, active=active),
                    [5 / 3, 0.0, 2 / 3, -4 / 3])
    assert_allclose(difference_rewards(0.6, [1.0, 9.0, 2.0], active=[True, False, False]),
                    [0.6, 0.0, 0.0])


def test_difference_rewards_validation():
    with pytest.raises(ValueError, match='NaN'):
        difference_rewards(1.0, [1.0, NAN])
    with pytest.raises(ValueError, match='entries'):
        difference_rewards(1.0, [1.0, 2.0], active=[True])
    with pytest.raises(ValueError, match='gamma'):
        difference_rewards(1.0, [1.0, 2.0], gamma=0.0)
    with pytest.raises(ValueError, match='1-D'):
        difference_rewards(1.0, [[1.0, 2.0]])


# ---------------------------------------------------------------------------- eq. 10
def test_gt_team_reward_eq8_by_hand():
    truth = np.array([1.0, 2.0, 3.0, 4.0])
    x_b = np.array([2.0, 2.0, 5.0, 4.0])    # MAE 0.75
    x_a = np.array([1.5, 2.0, 3.0, 4.0])    # MAE 0.125
    assert gt_team_reward(truth, x_a, x_b) == pytest.approx(1 - 0.125 / 0.75)
    assert gt_team_reward(truth, x_b, x_b) == pytest.approx(0.0)
    assert gt_team_reward(truth, truth, x_b) == pytest.approx(1.0)
    worse = np.array([3.0, 2.0, 6.0, 4.0])  # MAE 1.25 > 0.75: negative reward
    assert gt_team_reward(truth, worse, x_b) == pytest.approx(1 - 1.25 / 0.75)
    assert_allclose(gt_team_reward(truth, np.stack([x_a, truth]), x_b), [5 / 6, 1.0])
    with pytest.raises(ValueError, match='perfect background'):
        gt_team_reward(truth, x_a, truth)
    with pytest.raises(ValueError, match='shapes'):
        gt_team_reward(truth, x_a[:3], x_b)


# ---------------------------------------------------------------------------- eq. 11
def test_gt_difference_rewards_eq9_by_hand():
    r_minus = np.array([0.2, 0.3, 0.5])  # sum 1: c_i = (1 - r_i) / 2
    c = gt_difference_contributions(r_minus)
    assert_allclose(c, [0.4, 0.35, 0.25])
    assert c.sum() == pytest.approx(1.0)
    assert_allclose(gt_difference_rewards(2.0, r_minus), [0.8, 0.7, 0.5])
    assert_allclose(gt_difference_contributions(-r_minus), [0.4, 0.35, 0.25])  # negatives
    assert_allclose(gt_difference_rewards(-1.0, r_minus), [-0.4, -0.35, -0.25])


def test_gt_difference_rewards_degenerate_and_inactive():
    assert_allclose(gt_difference_rewards(0.7, [0.3]), [0.7])                    # one drone
    assert_allclose(gt_difference_contributions([0.4, 0.4, 0.4]), [1 / 3] * 3)   # all equal
    assert_allclose(gt_difference_contributions([0.5, -0.5]), [0.5, 0.5])        # sum 0
    assert_allclose(gt_difference_contributions([0.0, 0.0]), [0.5, 0.5])
    assert_allclose(gt_difference_contributions([0.2, NAN, 0.3, 0.5],
                                                active=[True, False, True, True]),
                    [0.4, 0.0, 0.35, 0.25])
    assert_allclose(gt_difference_rewards(1.0, [0.2, 0.3], active=[False, True]), [0.0, 1.0])
    with pytest.raises(ValueError, match='NaN'):
        gt_difference_contributions([0.2, NAN])


# ------------------------------------------------------------- with the BLUE engine
def test_difference_rewards_from_blue_counterfactuals():
    """One slot end to end: the reward pieces from one factorisation match re-solves."""
    rng = np.random.default_rng(0)
    row, col = np.divmod(np.arange(100), 10)
    coords = np.column_stack([(col + 0.5) * 50.0, (row + 0.5) * 50.0])
    x_b = rng.uniform(5.0, 60.0, 100)
    drone = np.array([0, 1, 2, 0, 1, 2, 0, 1, 2])
    step = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2])
    cells = np.array([5, 50, 95, 6, 51, 94, 16, 51, 84])  # drone 1 re-reads cell 51
    y = x_b[cells] * 0.8
    prev = blue_analysis(x_b, cells[:6], y[:6], coords, 0.3, 0.015).x_a
    groups = newest_groups(drone, step)
    res = blue_analysis(x_b, cells, y, coords, 0.3, 0.015, groups=groups)
    R = team_reward(prev, res.x_a)
    r_minus = team_reward_from_means(prev.mean(), res.counterfactual_means(groups))
    for i, g in enumerate(groups):
        keep = np.setdiff1d(np.arange(cells.size), g)
        again = blue_analysis(x_b, cells[keep], y[keep], coords, 0.3, 0.015).x_a
        assert r_minus[i] == pytest.approx(team_reward(prev, again), rel=1e-6, abs=1e-9)
    rewards = difference_rewards(R, r_minus)
    assert rewards.sum() == pytest.approx(R)
