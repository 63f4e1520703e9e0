"""Signed protocol messages: who sent a message, proven, on any middleware.

Every protocol message carries an `auth` field (smog_msgs/Auth): signer, mission, sequence
number and an Ed25519 signature (libsodium's, by PyNaCl). The signature covers
`canonical(topic, msg)`: the topic, the message type, every field but `auth` in declaration
order (nested messages in place), then auth's signer, mission and sequence number; strings
and sequences with their lengths, numbers little-endian. Not the CDR bytes: CDR leaves its
alignment padding unset (equal messages serialize differently), so a receiver could not
re-create what was signed; the canonical form is the same on every middleware and for a
recording read back offline.

A receiver (`Verifier.judge`) refuses, before any other check, a message that is unsigned,
of another mission, from an identity the trust file does not know or does not allow on the
topic, altered (the signature does not verify), or older than the newest it took from that
signer on that topic (`replayed`). Each refusal stands alone: the genuine messages beside a
forger's are taken as if it were not there.
"""
from __future__ import annotations

import hashlib
import importlib
import operator
import struct
import time
from collections import OrderedDict

import numpy as np
from nacl.exceptions import BadSignatureError
from rosidl_parser import definition as d

from .diagnostics import Verdict
from .keystore import Trust

# (struct code, numpy dtype) of the basic types the messages use.
_BASIC = {'float': ('f', '<f4'), 'double': ('d', '<f8'), 'boolean': ('?', '?'),
          'octet': ('c', 'u1'), 'uint8': ('B', 'u1'), 'int8': ('b', 'i1'),
          'uint16': ('H', '<u2'), 'int16': ('h', '<i2'), 'uint32': ('I', '<u4'),
          'int32': ('i', '<i4'), 'uint64': ('Q', '<u8'), 'int64': ('q', '<i8')}
_COUNT = struct.Struct('<I')
_PLANS: dict = {}   # (message class, field left out) -> its encoder


def _text(out: bytearray, s: str) -> None:
    b = s.encode('utf-8')
    out += _COUNT.pack(len(b))
    out += b


def _array(name: str):
    dtype = _BASIC[name][1]

    def encode(out, v):
        a = np.frombuffer(bytes(v), 'u1') if isinstance(v, (bytes, bytearray)) else \
            np.asarray(v, dtype)
        out += _COUNT.pack(a.size)
        out += a.astype(dtype, copy=False).tobytes()
    return encode


def _sequence(t):
    """encode(out, value) of a sequence (or array) field of rosidl type t."""
    inner = t.value_type
    if isinstance(inner, d.BasicType):
        return _array(inner.typename)
    one = _text if isinstance(inner, (d.AbstractString, d.AbstractWString)) else \
        (lambda out, m: plan(type(m))(out, m))

    def encode(out, v):
        out += _COUNT.pack(len(v))
        for item in v:
            one(out, item)
    return encode


def _steps(cls, skip: str, prefix: str, steps: list, run: list) -> None:
    """Append to `steps` the encoders of cls's fields (but `skip`), nested messages flattened
    into dotted paths from the top message; run: the (struct codes, paths) not yet packed."""
    for name, t in zip(cls.get_fields_and_field_types(), cls.SLOT_TYPES):
        if name == skip:
            continue
        # The slot itself, not its property: the value as the message holds it.
        path = prefix + (f'_{name}' if f'_{name}' in cls.__slots__ else name)
        if isinstance(t, d.BasicType):
            run.append((_BASIC[t.typename][0], path))
            continue
        if isinstance(t, d.NamespacedType):
            module = importlib.import_module('.'.join(t.namespaces))
            _steps(getattr(module, t.name), '', path + '.', steps, run)
            continue
        _flush(steps, run)
        encode = _text if isinstance(t, (d.AbstractString, d.AbstractWString)) else _sequence(t)
        steps.append(lambda out, m, enc=encode, get=operator.attrgetter(path): enc(out, get(m)))


def _flush(steps: list, run: list) -> None:
    if run:
        pack = struct.Struct('<' + ''.join(c for c, _ in run)).pack
        get = operator.attrgetter(*(p for _, p in run))
        steps.append((lambda out, m: out.extend(pack(get(m)))) if len(run) == 1 else
                     (lambda out, m: out.extend(pack(*get(m)))))
        run.clear()


