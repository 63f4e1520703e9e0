"""Resumable experiment sweeps: run one function over many (method, setting, seed) jobs.

Each finished job is one JSON file `out_dir/jobs/<key>.json`, written atomically, so a sweep
that was stopped (or that failed in some jobs) is resumed by running it again: jobs whose file
holds the same job are not run again.  Jobs run in local worker processes (default), serially
in this process (`workers=0`), or as Ray tasks on a local or remote cluster (`ray_address`).
The aggregation helpers (`mean_ci`, `summarise`, `write_csv`, `markdown_table`) turn the
stored results into tables.  No rclpy here: sweeps run without ROS.
"""

from __future__ import annotations

import csv
import importlib.util
import io
import json
import math
import multiprocessing
import numbers
import os
import pickle
import re
import socket
import statistics
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from datetime import datetime
from typing import Any

from smog_common.atomic import write_atomic

__all__ = ["Job", "run_jobs", "mean_ci", "summarise", "write_csv", "markdown_table"]

_NAME = re.compile(r"[A-Za-z0-9._+-]+")
_MAX_KEY = 200  # a file name is at most 255 bytes, and write_atomic adds '.json.tmp'
_THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
_TRACEBACK_FRAMES = 6  # the innermost frames of a failed job's traceback that are logged


@dataclass(frozen=True)
class Job:
    """One run of the sweep's function: a method on a setting with a seed, plus the
    JSON-serialisable `params` that the function needs (they are stored with the result, so
    a changed parameter is noticed on resume)."""

    method: str
    setting: str
    seed: int
    params: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("method", "setting"):
            value = getattr(self, name)
            if not isinstance(value, str) or not _NAME.fullmatch(value):
                raise ValueError(f"Job {name} {value!r}: use only letters, digits and . _ + -")
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) \
                or self.seed < 0:
            raise ValueError(f"Job seed {self.seed!r}: must be an integer >= 0")
        object.__setattr__(self, "seed", int(self.seed))  # numpy integers are stored as int
        if not isinstance(self.params, dict):
            raise ValueError(f"Job params must be a dict, not {type(self.params).__name__}")
        try:
            json.dumps(self.params)
        except (TypeError, ValueError) as e:
            raise ValueError(f"Job params of {self.key} are not JSON-serialisable: {e}") from e
        if len(self.key) > _MAX_KEY:
            raise ValueError(f"Job key {self.key!r} is longer than {_MAX_KEY} characters")

    @property
    def key(self) -> str:
        """The job's file name stem; unambiguous because names cannot hold '='."""
        return f"method={self.method}__setting={self.setting}__seed={self.seed}"

    def to_dict(self) -> dict:
        """The job as it is stored: JSON's view of it (tuples in params become lists)."""
        return json.loads(json.dumps(asdict(self)))


def _limit_threads() -> None:
    """Worker initializer: one BLAS/OpenMP/torch thread per worker, as the workers are
    already as many as the cores.  Runs before the job function's module is imported, and
    this module imports neither numpy nor torch at the top, so the limits take effect."""
    os.environ.update(_THREAD_ENV)
    if importlib.util.find_spec("torch") is not None:
        import torch
        torch.set_num_threads(1)


def _run_one(fn: Callable[[Job], dict], job: Job) -> dict:
    """Run fn(job) where the job runs (a worker); a failure comes back as its traceback text,
    so serial, process-pool and Ray runs all report it alike."""
    t0 = time.perf_counter()
    try:
        result = fn(job)
        if not isinstance(result, dict):
            raise TypeError(f"the job function returned {type(result).__name__}, not a dict")
        json.dumps(result)  # fail here, with the job's traceback, not on the driver
    except Exception:
        return {"error": traceback.format_exc(limit=-_TRACEBACK_FRAMES)}
    return {"result": result, "wall_s": time.perf_counter() - t0,
            "finished": datetime.now().astimezone().isoformat(timespec="seconds"),
            "host": socket.gethostname()}


def _duration(s: float) -> str:
    if s < 60:
        return f"{s:.1f} s"
    return f"{s / 60:.1f} min" if s < 3600 else f"{s / 3600:.1f} h"


