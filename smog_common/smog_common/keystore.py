"""The mission keystore: one Ed25519 identity per node and the trust file that says which
identity may publish on which protocol topic (in the spirit of `ros2 security
create_keystore` / `create_enclave`, for middlewares without DDS Security).

    python -m smog_common.keystore create DIR --drones 3 [--mission NAME]
    python -m smog_common.keystore show DIR

Layout of DIR:

    trust.json           the mission id and, per identity, its public key and its topics
    keys/<identity>.key  the identity's private key (PEM, PKCS#8), readable by its owner only

An identity is a node's fully qualified name (`/assimilator`, `/drone_0/drone`,
`/drone_0/policy`); listeners (`/views`, `/recorder`) have keys and no topics. A node needs
its own key and the trust file; an offline verifier of recordings needs the trust file only.
One keystore is one mission: its id is in every signature, so nothing of another mission's
traffic is accepted. Key files are written and read by `cryptography` (PKCS#8, as OpenSSL
reads them); signing and verifying are libsodium's (PyNaCl), about 2.4x faster at verifying
here than OpenSSL's, which every message of the protocol pays.
"""
from __future__ import annotations

import argparse
import base64
import json
import os
import stat
import sys
import uuid
from dataclasses import dataclass

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from nacl.signing import SigningKey, VerifyKey

from . import topics
from .atomic import write_atomic
from .mission import drone_ids

FORMAT = 'smog-keystore/1'
TRUST_FILE = 'trust.json'
KEYS_DIR = 'keys'
# Where a node looks when its `keystore` parameter is '' (as ROS_SECURITY_KEYSTORE does).
KEYSTORE_ENV = 'SMOG_KEYSTORE'
ASSIMILATOR = '/assimilator'
LISTENERS = ('/views', '/recorder')
ASSIMILATOR_TOPICS = (topics.EPISODE_START, topics.GLOBAL_STATE, topics.REWARDS,
                      topics.BACKGROUND, topics.ANALYSIS, topics.VARIANCE)


class KeystoreError(ValueError):
    """A keystore that cannot be used: the message names the file and what is wrong."""


def vehicle(drone: str) -> str:
    """The identity of drone i's vehicle node (the simulated drone or the MAVLink bridge)."""
    return f'/{drone}/drone'


def policy(drone: str) -> str:
    return f'/{drone}/policy'


def mission_identities(n_drones: int) -> dict:
    """identity -> the topics it may publish on, for the mission's launch file."""
    out = {ASSIMILATOR: list(ASSIMILATOR_TOPICS)}
    for d in drone_ids(n_drones):
        out[vehicle(d)] = [f'/{d}/{topics.OBSERVATION}', f'/{d}/{topics.DRONE_STATUS}']
        out[policy(d)] = [f'/{d}/{topics.WAYPOINT}']
    out.update({name: [] for name in LISTENERS})
    return out


def key_file(root: str, identity: str) -> str:
    return os.path.join(root, KEYS_DIR, identity.strip('/').replace('/', '.') + '.key')


def _b64(raw: bytes) -> str:
    return base64.b64encode(raw).decode('ascii')


def create(root: str, n_drones: int, mission: str = '', identities: dict | None = None) -> str:
    """Make a keystore in `root` (new or empty) for a mission of n_drones; its mission id."""
    if n_drones < 1:
        raise KeystoreError(f'a mission needs at least one drone, got --drones {n_drones}')
    if os.path.exists(root) and os.listdir(root):
        raise KeystoreError(f'{root} is not empty: a keystore is made in a new folder (its '
                            'keys would be replaced)')
    mission = mission or uuid.uuid4().hex
    identities = identities or mission_identities(n_drones)
    os.makedirs(os.path.join(root, KEYS_DIR), mode=0o700, exist_ok=True)
    os.chmod(os.path.join(root, KEYS_DIR), 0o700)
    trust = {'format': FORMAT, 'mission': mission, 'identities': {}}
    for identity, speaks in identities.items():
        key = Ed25519PrivateKey.generate()
        pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
        path = key_file(root, identity)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, 'wb') as f:
            f.write(pem)
        public = key.public_key().public_bytes(serialization.Encoding.Raw,
                                               serialization.PublicFormat.Raw)
        trust['identities'][identity] = {'public_key': _b64(public), 'topics': sorted(speaks)}
    write_atomic(os.path.join(root, TRUST_FILE), json.dumps(trust, indent=1) + '\n')
    return mission


