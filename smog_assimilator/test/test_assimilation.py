"""Assimilation: slot bookkeeping over blue_analysis and credit, checked by re-solving."""
import numpy as np
import pytest

from smog_assimilator import credit
from smog_assimilator.assimilation import Assimilation, AssimilationConfig
from smog_assimilator.blue import blue_analysis
from smog_common.grid import Grid

GRID = Grid(6, 5, 50.0)
RNG = np.random.default_rng(4)
TRUTH = RNG.uniform(0, 50, GRID.n)
X_B = TRUTH * (1 + 0.3 * np.abs(RNG.standard_normal(GRID.n)))
STEPS = [([0, 7, 29], [True, True, True]), ([3, 7, 20], [True, True, True]),
         ([9, 7, 21], [True, False, True]), ([9, 7, 22], [False, False, True])]


def _run(scheme, bias='over'):
    cfg = AssimilationConfig(alpha=0.3, delta=0.014, scheme=scheme, bias=bias)
    a = Assimilation(X_B, GRID.coords, 3, cfg, truth=TRUTH)
    return cfg, [a.assimilate(t, c, TRUTH[c], s) for t, (c, s) in enumerate(STEPS)]


def _resolve(upto, drop=None):
    """Brute force: BLUE on every reading up to step `upto`, without drone `drop`'s last one."""
    cells = [c for t, (cs, ss) in enumerate(STEPS[:upto + 1])
             for i, (c, s) in enumerate(zip(cs, ss))
             if s and not (t == upto and i == drop)]
    return blue_analysis(X_B, np.array(cells), TRUTH[cells], GRID.coords, 0.3, 0.014).x_a


@pytest.mark.parametrize('bias', ['over', 'under'])
def test_difference_rewards_from_resolves(bias):
    cfg, results = _run('difference', bias)
    assert np.isnan(results[0].team_reward) and not results[0].rewards.any()
    for t in range(1, len(STEPS)):
        prev, now = _resolve(t - 1), _resolve(t)
        np.testing.assert_allclose(results[t].x_a, now, rtol=1e-10, atol=1e-10)
        R = credit.team_reward(prev, now, bias)
        assert results[t].team_reward == pytest.approx(R, rel=1e-10, abs=1e-12)
        sensed = np.array(STEPS[t][1])
        r_minus = [credit.team_reward(prev, _resolve(t, i), bias) if sensed[i] else R
                   for i in range(3)]
        np.testing.assert_allclose(results[t].r_minus, r_minus, rtol=1e-9, atol=1e-12)
        expect = credit.difference_rewards(R, np.array(r_minus), active=sensed)
        np.testing.assert_allclose(results[t].rewards, expect, rtol=1e-8, atol=1e-12)
        assert (results[t].rewards[~sensed] == 0).all()


def test_gt_difference_from_resolves():
    _, results = _run('gt_difference')
    t = 2
    now = _resolve(t)
    R = credit.gt_team_reward(TRUTH, now, X_B)
    assert results[t].team_reward == pytest.approx(R, rel=1e-10)
    r_minus = [credit.gt_team_reward(TRUTH, _resolve(t, i), X_B) if s else R
               for i, s in enumerate(STEPS[t][1])]
    np.testing.assert_allclose(results[t].r_minus, r_minus, rtol=1e-9)


def test_equal_split_and_variance():
    _, results = _run('equal_split')
    r = results[3]
    assert r.rewards[2] == pytest.approx(r.team_reward) and r.rewards[0] == r.rewards[1] == 0
    assert np.all(r.variance >= 0) and r.variance[22] == pytest.approx(0, abs=1e-6)


def test_errors():
    with pytest.raises(ValueError, match='ground truth'):
        Assimilation(X_B, GRID.coords, 3, AssimilationConfig(scheme='gt_equal_split'))
    with pytest.raises(ValueError, match='scheme'):
        AssimilationConfig(scheme='shapley')
    a = Assimilation(X_B, GRID.coords, 3)
    with pytest.raises(ValueError, match='out of order'):
        a.assimilate(1, [0, 1, 2], [1.0, 1.0, 1.0], [True] * 3)


def test_a_refused_step_leaves_the_episode_as_it_was():
    a = Assimilation(X_B, GRID.coords, 3)
    a.assimilate(0, [0, 1, 2], [1.0, 2.0, 3.0], [True] * 3)
    with pytest.raises(ValueError):
        a.assimilate(1, [3, 4, 5], [1.0, float('nan'), 3.0], [True] * 3)
    assert a.step == 0 and a.observed_cells.tolist() == [0, 1, 2]
    assert a.assimilate(1, [3, 4, 5], [1.0, 2.0, 3.0], [True] * 3).step == 1
