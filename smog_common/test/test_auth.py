"""Signed messages (auth.py): every forgery is refused on its own, the genuine message is not."""
import copy
import math

import numpy as np
import pytest

from smog_common import keystore as ks
from smog_common.auth import Signer, Verifier, canonical
from smog_msgs.msg import GlobalState, Observation, PollutionMap, Waypoint


@pytest.fixture(scope='module')
def store(tmp_path_factory):
    root = str(tmp_path_factory.mktemp('ks') / 'keys')
    ks.create(root, 2, mission='m')
    trust = ks.load_trust(root)
    return root, trust


def _signer(store, identity):
    root, trust = store
    return Signer(identity, trust.mission, ks.load_private_key(root, identity, trust))


def _waypoint(**over):
    w = Waypoint(drone_id='drone_0', episode=1, step=2, cell=33, land=False)
    for k, v in over.items():
        setattr(w, k, v)
    return w


def _state():
    m = PollutionMap(width=10, height=10, resolution=50.0, quantity='concentration', unit='ppm')
    m.data = np.linspace(0, 1, 100, dtype=np.float32).tolist()
    s = GlobalState(episode=0, step=3, drone_ids=['drone_0', 'drone_1'], budgets=[10.0, 20.5],
                    active=[True, False], lost=[False, True], analysis=m,
                    variance=copy.deepcopy(m), done=False)
    s.header.frame_id = 'map'
    return s


def test_a_signed_message_verifies_and_its_repeat_too(store):
    v = Verifier(store[1])
    w = _signer(store, '/drone_0/policy').sign('/drone_0/waypoint', _waypoint())
    assert len(w.auth.signature) == 64 and w.auth.signer == '/drone_0/policy'
    assert v.judge('/drone_0/waypoint', w).accepted
    assert v.judge('/drone_0/waypoint', w).accepted   # a re-send: the same message


@pytest.mark.parametrize('change', ['cell', 'episode', 'land', 'seq', 'mission', 'stamp'])
def test_any_change_after_signing_breaks_the_signature(store, change):
    v = Verifier(store[1])
    w = _signer(store, '/drone_0/policy').sign('/drone_0/waypoint', _waypoint())
    # Judged genuine first: its signature stands for the same bytes only (auth._GOOD).
    assert Verifier(store[1]).judge('/drone_0/waypoint', w).accepted
    if change == 'cell':
        w.cell = 34
    elif change == 'episode':
        w.episode = 2
    elif change == 'land':
        w.land = True
    elif change == 'seq':
        w.auth.seq += 1
    elif change == 'mission':
        w.auth.mission = 'other'
    else:
        w.header.stamp.nanosec = 1
    verdict = v.judge('/drone_0/waypoint', w)
    assert verdict.kind == 'unauthenticated', verdict


def test_unsigned_unknown_unauthorised_and_foreign_signers_are_refused(store, tmp_path):
    v = Verifier(store[1])
    assert v.judge('/drone_0/waypoint', _waypoint()).reason == 'unsigned'
    # drone_1's policy may not steer drone_0, nor the drone steer itself.
    for identity in ('/drone_1/policy', '/drone_0/drone', '/views'):
        w = _signer(store, identity).sign('/drone_0/waypoint', _waypoint())
        verdict = v.judge('/drone_0/waypoint', w)
        assert verdict.kind == 'unauthenticated' and 'may not publish' in verdict.reason
    # Signed for the right topic, replayed on another one.
    w = _signer(store, '/drone_0/policy').sign('/drone_0/waypoint', _waypoint())
    assert v.judge('/drone_1/waypoint', w).kind == 'unauthenticated'
    # A name forger with a key of its own; another mission's genuine node.
    other = str(tmp_path / 'other')
    ks.create(other, 2, mission='m')          # same mission name, other keys
    t2 = ks.load_trust(other)
    forged = Signer('/drone_0/policy', 'm', ks.load_private_key(other, '/drone_0/policy', t2))
    verdict = v.judge('/drone_0/waypoint', forged.sign('/drone_0/waypoint', _waypoint()))
    assert verdict.kind == 'unauthenticated' and 'does not verify' in verdict.reason
    ks.create(str(tmp_path / 'o2'), 2, mission='m2')
    t3 = ks.load_trust(str(tmp_path / 'o2'))
    genuine_elsewhere = Signer('/drone_0/policy', 'm2', ks.load_private_key(
        str(tmp_path / 'o2'), '/drone_0/policy', t3))
    verdict = v.judge('/drone_0/waypoint',
                      genuine_elsewhere.sign('/drone_0/waypoint', _waypoint()))
    assert verdict.kind == 'unauthenticated' and "mission 'm2'" in verdict.reason
    w = _signer(store, '/drone_0/policy').sign('/drone_0/waypoint', _waypoint())
    w.auth.signer = '/nobody'
    assert 'no identity' in v.judge('/drone_0/waypoint', w).reason


