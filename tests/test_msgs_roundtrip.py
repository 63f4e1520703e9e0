"""Two processes exchange every smog_msgs message over Fast DDS; compare field by field."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from msg_fixtures import build_messages, to_dict

ROLES = Path(__file__).parent / 'roles'


def _diff(a, b, path=''):
    """First difference between two nested values, as 'path: a != b', or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return f'{path}: fields {sorted(a)} != {sorted(b)}'
        return next((d for k in a if (d := _diff(a[k], b[k], f'{path}.{k}'))), None)
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f'{path}: length {len(a)} != {len(b)}'
        return next((d for i, (x, y) in enumerate(zip(a, b)) if (d := _diff(x, y, f'{path}[{i}]'))),
                    None)
    return None if (a == b and type(a) is type(b)) else f'{path}: {a!r} != {b!r}'


@pytest.fixture(scope='module')
def received(tmp_path_factory):
    out = tmp_path_factory.mktemp('roundtrip') / 'received.json'
    env = dict(os.environ)
    talker = subprocess.Popen([sys.executable, str(ROLES / 'msg_talker.py')], env=env,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert talker.stdout.readline().strip() == 'talker: published'
        listener = subprocess.run([sys.executable, str(ROLES / 'msg_listener.py'), str(out), '30'],
                                  env=env, capture_output=True, text=True, timeout=60)
        assert listener.returncode == 0, listener.stderr
    finally:
        talker.stdin.close()
        assert talker.wait(timeout=20) == 0
    return json.loads(out.read_text())


@pytest.mark.parametrize('topic', sorted(build_messages()))
def test_message_survives_the_wire(received, topic):
    sent = to_dict(build_messages()[topic])
    assert _diff(sent, received[topic], topic) is None, _diff(sent, received[topic], topic)


def test_large_map_values(received):
    data = received['pollution_map']['data']
    assert len(data) == 10_000
    expected = build_messages()['pollution_map'].data
    assert data[0] == expected[0] and data[9_999] == expected[9_999] and data[0] != data[1]
    assert 0.0 < max(data) <= 300.0


def test_fixtures_are_not_defaults():
    # Guards the comparison against passing trivially on default-constructed messages.
    for topic, msg in build_messages().items():
        default = to_dict(type(msg)())
        populated = to_dict(msg)
        same = [k for k in populated if populated[k] == default[k]]
        assert not same, f'{topic}: fields left at default {same}'


def test_diff_reports_mismatch():
    assert _diff({'a': [1.0, 2.0]}, {'a': [1.0, 2.5]}) == '.a[1]: 2.0 != 2.5'
    assert _diff({'a': 1}, {'a': 1.0}) is not None
