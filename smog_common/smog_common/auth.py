"""Signed protocol messages: who sent a message, proven, on any middleware.

Every protocol message carries an `auth` field (smog_msgs/Auth): signer, mission, sequence
number and an Ed25519 signature. The signature covers `canonical(topic, msg)`: the topic, the
message type and every field but the signature itself, in declaration order, each in a fixed
little-endian form. Not the CDR bytes: CDR leaves its alignment padding unset (equal messages
serialize differently), so a receiver could not re-create what was signed; the canonical form
is the same on every middleware and for a recording read back offline.

A receiver (`Verifier.judge`) refuses, before any other check, a message that is unsigned,
of another mission, from an identity the trust file does not know or does not allow on the
topic, altered (the signature does not verify), or older than the newest it took from that
signer on that topic (`replayed`). Each refusal stands alone: the genuine messages beside a
forger's are taken as if it were not there.
"""
from __future__ import annotations

import struct
import time

import numpy as np
from cryptography.exceptions import InvalidSignature
from rosidl_parser import definition as d

from .diagnostics import Verdict
from .keystore import Trust

# (struct code, numpy dtype) of the basic types the messages use.
_BASIC = {'float': ('<f', '<f4'), 'double': ('<d', '<f8'), 'boolean': ('<?', '?'),
          'octet': ('<B', 'u1'), 'uint8': ('<B', 'u1'), 'int8': ('<b', 'i1'),
          'uint16': ('<H', '<u2'), 'int16': ('<h', '<i2'), 'uint32': ('<I', '<u4'),
          'int32': ('<i', '<i4'), 'uint64': ('<Q', '<u8'), 'int64': ('<q', '<i8')}
_COUNT = struct.Struct('<I')
_FIELDS: dict = {}   # message class -> its (field name, encoder) list


def _text(out: bytearray, s: str) -> None:
    b = s.encode('utf-8')
    out += _COUNT.pack(len(b))
    out += b


def _basic(name: str):
    code, _ = _BASIC[name]
    pack = struct.Struct(code).pack
    if name == 'octet':
        return lambda out, v: out.extend(bytes(v))
    return lambda out, v: out.extend(pack(v))


def _array(name: str):
    _, dtype = _BASIC[name]

    def encode(out, v):
        a = np.frombuffer(bytes(v), 'u1') if isinstance(v, (bytes, bytearray)) else \
            np.asarray(v, dtype)
        out += _COUNT.pack(a.size)
        out += a.astype(dtype, copy=False).tobytes()
    return encode


def _encoder(t):
    if isinstance(t, d.BasicType):
        return _basic(t.typename)
    if isinstance(t, (d.AbstractString, d.AbstractWString)):
        return _text
    if isinstance(t, d.NamespacedType):
        return _message
    if isinstance(t, d.AbstractNestedType):
        inner = t.value_type
        if isinstance(inner, d.BasicType):
            return _array(inner.typename)
        one = _encoder(inner)

        def encode(out, v):
            out += _COUNT.pack(len(v))
            for item in v:
                one(out, item)
        return encode
    raise TypeError(f'no canonical encoding for {t!r}')


def _fields(cls):
    if cls not in _FIELDS:
        names = list(cls.get_fields_and_field_types())
        _FIELDS[cls] = [(n, _encoder(t)) for n, t in zip(names, cls.SLOT_TYPES)]
    return _FIELDS[cls]


def _message(out: bytearray, msg, skip: str = '') -> None:
    for name, encode in _fields(type(msg)):
        if name != skip:
            encode(out, getattr(msg, name))


def _type_name(msg) -> str:
    m = type(msg).__module__.split('.')   # e.g. smog_msgs.msg._waypoint
    return f'{m[0]}/{m[1]}/{type(msg).__name__}'


def canonical(topic: str, msg) -> bytes:
    """What a signature covers: topic, type and every field of `msg` but auth.signature."""
    out = bytearray()
    _text(out, topic)
    _text(out, _type_name(msg))
    for name, encode in _fields(type(msg)):
        if name == 'auth':
            _message(out, msg.auth, skip='signature')
        else:
            encode(out, getattr(msg, name))
    return bytes(out)


class Signer:
    """Signs messages as one identity of one mission."""

    def __init__(self, identity: str, mission: str, key):
        self.identity, self.mission, self.key = identity, mission, key
        self.seq = 0
        self.signed = 0   # messages signed, for /diagnostics

    def sign(self, topic: str, msg):
        """Fill msg.auth (in place) for `topic`; returns msg."""
        # From the wall clock: a restarted signer goes on above what it signed before.
        self.seq = max(self.seq + 1, time.time_ns())
        a = msg.auth
        a.signer, a.mission, a.seq, a.signature = self.identity, self.mission, self.seq, b''
        a.signature = self.key.sign(canonical(topic, msg))
        self.signed += 1
        return msg


class Verifier:
    """Judges the auth field of messages taken from topics, against a trust file."""

    def __init__(self, trust: Trust):
        self.trust = trust
        self.newest: dict = {}   # (signer, topic) -> newest sequence number taken

    def judge(self, topic: str, msg) -> Verdict:
        a, trust = msg.auth, self.trust
        if len(a.signature) == 0:
            return Verdict('unauthenticated', 'unsigned')
        if a.mission != trust.mission:
            return Verdict('unauthenticated', f'signed for mission {a.mission!r}, not this '
                           f'one ({trust.mission!r})')
        if a.signer not in trust.keys:
            return Verdict('unauthenticated', f'signer {a.signer!r} is no identity of the '
                           'mission')
        if not trust.may_speak(a.signer, topic):
            return Verdict('unauthenticated', f'{a.signer} may not publish on {topic} '
                           f'(only {trust.speakers(topic)} may)')
        try:
            trust.keys[a.signer].verify(bytes(a.signature), canonical(topic, msg))
        except InvalidSignature:
            return Verdict('unauthenticated', f'the signature of {a.signer} does not verify '
                           '(altered, or signed with another key)')
        key = (a.signer, topic)
        if a.seq < self.newest.get(key, 0):
            return Verdict('replayed', f'{a.signer} sequence {a.seq}, older than the '
                           f'{self.newest[key]} already taken on {topic}')
        self.newest[key] = a.seq
        return Verdict('accepted')
