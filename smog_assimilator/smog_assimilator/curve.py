"""The learning curve of online training as the assimilator measures it (paper Fig. 3:
mean final MAE(x_a) of the evaluation episodes vs training steps): curve.csv and curve.png,
and the same as TensorBoard scalars (eval/mae_mean, eval/mae_std) beside the learners'."""
from __future__ import annotations

import os
import time
from collections.abc import Sequence

from smog_common.atomic import write_atomic

from .schedule import EvalRow

CURVE_COLUMNS = ('step', 'episodes', 'eval_mae_mean', 'eval_mae_std', 'eval_mae_background',
                 'eval_mae_all', 'wall_time_s')


def write_curve(folder: str, rows: Sequence[EvalRow], walls: Sequence[float]
                ) -> tuple[str, str]:
    """curve.csv (CURVE_COLUMNS; eval_mae_all: the episodes' MAEs, space separated) and
    curve.png in folder; returns their paths."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    csv_path, png_path = os.path.join(folder, 'curve.csv'), os.path.join(folder, 'curve.png')
    lines = [','.join(CURVE_COLUMNS)]
    for r, wall in zip(rows, walls):
        lines.append(f'{r.step},{r.episodes},{r.mean:.6g},{r.std:.6g},{r.mae_background:.6g},'
                     f'{" ".join(f"{m:.6g}" for m in r.mae)},{wall:.1f}')
    write_atomic(csv_path, '\n'.join(lines) + '\n')

    fig, ax = plt.subplots(figsize=(7, 4))
    s = [r.step for r in rows]
    mu = [r.mean for r in rows]
    sd = [r.std for r in rows]
    ax.plot(s, mu, '-o', ms=3, label='greedy C51 (mean over evaluation episodes)')
    ax.fill_between(s, [m - d for m, d in zip(mu, sd)], [m + d for m, d in zip(mu, sd)],
                    alpha=0.25, label='± std')
    ax.step(s, [r.mae_background for r in rows], 'k--', where='post', lw=1,
            label='MAE(x_b) of the plume evaluated on')
    ax.set_xlabel('training step (slots)')
    ax.set_ylabel('final MAE of x_a (ppm)')
    ax.set_title('Online training over ROS 2: evaluation MAE', fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    write_atomic(png_path, lambda f: fig.savefig(f, dpi=110, format='png'))
    plt.close(fig)
    return csv_path, png_path


class EvalScalars:
    """TensorBoard event file of the evaluation rows (tensorboard's own writer: no torch)."""

    def __init__(self, folder: str):
        from tensorboard.summary.writer.event_file_writer import EventFileWriter
        self.writer = EventFileWriter(folder)

    def add(self, row: EvalRow) -> None:
        from tensorboard.compat.proto.event_pb2 import Event
        from tensorboard.compat.proto.summary_pb2 import Summary
        values = [Summary.Value(tag='eval/mae_mean', simple_value=row.mean),
                  Summary.Value(tag='eval/mae_std', simple_value=row.std)]
        self.writer.add_event(Event(wall_time=time.time(), step=row.step,
                                    summary=Summary(value=values)))
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
