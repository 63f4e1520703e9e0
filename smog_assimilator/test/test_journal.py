"""The assimilator's journal: exact round trip, and a damaged tail detected and set aside."""
import math
import os

import pytest

from smog_assimilator.journal import Journal, JournalError, read


def _write(path, n=3):
    j = Journal(path)
    j.write('begin', episode=0, start=[3, 4], evaluation=False)
    for t in range(n):
        j.write('obs', o=['drone_0', 0, t, 3 + t, 0.1 + t / 3, 1900.0 - t, False])
    j.write('obs', o=['drone_1', 0, 0, 4, math.nan, 0.0, True])
    j.sync()
    j.close()


def test_records_come_back_exactly(tmp_path):
    path = str(tmp_path / 'j' / 'journal')
    _write(path)
    rec = read(path)
    assert rec.corrupt_bytes == 0 and rec.reason == '' and rec.good_bytes == os.path.getsize(path)
    assert [r['k'] for r in rec.records] == ['begin', 'obs', 'obs', 'obs', 'obs']
    assert rec.records[2]['o'][4] == 0.1 + 1 / 3     # floats round-trip bit for bit
    assert math.isnan(rec.records[4]['o'][4])
    j = Journal(path)                               # reopened: appends after what it holds
    assert len(j.recovered.records) == 5
    j.write('close', episode=0, step=0)
    j.close()
    assert [r['k'] for r in read(path).records][-1] == 'close'


@pytest.mark.parametrize('damage, reason', [
    (lambda b: b[:-7], 'cut short'),                                   # torn last write
    (lambda b: b.replace(b'"drone_0",0,1', b'"drone_0",0,7'), 'checksum'),  # flipped bits
    (lambda b: b + b'garbage\n', 'record 6'),
    (lambda b: b + b'00000000 \n', 'record 6'),
])
def test_a_damaged_tail_is_set_aside_and_the_good_records_kept(tmp_path, damage, reason):
    path = str(tmp_path / 'journal')
    _write(path)
    with open(path, 'rb') as f:
        good = f.read()
    with open(path, 'wb') as f:
        f.write(damage(good))
    rec = read(path)
    assert reason in rec.reason and rec.corrupt_bytes > 0
    kept = len(rec.records)
    j = Journal(path)
    assert len(j.recovered.records) == kept and os.path.getsize(path) == rec.good_bytes
    assert os.path.getsize(path + '.corrupt') == rec.corrupt_bytes
    j.write('close', episode=0, step=0)
    j.close()
    after = read(path)
    assert after.reason == '' and len(after.records) == kept + 1


def test_missing_journal_is_empty_and_unwritable_is_an_error(tmp_path):
    assert read(str(tmp_path / 'none')).records == []
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    with pytest.raises(JournalError, match='journal'):
        Journal(str(blocker / 'journal'))
