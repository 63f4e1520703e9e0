"""Decision time of the variance planners per slot: the rollout against its base policy,
and the cost-aware greedy at field scale.

    python smog_planner/benchmarks/bench_plan.py           # 3 drones, 500 and 2000 m
    python smog_planner/benchmarks/bench_plan.py --quick   # 1 episode per row (CI size)

Every planner flies the same episodes (start cells from reset seeds 0..E-1) of the default
grid (10 x 10, 50 m) with 3 drones, noiseless; each slot's `joint_actions` (the whole team's
decision, what every policy node computes) is timed on one BLAS thread. The reference is
greedy per metre, the rollout's base policy, measured in the same run; the rollout's goal is
at most 20 ms per slot at its defaults. Also printed: the final MAE ratio, to show what the
time buys. `rollout_variance candidates=1` is the dense greedy per metre (n x n posterior)
that greedy_variance_per_m was before posterior.GridPosterior: the old cost.

Field scale: greedy_variance_per_m flies 8 drones on a 100 x 100 grid of 20 m cells (delta
0.014 /m), 4000 m each, one whole episode (with --quick its first slots); the table gives
the decision ms per slot (mean of 3 slots) once 10, 100 and 400 readings are in (10 and 100
with --quick), then the whole slot's rate (view, decision and env step, BLUE included), the
planner's posterior (its factors) and the process's peak memory. The goal: >= 5 slots/s,
<= 3 GB. The dense posterior would need 8 n^2 bytes = 0.8 GB per n x n matrix there, and
~n^2 k flops per slot.
"""
import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_var] = '1'

import argparse  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from smog_common.mission import MissionConfig  # noqa: E402
from smog_planner.env import SmogParallelEnv  # noqa: E402
from smog_planner.planners.policies import make_policy  # noqa: E402
from smog_planner.planners.team_view import view_from_env  # noqa: E402

GOAL_MS = 20.0
PLANNERS = (('greedy_variance_per_m', {}), ('rollout_variance', {'candidates': 1}),
            ('rollout_variance', {}), ('rollout_variance', {'horizon': 0}),
            ('rollout_variance', {'candidates': 0}))
FIELD = dict(n_drones=8, budgets=4000.0, grid_width=100, grid_height=100, resolution=20.0,
             delta=0.014)
GOAL_SLOTS_S, GOAL_GB = 5.0, 3.0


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


def field(marks, whole: bool):
    """One field-scale episode (whole, or until the marks are measured): decision ms at each
    mark of readings (mean of 3 slots from there), the whole slot's rate, the slots flown,
    the readings at the end and the posterior's MB."""
    m = MissionConfig(**FIELD)
    env = SmogParallelEnv(m)
    policy = make_policy('greedy_variance_per_m', alpha=m.alpha, delta=m.delta, v0=m.v0)
    env.reset(seed=0)
    decide, started, rows = [], time.perf_counter(), {}
    while env.agents and (whole or len(rows) < len(marks)):
        view = view_from_env(env, 0)
        t0 = time.perf_counter()
        acts = policy.joint_actions(view)
        decide.append((view.observed_cells.size, 1e3 * (time.perf_counter() - t0)))
        env.step({a: int(acts[i]) for i, a in enumerate(env.possible_agents) if a in env.agents})
        for mark in marks:
            at = [ms for k, ms in decide if k >= mark]
            if mark not in rows and len(at) == 3:
                rows[mark] = (min(k for k, _ in decide if k >= mark), float(np.mean(at)))
    rate = len(decide) / (time.perf_counter() - started)
    post = policy._post
    mb = sum(a.nbytes for a in (post._U, post._B, post._G, post._Y)) / 2 ** 20
    return rows, rate, len(decide), env.assimilation.observed_cells.size, mb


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

    marks = (10, 100) if a.quick else (10, 100, 400)
    rows, rate, slots, readings, mb = field(marks, whole=not a.quick)
    print(f'\nfield scale: greedy_variance_per_m, {FIELD["n_drones"]} drones, '
          f'{FIELD["grid_width"]} x {FIELD["grid_height"]} grid of {FIELD["resolution"]:g} m, '
          f'delta {FIELD["delta"]}, {FIELD["budgets"]:g} m each; one BLAS thread')
    print('| readings so far | decide ms per slot (team) |')
    print('|---|---|')
    for mark in marks:
        if mark in rows:
            print(f'| {rows[mark][0]} | {rows[mark][1]:.1f} |')
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    print(f'{"the first " if a.quick else "the whole mission: "}{slots} slots, {readings} '
          f'readings (view, decision, env step with BLUE) at {rate:.1f} slots/s; the '
          f'posterior\'s factors {mb:.0f} MB, process peak {peak_gb:.2f} GB (goal >= '
          f'{GOAL_SLOTS_S:g} slots/s, <= {GOAL_GB:g} GB): '
          f'{"met" if rate >= GOAL_SLOTS_S and peak_gb <= GOAL_GB else "NOT met"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