def _read_stored(path: str) -> dict | None:
    """The record in `path`, or None if it cannot be read as one (a truncated write)."""
    try:
        with open(path, encoding="utf-8") as f:
            record = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    ok = isinstance(record, dict) and isinstance(record.get("job"), dict) and "result" in record
    return record if ok else None


def run_jobs(fn: Callable[[Job], dict], jobs: Iterable[Job], out_dir, *,
             workers: int | None = None, ray_address: str | None = None,
             log: Callable[[str], Any] = print) -> dict[str, dict]:
    """Run fn(job) -> dict for every job not already stored in `out_dir/jobs/`; return
    {key: record} for all jobs, in their order, a record being {"job", "result", "wall_s",
    "finished", "host"}.

    workers: local worker processes (default: one per core, at most one per job); 0 runs the
    jobs one after another in this process.  fn must then be a module-level function, as the
    workers import it by name.  ray_address: run the jobs as Ray tasks instead, on the cluster
    at that address ('local': start a local Ray, with `workers` CPUs if given); the workers
    there must be able to import fn's module.  A job that raises is logged and not stored;
    the others go on, and a RuntimeError naming the failed keys is raised at the end.
    """
    jobs = _checked_jobs(fn, jobs, workers, ray_address)
    keys = [j.key for j in jobs]
    job_dir = os.path.join(os.fspath(out_dir), "jobs")
    os.makedirs(job_dir, exist_ok=True)
    records, pending = _stored_records(jobs, job_dir, log)
    if not pending:
        log(f"[sweep] {len(jobs)} jobs: all already done (resumed)")
        return {key: records[key] for key in keys}
    workers, where = _placement(workers, ray_address, len(pending))
    log(f"[sweep] {len(jobs)} jobs: {len(records)} already done (resumed), "
        f"{len(pending)} to run {where}")

    progress = _Progress(job_dir, records, len(pending), log)
    if ray_address is not None:
        _run_on_ray(fn, pending, ray_address, workers, progress.finish)
    elif workers == 0:
        for job in pending:
            progress.finish(job, _run_one(fn, job))
    else:
        _run_in_pool(fn, pending, workers, progress.finish)

    if progress.failed:
        raise RuntimeError(f"{len(progress.failed)} of {len(pending)} jobs failed (not stored, "
                           f"so a rerun retries them): {', '.join(progress.failed)}")
    return {key: records[key] for key in keys}  # in the order asked, not as finished


