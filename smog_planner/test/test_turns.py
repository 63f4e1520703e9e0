"""turns.py: which state a drone's online learner answers when (states in order after their
start and reward; a cell-feature learner after its teammates' picks), without ROS."""
import numpy as np

from smog_common.grid import Grid
from smog_common.state_form import StateIn
from smog_planner.planners.features import CellFeatures
from smog_planner.planners.team_view import view_from_state, view_observations
from smog_planner.turns import SlotPairing, TurnTaking

GRID = Grid(3, 3, 50.0)
IDS = ('drone_0', 'drone_1', 'drone_2')
X_B = np.linspace(1.0, 9.0, GRID.n)
LAND = GRID.n
FEATURES = CellFeatures(0.3, 0.014)


def state(episode, step, cells=(0, 4, 8), active=(True,) * 3):
    active = np.array(active, bool)
    rng = np.random.default_rng([episode, step])
    return StateIn(episode, step, IDS, GRID.centre(np.array(cells)),
                   np.full(3, 500.0 - 50 * step), active, GRID, GRID,
                   rng.uniform(0, 10, GRID.n), rng.uniform(0, 1, GRID.n), not active.any())


def view(s):
    return view_from_state(s.grid, s.episode, s.step, s.cells, s.budgets, s.active, s.x_a,
                           s.variance, x_b=X_B)


class Online:
    """An OnlineLearner's interface, recording what it is fed."""

    def __init__(self, events):
        self.events, self.fed = events, []

    def slot(self, e, t, evaluation, obs, mask, active, reward, done, act_obs=None):
        self.events.append(('slot', e, t))
        self.fed.append(dict(obs=obs, mask=mask, active=active, reward=reward, act_obs=act_obs))
        return None if done or not active else 10 * t + 1

    def save(self):
        self.events.append(('save',))


class Learner:
    """A learner_factory.DroneLearner's interface: rewards divided by 4."""

    def __init__(self, events, features):
        self.online, self.features = Online(events), features

    def reward_scale(self, x_b):
        assert x_b is X_B
        return 4.0


def turns(drone, features=None):
    events, warned = [], []

    def make(grid, n, i, ids):
        events.append(('make', grid, n, i, ids))
        return Learner(events, features)

    t = TurnTaking(drone, make, lambda s, a: events.append(('fly', s.episode, s.step, a)),
                   lambda e, t: events.append(('status', e, t)), warned.append)
    return t, events, warned


def first_state(drone, s, features=FEATURES):
    """The turns of `drone` once training episode 0 has started and its state s is in."""
    t, events, warned = turns(drone, features)
    t.pairing.start(0, False)
    t.pairing.state(0, 0, (s, ()))
    return t, events, warned


def test_states_are_answered_in_order_once_their_start_and_reward_are_in():
    t, events, _ = turns('drone_1')
    s0, s1 = state(0, 0), state(0, 1, cells=(1, 5, 7))
    t.pairing.state(0, 1, (s1, ()))
    t.pairing.state(0, 0, (s0, ()))
    assert t.advance(None) == [] and events == []   # no learner before the background
    assert t.advance(X_B) == [] and events == []    # nor before the episode's kind is known
    t.pairing.start(0, False)
    t.advance(X_B)
    assert events == [('make', GRID, 3, 1, IDS), ('slot', 0, 0), ('fly', 0, 0, 1),
                      ('status', 0, 0)]               # step 1 waits for its reward
    t.pairing.reward(0, 1, 3.0)
    t.advance(X_B)
    assert events[4:] == [('slot', 0, 1), ('fly', 0, 1, 11), ('status', 0, 1)]
    fed = t.learner.online.fed
    assert [f['reward'] for f in fed] == [None, 0.75]  # divided by the learner's scale
    for f, s in zip(fed, (s0, s1)):
        np.testing.assert_array_equal(f['obs'], view_observations(view(s))[1])
        np.testing.assert_array_equal(f['mask'], view(s).action_mask[1])
        assert f['active'] is True and f['act_obs'] is None
    # An evaluation episode's first state: the learner is kept before its status is said.
    t.pairing.start(1, True)
    t.pairing.state(1, 0, (state(1, 0), ()))
    t.advance(X_B)
    assert events[7:] == [('slot', 1, 0), ('fly', 1, 0, 1), ('save',), ('status', 1, 0)]
    assert sum(e[0] == 'make' for e in events) == 1


def test_a_drone_that_does_not_fly_sends_no_waypoint():
    t, events, _ = first_state('drone_2', state(0, 0, active=(True, True, False)), None)
    t.advance(X_B)
    assert events[1:] == [('slot', 0, 0), ('status', 0, 0)]


