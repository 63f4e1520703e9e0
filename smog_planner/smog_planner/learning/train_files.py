"""The files of a training run in its --out folder (train.py's module doc): their names, and
metrics.csv's columns, read back and cut back on resume.

Below both the trainer (train.py) and its plots (train_plots.py), which read them.
"""
from __future__ import annotations

import csv
import os
from dataclasses import dataclass

from .checkpoint import write_atomic

__all__ = ["CHECKPOINT_NAME", "STATE_NAME", "REPLAY_NAME", "METRICS_NAME", "PLOT_NAME",
           "BASELINES_NAME", "METRIC_COLUMNS", "RunFiles", "read_metrics", "truncate_metrics"]

CHECKPOINT_NAME, STATE_NAME, REPLAY_NAME = "checkpoint.pt", "trainer_state.json", "replay.npz"
METRICS_NAME, PLOT_NAME, BASELINES_NAME = "metrics.csv", "curves.png", "baselines.json"

METRIC_COLUMNS = (
    "step",               # env steps done
    "episodes",           # training episodes finished
    "train_steps",        # C51 updates done
    "epsilon",            # exploration rate of the last step
    "mean_return",        # per-agent undiscounted return, mean over agents and over the
                          # training episodes finished since the previous row (NaN: none)
    "team_return",        # sum_t R_t of those episodes (mean)
    "train_mae",          # final MAE(x_a) of those (exploring) training episodes (mean)
    "loss",               # C51 cross-entropy, mean over agents and updates since the last row
    "q_taken",            # mean expected Q of the taken actions in those updates
    "eval_mae_mean",      # greedy policy, final MAE(x_a) over the eval episodes (ppm)
    "eval_mae_std",       # population std of the same
    "eval_mae_background",  # MAE(x_b) (ppm), the same for every episode of a mission
    "eval_team_return",   # mean team return of the eval episodes
    "eval_steps",         # mean slots per eval episode
    "eval_illegal",       # illegal actions in the eval episodes (must stay 0)
    "wall_time_s",        # training wall time so far, over all resumes
)


@dataclass(frozen=True)
class RunFiles:
    """The output files of a run (module doc), all in its --out folder."""

    checkpoint: str
    state: str
    replay: str
    metrics: str
    png: str
    baselines: str

    @classmethod
    def in_folder(cls, out: str) -> RunFiles:
        return cls(*(os.path.join(out, name) for name in (
            CHECKPOINT_NAME, STATE_NAME, REPLAY_NAME, METRICS_NAME, PLOT_NAME, BASELINES_NAME)))


def read_metrics(path: str) -> list[dict[str, float]]:
    """Rows of metrics.csv as dicts of floats (malformed lines, e.g. a crash mid-write, skipped)."""
    rows = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            try:
                rows.append({k: float(row[k]) for k in METRIC_COLUMNS})
            except (KeyError, TypeError, ValueError):
                continue
    return rows


def truncate_metrics(path: str, step: int, eval_every: int) -> None:
    """Keep the rows a run resumed at `step` would have written itself: periodic rows up to
    `step` (an end-of-run row at a step that is not a multiple of eval_every is dropped)."""
    if not os.path.exists(path):
        return
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    keep = [METRIC_COLUMNS]
    for row in rows[1:]:
        try:
            s = int(float(row[0]))
        except (IndexError, ValueError):
            continue
        if len(row) == len(METRIC_COLUMNS) and s <= step and s % eval_every == 0:
            keep.append(row)
    write_atomic(path, "".join(",".join(r) + "\n" for r in keep))