def _checked_jobs(fn: Callable[[Job], dict], jobs: Iterable[Job], workers: int | None,
                  ray_address: str | None) -> list[Job]:
    """The jobs as a list, once they and run_jobs' other arguments are checked."""
    jobs = list(jobs)
    if not all(isinstance(j, Job) for j in jobs):
        raise TypeError("jobs must all be Job instances")
    dupes = sorted(k for k, count in Counter(j.key for j in jobs).items() if count > 1)
    if dupes:
        raise ValueError(f"duplicate jobs: {', '.join(dupes)}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 0):
        raise ValueError(f"workers must be an integer >= 0, not {workers!r}")
    if ray_address is not None and workers == 0:
        raise ValueError("workers=0 (run serially) cannot be combined with ray_address")
    if ray_address not in (None, "local") and workers is not None:
        raise ValueError("workers is only for local runs: a Ray cluster has its own CPUs")
    if ray_address is None and workers != 0:
        try:
            pickle.dumps(fn)
        except (pickle.PicklingError, AttributeError, TypeError) as e:
            raise ValueError(f"worker processes need a module-level job function, not "
                             f"{fn!r} ({e}); or pass workers=0") from e
    return jobs


def _stored_records(jobs: Sequence[Job], job_dir: str, log: Callable[[str], Any]
                    ) -> tuple[dict[str, dict], list[Job]]:
    """({key: record} of the jobs already stored in `job_dir`, the jobs still to run); a
    stored file of the same key but other parameters is refused (ValueError)."""
    records: dict[str, dict] = {}
    pending: list[Job] = []
    conflicts: list[str] = []
    for job in jobs:
        path = os.path.join(job_dir, job.key + ".json")
        if not os.path.exists(path):
            pending.append(job)
            continue
        stored = _read_stored(path)
        if stored is None:
            log(f"[sweep] WARN: {path} cannot be read (a run stopped while writing it?); "
                f"the job runs again")
            pending.append(job)
        elif stored["job"] != job.to_dict():
            conflicts.append(path)
        else:
            records[job.key] = stored
    if conflicts:
        raise ValueError(
            "stored results were made by other parameters than these jobs have: "
            + ", ".join(conflicts) + "; delete those files or use another out_dir")
    return records, pending


def _placement(workers: int | None, ray_address: str | None, n_pending: int
               ) -> tuple[int | None, str]:
    """(workers, where the jobs run, in words): the local default is one worker per core,
    at most one per job."""
    if ray_address is not None:
        return workers, "on Ray" + (" (local)" if ray_address == "local"
                                    else f" at {ray_address}")
    if workers == 0:
        return workers, "serially in this process"
    workers = workers or min(n_pending, os.cpu_count() or 1)
    return workers, f"on {workers} local worker{'s' if workers > 1 else ''}"


class _Progress:
    """Stores each finished job's record (or reports its failure) and logs the progress."""

    def __init__(self, job_dir: str, records: dict[str, dict], n_pending: int,
                 log: Callable[[str], Any]):
        self.job_dir, self.records, self.n_pending, self.log = job_dir, records, n_pending, log
        self.failed: list[str] = []
        self.done = 0
        self.t_start = time.monotonic()

    def finish(self, job: Job, out: dict) -> None:
        """Store (or report) one finished job and log the progress."""
        self.done += 1
        head = f"[sweep] {self.done}/{self.n_pending}"
        what = f"{job.method} {job.setting} seed {job.seed}"
        if "error" in out:
            self.failed.append(job.key)
            lines = out["error"].rstrip().splitlines()
            self.log(f"{head} FAILED: {what} ({job.key}):\n"
                     + "\n".join("    " + ln for ln in lines))
            return
        text = json.dumps({"job": job.to_dict(), **out}, indent=1) + "\n"
        write_atomic(os.path.join(self.job_dir, job.key + ".json"), text)
        self.records[job.key] = json.loads(text)  # as a resumed run would return it
        elapsed = time.monotonic() - self.t_start
        left = self.n_pending - self.done
        tail = (f"eta {_duration(elapsed / self.done * left)}" if left
                else f"all {self.n_pending} in {_duration(elapsed)}")
        self.log(f"{head} done: {what} in {_duration(out['wall_s'])} ({tail})")


def _run_in_pool(fn, pending: list[Job], workers: int,
                 finish: Callable[[Job, dict], None]) -> None:
    """Run the jobs in `workers` local spawned processes, handing each to `finish` as soon
    as it is done."""
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_limit_threads,
                               mp_context=multiprocessing.get_context("spawn"))
    try:
        futures = {pool.submit(_run_one, fn, job): job for job in pending}
        for future in as_completed(futures):
            try:
                out = future.result()
            except Exception as e:  # BrokenProcessPool: a worker died (killed, memory)
                out = {"error": f"{type(e).__name__}: {e}"}
            finish(futures[future], out)
    finally:  # on Ctrl-C, do not start the jobs still queued
        pool.shutdown(wait=True, cancel_futures=True)


def _run_on_ray(fn, pending: list[Job], ray_address: str, workers: int | None,
                finish: Callable[[Job, dict], None]) -> None:
    """Run the jobs as one-CPU Ray tasks, handing each to `finish` (on this, the driver) as
    soon as it is done; Ray is shut down afterwards if this call started it."""
    try:
        import ray
    except ImportError as e:
        raise RuntimeError("ray_address is set but Ray is not installed: pip install ray "
                           "(requirements.lock pins the version)") from e
    started = not ray.is_initialized()
    if started and ray_address == "local":
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    elif started:
        ray.init(address=ray_address)
    try:
        # The thread limits must be in the environment before a worker imports numpy.
        task = ray.remote(num_cpus=1, runtime_env={"env_vars": _THREAD_ENV})(_run_one)
        refs = {task.remote(fn, job): job for job in pending}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            job = refs.pop(ready[0])
            try:
                out = ray.get(ready[0])
            except Exception as e:  # the worker died, or could not import fn's module
                out = {"error": f"{type(e).__name__}: {e}"}
            finish(job, out)
    finally:
        if started:
            ray.shutdown()


