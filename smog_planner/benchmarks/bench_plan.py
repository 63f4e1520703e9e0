"""Decision time of the variance planners per slot: the rollout against its base policy.

    python smog_planner/benchmarks/bench_plan.py           # 3 drones, 500 and 2000 m
    python smog_planner/benchmarks/bench_plan.py --quick   # 1 episode per row (CI size)

Every planner flies the same episodes (start cells from reset seeds 0..E-1) of the default
grid (10 x 10, 50 m) with 3 drones, noiseless; each slot's `joint_actions` (the whole team's
decision, what every policy node computes) is timed on one BLAS thread. The reference is
greedy per metre, the rollout's base policy, measured in the same run; the rollout's goal is
at most 20 ms per slot at its defaults. Also printed: the final MAE ratio, to show what the
time buys.
"""
import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_var] = '1'

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from smog_common.mission import MissionConfig  # noqa: E402
from smog_planner.env import SmogParallelEnv  # noqa: E402
from smog_planner.policies import make_policy, view_from_env  # noqa: E402

GOAL_MS = 20.0
PLANNERS = (('greedy_variance_per_m', {}), ('rollout_variance', {}),
            ('rollout_variance', {'horizon': 0}), ('rollout_variance', {'candidates': 0}))


def measure(budget: float, name: str, extra: dict, episodes: int):
    m = MissionConfig(n_drones=3, budgets=budget)
    env = SmogParallelEnv(m)
    policy = make_policy(name, alpha=m.alpha, delta=m.delta, v0=m.v0, **extra)
    times, ratios = [], []
    for seed in range(episodes):
        env.reset(seed=seed)
        while env.agents:
            view = view_from_env(env, seed)
            started = time.perf_counter()
            acts = policy.joint_actions(view)
            times.append(1e3 * (time.perf_counter() - started))
            env.step({a: int(acts[i]) for i, a in enumerate(env.possible_agents)
                      if a in env.agents})
        ratios.append(env.assimilation.result.mae_analysis / env.assimilation.mae_background)
    return np.array(times), float(np.mean(ratios))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='1 episode per row (CI size)')
    a = ap.parse_args(argv)
    episodes = 1 if a.quick else 10
    print(f'{"quick: " if a.quick else ""}3 drones, default grid, {episodes} episode(s) per '
          f'row, one BLAS thread; ms per slot (the whole team)')
    print('| budget | planner | mean ms | p95 ms | max ms | x greedy per m | ratio |')
    print('|---|---|---|---|---|---|---|')
    worst = 0.0
    for budget in (500.0, 2000.0):
        ref = None
        for name, extra in PLANNERS:
            t, ratio = measure(budget, name, extra, episodes)
            ref = t.mean() if ref is None else ref
            label = name + ''.join(f' {k}={v}' for k, v in extra.items())
            print(f'| {budget:g} m | {label} | {t.mean():.2f} | {np.percentile(t, 95):.2f} | '
                  f'{t.max():.2f} | {t.mean() / ref:.1f} | {ratio:.4f} |', flush=True)
            if name == 'rollout_variance' and not extra:
                worst = max(worst, t.mean())
    print(f'rollout_variance at its defaults: at most {worst:.1f} ms per slot on average '
          f'(goal {GOAL_MS:g} ms): {"met" if worst <= GOAL_MS else "NOT met"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
