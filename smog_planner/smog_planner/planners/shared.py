"""One policy for all the policy nodes of a process (a composed fleet), each slot planned once.

Every policy node computes the whole team's joint action from the global state and flies its
own entry of it (so that drones choosing in turn agree without talking). In one process, N
nodes with the same mode and settings would compute the same joint action N times: at 32
drones that is 32 x 6 ms of greedy per slot. A policy is a function of the TeamView (its
randomness is seeded by the view's episode and step), so the nodes share one, and it answers
a view equal to the last one it planned with that plan.
"""
from __future__ import annotations

import hashlib

import numpy as np

from .policies import make_policy
from .team_view import Policy, TeamView

_ARRAYS = ('cells', 'budgets', 'active', 'action_mask', 'x_a', 'variance', 'x_b',
           'observed_cells')


def view_key(view: TeamView) -> bytes:
    """A digest of everything a policy may read in the view."""
    h = hashlib.blake2b(repr((view.grid, view.episode, view.step)).encode(), digest_size=16)
    for name in _ARRAYS:
        a = getattr(view, name)
        h.update(b'-' if a is None else np.ascontiguousarray(a).data)
    return h.digest()


class SharedPolicy(Policy):
    """A policy whose plan for the last view it saw is reused for an equal view."""

    def __init__(self, policy: Policy):
        self.policy = policy
        self.name, self.needs_background = policy.name, policy.needs_background
        self._last = (None, None)   # (view_key, joint action)

    def joint_actions(self, view: TeamView) -> np.ndarray:
        key = view_key(view)
        if key != self._last[0]:
            self._last = (key, np.asarray(self.policy.joint_actions(view)))
        return self._last[1].copy()

    def __getattr__(self, name):   # the rest of the policy's (a learner's, e.g.), as it is
        return getattr(self.policy, name)


class SharedPolicies:
    """make_policy for the nodes of one process: one SharedPolicy per mode and settings."""

    def __init__(self):
        self._made: dict = {}

    def __call__(self, name: str, **kwargs) -> Policy:
        key = (name, tuple(sorted(kwargs.items())))
        if key not in self._made:
            self._made[key] = SharedPolicy(make_policy(name, **kwargs))
        return self._made[key]
