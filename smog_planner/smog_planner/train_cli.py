"""Command line and plots of the offline trainer (train.py).

    python -m smog_planner.train --preset quick --out runs/quick   # or -m smog_planner.train_cli
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
from collections.abc import Sequence
from typing import Any, Optional

import numpy as np

from smog_assimilator.assimilation import BIASES, SCHEMES
from smog_common.mission import grid_size

from .checkpoint import CheckpointError, write_atomic
from .train import (
    BASELINES_NAME,
    PRESETS,
    STATE_NAME,
    TrainConfig,
    preset,
    read_metrics,
    saved_config,
    train,
)

__all__ = ["plot_curves", "main"]

_COLOURS = {"random": "tab:red", "lawnmower": "tab:orange", "greedy_variance": "tab:green"}


# ============================================================================ plots
def plot_curves(metrics_csv: str, png: str, baselines: Optional[dict[str, Any]] = None) -> str:
    """Training curves: eval MAE(x_a) vs step (mean +- std band) with MAE(x_b) and the
    baselines (read from baselines.json next to the CSV unless given) as horizontal lines;
    below, the training loss and the per-agent return.  Returns the png path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = os.path.dirname(os.path.abspath(metrics_csv))
    rows = read_metrics(metrics_csv)
    if baselines is None and os.path.exists(os.path.join(folder, BASELINES_NAME)):
        with open(os.path.join(folder, BASELINES_NAME)) as f:
            baselines = json.load(f)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1.3]})
    if rows:
        _plot_eval(ax, rows, baselines or {})
        _plot_training(ax2, rows)
    ax.set_ylabel("final MAE of x_a (ppm)")
    ax.set_title(_title(folder), fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax2.set_xlabel("env step")
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    write_atomic(png, lambda f: fig.savefig(f, dpi=110, format="png"))
    plt.close(fig)
    return png


def _plot_eval(ax, rows: list[dict[str, float]], baselines: dict[str, Any]) -> None:
    import matplotlib.ticker as ticker

    s, mu, sd = (np.array([r[k] for r in rows]) for k in ("step", "eval_mae_mean", "eval_mae_std"))
    ax.plot(s, mu, "-o", ms=3, color="C0", label="C51 greedy (eval mean)")
    ax.fill_between(s, mu - sd, mu + sd, color="C0", alpha=0.25, label="± std over eval episodes")
    ax.axhline(rows[-1]["eval_mae_background"], color="k", ls="--", lw=1,
               label=f"MAE(x_b) = {rows[-1]['eval_mae_background']:.3f}")
    for name, v in sorted(baselines.items()):
        if isinstance(v, dict) and "mae_mean" in v:
            ax.axhline(v["mae_mean"], color=_COLOURS.get(name, "tab:gray"), ls=":", lw=1.5,
                       label=f"{name} = {v['mae_mean']:.3f}")
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(ticker.FormatStrFormatter("%.3g"))
    ax.yaxis.set_minor_formatter(ticker.NullFormatter())


def _plot_training(ax, rows: list[dict[str, float]]) -> None:
    s = [r["step"] for r in rows]
    ax.plot(s, [r["loss"] for r in rows], color="tab:purple")
    ax.set_ylabel("train loss", color="tab:purple")
    ret = ax.twinx()
    ret.plot(s, [r["mean_return"] for r in rows], color="tab:olive")
    ret.set_ylabel("return / agent", color="tab:olive")


def _title(folder: str) -> str:
    title = f"Eval MAE vs training step ({os.path.basename(folder)})"
    try:  # the mission, when the run's trainer state is next to the CSV
        with open(os.path.join(folder, STATE_NAME)) as f:
            mc = json.load(f)["config"]["mission"]
        title += (f"\nN={mc['n_drones']}, B={mc['budgets']} m, alpha={mc['alpha']}, "
                  f"delta={mc['delta']}/m, bias={mc['bias']}, scheme={mc['scheme']}")
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return title


# ============================================================================ CLI
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m smog_planner.train", description=(
        "Train the independent C51 drone policies offline (paper III.C / Table I)."))
    p.add_argument("--preset", choices=sorted(PRESETS), default=None,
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
