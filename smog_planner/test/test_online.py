"""online.py: one drone's learner fed state by state; its checkpoint generations."""
import os

import numpy as np
import pytest
import torch

from smog_planner.learning.c51_config import C51Config
from smog_planner.learning.checkpoint import CheckpointError
from smog_planner.learning.learner import Learner
from smog_planner.learning.online import OnlineLearner, generations, resume, team_net

D, A = 6, 5
CFG = C51Config(hidden=(8,), batch_size=4, learning_starts=5, buffer_capacity=100)


def _feed(online, rng, episodes=3, length=6):
    """Synthetic episodes: the drone lands at the last step."""
    for e in range(episodes):
        for t in range(length + 1):
            mask = np.ones(A, bool)
            online.slot(e, t, False, rng.random(D), mask, t < length,
                        None if t == 0 else float(rng.random()), t == length)


def _online(tmp_path, agent=0, every=0, log=None):
    learner = Learner.create(D, A, CFG, seed=1, agents=[agent])
    return OnlineLearner(learner, A - 1, str(tmp_path / f'drone_{agent}'), every,
                         log=log or (lambda s: None))


def test_learns_and_keeps_the_two_newest_generations(tmp_path):
    online = _online(tmp_path, every=5)
    before = [p.detach().clone() for p in online.learner.net.params]
    _feed(online, np.random.default_rng(0))
    lr = online.learner
    assert lr.steps == 18 and lr.net.train_step == 14 and np.isfinite(online.last_loss)
    assert any(not torch.equal(a, b) for a, b in zip(before, lr.net.params))
    gens = generations(str(tmp_path / 'drone_0'))
    assert [os.path.basename(g) for g in gens] == ['step_000000015', 'step_000000010']
    online.save()
    found, state, gen = resume(str(tmp_path / 'drone_0'))
    assert gen.endswith('step_000000018') and state['env_step'] == 18
    for a, b in zip(found.net.params, lr.net.params):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert found.replay.total_added == 18
    # The resumed learner explores as the original would have (RNG states restored).
    obs, mask = np.random.default_rng(5).random((1, D)), np.ones((1, A), bool)
    assert found.act(obs, mask, np.ones(1, bool))[0] == lr.act(obs, mask, np.ones(1, bool))[0]


@pytest.mark.parametrize('damage', ['truncate', 'no_state', 'other_step'])
def test_a_bad_newest_generation_is_refused_and_the_previous_used(tmp_path, damage):
    online = _online(tmp_path, every=9)
    _feed(online, np.random.default_rng(0))
    newest, previous = generations(str(tmp_path / 'drone_0'))
    if damage == 'truncate':
        path = os.path.join(newest, 'checkpoint.pt')
        with open(path, 'r+b') as f:
            f.truncate(os.path.getsize(path) // 2)
    elif damage == 'no_state':
        os.remove(os.path.join(newest, 'learner.json'))
    else:  # a crash between the writes: replay of one step, networks of another
        os.replace(os.path.join(previous, 'replay.npz'), os.path.join(newest, 'replay.npz'))
        previous = None
    said = []
    found = resume(str(tmp_path / 'drone_0'), log=said.append)
    assert said and newest in said[0] and 'refused' in said[0]
    if previous is None:
        assert found is None or found[2] != newest
    else:
        assert found[2] == previous and found[0].steps == 9
    # The learner's own resume sets the refused one aside: it is no longer a generation.
    resume(str(tmp_path / 'drone_0'), log=said.append, set_aside=True)
    assert newest not in generations(str(tmp_path / 'drone_0'))
    assert os.path.isdir(os.path.join(tmp_path / 'drone_0', 'refused_' + os.path.basename(newest)))


def test_a_generation_of_another_mission_is_refused(tmp_path):
    online = _online(tmp_path, every=9)
    _feed(online, np.random.default_rng(0))
    said = []
    assert resume(str(tmp_path / 'drone_0'), dict(obs_dim=D + 1, n_actions=A), said.append) \
        is None
    assert len(said) == 2 and all('obs_dim mismatch' in line for line in said)
    assert resume(str(tmp_path / 'drone_0'), dict(obs_dim=D, agents=[1]), said.append) is None
    assert 'the learner of agent (0,), not [1]' in said[-1]


def test_team_net_stacks_the_drones_rows(tmp_path):
    rows = []
    for agent in range(2):
        online = _online(tmp_path, agent)
        _feed(online, np.random.default_rng(agent))
        online.save()
        rows.append(online.learner.net)
    team = team_net(str(tmp_path))
    assert team.n_agents == 2 and team.agents == (0, 1)
    obs = np.random.default_rng(3).random((2, D)).astype(np.float32)
    q = team.q_values(obs)
    for k, net in enumerate(rows):
        np.testing.assert_allclose(q[k], net.q_values(obs[k:k + 1])[0], rtol=1e-6)
    with pytest.raises(CheckpointError, match='no drone_'):
        team_net(str(tmp_path / 'nothing'))