def mean_ci(values: Iterable[float], level: float = 0.95) -> tuple[float, float, float, int]:
    """(mean, lo, hi, n): the mean of `values` and its Student-t confidence interval at
    `level`, from the sample standard deviation (ddof=1); lo = hi = mean for one value."""
    from scipy.stats import t  # here, not at the top: see _limit_threads

    xs = [float(v) for v in values]
    if not xs:
        raise ValueError("mean_ci of no values")
    if not all(math.isfinite(x) for x in xs):
        raise ValueError(f"mean_ci refuses NaN and infinite values: {xs}")
    if not 0 < level < 1:
        raise ValueError(f"confidence level {level} is not between 0 and 1")
    mean, n = statistics.fmean(xs), len(xs)
    if n == 1:
        return mean, mean, mean, 1
    half = float(t.ppf((1 + level) / 2, n - 1)) * statistics.stdev(xs) / math.sqrt(n)
    return mean, mean - half, mean + half, n


def summarise(rows: Sequence[dict], by: tuple[str, ...], values: tuple[str, ...],
              level: float = 0.95) -> list[dict]:
    """One row per group of `rows` with equal `by` fields (in order of first appearance):
    the `by` fields, `n` (rows in the group), and `<v>_mean`, `<v>_lo`, `<v>_hi` (see
    `mean_ci`) for each field v of `values`."""
    if isinstance(by, str) or isinstance(values, str):
        raise TypeError("by and values are tuples of field names, not strings")
    groups: dict[tuple, list[dict]] = {}
    for i, row in enumerate(rows):
        missing = [f for f in (*by, *values) if f not in row]
        if missing:
            raise ValueError(f"row {i} has no {', '.join(missing)}: {row}")
        groups.setdefault(tuple(row[f] for f in by), []).append(row)
    out = []
    for group, members in groups.items():
        summary = {**dict(zip(by, group)), "n": len(members)}
        for v in values:
            try:
                mean, lo, hi, _ = mean_ci([r[v] for r in members], level)
            except ValueError as e:
                raise ValueError(f"{v} of group {dict(zip(by, group))}: {e}") from e
            summary.update({f"{v}_mean": mean, f"{v}_lo": lo, f"{v}_hi": hi})
        out.append(summary)
    return out


def write_csv(path, rows: Sequence[dict], columns: Sequence[str] | None = None) -> None:
    """Write `rows` as CSV, atomically: the given `columns` (default: every field, in order
    of first appearance); a field a row lacks is an empty cell."""
    if columns is None:
        columns = list(dict.fromkeys(k for row in rows for k in row))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, buf.getvalue())


def markdown_table(rows: Sequence[dict], columns: Sequence[str],
                   formats: dict[str, str] | None = None) -> str:
    """A GitHub markdown table of `columns` of `rows`; `formats` maps a column to a format
    spec (e.g. '.3f').  Columns of numbers are right-aligned; a missing value is empty."""
    formats = formats or {}
    if not columns:
        raise ValueError("markdown_table needs at least one column")
    unknown = sorted(set(formats) - set(columns))
    if unknown:
        raise ValueError(f"formats for columns not in the table: {', '.join(unknown)}")

    def is_number(v) -> bool:
        return isinstance(v, numbers.Real) and not isinstance(v, bool)

    def cell(row: dict, c: str) -> str:
        v = row.get(c)
        if v is None:
            return ""
        return (format(v, formats[c]) if c in formats else str(v)).replace("|", r"\|")

    align = []
    for c in columns:
        present = [row[c] for row in rows if row.get(c) is not None]
        align.append("---:" if present and all(map(is_number, present)) else "---")
    header = [c.replace("|", r"\|") for c in columns]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(align) + " |"]
    lines += ["| " + " | ".join(cell(row, c) for c in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"
