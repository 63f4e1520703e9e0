"""Offline trainer: the quick preset end to end, exact resume, the checkpoint as a policy,
landed drones' rows, clear errors on bad checkpoints, and a cheap learning check."""
import csv
import dataclasses
import json
import os
import shutil

import numpy as np
import pytest
import torch

from smog_assimilator.blue import BlueParams
from smog_common.mission import MissionConfig, random_start_cells
from smog_planner.env import SmogParallelEnv
from smog_planner.learning.c51 import BatchedC51, CheckpointError
from smog_planner.learning.c51_config import support_bounds
from smog_planner.learning.evaluation import evaluate
from smog_planner.learning.replay_buffer import MultiAgentReplayBuffer
from smog_planner.learning.train import TrainConfig, Trainer, preset, support_for, train
from smog_planner.learning.train_cli import main
from smog_planner.learning.train_files import METRIC_COLUMNS, read_metrics
from smog_planner.learning.train_plots import plot_curves
from smog_planner.planners.policies import RandomNavigation, make_policy, run_episode


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One uninterrupted quick-preset run (with the replay buffer saved), shared by the tests."""
    out = tmp_path_factory.mktemp("quick")
    cfg = preset("quick", out=str(out), save_replay=True)
    lines = []
    summary = train(cfg, log=lines.append)
    return cfg, summary, lines


def _copy_run(quick, tmp_path):
    cfg, _, _ = quick
    dst = tmp_path / "run"
    shutil.copytree(cfg.out, dst)
    return cfg.replace(out=str(dst))


def test_quick_preset_runs_end_to_end(quick):
    cfg, summary, lines = quick
    out = cfg.out
    for name in ("metrics.csv", "curves.png", "checkpoint.pt", "trainer_state.json",
                 "replay.npz", "baselines.json"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    with open(os.path.join(out, "curves.png"), "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    rows = read_metrics(os.path.join(out, "metrics.csv"))
    assert _rows(os.path.join(out, "metrics.csv"))[0] == list(METRIC_COLUMNS)
    assert [r["step"] for r in rows] == [0, 100, 200, 300]
    assert all(np.isfinite(r["eval_mae_mean"]) and r["eval_mae_std"] >= 0 for r in rows)
    assert all(r["eval_illegal"] == 0 for r in rows)
    assert rows[-1]["train_steps"] == 201 and rows[-1]["episodes"] == summary["episodes"] > 0
    assert np.isfinite(rows[-1]["loss"]) and np.isfinite(rows[-1]["mean_return"])
    assert summary["step"] == 300 and summary["start_step"] == 0 and not summary["stopped"]
    # the user sees the config (with delta and bias), one line per evaluation, a summary
    assert "delta=0.014" in lines[0] and "bias=over" in lines[0] and "scheme=difference" in lines[0]
    assert sum("eval MAE" in ln and "[train] step" in ln for ln in lines) == len(rows)
    assert lines[-1].startswith("[train] done: 300 steps")
    base = json.load(open(os.path.join(out, "baselines.json")))
    assert base["eval_seeds"] == [0, 1] and base["random"]["mae_mean"] > 0
    # plot_curves is usable on its own
    png = plot_curves(os.path.join(out, "metrics.csv"), os.path.join(out, "again.png"))
    assert os.path.getsize(png) > 0


def test_resume_continues_exactly(quick, tmp_path):
    cfg, _, _ = quick
    part = cfg.replace(out=str(tmp_path / "part"), baselines=False)
    calls = []
    s1 = train(part, should_stop=lambda: calls.append(1) or len(calls) > 152, log=lambda s: None)
    assert s1["stopped"] and s1["step"] == 152
    state = json.load(open(tmp_path / "part" / "trainer_state.json"))
    assert state["step"] == 152 and state["episode"]["actions"], "stop should fall mid-episode"
    s2 = train(part, resume=True, log=lambda s: None)
    assert s2["start_step"] == 152 and s2["step"] == 300
    # same metrics (the end-of-run row at 152 was dropped) and same networks/buffer
    strip = lambda rows: [r[:-1] for r in rows]  # noqa: E731  (wall time differs)
    assert (strip(_rows(tmp_path / "part" / "metrics.csv"))
            == strip(_rows(os.path.join(cfg.out, "metrics.csv"))))
    a = BatchedC51.load(os.path.join(cfg.out, "checkpoint.pt"))
    b = BatchedC51.load(str(tmp_path / "part" / "checkpoint.pt"))
    assert a.train_step == b.train_step == 201 and a.env_step == b.env_step == 300
    for p, q in zip(a.params + a.target_params, b.params + b.target_params):
        assert torch.equal(p, q)
    ra = MultiAgentReplayBuffer.load(os.path.join(cfg.out, "replay.npz"))
    rb = MultiAgentReplayBuffer.load(str(tmp_path / "part" / "replay.npz"))
    for k in ("obs", "actions", "rewards", "dones"):
        np.testing.assert_array_equal(ra.get(k), rb.get(k))
    assert ([g.bit_generator.state for g in ra.rngs]
            == [g.bit_generator.state for g in rb.rngs])



def test_trainer_driven_by_hand_matches_train(quick, tmp_path):
    """Trainer.fresh / step / save / resume / run: the same learners as one train() call."""
    cfg, _, _ = quick
    part = cfg.replace(out=str(tmp_path / "hand"), baselines=False)
    t = Trainer.fresh(part, log=lambda s: None)
    assert t.steps == 0 and [r["step"] for r in read_metrics(t.files.metrics)] == [0]
    updates = [t.step() for _ in range(101)]
    assert [u is None for u in updates[98:]] == [True, False, False]  # learning_starts 100
    t.save()
    r = Trainer.resume(part, log=lambda s: None)
    assert r.steps == r.start_step == 101 and r.learner.replay.size == 101
    assert r.state.episode == t.state.episode and r.state.tally == t.state.tally
    assert r.learner.rng_states() == t.learner.rng_states()
    assert r.setup.team.env.episode == t.setup.team.env.episode == t.state.episodes
    assert r.run()["step"] == 300
    a = BatchedC51.load(os.path.join(cfg.out, "checkpoint.pt"))
    b = BatchedC51.load(r.files.checkpoint)
    assert a.train_step == b.train_step == 201
    for p, q in zip(a.params + a.target_params, b.params + b.target_params):
        assert torch.equal(p, q)


def test_checkpoint_plays_through_make_policy(quick):
    cfg, summary, _ = quick
    pol = make_policy("greedy", checkpoint=summary["checkpoint"])
    env = SmogParallelEnv(cfg.mission)
    maes = []
    for seed in (0, 1, 7):
        m = run_episode(env, pol, seed=seed)
        assert not env.agents and m["illegal_actions"] == 0 and m["steps"] > 0
        assert max(m["distance_per_drone"]) <= 500.0 + 1e-9
        maes.append(m["mae_analysis"])
    # the checkpoint is the policy the last evaluation measured (eval seeds 0, 1)
    assert np.isclose(np.mean(maes[:2]), summary["final_eval_mae"], rtol=1e-5)
    assert pol.learner.metadata["mission"]["scheme"] == "difference"


def test_training_episodes_are_the_assimilators(quick, tmp_path):
    """Training episode k starts from the k-th draw of random_start_cells on
    default_rng(mission seed), as the assimilator's Coordinator draws them, and is env
    episode k (the drones' sensor noise)."""
    cfg, _, _ = quick
    t = Trainer.fresh(cfg.replace(out=str(tmp_path / "ep"), baselines=False), log=lambda s: None)
    env, rng = t.setup.team.env, np.random.default_rng(cfg.mission.seed)
    seen = 0
    while seen < 3:
        assert env.episode == t.state.episodes == seen
        start = random_start_cells(rng, env.grid.n, cfg.mission.n_drones).tolist()
        assert t.state.episode.start_cells == start
        assert env.fleet.cells.tolist() == start and not t.state.episode.actions
        while t.state.episodes == seen:
            t.step()
        seen += 1


def test_landed_drones_store_absorbing_rows(quick):
    cfg, _, _ = quick
    buf = MultiAgentReplayBuffer.load(os.path.join(cfg.out, "replay.npz"))
    obs, nxt, act, rew, done, nmask = (buf.get(k) for k in (
        "obs", "next_obs", "actions", "rewards", "dones", "next_masks"))
    land = buf.n_actions - 1
    n_absorbing = 0
    for i in range(buf.n_agents):
        landed = False
        for t in range(buf.size):
            if landed:  # after its landing transition, until the episode ends
                n_absorbing += 1
                assert done[i, t] and act[i, t] == land and rew[i, t] == 0
                np.testing.assert_array_equal(obs[i, t], nxt[i, t])
                assert nmask[i, t, land] and nmask[i, t].sum() == 1
            elif done[i, t]:  # the landing transition itself: a live drone chose land
                assert act[i, t] == land and nmask[i, t].sum() == 1
                landed = True
            else:
                assert nmask[i, t].any()
            if done[:, t].all():  # episode over: next row starts a new one
                landed = False
    assert n_absorbing > 0  # drones do land at different slots in the quick mission


def test_support_bounds_per_scheme(quick):
    cfg, summary, _ = quick
    env = SmogParallelEnv(cfg.mission)
    s = BlueParams(alpha=0.3, delta=env.config.delta).sigma(env.x_b).mean()
    lo, hi, rule = support_for(cfg.mission, env.x_b, 50.0, 0.99)
    assert (lo, hi) == pytest.approx((-s, 2 * s)) and "DA" in rule
    learner = BatchedC51.load(summary["checkpoint"])
    assert (learner.config.v_min, learner.config.v_max) == pytest.approx((-s, 2 * s))
    none = dataclasses.replace(cfg.mission, bias="none")
    assert support_for(none, env.x_b, 50.0, 0.99)[:2] == pytest.approx((-2 * s, 2 * s))
    gt = MissionConfig(scheme="gt_difference", budgets=2000.0)
    assert support_for(gt, env.x_b, 50.0, 0.99)[:2] == pytest.approx(
        support_bounds(0.0, 1.0, 0.99, horizon=41, margin=0.05))


def test_bad_checkpoints_give_clear_errors(quick, tmp_path, capsys):
    cfg = _copy_run(quick, tmp_path)
    ckpt = os.path.join(cfg.out, "checkpoint.pt")
    data = bytearray(open(ckpt, "rb").read())
    data[len(data) // 2] ^= 0xFF
    open(ckpt, "wb").write(bytes(data))
    with pytest.raises(CheckpointError, match="corrupt"):
        train(cfg.replace(total_steps=400), resume=True, log=lambda s: None)
    with pytest.raises(CheckpointError, match="corrupt"):
        make_policy("greedy", checkpoint=ckpt)
    assert main(["--resume", "--out", cfg.out, "--steps", "400"]) == 2
    assert "corrupt" in capsys.readouterr().err
    with open(os.path.join(cfg.out, "trainer_state.json"), "w") as f:
        f.write('{"format": "smog_planner.learning.train.Trai')  # truncated
    with pytest.raises(CheckpointError, match="corrupt"):
        train(cfg, resume=True, log=lambda s: None)


def test_resume_refuses_mismatches(quick, tmp_path):
    cfg = _copy_run(quick, tmp_path)
    other = cfg.replace(mission=dataclasses.replace(cfg.mission, scheme="equal_split"))
    with pytest.raises(CheckpointError, match="scheme"):
        train(other, resume=True, log=lambda s: None)
    os.remove(os.path.join(cfg.out, "replay.npz"))  # the state says it was saved
    with pytest.raises(CheckpointError, match="replay.npz"):
        train(cfg.replace(total_steps=400), resume=True, log=lambda s: None)
    with pytest.raises(CheckpointError, match="no trainer state"):
        train(cfg.replace(out=str(tmp_path / "empty")), resume=True, log=lambda s: None)


def test_config_validation():
    with pytest.raises(ValueError, match="eval_every"):
        TrainConfig(eval_every=0)
    with pytest.raises(ValueError, match="c51"):
        TrainConfig(c51={"not_a_field": 1})
    with pytest.raises(ValueError, match="learning_starts"):
        TrainConfig(c51={"buffer_capacity": 10, "learning_starts": 100})
    cfg = preset("paper")
    assert cfg.total_steps == 100_000 and cfg.eval_every == 1000 and cfg.c51 == {}
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


def test_cli_prints_config_and_summary(tmp_path, capsys):
    out = str(tmp_path / "cli")
    rc = main(["--preset", "quick", "--out", out, "--steps", "120", "--eval-every", "60",
               "--no-baselines", "--budget", "400", "--alpha", "0.5", "--threads", "1"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "delta=0.014" in text and "bias=over" in text
    assert "alpha=0.5" in text and "budgets=400.0" in text
    assert "[train] done: 120 steps" in text
    assert [r["step"] for r in read_metrics(os.path.join(out, "metrics.csv"))] == [0, 60, 120]
    # a fresh run does not silently replace a run
    assert main(["--preset", "quick", "--out", out, "--steps", "10", "--no-baselines"]) == 2
    assert "already holds a training run" in capsys.readouterr().err
    # --resume takes the run's own config; only resumable fields may change
    assert main(["--resume", "--out", out, "--steps", "180"]) == 0
    assert "resumed at step 120" in capsys.readouterr().out
    assert main(["--resume", "--out", out, "--alpha", "0.3"]) == 2
    assert "alpha" in capsys.readouterr().err


def test_learning_beats_random_navigation(tmp_path):
    """1 drone, 500 m, lr 1e-3, 1500 steps: the greedy policy must beat random navigation's
    mean final MAE on the same 10 eval starts (and the untrained net).  Measured: learned
    1.52-1.98 ppm over trainer seeds 0-3, random 2.77, untrained 2.9-3.3, MAE(x_b) 3.74."""
    mission = MissionConfig(n_drones=1, budgets=500.0)
    cfg = preset("quick", mission=mission, total_steps=1500, eval_every=1500, eval_episodes=10,
                 checkpoint_every=1500, baselines=False, out=str(tmp_path / "learn"),
                 c51=dict(lr=1e-3, batch_size=32, buffer_capacity=10_000, learning_starts=200))
    summary = train(cfg, log=lambda s: None)
    rows = read_metrics(summary["metrics"])
    random_mae = evaluate(SmogParallelEnv(mission), RandomNavigation(seed=0),
                          range(10))["eval_mae_mean"]
    assert summary["final_eval_mae"] < 0.85 * random_mae, (summary["final_eval_mae"], random_mae)
    assert summary["final_eval_mae"] < rows[0]["eval_mae_mean"]


def test_a_run_from_an_init_checkpoint_keeps_its_settings_and_resumes(quick, tmp_path):
    out = quick[0].out
    source = BatchedC51.load(os.path.join(out, "checkpoint.pt"))
    cfg = preset("quick", out=str(tmp_path / "init"), save_replay=True, baselines=False,
                 init_checkpoint=os.path.join(out, "checkpoint.pt"),
                 total_steps=source.env_step + 60, checkpoint_every=40, eval_every=1000,
                 scenario="fft07:wind_from=300")
    t = Trainer.fresh(cfg, log=lambda s: None)
    assert t.learner.net.config == source.config and t.steps == source.env_step
    for a, b in zip(t.learner.net.params, source.params):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    t.run()
    again = Trainer.resume(cfg.replace(total_steps=source.env_step + 90), log=lambda s: None)
    assert again.steps == source.env_step + 60 and again.learner.replay.size == 60
    again.run()
    assert again.steps == source.env_step + 90
