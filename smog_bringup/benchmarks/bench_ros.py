"""bench-ros: slots per second of the mission over ROS 2 (Fast DDS, loopback) against the
in-process env on the same episodes, measured in one run.

    python smog_bringup/benchmarks/bench_ros.py [--episodes 5] [--n-drones 3 8] [--quick]

The ROS side is the real mission (launch runner, one process per node, drones as fast as
possible, random navigation), flown with security off and on in turn (every message signed
and verified: docs/security.md); slots/s counts the slots' global states from the first
slot's to the last, as an observer node receives them (the start-up and the wait for the
fleet before the first slot are in "incl. start-up"). The in-process side plays the same
start cells and policy. Then the cost of signing and verifying each protocol message, and of
one slot.
"""
import argparse
import os
import time

import numpy as np
import rclpy

from smog_bringup.runner import fly_benchmark_mission, isolate_ros_graph
from smog_msgs.msg import EpisodeStart, GlobalState
from smog_planner.env import SmogParallelEnv
from smog_planner.planners.policies import RandomNavigation, run_episode


def ros_run(n_drones, episodes, seed, security=True, what='bench-ros', **arguments):
    """(slots, their seconds, wall s, start cells per episode) of a mission flown with random
    navigation, or as `arguments` (launch arguments) say."""
    states, starts = [], {}
    rclpy.init()
    wall = fly_benchmark_mission(
        {'n_drones': n_drones, 'mode': 'random', 'episodes': episodes, 'seed': seed,
         'viewers': 1, 'security': 'true' if security else 'false', **arguments},
        timeout=1800, what=what, observe=[
            (GlobalState, '/smog/global_state',
             lambda m: states.append((time.perf_counter(), m.episode, m.step))),
            (EpisodeStart, '/smog/episode_start',
             lambda m: starts.setdefault(m.episode, list(m.start_cells)))])
    rclpy.try_shutdown()
    # Each slot once (the assimilator says again where it stands while a slot waits), timed
    # from the first slot's state: the first waits for the whole fleet to hear episode 0.
    first = {}
    for when, episode, step in states:
        first.setdefault((episode, step), when)
    slots = sorted(when for (_, step), when in first.items() if step >= 1)
    return len(slots), slots[-1] - slots[0], wall, [starts[e] for e in sorted(starts)]


def env_run(n_drones, seed, starts):
    env = SmogParallelEnv(n_drones=n_drones, seed=seed)
    policy = RandomNavigation(seed=seed)
    steps = 0
    t0 = time.perf_counter()
    for e, cells in enumerate(starts):
        steps += run_episode(env, policy, seed, episode=e, options={'start_cells': cells})['steps']
    return steps, time.perf_counter() - t0


