"""The assimilator's durable journal: every accepted observation and every protocol decision,
append-only, so that a restarted assimilator rebuilds the same state (the same analysis, bit
for bit: BLUE is deterministic in its inputs) and the mission goes on.

One record per line, `<crc32 of the JSON, 8 hex digits> <JSON>`. Floats are written by
`repr` (exact round trip; NaN as NaN). Records are buffered and flushed to disk (fsync)
before the slot they belong to is assimilated. A line that is cut short or fails its
checksum ends the readable journal: it and everything after it are set aside in
`<path>.corrupt`, reported, and the state of the last good record is used.

Record kinds (field `k`):
    begin  episode, start cells, evaluation   an episode starts
    obs    the ObservationIn fields            an accepted observation
    skip   drone ids                           overdue drones skipped for the slot
    lost   drone ids                           drones marked lost
    close  episode, step                       the slot is assimilated
"""
from __future__ import annotations

import json
import os
import zlib
from dataclasses import dataclass


class JournalError(ValueError):
    """A journal that cannot be opened or written, or that is another mission's."""


@dataclass(frozen=True)
class Recovered:
    records: list           # the good records, in order
    good_bytes: int
    corrupt_bytes: int      # set aside after the last good record
    reason: str = ''        # why the readable journal ended early ('' = it did not)


def _line(record: dict) -> bytes:
    body = json.dumps(record, separators=(',', ':'))
    return f'{zlib.crc32(body.encode()):08x} {body}\n'.encode()


def read(path: str) -> Recovered:
    """The good records of a journal (none if it does not exist)."""
    try:
        with open(path, 'rb') as f:
            data = f.read()
    except FileNotFoundError:
        return Recovered([], 0, 0)
    records, pos, reason = [], 0, ''
    while pos < len(data):
        end = data.find(b'\n', pos)
        if end < 0:
            reason = f'record {len(records) + 1} is cut short (no end of line)'
            break
        line = data[pos:end]
        crc, _, body = line.partition(b' ')
        try:
            if int(crc, 16) != zlib.crc32(body):
                raise ValueError('checksum mismatch')
            record = json.loads(body)
            if not isinstance(record, dict) or 'k' not in record:
                raise ValueError('not a journal record')
        except ValueError as e:
            reason = f'record {len(records) + 1}: {e}'
            break
        records.append(record)
        pos = end + 1
    return Recovered(records, pos, len(data) - pos, reason)


class Journal:
    """Appends records to `path`, after recovering what it already holds."""

    def __init__(self, path: str):
        self.path = path
        try:
            self.recovered = read(path)
            if self.recovered.corrupt_bytes:
                with open(path, 'rb') as f:
                    f.seek(self.recovered.good_bytes)
                    tail = f.read()
                with open(path + '.corrupt', 'ab') as f:
                    f.write(tail)
                os.truncate(path, self.recovered.good_bytes)
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            self._file = open(path, 'ab')
        except OSError as e:
            raise JournalError(f'journal {path}: {e}') from None

    def write(self, kind: str, **fields) -> None:
        self._file.write(_line({'k': kind, **fields}))

    def sync(self) -> None:
        """Make everything written so far durable (before the slot is assimilated)."""
        try:
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as e:
            raise JournalError(f'journal {self.path}: {e}') from None

    def close(self) -> None:
        if not self._file.closed:
            self.sync()
            self._file.close()