def test_states_whose_reward_never_came_are_dropped_newest_first():
    t, events, _ = turns('drone_0')
    t.pairing.start(0, False)
    for step in (0, 2, 3):
        t.pairing.state(0, step, (state(0, step), ()))
    assert t.advance(X_B) == []                    # step 2's reward may still come
    t.pairing.start(1, False)
    t.pairing.state(1, 0, (state(1, 0), ()))
    assert t.advance(X_B) == [(0, 3), (0, 2)]
    assert [e for e in events if e[0] == 'slot'] == [('slot', 0, 0), ('slot', 1, 0)]
    assert t.advance(X_B) == [] and t.pairing.dropped == []


def test_a_cell_feature_learner_chooses_after_the_drones_before_it():
    s = state(0, 0)
    t, events, _ = first_state('drone_2', s)
    t.pick(0, 2, 'drone_0', 3)                      # a pick of a later slot: kept for it
    t.advance(X_B)
    assert [e[0] for e in events] == ['make'] and t.held is not None
    t.pick(0, 1, 'drone_0', 1)
    t.advance(X_B)
    assert [e[0] for e in events] == ['make']       # drone_1's pick has not come
    t.pick(0, 1, 'drone_1', 5)
    t.pick(0, 1, 'drone_1', 2)                      # another copy of the key: the first counts
    t.advance(X_B)
    assert events[1:] == [('slot', 0, 0), ('fly', 0, 0, 1), ('status', 0, 0)]
    fed = t.learner.online.fed[0]
    np.testing.assert_array_equal(fed['obs'], FEATURES(view(s))[2])
    np.testing.assert_array_equal(fed['act_obs'], FEATURES(view(s), np.array([1, 5]))[2])
    assert not np.array_equal(fed['act_obs'], fed['obs'])
    assert t.held is None and t.picks == {(0, 2, 'drone_0'): 3}


def test_the_first_drone_and_landed_teammates_are_not_waited_for():
    first, events, _ = first_state('drone_0', state(0, 0))
    first.advance(X_B)
    assert events[1:] == [('slot', 0, 0), ('fly', 0, 0, 1), ('status', 0, 0)]
    fed = first.learner.online.fed[0]
    assert fed['act_obs'] is fed['obs']
    s = state(0, 0, active=(False, True, True))
    last, events, _ = first_state('drone_2', s)
    last.pick(0, 1, 'drone_1', 2)
    last.advance(X_B)
    np.testing.assert_array_equal(last.learner.online.fed[0]['act_obs'],
                                  FEATURES(view(s), np.array([LAND, 2]))[2])


def test_a_teammate_pick_that_never_comes_counts_as_landing_once_a_newer_state_is_in():
    s0 = state(0, 0)
    t, events, warned = first_state('drone_1', s0)
    t.advance(X_B)
    assert t.held is not None and not warned
    t.pairing.state(0, 1, (state(0, 1, cells=(1, 5, 7)), ()))   # not ready: no reward yet
    t.advance(X_B)
    assert warned == ["episode 0 step 0: no waypoint from ['drone_0'] before a newer state: "
                      'chose as if they landed']
    assert events[1:] == [('slot', 0, 0), ('fly', 0, 0, 1), ('status', 0, 0)]
    np.testing.assert_array_equal(t.learner.online.fed[0]['act_obs'],
                                  FEATURES(view(s0), np.array([LAND]))[1])


def test_picks_before_are_the_earlier_drones_actions_land_for_those_not_active():
    t, _, _ = turns('drone_2')
    s = state(0, 0, active=(True, False, True))
    assert len(t.picks_before(s, 0)) == 0            # the first drone waits for no one
    assert t.picks_before(s, 2) is None              # drone_0's pick has not come
    t.pick(0, 1, 'drone_0', 7)
    np.testing.assert_array_equal(t.picks_before(s, 2), [7, LAND])


def test_slot_pairing_orders_states_rewards_and_starts():
    p = SlotPairing()
    p.state(0, 1, 'b')
    p.state(0, 0, 'a')
    assert list(p.ready()) == []                   # the episode's kind is not known yet
    p.start(0, False)
    assert list(p.ready()) == [(0, 0, False, None, 'a')]   # step 1 waits for its reward
    p.reward(0, 2, -0.5)                           # early reward of a later step: kept
    p.reward(0, 1, 0.25)
    assert list(p.ready()) == [(0, 1, False, 0.25, 'b')]
    p.state(0, 2, 'c')
    assert list(p.ready()) == [(0, 2, False, -0.5, 'c')]
    # An evaluation episode needs no rewards.
    p.start(1, True)
    p.state(1, 0, 'd')
    p.state(1, 1, 'e')
    assert [x[:4] for x in p.ready()] == [(1, 0, True, None), (1, 1, True, None)]
    # A training state whose reward never came, once a later episode's state is in.
    p.start(2, False)
    p.state(2, 3, 'f')
    p.state(3, 0, 'g')
    p.start(3, False)
    assert list(p.ready()) == [(3, 0, False, None, 'g')] and p.dropped == [(2, 3)]
    assert set(p.evaluation) == {3} and not p.rewards   # nothing of old episodes is kept
