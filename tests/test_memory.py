"""20 consecutive episodes, 3 drones and 8 drones: no node's memory grows.

Each node process's resident set (VmRSS of /proc/<pid>/status; pids from Mission.children())
is sampled at every new global state the observer receives; an episode's figure is the
largest sample taken at its states. Sampling follows the mission's progress, not a clock: a
50 ms sampling thread missed whole 8-drone episodes beside a CPU-bound process. A node leaks
if the median over episodes 16-20 exceeds the median over episodes 2-5 (1-based) by more than
the tolerance and keeps growing: each half of that growth (to the median of episodes 9-12,
and from it) is over half the tolerance. A leak grows in both; a one-off step does not (seen
on a loaded machine: one drone's RSS stepped 1.1 MiB between two episodes and stayed flat,
+626 KiB between the windows).

Tolerance, from measurement (this machine, 2 cores, Python 3.11, Fast DDS; budget 600 m, about
8 slots per episode; SMOG_MEMORY_PRINT=1 prints every node's per-episode figures): on the tree
of 15 Dec 2026 every node's RSS creeps up by a few KiB per episode, nearly monotonically
(assimilator 108.6 -> 109.1 MiB over 20 episodes at 8 drones); the growth between the two
medians was +46 to +224 KiB (largest: the assimilator, 8 drones) and the largest jump between
two consecutive episodes 216 KiB (a policy, 8 drones). TOLERANCE_KIB = 512 KiB is over twice
both: it flags a leak of about 37 KiB per episode or more (512 KiB over the 14 episodes between
the windows' middles; ~5 KiB per slot, two or three 100-cell maps kept per slot) and stays
clear of the creep and the allocator's noise; a smaller leak needs a longer run. The
per-episode slope of a least-squares fit is printed too.
"""
from __future__ import annotations

import os
import statistics

import pytest
from mission_harness import Mission, Observer

TOLERANCE_KIB = 512
EPISODES = 20
EARLY = range(1, 5)    # episodes 2-5, 1-based
MID = range(8, 12)     # episodes 9-12
LATE = range(15, 20)   # episodes 16-20


def _rss_kib(pid):
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def _name(pid):
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            args = f.read().split(b'\0')
    except FileNotFoundError:
        return str(pid)
    exe = os.path.basename(args[0].decode()) if args else '?'
    for a in args:
        a = a.decode()
        if a.startswith('__ns:='):
            return f'{a[6:].strip("/")}/{exe}'
        if a.endswith(('/assimilator', '/views', '/drone', '/policy')):
            exe = os.path.basename(a)
    return exe


class Sampler(Observer):
    """The mission's observer, taking each watched node's RSS at every new global state."""

    def __init__(self, n_drones):
        self.pids, self.samples = [], {}   # pid -> episode -> max RSS KiB
        super().__init__(n_drones)

    def watch(self, pids):
        self.samples = {p: {} for p in pids}
        self.pids = list(pids)

    def _add(self, topic, msg):
        super()._add(topic, msg)
        if topic == '/smog/global_state':
            for p in self.pids:
                rss = _rss_kib(p)
                if rss is not None:
                    per = self.samples[p]
                    per[msg.episode] = max(per.get(msg.episode, 0), rss)


@pytest.mark.parametrize('n_drones', [3, 8])
def test_no_node_grows_over_20_episodes(n_drones):
    observer = sampler = Sampler(n_drones)
    mission = Mission(n_drones=n_drones, episodes=EPISODES, seed=4, budget=600.0,
                      time_scale=0.0)
    try:
        observer.wait_for(lambda o: o.get('/smog/global_state'), 120, 'the first state')
        pids = mission.children()
        assert len(pids) == 2 + 2 * n_drones, pids
        names = {p: _name(p) for p in pids}
        sampler.watch(pids)
        rc = mission.wait(600)
    finally:
        mission.kill()
        observer.close()
    assert rc == 0, mission.tail(40)
    episodes = {s.episode for s in observer.get('/smog/global_state') if s.done}
    assert episodes == set(range(EPISODES)), sorted(episodes)
    report, grown = [], []
    for p in pids:
        per = sampler.samples[p]
        early, mid, late = ([per[e] for e in window if e in per] for window in (EARLY, MID, LATE))
        assert min(len(early), len(mid), len(late)) >= 3, (names[p], sorted(per))
        steps = [abs(per[e + 1] - per[e]) for e in range(1, EPISODES - 1)
                 if e in per and e + 1 in per]
        growth = statistics.median(late) - statistics.median(early)
        xs = [e for e in sorted(per) if e >= 1]
        slope = statistics.linear_regression(xs, [per[e] for e in xs]).slope
        halves = (statistics.median(mid) - statistics.median(early),
                  statistics.median(late) - statistics.median(mid))
        report.append(f'{names[p]:>22}: episodes 2-5 median {statistics.median(early) / 1024:7.1f}'
                      f' MiB, 16-20 median {statistics.median(late) / 1024:7.1f} MiB, growth '
                      f'{growth:+7.0f} KiB ({halves[0]:+.0f} then {halves[1]:+.0f}; '
                      f'{slope:+.1f} KiB/episode), largest step between episodes '
                      f'{max(steps, default=0)} KiB')
        if os.environ.get('SMOG_MEMORY_PRINT'):
            report.append('    ' + ' '.join(f'{e}:{per[e]}' for e in sorted(per)))
        if growth > TOLERANCE_KIB and min(halves) > TOLERANCE_KIB / 2:
            grown.append(names[p])
    print(f'\n{n_drones} drones, {EPISODES} episodes, RSS per node:\n' + '\n'.join(report))
    assert not grown, f'memory grew by more than {TOLERANCE_KIB} KiB, and kept growing: ' \
        f'{grown}\n' + \
        '\n'.join(report)
