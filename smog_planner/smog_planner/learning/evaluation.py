"""A policy's evaluation episodes: one per fixed seed, their mean final MAE(x_a) and the rest
(evaluate), and the baseline planners on the same episodes (team_baselines): the trainer's
evaluation metrics."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Optional

import numpy as np

from ..env import SmogParallelEnv
from ..planners.greedy import GreedyVariance, GreedyVariancePerMetre
from ..planners.policies import Lawnmower, RandomNavigation, run_episode
from .train_config import TrainConfig


def evaluate(env: SmogParallelEnv, policy, seeds: Sequence[int],
             scenarios: Optional[Sequence] = None) -> dict[str, float]:
    """Play one episode per env seed with `policy` (on scenarios[j] for seed j, when given);
    mean/std of the final MAE(x_a) etc."""
    if scenarios is not None and len(scenarios) != len(seeds):
        raise ValueError(f"{len(scenarios)} scenarios for {len(seeds)} evaluation seeds")
    res = [run_episode(env, policy, seed=int(s),
                       options=None if scenarios is None else {"scenario": scenarios[j]})
           for j, s in enumerate(seeds)]
    mae = np.array([r["mae_analysis"] for r in res])
    return {"eval_mae_mean": float(mae.mean()), "eval_mae_std": float(mae.std()),
            "eval_mae_background": float(np.mean([r["mae_background"] for r in res])),
            "eval_team_return": float(np.mean([r["team_return"] for r in res])),
            "eval_steps": float(np.mean([r["steps"] for r in res])),
            "eval_illegal": int(sum(r["illegal_actions"] for r in res)),
            "eval_mae_all": mae.tolist()}


def team_baselines(cfg: TrainConfig, env: SmogParallelEnv, seeds: Sequence[int],
                   scenarios: Optional[Sequence] = None) -> dict[str, Any]:
    """The planners' evaluate() on a learner's evaluation episodes, to log beside it."""
    m = cfg.mission
    pols = {"random": RandomNavigation(seed=0), "lawnmower": Lawnmower(),
            "greedy_variance": GreedyVariance(m.alpha, m.delta, m.v0),
            "greedy_variance_per_m": GreedyVariancePerMetre(m.alpha, m.delta, m.v0)}
    out: dict[str, Any] = {"eval_seeds": list(map(int, seeds))}
    for name, pol in pols.items():
        e = evaluate(env, pol, seeds, scenarios)
        out[name] = {"mae_mean": e["eval_mae_mean"], "mae_std": e["eval_mae_std"]}
        out["mae_background"] = e["eval_mae_background"]
    return out
