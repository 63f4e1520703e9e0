"""bench-ros: slots per second of the mission over ROS 2 (Fast DDS, loopback) against the
in-process env on the same episodes, measured in one run.

    python smog_bringup/benchmarks/bench_ros.py [--episodes 5] [--n-drones 3] [--quick]

The ROS side is the real mission (launch runner, one process per node, drones as fast as
possible, random navigation); slots/s counts global states from the first to the last
received by an observer node. The in-process side plays the same start cells and policy.
"""
import argparse
import os
import time

import rclpy

from smog_bringup.runner import fly_or_exit, isolate_ros_graph
from smog_msgs.msg import EpisodeStart, GlobalState
from smog_planner.env import SmogParallelEnv
from smog_planner.policies import RandomNavigation, run_episode


def ros_run(n_drones, episodes, seed):
    states, starts = [], []
    rclpy.init()
    wall = fly_or_exit(
        {'n_drones': n_drones, 'mode': 'random', 'episodes': episodes, 'seed': seed,
         'viewers': 1}, timeout=600, what='bench-ros',
        observe=[(GlobalState, '/smog/global_state',
                  lambda m: states.append((time.perf_counter(), m.episode, m.step))),
                 (EpisodeStart, '/smog/episode_start',
                  lambda m: starts.append(list(m.start_cells)))])
    rclpy.try_shutdown()
    slots = sum(1 for _, _, step in states if step >= 1)
    elapsed = states[-1][0] - states[0][0]
    return slots, elapsed, wall, starts


def env_run(n_drones, seed, starts):
    env = SmogParallelEnv(n_drones=n_drones, seed=seed)
    policy = RandomNavigation(seed=seed)
    steps = 0
    t0 = time.perf_counter()
    for e, cells in enumerate(starts):
        steps += run_episode(env, policy, seed, episode=e, options={'start_cells': cells})['steps']
    return steps, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--episodes', type=int, default=5)
    ap.add_argument('--n-drones', type=int, default=3)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--quick', action='store_true', help='one episode (CI)')
    a = ap.parse_args(argv)
    episodes = 1 if a.quick else a.episodes
    isolate_ros_graph(os.environ)   # the observer here and the mission's nodes: one graph
    slots, elapsed, wall, starts = ros_run(a.n_drones, episodes, a.seed)
    env_steps, env_s = env_run(a.n_drones, a.seed, starts)
    ros_rate, env_rate = slots / elapsed, env_steps / env_s
    print(f'bench-ros{" (quick)" if a.quick else ""}: {a.n_drones} drones, {episodes} episode(s), '
          f'random navigation, drones as fast as possible, Fast DDS on loopback')
    print(f'{"":28}{"slots":>8}{"seconds":>10}{"slots/s":>10}')
    print(f'{"ROS 2 mission":28}{slots:8d}{elapsed:10.2f}{ros_rate:10.1f}')
    print(f'{"ROS 2 incl. start-up":28}{slots:8d}{wall:10.2f}{slots / wall:10.1f}')
    print(f'{"in-process SmogParallelEnv":28}{env_steps:8d}{env_s:10.3f}{env_rate:10.1f}')
    print(f'in-process / ROS: {env_rate / ros_rate:.1f}x;  target >= 50 slots/s over ROS: '
          f'{"met" if ros_rate >= 50 else "MISSED"}')
    if env_steps != slots:  # same starts, same policy, same science: same episodes
        raise SystemExit(f'bench-ros: {env_steps} env steps but {slots} ROS slots')


if __name__ == '__main__':
    main()