def test_an_older_message_of_a_signer_is_a_replay_and_the_genuine_flow_goes_on(store):
    v, s = Verifier(store[1]), _signer(store, '/drone_0/policy')
    old = s.sign('/drone_0/waypoint', _waypoint(step=2))
    new = s.sign('/drone_0/waypoint', _waypoint(step=3))
    assert new.auth.seq > old.auth.seq
    assert v.judge('/drone_0/waypoint', new).accepted
    v.taken('/drone_0/waypoint', new)
    assert v.judge('/drone_0/waypoint', old).kind == 'replayed'
    assert v.judge('/drone_0/waypoint', new).accepted


def test_a_signed_message_judged_but_not_taken_makes_no_replay(store):
    """An insider's later-signed message refused for its content must not make the genuine
    earlier-signed one (and its re-sends) a replay: only a taken message moves the signer on."""
    v, s = Verifier(store[1]), _signer(store, '/drone_0/policy')
    genuine = s.sign('/drone_0/waypoint', _waypoint(step=2))
    forged = s.sign('/drone_0/waypoint', _waypoint(step=2, cell=99))
    assert v.judge('/drone_0/waypoint', forged).accepted   # signed: content is the node's
    assert v.judge('/drone_0/waypoint', genuine).accepted
    v.taken('/drone_0/waypoint', genuine)
    assert v.judge('/drone_0/waypoint', genuine).accepted   # its re-send


def test_a_restarted_signer_counts_on_above_what_it_signed(store):
    first = _signer(store, '/drone_0/policy').sign('/drone_0/waypoint', _waypoint())
    again = _signer(store, '/drone_0/policy').sign('/drone_0/waypoint', _waypoint())
    assert again.auth.seq > first.auth.seq


def test_a_state_with_maps_verifies_after_a_round_trip_through_cdr(store):
    from rclpy.serialization import deserialize_message, serialize_message
    v = Verifier(store[1])
    s = _signer(store, '/assimilator').sign('/smog/global_state', _state())
    back = deserialize_message(serialize_message(s), GlobalState)
    assert v.judge('/smog/global_state', back).accepted
    back.analysis.data[7] += 1.0
    assert v.judge('/smog/global_state', back).kind == 'unauthenticated'


def test_canonical_bytes_do_not_depend_on_how_a_value_was_given():
    # float32 data given as doubles or as float32; NaN readings; lists or arrays.
    a = Observation(drone_id='drone_0', ppm=math.nan, budget_remaining=10.0)
    b = Observation(drone_id='drone_0', ppm=float('nan'), budget_remaining=10)
    assert canonical('/t', a) == canonical('/t', b)
    m1 = PollutionMap(width=2, height=1)
    m1.data = [0.1, 0.2]
    m2 = PollutionMap(width=2, height=1)
    m2.data = np.array([0.1, 0.2], np.float32)
    assert canonical('/t', m1) == canonical('/t', m2)
    # ... and do depend on the topic and the type.
    assert canonical('/t', m1) != canonical('/u', m1)
    assert canonical('/t', Waypoint()) != canonical('/t', Observation())
