"""The mission keystore: create, load, and a clear error for each way it can be unusable."""
import json
import os

import pytest

from smog_common import keystore as ks


def test_create_makes_a_key_per_node_and_a_trust_file_of_who_speaks_where(tmp_path):
    root = str(tmp_path / 'keys')
    mission = ks.create(root, 2, mission='field-day')
    assert mission == 'field-day'
    trust = ks.load_trust(root)
    assert trust.mission == 'field-day'
    assert sorted(trust.keys) == sorted(['/assimilator', '/drone_0/drone', '/drone_0/policy',
                                         '/drone_1/drone', '/drone_1/policy', '/views',
                                         '/recorder'])
    assert trust.allowed_publishers('/drone_1/waypoint') == ['/drone_1/policy']
    assert trust.allowed_publishers('/drone_0/observation') == ['/drone_0/drone']
    assert trust.allowed_publishers('/smog/global_state') == ['/assimilator']
    assert trust.topics['/views'] == frozenset()
    for identity in trust.keys:
        path = ks.key_file(root, identity)
        assert os.stat(path).st_mode & 0o777 == 0o600, path
        ks.load_private_key(root, identity, trust)
    assert os.stat(os.path.join(root, 'keys')).st_mode & 0o777 == 0o700


def test_two_keystores_have_different_missions_and_keys(tmp_path):
    a, b = str(tmp_path / 'a'), str(tmp_path / 'b')
    ks.create(a, 1)
    ks.create(b, 1)
    ta, tb = ks.load_trust(a), ks.load_trust(b)
    assert ta.mission != tb.mission
    assert bytes(ta.keys['/assimilator']) != bytes(tb.keys['/assimilator'])


def test_create_refuses_a_folder_that_is_not_empty_and_no_drones(tmp_path):
    (tmp_path / 'x').write_text('mine')
    with pytest.raises(ks.KeystoreError, match='not empty'):
        ks.create(str(tmp_path), 1)
    with pytest.raises(ks.KeystoreError, match='at least one drone'):
        ks.create(str(tmp_path / 'new'), 0)


def test_a_missing_keystore_or_trust_file_names_what_is_missing(tmp_path):
    with pytest.raises(ks.KeystoreError, match='does not exist'):
        ks.load_trust(str(tmp_path / 'nowhere'))
    with pytest.raises(ks.KeystoreError, match='trust.json is missing'):
        ks.load_trust(str(tmp_path))
    (tmp_path / 'trust.json').write_text('{"format": "other"}')
    with pytest.raises(ks.KeystoreError, match='not a smog-keystore/1 trust file'):
        ks.load_trust(str(tmp_path))
    (tmp_path / 'trust.json').write_text(json.dumps(
        {'format': ks.FORMAT, 'mission': 'm', 'identities': {'/a': {'public_key': '!!'}}}))
    with pytest.raises(ks.KeystoreError, match='malformed entry'):
        ks.load_trust(str(tmp_path))


def test_a_private_key_open_to_others_missing_or_foreign_is_refused_naming_the_file(tmp_path):
    root = str(tmp_path / 'k')
    ks.create(root, 1)
    trust = ks.load_trust(root)
    path = ks.key_file(root, '/drone_0/policy')
    os.chmod(path, 0o644)
    with pytest.raises(ks.KeystoreError, match=f'{path} is open to other users.*chmod 600'):
        ks.load_private_key(root, '/drone_0/policy', trust)
    os.chmod(path, 0o600)
    # Another identity's key in its place: not the key the trust file names.
    os.replace(ks.key_file(root, '/drone_0/drone'), path)
    with pytest.raises(ks.KeystoreError, match='is not the key'):
        ks.load_private_key(root, '/drone_0/policy', trust)
    with pytest.raises(ks.KeystoreError, match='key of /drone_0/drone is missing'):
        ks.load_private_key(root, '/drone_0/drone', trust)
    with pytest.raises(ks.KeystoreError, match="no identity '/drone_5/policy'"):
        ks.load_private_key(root, '/drone_5/policy', trust)


def test_the_command_line_creates_and_shows(tmp_path, capsys):
    root = str(tmp_path / 'k')
    assert ks.main(['create', root, '--drones', '3', '--mission', 'm1']) == 0
    assert 'mission m1, 9 identities' in capsys.readouterr().out
    assert ks.main(['show', root]) == 0
    out = capsys.readouterr().out
    assert '/drone_2/policy: /drone_2/waypoint' in out and '/views: (listens)' in out
    assert ks.main(['create', root, '--drones', '3']) == 2
    assert 'not empty' in capsys.readouterr().err
