"""bench-online: online training steps per second over ROS 2 (policy mode train) against the
in-process trainer on the same configuration, measured in one run.

    python smog_bringup/benchmarks/bench_online.py [--steps 2000] [--preset quick] [--quick]
    python smog_bringup/benchmarks/bench_online.py --preset cells_quick --steps 1000

Both sides are the same computation (tests/test_online_training.py): 3 drones, the preset's
C51 settings and reward scheme, seed 0, no evaluation (a cells preset's drones choose in
turn, over ROS from each other's waypoints). Steps/s counts training slots between the first and the
last global state the observer receives (ROS) and trainer.step() calls (in-process). Where the
time goes: the in-process side is split into the env's slots and the learners' act/update,
and the ROS protocol alone is measured by the same mission flown with random navigation.
"""
import argparse
import os
import tempfile
import time

import rclpy

from smog_bringup.runner import fly_benchmark_mission, isolate_ros_graph
from smog_common.mission import MissionConfig
from smog_msgs.msg import GlobalState
from smog_planner.learning.train_config import preset

N, SEED = 3, 0


def ros_rate(arguments: dict) -> tuple[int, float]:
    """(slots, seconds between the first and the last global state) of one mission."""
    states = []
    fly_benchmark_mission({'n_drones': N, 'seed': SEED, 'viewers': 1, 'views': 'false',
                           **arguments},
                          timeout=1800, what='bench-online',
                          observe=[(GlobalState, '/smog/global_state',
                                    lambda m: states.append((time.perf_counter(), m.step)))])
    slots = sum(1 for _, step in states if step >= 1)
    return slots, states[-1][0] - states[0][0]


def in_process(preset_name: str, steps: int, budget: float) -> dict:
    from smog_planner.learning.train import Trainer
    scheme = preset(preset_name).mission.scheme
    cfg = preset(preset_name, mission=MissionConfig(n_drones=N, budgets=budget, seed=SEED,
                                                    scheme=scheme),
                 seed=SEED, total_steps=steps, eval_every=10 ** 9, eval_episodes=1,
                 baselines=False, out=tempfile.mkdtemp(prefix='bench_online_'))
    trainer = Trainer.fresh(cfg, log=lambda s: None)
    env_s = [0.0]
    team_step = trainer.setup.team.step

    def timed(actions):
        t0 = time.perf_counter()
        try:
            return team_step(actions)
        finally:
            env_s[0] += time.perf_counter() - t0
    trainer.setup.team.step = timed
    t0 = time.perf_counter()
    while trainer.steps < steps:
        trainer.step()
    total = time.perf_counter() - t0
    return {'steps': steps, 'seconds': total, 'env_s': env_s[0],
            'updates': trainer.learner.net.train_step}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--steps', type=int, default=2000)
    ap.add_argument('--preset', default='quick', choices=('quick', 'paper', 'cells_quick'))
    ap.add_argument('--budget', type=float, default=500.0)
    ap.add_argument('--quick', action='store_true', help='200 steps (CI)')
    a = ap.parse_args(argv)
    steps = 200 if a.quick else a.steps
    isolate_ros_graph(os.environ)
    rclpy.init()
    with tempfile.TemporaryDirectory(prefix='bench_online_run_') as run_dir:
        slots, seconds = ros_rate({'mode': 'train', 'steps': steps, 'run_dir': run_dir,
                                   'preset': a.preset, 'budget': a.budget,
                                   'scheme': preset(a.preset).mission.scheme,
                                   'checkpoint_every': 10 ** 9, 'eval_every': 0})
    # The protocol alone: as many episodes, random navigation (no learning).
    proto_slots, proto_s = ros_rate({'mode': 'random', 'episodes': 8 if a.quick else 40,
                                     'budget': a.budget})
    rclpy.try_shutdown()
    ref = in_process(a.preset, slots, a.budget)
    online, offline = slots / seconds, ref['steps'] / ref['seconds']
    learn_s = ref['seconds'] - ref['env_s']
    print(f'bench-online{" (quick)" if a.quick else ""}: {N} drones, preset {a.preset}, '
          f'{a.budget:g} m, {slots} training steps ({ref["updates"]} C51 updates per drone), '
          f'Fast DDS on loopback')
    print(f'{"":34}{"steps":>8}{"seconds":>10}{"steps/s":>10}')
    print(f'{"ROS 2, policy mode train":34}{slots:8d}{seconds:10.2f}{online:10.1f}')
    print(f'{"ROS 2, random navigation":34}{proto_slots:8d}{proto_s:10.2f}'
          f'{proto_slots / proto_s:10.1f}')
    print(f'{"in-process Trainer":34}{ref["steps"]:8d}{ref["seconds"]:10.2f}{offline:10.1f}')
    print(f'where the time goes, per step: in-process env {1e3 * ref["env_s"] / ref["steps"]:.1f} '
          f'ms + learners {1e3 * learn_s / ref["steps"]:.1f} ms (3 drones batched); over ROS the '
          f'protocol alone {1e3 * proto_s / proto_slots:.1f} ms per slot, so about '
          f'{1e3 * (seconds / slots - proto_s / proto_slots):.1f} ms of learning per slot '
          f'(3 learners, one process each, on the cores that also run the mission)')
    print(f'online training: {online:.1f} steps/s over ROS, {offline:.1f} steps/s in-process, '
          f'ratio {online / offline:.2f}')


if __name__ == '__main__':
    main()
