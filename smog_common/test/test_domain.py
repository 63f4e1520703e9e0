"""domain.claim_domain: ids held exclusively by live processes, freed when they end."""
import subprocess
import sys

import pytest

from smog_common import domain

_CLAIM = ('import sys; from smog_common import domain; domain.FIRST, domain.LAST = 1, 3; '
          'print(domain.claim_domain(sys.argv[1]), flush=True); sys.stdin.read()')


def _holder(lock_dir):
    """A process that claims a domain and holds it until its stdin closes; (process, id)."""
    p = subprocess.Popen([sys.executable, '-c', _CLAIM, str(lock_dir)], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    return p, int(line) if line.strip().isdigit() else line


def _end(p):
    p.stdin.close()
    p.wait(30)


def test_live_processes_hold_distinct_domains_and_an_ended_ones_is_free_again(tmp_path):
    held = [_holder(tmp_path) for _ in range(3)]
    try:
        assert sorted(d for _, d in held) == [1, 2, 3]
        _end(held[1][0])
        again = _holder(tmp_path)
        held.append(again)
        assert again[1] == held[1][1]   # the only one free
    finally:
        for p, _ in held:
            if p.poll() is None:
                _end(p)


def test_all_taken_is_a_clear_error(tmp_path, monkeypatch):
    holders = [_holder(tmp_path) for _ in range(3)]
    try:
        monkeypatch.setattr(domain, '_held', {})
        monkeypatch.setattr(domain, 'FIRST', 1)
        monkeypatch.setattr(domain, 'LAST', 3)
        with pytest.raises(RuntimeError, match='set ROS_DOMAIN_ID yourself'):
            domain.claim_domain(str(tmp_path))
    finally:
        for p, _ in holders:
            _end(p)


def test_a_process_keeps_the_domain_it_holds(tmp_path, monkeypatch):
    monkeypatch.setattr(domain, '_held', {})
    first = domain.claim_domain(str(tmp_path))
    assert domain.claim_domain(str(tmp_path)) == first
    domain._held[first].close()
