import numpy as np
import pytest

from smog_drone_sim.sensor import Sensor

TRUTH = np.array([0.0, 1.0, 10.0, 300.0])


def test_noiseless_reads_truth():
    s = Sensor(TRUTH)
    assert s.v0 == 0.0
    assert s.read(3) == 300.0 and isinstance(s.read(3), float)
    np.testing.assert_array_equal(s.read([0, 2, 2]), [0.0, 10.0, 10.0])


def test_noise_deterministic_for_seed_and_clipped():
    a = Sensor(TRUTH, noise_std=2.0, seed=7)
    b = Sensor(TRUTH, noise_std=2.0, seed=7)
    ra = np.array([a.read(np.arange(4)) for _ in range(5)])
    rb = np.array([b.read(np.arange(4)) for _ in range(5)])
    np.testing.assert_array_equal(ra, rb)
    other = Sensor(TRUTH, 2.0, seed=8).read(np.tile(np.arange(4), 5)).reshape(5, 4)
    assert not np.array_equal(ra, other)
    assert np.all(ra >= 0.0)
    assert a.v0 == 4.0


def test_noise_std():
    s = Sensor(np.full(1, 100.0), noise_std=3.0, seed=1)
    y = s.read(np.zeros(20000, dtype=int))
    assert y.std() == pytest.approx(3.0, rel=0.03)
    assert y.mean() == pytest.approx(100.0, abs=0.1)


@pytest.mark.parametrize('cells,exc', [(4, ValueError), (-1, ValueError), (1.0, TypeError)])
def test_bad_cells(cells, exc):
    with pytest.raises(exc):
        Sensor(TRUTH).read(cells)


def test_bad_construction():
    with pytest.raises(ValueError):
        Sensor([-1.0, 2.0])
    with pytest.raises(ValueError):
        Sensor(TRUTH, noise_std=-0.1)