def plan(cls, skip: str = ''):
    """encode(out, msg) of a message class: every field but `skip`, in declaration order,
    nested messages in place, each run of basic scalars one little-endian struct. Made once
    per class: it runs for every message signed or checked."""
    key = (cls, skip)
    if key not in _PLANS:
        steps, run = [], []
        _steps(cls, skip, '', steps, run)
        _flush(steps, run)

        def encode(out, m):
            for step in steps:
                step(out, m)
        _PLANS[key] = encode
    return _PLANS[key]


def _type_name(msg) -> str:
    m = type(msg).__module__.split('.')   # e.g. smog_msgs.msg._waypoint
    return f'{m[0]}/{m[1]}/{type(msg).__name__}'


def canonical(topic: str, msg) -> bytes:
    """What a signature covers: topic, type, every field of `msg` but auth, then auth but its
    signature."""
    out = bytearray()
    _text(out, topic)
    _text(out, _type_name(msg))
    plan(type(msg), skip='auth')(out, msg)
    plan(type(msg.auth), skip='signature')(out, msg.auth)
    return bytes(out)


class Signer:
    """Signs messages as one identity of one mission."""

    def __init__(self, identity: str, mission: str, key):
        """key: the identity's nacl SigningKey (keystore.load_private_key)."""
        self.identity, self.mission, self.key = identity, mission, key
        self.seq = 0
        self.signed = 0   # messages signed, for /diagnostics

    def sign(self, topic: str, msg):
        """Fill msg.auth (in place) for `topic`; returns msg."""
        # From the wall clock: a restarted signer goes on above what it signed before.
        self.seq = max(self.seq + 1, time.time_ns())
        a = msg.auth
        a.signer, a.mission, a.seq, a.signature = self.identity, self.mission, self.seq, b''
        a.signature = self.key.sign(canonical(topic, msg)).signature
        self.signed += 1
        return msg


# The signatures this process found good lately, (public key, signature) -> a digest of what
# they signed: every node of a composed fleet checks each global state, and the first one's
# check stands for the rest (the same bytes under the same signature). A few suffice: the
# nodes check a message within moments of each other.
_GOOD: OrderedDict = OrderedDict()
_GOOD_MAX = 64


def _verifies(key, signed: bytes, signature: bytes) -> bool:
    memo, digest = (bytes(key), signature), hashlib.blake2b(signed, digest_size=32).digest()
    if _GOOD.get(memo) == digest:
        return True
    try:
        key.verify(signed, signature)
    except (BadSignatureError, ValueError):   # ValueError: not 64 bytes
        return False
    _GOOD[memo] = digest
    if len(_GOOD) > _GOOD_MAX:
        _GOOD.popitem(last=False)
    return True


class Verifier:
    """Judges the auth field of messages taken from topics, against a trust file."""

    def __init__(self, trust: Trust):
        self.trust = trust
        self.newest: dict = {}   # (signer, topic) -> newest sequence number taken

    def judge(self, topic: str, msg) -> Verdict:
        """The verdict on a message's proof of sender; it changes nothing (see taken)."""
        a, trust = msg.auth, self.trust
        if len(a.signature) == 0:
            return Verdict('unauthenticated', 'unsigned')
        if a.mission != trust.mission:
            return Verdict('unauthenticated', f'signed for mission {a.mission!r}, not this '
                           f'one ({trust.mission!r})')
        if a.signer not in trust.keys:
            return Verdict('unauthenticated', f'signer {a.signer!r} is no identity of the '
                           'mission')
        if not trust.may_publish(a.signer, topic):
            return Verdict('unauthenticated', f'{a.signer} may not publish on {topic} '
                           f'(only {trust.allowed_publishers(topic)} may)')
        if not _verifies(trust.keys[a.signer], canonical(topic, msg), bytes(a.signature)):
            return Verdict('unauthenticated', f'the signature of {a.signer} does not verify '
                           '(altered, or signed with another key)')
        key = (a.signer, topic)
        if a.seq < self.newest.get(key, 0):
            return Verdict('replayed', f'{a.signer} sequence {a.seq}, older than the '
                           f'{self.newest[key]} already taken on {topic}')
        return Verdict('accepted')

    def taken(self, topic: str, msg) -> None:
        """A message judged accepted was taken (its content too): older ones of its signer on
        the topic are replays from now on. Only once taken: a signed message refused for its
        content (a faulty insider's) must not make the genuine one it came before a replay."""
        key = (msg.auth.signer, topic)
        self.newest[key] = max(self.newest.get(key, 0), msg.auth.seq)