def crypto_costs(n_drones, repeat):
    """(message, sign us, verify us) on the default grid, and the signing and verifying CPU
    of one slot, ms: the assimilator signs a state, a reward split and two maps, each drone
    an observation and each policy a waypoint; each policy and drone verifies the state, each
    drone its waypoint, the assimilator every observation, the views node all of them."""
    import tempfile

    from builtin_interfaces.msg import Time

    from smog_common import keystore
    from smog_common.auth import Signer, Verifier
    from smog_common.convert import map_msg, points
    from smog_common.grid import Grid
    from smog_msgs.msg import Observation, RewardSplit, Waypoint
    grid, ids = Grid(10, 10, 50.0), [f'drone_{i}' for i in range(n_drones)]
    with tempfile.TemporaryDirectory() as root:
        keys = os.path.join(root, 'k')
        keystore.create(keys, n_drones)
        trust = keystore.load_trust(keys)
        signer = {i: Signer(i, trust.mission, keystore.load_private_key(keys, i, trust))
                  for i in ('/assimilator', '/drone_0/drone', '/drone_0/policy')}
    values = np.random.default_rng(0).uniform(0, 10, grid.n)
    state = GlobalState(drone_ids=ids, positions=points(grid.centre(np.arange(n_drones)), 2.0),
                        budgets=[1000.0] * n_drones, active=[True] * n_drones,
                        lost=[False] * n_drones, analysis=map_msg(grid, values, Time()),
                        variance=map_msg(grid, values, Time()))
    cases = [('GlobalState', '/assimilator', '/smog/global_state', state),
             ('PollutionMap', '/assimilator', '/smog/analysis', map_msg(grid, values, Time())),
             ('RewardSplit', '/assimilator', '/smog/rewards',
              RewardSplit(drone_ids=ids, rewards=[0.1] * n_drones)),
             ('Observation', '/drone_0/drone', '/drone_0/observation',
              Observation(drone_id='drone_0', cell=3, ppm=1.5, budget_remaining=900.0)),
             ('Waypoint', '/drone_0/policy', '/drone_0/waypoint',
              Waypoint(drone_id='drone_0', step=2, cell=4))]
    rows, cost = [], {}
    verifier = Verifier(trust)
    for name, who, topic, msg in cases:
        t0 = time.perf_counter()
        for _ in range(repeat):
            signer[who].sign(topic, msg)
        t1 = time.perf_counter()
        for _ in range(repeat):
            assert verifier.judge(topic, msg).accepted
        t2 = time.perf_counter()
        cost[name] = ((t1 - t0) / repeat * 1e3, (t2 - t1) / repeat * 1e3)
        rows.append((name, cost[name][0] * 1e3, cost[name][1] * 1e3))
    n = n_drones
    sign = sum(cost[k][0] for k in ('GlobalState', 'RewardSplit')) + 2 * cost['PollutionMap'][0] \
        + n * (cost['Observation'][0] + cost['Waypoint'][0])
    verify = (2 * n + 1) * cost['GlobalState'][1] + 2 * cost['PollutionMap'][1] \
        + 2 * n * cost['Observation'][1] + 2 * n * cost['Waypoint'][1]
    return rows, sign, verify


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--episodes', type=int, default=5)
    ap.add_argument('--n-drones', type=int, nargs='+', default=[3, 8])
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--repeats', type=int, default=3, help='runs of each (off, on) pair')
    ap.add_argument('--quick', action='store_true', help='one episode, 3 drones, once (CI)')
    a = ap.parse_args(argv)
    episodes, repeats = (1, 1) if a.quick else (a.episodes, a.repeats)
    fleets = [3] if a.quick else a.n_drones
    isolate_ros_graph(os.environ)   # the observer here and the mission's nodes: one graph
    print(f'bench-ros{" (quick)" if a.quick else ""}: {episodes} episode(s), random '
          'navigation, drones as fast as possible, Fast DDS on loopback')
    print(f'{"":34}{"slots":>8}{"seconds":>10}{"slots/s":>10}')
    mismatch, rates = [], {}
    for n in fleets:
        for _ in range(repeats):   # off and on in turn: the machine's drift hits both
            for security in (False, True):
                slots, elapsed, wall, starts = ros_run(n, episodes, a.seed, security)
                env_steps, env_s = env_run(n, a.seed, starts)
                ros_rate = (slots - 1) / elapsed
                rates.setdefault((n, security), []).append(ros_rate)
                what = f'{n} drones, security {"on" if security else "off"}'
                print(f'{"ROS 2 mission, " + what:34}{slots:8d}{elapsed:10.2f}{ros_rate:10.1f}')
                print(f'{"  incl. start-up":34}{slots:8d}{wall:10.2f}{slots / wall:10.1f}')
                if env_steps != slots:  # same starts, same policy, same science
                    mismatch.append(f'{what}: {env_steps} env steps but {slots} ROS slots')
        env_rate = env_steps / env_s
        print(f'{"in-process SmogParallelEnv":34}{env_steps:8d}{env_s:10.3f}{env_rate:10.1f}')
        off, on = (float(np.median(rates[(n, s)])) for s in (False, True))
        print(f'{n} drones, median of {repeats}: {off:.1f} slots/s security off, {on:.1f} on: '
              f'security costs {100 * (1 - on / off):+.1f} % (goal <= 10 %: '
              f'{"met" if on >= 0.9 * off else "MISSED"}); in-process / ROS (secured) '
              f'{env_rate / on:.1f}x; target >= 50 slots/s over ROS: '
              f'{"met" if on >= 50 else "MISSED"}')
    print('\nsigning and verifying (Ed25519, libsodium by PyNaCl; default 10 x 10 grid)')
    print(f'{"message":16}{"sign us":>10}{"verify us":>11}')
    for n in fleets:
        rows, sign, verify = crypto_costs(n, 50 if a.quick else 500)
        if n == fleets[0]:
            for name, s_us, v_us in rows:
                print(f'{name:16}{s_us:10.0f}{v_us:11.0f}')
        print(f'per slot at {n} drones: {sign:.2f} ms signing, {verify:.2f} ms verifying (CPU, '
              'all nodes together)')
    if mismatch:
        raise SystemExit('bench-ros: ' + '; '.join(mismatch))


if __name__ == '__main__':
    main()
