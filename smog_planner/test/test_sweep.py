"""The experiment-sweep runner (smog_planner.experiments.sweep): job keys, resume, failures,
progress, local worker processes and Ray, and the aggregation helpers."""

import csv
import importlib
import json
import math
import os
import re
import sys
import time

import numpy as np
import pytest

from smog_planner.experiments.sweep import (
    Job,
    markdown_table,
    mean_ci,
    run_jobs,
    summarise,
    write_csv,
)

HERE = os.path.dirname(os.path.abspath(__file__))


def _job(job):
    """The sweep's job function in these tests: leaves a marker file per call (so a test can
    count the calls, across processes), fails or returns a non-result on request."""
    p = job.params
    with open(os.path.join(p["marker"], f"{job.key}.{os.getpid()}.{time.time_ns()}"), "w"):
        pass
    mode = p.get("mode", "ok")
    if mode == "raise":
        raise RuntimeError(f"boom in {job.key}")
    if mode == "list":
        return [job.seed]
    if mode == "set":
        return {"s": {job.seed}}
    result = {"square": job.seed ** 2, "tag": f"{job.method}/{job.setting}", "pair": (1, 2)}
    if p.get("threads"):
        import torch
        result["threads"] = {v: os.environ.get(v) for v in
                             ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
        result["torch_threads"] = torch.get_num_threads()
    return result


@pytest.fixture
def fn(monkeypatch):
    """`_job` of this file imported as the plain module 'test_sweep': worker processes import
    the job function by its module's name, and pytest's name for this file
    (smog_planner.test.test_sweep) cannot be imported there."""
    monkeypatch.syspath_prepend(HERE)
    return importlib.import_module("test_sweep")._job


@pytest.fixture
def marker(tmp_path):
    d = tmp_path / "calls"
    d.mkdir()
    return d


def calls(marker):
    """How many times the job function ran, per job key."""
    keys = [name.rsplit(".", 2)[0] for name in os.listdir(marker)]
    return {k: keys.count(k) for k in keys}


def jobs_of(marker, seeds=(0, 1, 2), method="m", setting="s", **params):
    return [Job(method, setting, s, {"marker": str(marker), **params}) for s in seeds]


class Log(list):
    """A `log` for run_jobs that keeps the lines."""

    def __call__(self, line):
        self.append(line)

    def text(self):
        return "\n".join(self)


# ---- Job ----

@pytest.mark.parametrize("method, setting, seed, key", [
    ("greedy_variance_per_m", "paper-3x2000-a0.3", 3,
     "method=greedy_variance_per_m__setting=paper-3x2000-a0.3__seed=3"),
    ("c51_paper", "hard-2x500-noise", 0, "method=c51_paper__setting=hard-2x500-noise__seed=0"),
    ("a+b", "x.y", np.int64(12), "method=a+b__setting=x.y__seed=12"),
])
def test_key(method, setting, seed, key):
    job = Job(method, setting, seed)
    assert job.key == key
    assert type(job.seed) is int


@pytest.mark.parametrize("args, match", [
    (("a b", "s", 0), "method"),
    (("a", "s/x", 0), "setting"),
    (("a", "", 0), "setting"),
    (("a=b", "s", 0), "method"),
    (("a__seed", "s", 0), None),  # '_' is allowed: keys stay unambiguous as '=' is not
    ((1, "s", 0), "method"),
    (("a", "s", -1), "seed"),
    (("a", "s", 1.5), "seed"),
    (("a", "s", True), "seed"),
    (("a", "s", 0, [1]), "params must be a dict"),
    (("a", "s", 0, {"x": object()}), "JSON"),
    (("a" * 150, "s" * 60, 0), "longer"),
])
def test_bad_jobs_refused(args, match):
    if match is None:
        Job(*args)
        return
    with pytest.raises(ValueError, match=match):
        Job(*args)


def test_duplicate_keys_refused_before_anything(tmp_path, marker):
    jobs = jobs_of(marker, seeds=(0, 1)) + [Job("m", "s", 1, {"other": 1})]
    with pytest.raises(ValueError, match=r"duplicate jobs: method=m__setting=s__seed=1$"):
        run_jobs(_job, jobs, tmp_path / "out", workers=0, log=Log())
    assert not (tmp_path / "out").exists() and calls(marker) == {}


# ---- running and storing ----

def test_serial_and_two_workers_give_the_same_results(tmp_path, marker, fn):
    jobs = jobs_of(marker, seeds=(0, 1, 2, 3))
    serial = run_jobs(fn, jobs, tmp_path / "a", workers=0, log=Log())
    log = Log()
    pooled = run_jobs(fn, jobs, tmp_path / "b", workers=2, log=log)
    assert "4 to run on 2 local workers" in log[0]
    assert list(serial) == list(pooled) == [j.key for j in jobs]
    for job in jobs:
        for out, records in (("a", serial), ("b", pooled)):
            record = records[job.key]
            assert set(record) == {"job", "result", "wall_s", "finished", "host"}
            assert record["job"] == {"method": "m", "setting": "s", "seed": job.seed,
                                     "params": {"marker": str(marker)}}
            with open(tmp_path / out / "jobs" / f"{job.key}.json") as f:
                assert json.load(f) == record  # what is returned is what is stored
        assert serial[job.key]["result"] == pooled[job.key]["result"] == {
            "square": job.seed ** 2, "tag": "m/s", "pair": [1, 2]}
    assert calls(marker) == {j.key: 2 for j in jobs}


def test_workers_run_with_one_thread(tmp_path, marker, fn, monkeypatch):
    for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.setenv(v, "3")
    (record,) = run_jobs(fn, jobs_of(marker, seeds=(0,), threads=True), tmp_path,
                         workers=1, log=Log()).values()
    assert record["result"]["threads"] == dict.fromkeys(
        ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"), "1")
    assert record["result"]["torch_threads"] == 1


def test_worker_processes_need_a_module_level_function(tmp_path, marker):
    jobs = jobs_of(marker, seeds=(0,))
    with pytest.raises(ValueError, match="module-level"):
        run_jobs(lambda job: {}, jobs, tmp_path, workers=2, log=Log())
    assert calls(marker) == {}
    assert run_jobs(lambda job: {"x": 1}, jobs, tmp_path, workers=0, log=Log())[
        jobs[0].key]["result"] == {"x": 1}


@pytest.mark.parametrize("kwargs, match", [
    ({"workers": -1}, "workers"),
    ({"workers": 1.5}, "workers"),
    ({"workers": 0, "ray_address": "local"}, "serially"),
    ({"workers": 2, "ray_address": "ray://head:10001"}, "own CPUs"),
])
def test_bad_arguments_refused(tmp_path, marker, kwargs, match):
    with pytest.raises(ValueError, match=match):
        run_jobs(_job, jobs_of(marker), tmp_path, log=Log(), **kwargs)
    assert calls(marker) == {}


def test_resume_runs_only_the_jobs_not_stored(tmp_path, marker):
    first = run_jobs(_job, jobs_of(marker), tmp_path, workers=0, log=Log())
    log = Log()
    again = run_jobs(_job, jobs_of(marker, seeds=(0, 1, 2, 3)), tmp_path, workers=0, log=log)
    assert calls(marker) == {j.key: 1 for j in jobs_of(marker, seeds=(0, 1, 2, 3))}
    assert log[0] == ("[sweep] 4 jobs: 3 already done (resumed), 1 to run serially in "
                      "this process")
    assert {k: again[k] for k in first} == first
    log = Log()
    assert run_jobs(_job, jobs_of(marker, seeds=(0, 1, 2, 3)), tmp_path, log=log) == again
    assert log == ["[sweep] 4 jobs: all already done (resumed)"]
    assert sum(calls(marker).values()) == 4


@pytest.mark.parametrize("damage", [
    lambda text: text[: len(text) // 2].encode(),  # a write cut short
    lambda text: b"",
    lambda text: b"\xff\xfe\x00",
    lambda text: b"[1, 2]",  # JSON, but not a record
    lambda text: b'{"job": {}}',
], ids=["truncated", "empty", "binary", "not-a-record", "no-result"])
def test_unreadable_result_is_run_again(tmp_path, marker, damage):
    jobs = jobs_of(marker, seeds=(0, 1))
    first = run_jobs(_job, jobs, tmp_path, workers=0, log=Log())
    path = tmp_path / "jobs" / f"{jobs[1].key}.json"
    path.write_bytes(damage(path.read_text()))
    log = Log()
    again = run_jobs(_job, jobs, tmp_path, workers=0, log=log)
    assert any("WARN" in line and str(path) in line for line in log)
    assert calls(marker) == {jobs[0].key: 1, jobs[1].key: 2}
    assert again[jobs[1].key]["result"] == first[jobs[1].key]["result"]
    assert json.loads(path.read_text()) == again[jobs[1].key]


def test_stored_result_of_other_params_refused_before_anything(tmp_path, marker):
    run_jobs(_job, jobs_of(marker, seeds=(0,), lr=1), tmp_path, workers=0, log=Log())
    changed = jobs_of(marker, seeds=(5, 0), lr=2)
    path = tmp_path / "jobs" / f"{changed[1].key}.json"
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*delete.*another out_dir"):
        run_jobs(_job, changed, tmp_path, workers=0, log=Log())
    assert calls(marker) == {changed[1].key: 1}  # the new job (seed 5) did not run
    assert not (tmp_path / "jobs" / f"{changed[0].key}.json").exists()


@pytest.mark.parametrize("workers", [0, 2])
@pytest.mark.parametrize("mode, why", [
    ("raise", "RuntimeError: boom in method=m__setting=bad__seed=1"),
    ("list", "returned list, not a dict"),
    ("set", "not JSON serializable"),
])
def test_failed_job_is_reported_at_the_end_and_retried(tmp_path, marker, fn, workers, mode,
                                                       why):
    ok = jobs_of(marker, seeds=(0, 2))
    bad = Job("m", "bad", 1, {"marker": str(marker), "mode": mode})
    log = Log()
    with pytest.raises(RuntimeError, match=rf"1 of 3 jobs failed .*: {bad.key}$"):
        run_jobs(fn, [ok[0], bad, ok[1]], tmp_path, workers=workers, log=log)
    assert sorted(os.listdir(tmp_path / "jobs")) == sorted(f"{j.key}.json" for j in ok)
    (failure,) = [line for line in log if "FAILED" in line]
    assert failure.startswith(f"[sweep] {log.index(failure)}/3 FAILED: m bad seed 1 ({bad.key}):")
    assert why in failure and "Traceback" in failure
    fixed = Job("m", "bad", 1, {"marker": str(marker)})
    log = Log()
    records = run_jobs(fn, [ok[0], fixed, ok[1]], tmp_path, workers=workers, log=log)
    assert records[bad.key]["result"]["square"] == 1
    assert "2 already done (resumed), 1 to run" in log[0]
    assert calls(marker) == {ok[0].key: 1, bad.key: 2, ok[1].key: 1}


def test_progress_lines(tmp_path, marker):
    log = Log()
    run_jobs(_job, jobs_of(marker, method="c51_paper", setting="hard-2x500-noise"), tmp_path,
             workers=0, log=log)
    assert log[0] == "[sweep] 3 jobs: 0 already done (resumed), 3 to run serially in this process"
    num = r"\d+\.\d (s|min|h)"
    for i, line in enumerate(log[1:3]):
        assert re.fullmatch(rf"\[sweep\] {i + 1}/3 done: c51_paper hard-2x500-noise seed {i} "
                            rf"in {num} \(eta {num}\)", line), line
    assert re.fullmatch(rf"\[sweep\] 3/3 done: c51_paper hard-2x500-noise seed 2 in {num} "
                        rf"\(all 3 in {num}\)", log[3]), log[3]
    assert len(log) == 4


def test_ray_local(tmp_path, marker, fn, monkeypatch):
    ray = pytest.importorskip("ray", reason="ray is pinned in requirements.lock")
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # the workers must not inherit it
    # Ray's workers inherit the environment, not this process's sys.path (as spawned ones do)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([HERE, os.environ.get("PYTHONPATH", "")]))
    jobs = jobs_of(marker, threads=True)
    log = Log()
    t0 = time.monotonic()
    records = run_jobs(fn, jobs, tmp_path, workers=2, ray_address="local", log=log)
    print(f"ray: {time.monotonic() - t0:.1f} s")
    assert not ray.is_initialized()  # shut down, as this call started it
    assert "3 to run on Ray (local)" in log[0] and len(log) == 4
    for job in jobs:
        result = records[job.key]["result"]
        assert result["square"] == job.seed ** 2
        assert result["threads"]["MKL_NUM_THREADS"] == "1" and result["torch_threads"] == 1
        assert (tmp_path / "jobs" / f"{job.key}.json").exists()
    assert calls(marker) == {j.key: 1 for j in jobs}


def test_ray_missing_is_a_clear_error(tmp_path, marker, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(RuntimeError, match="pip install ray"):
        run_jobs(_job, jobs_of(marker), tmp_path, ray_address="local", log=Log())
    assert calls(marker) == {}


# ---- aggregation ----

T975_3 = 3.182446305284263  # Student t quantiles from a table: t_{0.975,3}, t_{0.95,3}
T95_3 = 2.353363434801823
SD_1234 = math.sqrt(5 / 3)  # sample std of 1, 2, 3, 4


@pytest.mark.parametrize("values, level, expected", [
    ([1, 2, 3, 4], 0.95, (2.5, 2.5 - T975_3 * SD_1234 / 2, 2.5 + T975_3 * SD_1234 / 2, 4)),
    (np.array([4.0, 1, 3, 2]), 0.9, (2.5, 2.5 - T95_3 * SD_1234 / 2, 2.5 + T95_3 * SD_1234 / 2,
                                     4)),
    ([7.5], 0.95, (7.5, 7.5, 7.5, 1)),
    ([3, 3, 3], 0.95, (3.0, 3.0, 3.0, 3)),
])
def test_mean_ci(values, level, expected):
    got = mean_ci(values, level)
    assert got[3] == expected[3]
    assert got[:3] == pytest.approx(expected[:3], rel=1e-12)


@pytest.mark.parametrize("values, level, match", [
    ([], 0.95, "no values"),
    ([1.0, float("nan")], 0.95, "NaN"),
    ([1.0, float("inf")], 0.95, "infinite"),
    ([1, 2], 1.5, "level"),
])
def test_mean_ci_refuses(values, level, match):
    with pytest.raises(ValueError, match=match):
        mean_ci(values, level)


def test_summarise_groups_in_order_of_first_appearance():
    rows = [{"method": "b", "setting": "x", "seed": 0, "mae": 1.0, "t": 10},
            {"method": "a", "setting": "x", "seed": 0, "mae": 5.0, "t": 50},
            {"method": "b", "setting": "x", "seed": 1, "mae": 2.0, "t": 20},
            {"method": "b", "setting": "y", "seed": 0, "mae": 3.0, "t": 70},
            {"method": "b", "setting": "x", "seed": 2, "mae": 3.0, "t": 30},
            {"method": "b", "setting": "x", "seed": 3, "mae": 4.0, "t": 40}]
    out = summarise(rows, by=("method", "setting"), values=("mae", "t"))
    assert [(r["method"], r["setting"], r["n"]) for r in out] == [
        ("b", "x", 4), ("a", "x", 1), ("b", "y", 1)]
    assert list(out[0]) == ["method", "setting", "n", "mae_mean", "mae_lo", "mae_hi",
                            "t_mean", "t_lo", "t_hi"]
    half = T975_3 * SD_1234 / 2
    assert [out[0][k] for k in ("mae_mean", "mae_lo", "mae_hi")] == pytest.approx(
        [2.5, 2.5 - half, 2.5 + half])
    assert [out[0][k] for k in ("t_mean", "t_lo", "t_hi")] == pytest.approx(
        [25.0, 25.0 - 10 * half, 25.0 + 10 * half])  # t = 10 mae in this group
    assert out[1] == {"method": "a", "setting": "x", "n": 1, "mae_mean": 5.0, "mae_lo": 5.0,
                      "mae_hi": 5.0, "t_mean": 50.0, "t_lo": 50.0, "t_hi": 50.0}
    assert summarise(rows, by=(), values=("mae",))[0]["n"] == 6
    assert summarise([], by=("method",), values=("mae",)) == []


@pytest.mark.parametrize("rows, by, values, error, match", [
    ([{"method": "a"}], ("method",), ("mae",), ValueError, "row 0 has no mae"),
    ([{"method": "a", "mae": 1.0}, {"method": "a", "mae": float("nan")}], ("method",),
     ("mae",), ValueError, r"mae of group \{'method': 'a'\}.*NaN"),
    ([{"method": "a", "mae": 1.0}], "method", ("mae",), TypeError, "tuples"),
])
def test_summarise_refuses(rows, by, values, error, match):
    with pytest.raises(error, match=match):
        summarise(rows, by, values)


def test_markdown_table():
    rows = [{"method": "greedy", "n": 10, "mae": 1.23456, "note": "a|b"},
            {"method": "c51", "n": 3, "mae": 0.5}]
    assert markdown_table(rows, ["method", "n", "mae", "note"], {"mae": ".2f"}) == (
        "| method | n | mae | note |\n"
        "| --- | ---: | ---: | --- |\n"
        "| greedy | 10 | 1.23 | a\\|b |\n"
        "| c51 | 3 | 0.50 |  |\n")
    with pytest.raises(ValueError, match="maes"):
        markdown_table(rows, ["method", "mae"], {"maes": ".2f"})
    with pytest.raises(ValueError, match="column"):
        markdown_table(rows, [])


def test_write_csv(tmp_path):
    rows = [{"method": "a", "mae": 0.1, "extra": 1}, {"method": "b", "n": 2}]
    path = tmp_path / "t.csv"
    write_csv(path, rows)
    assert path.read_text() == "method,mae,extra,n\na,0.1,1,\nb,,,2\n"
    write_csv(path, rows, columns=["n", "method"])
    with open(path, newline="") as f:
        assert list(csv.DictReader(f)) == [{"n": "", "method": "a"}, {"n": "2", "method": "b"}]
    assert not os.path.exists(str(path) + ".tmp")
