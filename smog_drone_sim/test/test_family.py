import numpy as np
import pytest

from smog_drone_sim.family import (
    SPLITS,
    episode_plumes,
    family_plume,
    family_seeds,
    family_spec,
    random_plume,
)
from smog_drone_sim.plume import fft07_surrogate
from smog_drone_sim.scenario import scenario_from


def test_plumes_are_fixed_by_their_seed_and_differ_between_seeds():
    a, b = random_plume(7), random_plume(7)
    np.testing.assert_array_equal(a.truth, b.truth)
    assert not np.array_equal(random_plume(8).truth, a.truth)
    assert a.grid == fft07_surrogate().grid


def test_every_plume_is_on_the_grid_and_in_the_stated_ranges():
    for split in SPLITS:
        for k in range(len(family_seeds(split))):
            t = family_plume(split, k).truth
            assert 30.0 - 1e-3 <= t.max() <= 500.0 + 1e-3
            assert (t > 0.01 * t.max()).mean() >= 0.15 - 1e-9
            assert (t >= 0).all()


def test_splits_are_disjoint_and_their_plumes_distinct():
    train, held = set(family_seeds('train')), set(family_seeds('heldout'))
    assert not train & held
    maps = {family_plume(s, k).truth.tobytes() for s in SPLITS
            for k in range(len(family_seeds(s)))}
    assert len(maps) == len(train) + len(held)


def test_the_family_varies_what_a_planner_could_memorise():
    peaks = [int(np.argmax(family_plume('train', k).truth)) for k in range(200)]
    assert len(set(peaks)) > 40       # the hottest cell is all over the grid
    winds = {round(random_plume(s).metadata['wind']['direction_deg']) // 90 for s in range(40)}
    assert winds == {0, 1, 2, 3}


@pytest.mark.parametrize('spec, name', [('plume:3', 'plume-3'), ('plume:train:3', 'plume-train-3'),
                                        ('plume:heldout:0', 'plume-heldout-0')])
def test_scenario_specs(spec, name):
    sc = scenario_from(spec)
    assert sc.name == name
    assert family_spec('train', 3) == 'plume:train:3'


@pytest.mark.parametrize('spec', ['plume:', 'plume:x', 'plume:train:200', 'plume:test:1',
                                  'plume:heldout:-1', 'plume:1:2:3', 'plume:-4'])
def test_bad_specs_are_refused_with_the_expected_form(spec):
    with pytest.raises(ValueError, match='plume:'):
        scenario_from(spec)


def test_episode_plumes_draw_training_plumes_per_episode_deterministically():
    f, g = episode_plumes('plume:train', 0), episode_plumes('plume:train', 0)
    names = [f(e).name for e in range(50)]
    assert names == [g(e).name for e in range(50)]
    assert len(set(names)) > 30
    assert all(n.startswith('plume-train-') for n in names)
    assert [episode_plumes('plume:train', 1)(e).name for e in range(50)] != names
    assert episode_plumes('', 0) is None and episode_plumes('plume:3', 0) is None