@dataclass(frozen=True)
class Trust:
    """The trust file: the mission id, every identity's public key and topics."""

    mission: str
    keys: dict      # identity -> its public key (nacl VerifyKey)
    topics: dict    # identity -> frozenset of the topics it may publish on
    path: str = ''

    def may_publish(self, identity: str, topic: str) -> bool:
        return topic in self.topics.get(identity, ())

    def allowed_publishers(self, topic: str) -> list:
        return sorted(i for i, t in self.topics.items() if topic in t)


def load_trust(root: str) -> Trust:
    path = os.path.join(root, TRUST_FILE)
    if not os.path.isdir(root):
        raise KeystoreError(f'keystore {root!r} does not exist (make one: python -m '
                            'smog_common.keystore create DIR --drones N)')
    try:
        with open(path) as f:
            data = json.load(f)
    except FileNotFoundError:
        raise KeystoreError(f'{path} is missing: {root} is no keystore') from None
    except (OSError, ValueError) as e:
        raise KeystoreError(f'{path} cannot be read: {e}') from None
    if not isinstance(data, dict) or data.get('format') != FORMAT:
        raise KeystoreError(f'{path} is not a {FORMAT} trust file')
    keys, speaks = {}, {}
    try:
        for identity, entry in data['identities'].items():
            keys[identity] = VerifyKey(base64.b64decode(entry['public_key'], validate=True))
            speaks[identity] = frozenset(entry['topics'])
        mission = str(data['mission'])
    except (KeyError, TypeError, AttributeError, ValueError) as e:
        raise KeystoreError(f'{path}: malformed entry ({type(e).__name__}: {e})') from None
    if not mission:
        raise KeystoreError(f'{path}: no mission id')
    return Trust(mission, keys, speaks, path)


def load_private_key(root: str, identity: str, trust: Trust) -> SigningKey:
    """The identity's private key, refused when missing, readable by others, or not the key
    the trust file names."""
    path = key_file(root, identity)
    if identity not in trust.keys:
        raise KeystoreError(f'{trust.path} has no identity {identity!r} (it has '
                            f'{sorted(trust.keys)})')
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise KeystoreError(f'the key of {identity} is missing: {path}') from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeystoreError(f'{path} is open to other users (mode {stat.filemode(mode)}): a '
                            f'private key must be its owner\'s only (chmod 600 {path})')
    try:
        with open(path, 'rb') as f:
            key = serialization.load_pem_private_key(f.read(), password=None)
    except (OSError, ValueError, TypeError) as e:
        raise KeystoreError(f'{path} is no readable private key: {e}') from None
    if not isinstance(key, Ed25519PrivateKey):
        raise KeystoreError(f'{path} is not an Ed25519 key')
    signing = SigningKey(key.private_bytes(serialization.Encoding.Raw,
                                           serialization.PrivateFormat.Raw,
                                           serialization.NoEncryption()))
    if signing.verify_key != trust.keys[identity]:
        raise KeystoreError(f'{path} is not the key {trust.path} names for {identity}')
    return signing


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='python -m smog_common.keystore',
                                     description='The mission keystore (docs/security.md).')
    sub = parser.add_subparsers(dest='command', required=True)
    c = sub.add_parser('create', help='make a keystore for a mission')
    c.add_argument('dir')
    c.add_argument('--drones', type=int, required=True, help='drones of the mission')
    c.add_argument('--mission', default='', help='the mission id (default: a random one)')
    s = sub.add_parser('show', help='list the identities of a keystore and their topics')
    s.add_argument('dir')
    a = parser.parse_args(argv)
    try:
        if a.command == 'create':
            mission = create(a.dir, a.drones, a.mission)
            print(f'keystore {a.dir}: mission {mission}, {len(mission_identities(a.drones))} '
                  'identities')
        else:
            trust = load_trust(a.dir)
            print(f'mission {trust.mission}')
            for identity in sorted(trust.keys):
                print(f'  {identity}: {", ".join(sorted(trust.topics[identity])) or "(listens)"}')
    except KeystoreError as e:
        print(f'keystore: error: {e}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
