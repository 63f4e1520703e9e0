"""The training curves of a run (curves.png): eval MAE(x_a) vs step with MAE(x_b) and the
baselines, the training loss and the per-agent return.

The trainer draws them at the end of each run; they also draw from any run's metrics.csv.
"""
from __future__ import annotations

import json
import os
from typing import Any, Optional

import numpy as np

from .checkpoint import write_atomic
from .train_files import BASELINES_NAME, STATE_NAME, read_metrics

__all__ = ["plot_curves"]

_COLOURS = {"random": "tab:red", "lawnmower": "tab:orange", "greedy_variance": "tab:green"}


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
