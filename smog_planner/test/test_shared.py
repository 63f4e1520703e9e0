"""One policy for the policy nodes of a process (shared.py): each slot planned once, and
exactly what the policy alone plans."""
import numpy as np

from smog_planner.env import SmogParallelEnv
from smog_planner.planners.policies import make_policy
from smog_planner.planners.shared import SharedPolicies, SharedPolicy, view_key
from smog_planner.planners.team_view import view_from_env


class Counting:
    name, needs_background = 'counting', True

    def __init__(self, policy):
        self.policy, self.calls = policy, 0

    def joint_actions(self, view):
        self.calls += 1
        return self.policy.joint_actions(view)


def test_equal_views_are_planned_once_and_as_the_policy_alone_plans():
    env = SmogParallelEnv(n_drones=4, seed=1)
    env.reset(seed=2)
    alone = make_policy('greedy_variance_per_m', alpha=0.3, delta=0.014)
    inner = Counting(make_policy('greedy_variance_per_m', alpha=0.3, delta=0.014))
    shared = SharedPolicy(inner)
    while env.agents:
        # Each node builds its own view from the same state: equal, not the same object.
        views = [view_from_env(env) for _ in range(4)]
        joints = [shared.joint_actions(v) for v in views]
        assert all(np.array_equal(j, alone.joint_actions(views[0])) for j in joints)
        joints[0][:] = -1   # a node's copy is its own
        assert (shared.joint_actions(views[1]) >= 0).all()
        env.step({a: int(joints[1][i]) for i, a in enumerate(env.possible_agents)
                  if a in env.agents})
    assert inner.calls == env.step_count   # once a slot


def test_a_view_that_differs_anywhere_is_planned_anew():
    env = SmogParallelEnv(n_drones=3, seed=1)
    env.reset(seed=0)
    v = view_from_env(env)
    other = view_from_env(env, episode=1)
    assert view_key(v) == view_key(view_from_env(env)) and view_key(v) != view_key(other)
    inner = Counting(make_policy('random', seed=0))
    shared = SharedPolicy(inner)
    shared.joint_actions(v)
    shared.joint_actions(other)
    assert inner.calls == 2


def test_one_shared_policy_per_mode_and_settings():
    policies = SharedPolicies()
    a = policies('greedy_variance_per_m', alpha=0.3, delta=0.014)
    assert policies('greedy_variance_per_m', delta=0.014, alpha=0.3) is a
    assert policies('greedy_variance_per_m', alpha=0.5, delta=0.014) is not a
    assert (a.name, a.needs_background) == ('greedy_variance_per_m', True)


def test_a_shared_learned_policy_is_fitted_to_the_grid_like_its_own():
    """What the policy node does at start (PolicyParams.fit reads the policy's learner)."""
    import os

    from smog_planner.params import PolicyParams
    shipped = os.path.join(os.path.dirname(__file__), '..', 'checkpoints',
                           'da-iql-cells-3x2000.pt')
    p = PolicyParams(mode='greedy', checkpoint=shipped, grid_width=20, grid_height=15,
                     resolution=30.0)
    shared = p.fit(SharedPolicies()('greedy', **p.policy_kwargs()))
    assert shared.learner.n_actions == 20 * 15 + 1
