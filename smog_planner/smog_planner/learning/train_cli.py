"""Command line of the offline trainer (train.py; its plots: train_plots.py).

  python -m smog_planner.learning.train_cli --preset quick --out runs/quick  # make train ARGS=...
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
from collections.abc import Sequence
from typing import Any, Optional

from smog_assimilator.assimilation import BIASES, SCHEMES
from smog_common.mission import grid_size

from .checkpoint import CheckpointError
from .train import train
from .train_config import TRAIN_PRESETS, TrainConfig, preset
from .train_state import saved_config

__all__ = ["main"]


# ============================================================================ CLI
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m smog_planner.learning.train_cli", description=(
        "Train the independent C51 drone policies offline (paper III.C / Table I)."))
    p.add_argument("--preset", choices=sorted(TRAIN_PRESETS), default=None,
                   help="labelled configuration (default: paper; with --resume: the checkpoint's)")
    p.add_argument("--out", default=None, help="output folder (default runs/<preset>)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run checkpointed in --out (its config unless overridden)")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh even if --out holds a run (deletes its files)")
    g = p.add_argument_group("mission")
    g.add_argument("--scheme", choices=SCHEMES)
    g.add_argument("--n-drones", type=int)
    g.add_argument("--budget", type=float, help="B_max per drone (m)")
    g.add_argument("--alpha", type=float)
    g.add_argument("--delta", type=float, help="correlation decay (1/m)")
    g.add_argument("--bias", choices=BIASES)
    g.add_argument("--mission-seed", type=int, help="the background's seed")
    g.add_argument("--grid", type=grid_size, metavar="WIDTHxHEIGHT",
                   help="the mission's grid in cells (default 10x10)")
    g.add_argument("--resolution", type=float, help="m between cell centres (default 50)")
    g.add_argument("--scenario", help="the truth field: '' (FFT07 surrogate), "
                   "'fft07:wind_from=DEG', 'plume:train|heldout:K', 'plume:train' (a "
                   "training plume per episode), or a field file")
    g = p.add_argument_group("training")
    g.add_argument("--steps", type=int, help="total env steps")
    g.add_argument("--lr", type=float)
    g.add_argument("--batch-size", type=int)
    g.add_argument("--epsilon", type=float, help="constant exploration rate")
    g.add_argument("--c51", action="append", default=[], metavar="KEY=VALUE",
                   help="any C51Config override, e.g. --c51 v_max=20 "
                        "--c51 epsilon_decay_steps=50000")
    g.add_argument("--eval-every", type=int)
    g.add_argument("--eval-episodes", type=int)
    g.add_argument("--checkpoint-every", type=int)
    g.add_argument("--save-replay", action="store_true", default=None,
                   help="save the replay buffer with each checkpoint (exact resume; big)")
    g.add_argument("--no-baselines", dest="baselines", action="store_false", default=None)
    g.add_argument("--seed", type=int)
    g.add_argument("--device", default=None, help="cpu | cuda")
    g.add_argument("--threads", type=int, help="torch threads (default 1)")
    g.add_argument("--init-checkpoint", help="start from this trained checkpoint (its weights "
                   "and optimiser; an empty replay buffer)")
    return p


def _parse_value(text: str):
    try:
        return json.loads(text)
    except ValueError:
        return text


def _config(a: argparse.Namespace, p: argparse.ArgumentParser, base: TrainConfig) -> TrainConfig:
    """`base` with the command line's overrides (ValueError for a bad value)."""
    mission = {k: v for k, v in (("scheme", a.scheme), ("n_drones", a.n_drones),
                                 ("budgets", a.budget), ("alpha", a.alpha), ("delta", a.delta),
                                 ("bias", a.bias), ("seed", a.mission_seed),
                                 ("resolution", a.resolution)) if v is not None}
    if a.grid is not None:
        mission.update(grid_width=a.grid[0], grid_height=a.grid[1])
    c51 = dict(base.c51)
    c51.update({k: v for k, v in (("lr", a.lr), ("batch_size", a.batch_size)) if v is not None})
    if a.epsilon is not None:
        c51.update(epsilon_start=a.epsilon, epsilon_end=a.epsilon, epsilon_decay_steps=0)
    for kv in a.c51:
        if "=" not in kv:
            p.error(f"--c51 expects KEY=VALUE, got {kv!r}")
        k, v = kv.split("=", 1)
        c51[k.strip()] = _parse_value(v)
    changes = {k: v for k, v in (
        ("total_steps", a.steps), ("eval_every", a.eval_every),
        ("eval_episodes", a.eval_episodes), ("checkpoint_every", a.checkpoint_every),
        ("save_replay", a.save_replay), ("baselines", a.baselines), ("seed", a.seed),
        ("device", a.device), ("threads", a.threads), ("scenario", a.scenario),
        ("init_checkpoint", a.init_checkpoint)) if v is not None}
    if mission:
        changes["mission"] = dataclasses.replace(base.mission, **mission)
    return base.replace(c51=c51, **changes)


def _train_until_signal(cfg: TrainConfig, resume: bool, overwrite: bool) -> dict[str, Any]:
    """train(), with SIGINT/SIGTERM asking it to checkpoint and stop (a second one aborts)."""
    stop = {"flag": False}

    def request_stop(signum, frame):
        if stop["flag"]:
            raise KeyboardInterrupt
        stop["flag"] = True
        print(f"[train] signal {signum}: checkpointing and stopping after this step "
              f"(again to abort)", flush=True)

    old = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return train(cfg, resume=resume, overwrite=overwrite, should_stop=lambda: stop["flag"])
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Exit status: 0 done, 130 stopped by a signal, 2 bad checkpoint or occupied --out."""
    p = _parser()
    a = p.parse_args(argv)
    if a.resume and a.out is None:
        p.error("--resume needs --out")
    if a.resume and a.preset is not None:
        p.error("--preset cannot be combined with --resume (the run's own config is used)")
    try:
        if a.resume:
            base = saved_config(a.out)
        else:
            base = preset(a.preset or "paper")
            base = base.replace(out=a.out or base.out)
        cfg = _config(a, p, base)
    except CheckpointError as e:
        return _error(e)
    except ValueError as e:  # a bad option value: a usage error
        p.error(str(e))
    try:
        summary = _train_until_signal(cfg, a.resume, a.overwrite)
    except (CheckpointError, FileExistsError) as e:
        return _error(e)
    return 130 if summary["stopped"] else 0


def _error(e: Exception) -> int:
    print(f"[train] error: {e}", file=sys.stderr, flush=True)
    return 2

if __name__ == "__main__":
    sys.exit(main())
