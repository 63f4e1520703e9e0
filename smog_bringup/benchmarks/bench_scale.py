"""bench-scale: slots per second and peak memory of missions at field scale, over ROS 2 and
in-process on the same episodes, measured in one run.

    python smog_bringup/benchmarks/bench_scale.py [--episodes 6] [--quick]

(`make bench-scale` also prints bench_blue.py's per-slot table: BLUE at n = 1e4 cells with
~1e3 readings, SequentialBlue against the re-solve.)

Each row is the real mission (the launch file: a process per node up to 8 drones, the
composed fleet of fleet_node.py above, and both at 8 drones, the reference), flown by the
default planner (greedy_variance_per_m) with drones as fast as possible and security on;
slots/s counts the global states from the first slot's to the last as an observer receives
them (bench_ros.py's measure). Memory is the mission's peak total proportional set size
(PSS: shared pages split among the processes that map them, so a process per node is not
charged its libraries N times), sampled every 0.2 s over the launch runner's process tree.
The in-process side plays the same start cells with the same policy in SmogParallelEnv; its
memory is the peak of what it allocates (tracemalloc, numpy included).
"""
import argparse
import os
import threading
import time
import tracemalloc

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import bench_ros  # noqa: E402  (this folder's: the mission flown and its slots timed)

from smog_bringup.runner import isolate_ros_graph  # noqa: E402
from smog_common.mission import MissionConfig  # noqa: E402
from smog_planner.env import SmogParallelEnv  # noqa: E402
from smog_planner.planners.policies import make_policy, run_episode  # noqa: E402

MODE = 'greedy_variance_per_m'
# (drones, grid width, height, resolution m, fleet, budget m)
FULL = [(3, 10, 10, 50.0, 'processes', 2000.0), (8, 10, 10, 50.0, 'processes', 2000.0),
        (8, 10, 10, 50.0, 'composed', 2000.0), (16, 10, 10, 50.0, 'composed', 2000.0),
        (32, 10, 10, 50.0, 'composed', 2000.0), (8, 50, 50, 20.0, 'composed', 2000.0),
        (8, 100, 100, 20.0, 'processes', 2000.0), (8, 100, 100, 20.0, 'composed', 2000.0)]
QUICK = [(3, 10, 10, 50.0, 'processes', 500.0), (16, 10, 10, 50.0, 'composed', 500.0),
         (8, 30, 30, 20.0, 'composed', 300.0)]
GOALS = {(32, 10, 10): 20.0, (8, 100, 100): 5.0}   # slots/s over ROS (the issue's)
MEMORY_GOAL_MB = 3000.0


def _tree(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in os.listdir(f'/proc/{p}/task'):
                with open(f'/proc/{p}/task/{task}/children') as f:
                    todo += [int(c) for c in f.read().split()]
        except OSError:
            pass
    return out


def _pss_mb(pids) -> float:
    total = 0
    for p in pids:
        try:
            with open(f'/proc/{p}/smaps_rollup') as f:
                total += sum(int(line.split()[1]) for line in f if line.startswith('Pss:'))
        except OSError:   # it ended meanwhile
            pass
    return total / 1024.0


class PeakMemory:
    """The peak PSS of the processes under this process's children, sampled in a thread."""

    def __init__(self, period_s=0.2):
        self.peak, self._stop = 0.0, threading.Event()
        self._thread = threading.Thread(target=self._run, args=(period_s,), daemon=True)

    def _run(self, period_s):
        me = os.getpid()
        while not self._stop.wait(period_s):
            pids = [p for p in _tree(me) if p != me]
            self.peak = max(self.peak, _pss_mb(pids))

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def ros_run(n, width, height, resolution, fleet, budget, episodes, seed):
    with PeakMemory() as memory:
        slots, elapsed, _, starts = bench_ros.ros_run(
            n, episodes, seed, what='bench-scale', fleet=fleet, mode=MODE, budget=budget,
            views='false', grid_width=width, grid_height=height, resolution=resolution)
    return slots, elapsed, memory.peak, starts


def env_run(n, width, height, resolution, budget, seed, starts):
    """(slots, seconds, peak MB): timed first, then played again under tracemalloc (which
    slows every allocation down) for its memory."""
    config = MissionConfig(n_drones=n, budgets=budget, seed=seed, grid_width=width,
                           grid_height=height, resolution=resolution)

    def play():
        env = SmogParallelEnv(config=config)
        policy = make_policy(MODE, alpha=config.alpha, delta=config.delta)
        t0 = time.perf_counter()
        steps = sum(run_episode(env, policy, seed, episode=e, options={'start_cells': cells})
                    ['steps'] for e, cells in enumerate(starts))
        return steps, time.perf_counter() - t0

    steps, seconds = play()
    tracemalloc.start()
    play()
    peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
    tracemalloc.stop()
    return steps, seconds, peak


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--episodes', type=int, default=6,
                    help='episodes a row (a 32-drone episode is ~1 s over ROS: fewer are noise)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--quick', action='store_true',
                    help='CI size: one episode of 3, 16 drones and a 30 x 30 grid, short budgets')
    a = ap.parse_args(argv)
    rows, episodes = (QUICK, 1) if a.quick else (FULL, a.episodes)
    isolate_ros_graph(os.environ)
    print(f'bench-scale{" (quick)" if a.quick else ""}: {episodes} episode(s) each, {MODE}, '
          'drones as fast as possible, security on, Fast DDS on loopback, '
          f'{os.cpu_count()} CPUs')
    head = (f'{"drones":>6} {"grid":>9} {"fleet":>9} {"budget":>7} | {"slots":>5} '
            f'{"ROS slots/s":>11} {"ROS MB":>7} | {"env slots/s":>11} {"env MB":>7} | goal')
    print(head)
    print('-' * len(head))
    for n, w, h, res, fleet, budget in rows:
        slots, elapsed, ros_mb, starts = ros_run(n, w, h, res, fleet, budget, episodes, a.seed)
        env_slots, env_s, env_mb = env_run(n, w, h, res, budget, a.seed, starts)
        if env_slots != slots:   # same starts, same policy, same science
            raise SystemExit(f'bench-scale: {n} drones on {w} x {h}: {env_slots} env slots but '
                             f'{slots} over ROS')
        rate = (slots - 1) / elapsed
        goal = GOALS.get((n, w, h))
        verdict = '' if goal is None else \
            f'>= {goal:g} slots/s: {"met" if rate >= goal else "MISSED"}'
        if (n, w, h) == (8, 100, 100):
            verdict += f', <= {MEMORY_GOAL_MB:g} MB: ' \
                       f'{"met" if ros_mb <= MEMORY_GOAL_MB else "MISSED"}'
        print(f'{n:6d} {f"{w}x{h}@{res:g}":>9} {fleet:>9} {budget:7g} | {slots:5d} '
              f'{rate:11.1f} {ros_mb:7.0f} | {env_slots / env_s:11.1f} {env_mb:7.0f} | '
              f'{verdict}')


if __name__ == '__main__':
    main()
