#!/usr/bin/env python3
"""Training throughput of the independent C51 learners: batched vs the obvious per-agent loop.

    python benchmarks/bench_train.py            # full run (~1 min on 2 cores)
    python benchmarks/bench_train.py --quick    # a few seconds, for CI
    python benchmarks/bench_train.py --threads 1,2 --obs-dim 112 --n-actions 101 --device cpu

One "update" = sample a batch of 128 joint transitions from the replay buffer + one training
step of all N agents (target computation, loss, backward, Adam, periodic target copy).

Variants (same networks obs -> 128 -> 64 -> A*51, same batch, same C51 maths):
  batched                   smog_planner.learning.c51.BatchedC51 (stacked weights, one computation)
  batched, full logits      the same with the online output layer evaluated for all actions
                            (ablation: shows what the taken-action-only evaluation buys)
  loop of 1-agent batched   N separate BatchedC51(n_agents=1) learners updated one after the
                            other: same code and tricks, no batching ACROSS agents (ablation)
  loop, tuned               N nn.Sequential learners, each its own fused Adam, vectorised
                            projection, full forward/backward per agent
  loop, obvious (ref)       as CleanRL's c51.py: N nn.Sequential learners, each its own
                            torch.optim.Adam (default implementation), full forward/backward,
                            vectorised projection  <- the reference of the "vs loop" column
  loop, CleanRL projection  the obvious loop with CleanRL's projection as written (a Python
                            loop of index_add_ over the batch rows)

Threads: torch intra-op threads are pinned per measurement with torch.set_num_threads(t)
(t from --threads) and inter-op threads to 1; variants are interleaved and each figure is
the median of --repeats timed blocks, to resist noise on a shared machine.

Environment steps/s: `env_steps_per_second(step_fn)` below is the hook for the lead to add
the PettingZoo env figure once the env exists; this script does not call it.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

try:
    from smog_planner.learning.c51 import BatchedC51, categorical_projection
    from smog_planner.learning.c51_config import C51Config
    from smog_planner.learning.replay_buffer import MultiAgentReplayBuffer
except ImportError:  # run from a source checkout without installing
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
    from smog_planner.learning.c51 import BatchedC51, categorical_projection
    from smog_planner.learning.c51_config import C51Config
    from smog_planner.learning.replay_buffer import MultiAgentReplayBuffer

TARGET_UPDATES_PER_S = 60.0
TARGET_RATIO = 2.0


# ============================================================================ env hook
def env_steps_per_second(step_fn: Callable[[], object], min_seconds: float = 2.0,
                         warmup_steps: int = 10) -> float:
    """Steps per second of step_fn (ONE joint env step; it resets the env itself when an
    episode ends) over at least `min_seconds` of wall time."""
    for _ in range(warmup_steps):
        step_fn()
    n, t0 = 0, time.perf_counter()
    while True:
        step_fn()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= min_seconds:
            return n / dt


# ================================================================ per-agent loop reference
class LoopC51:
    """The obvious implementation: one independent C51 learner per agent, trained one after
    the other (CleanRL c51.py style networks and update, plus legal-action masks)."""

    def __init__(self, n_agents, obs_dim, n_actions, cfg: C51Config, device, fused_adam: bool,
                 cleanrl_projection: bool, seed: int = 0):
        torch.manual_seed(seed)
        self.cfg, self.n, self.a, self.k = cfg, n_agents, n_actions, cfg.n_atoms
        self.device = torch.device(device)
        self.cleanrl_projection = cleanrl_projection
        sizes = (obs_dim, *cfg.hidden, n_actions * cfg.n_atoms)

        def net():
            layers = []
            for i in range(len(sizes) - 1):
                layers.append(nn.Linear(sizes[i], sizes[i + 1]))
                if i < len(sizes) - 2:
                    layers.append(nn.ReLU())
            return nn.Sequential(*layers).to(self.device)

        self.nets = [net() for _ in range(n_agents)]
        self.targets = [net() for _ in range(n_agents)]
        for t, q in zip(self.targets, self.nets):
            t.load_state_dict(q.state_dict())
        kw = dict(lr=cfg.lr, betas=cfg.adam_betas, eps=cfg.adam_eps)
        if fused_adam:
            kw["fused"] = True
        self.opts = [torch.optim.Adam(q.parameters(), **kw) for q in self.nets]
        self.z = torch.linspace(cfg.v_min, cfg.v_max, cfg.n_atoms, device=self.device)
        self.steps = 0

    def _project(self, tz, p):
        if not self.cleanrl_projection:
            return categorical_projection(tz, p, self.cfg.v_min, self.cfg.v_max)
        # CleanRL c51.py as written
        cfg = self.cfg
        dz = (cfg.v_max - cfg.v_min) / (cfg.n_atoms - 1)
        b = (tz.clamp(cfg.v_min, cfg.v_max) - cfg.v_min) / dz
        lo = b.floor().clamp(0, cfg.n_atoms - 1)
        up = b.ceil().clamp(0, cfg.n_atoms - 1)
        d_lo = (up + (lo == up).float() - b) * p
        d_up = (b - lo) * p
        out = torch.zeros_like(p)
        for i in range(out.size(0)):
            out[i].index_add_(0, lo[i].long(), d_lo[i])
            out[i].index_add_(0, up[i].long(), d_up[i])
        return out

    def update(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        cfg, k = self.cfg, self.k
        losses = []
        for i in range(self.n):
            def t(key, dt=torch.float32, i=i):
                return torch.as_tensor(batch[key][i], device=self.device).to(dt)
            obs, next_obs = t("obs"), t("next_obs")
            act, rew = t("actions", torch.int64), t("rewards")
            mask, done = t("next_masks", torch.bool), t("dones", torch.bool)
            bsz = obs.shape[0]
            rows = torch.arange(bsz, device=self.device)
            with torch.no_grad():
                p_next = torch.softmax(self.targets[i](next_obs).view(bsz, self.a, k), -1)
                q = (p_next @ self.z).masked_fill(~mask, -math.inf)
                p_star = p_next[rows, q.argmax(-1)]
                tz = cfg.reward_scale * rew[:, None] + cfg.gamma * (~done).float()[:, None] * self.z
                target = self._project(tz, p_star)
            logits = self.nets[i](obs).view(bsz, self.a, k)[rows, act]
            loss = -(target * F.log_softmax(logits, -1)).sum(-1).mean()
            self.opts[i].zero_grad(set_to_none=True)
            loss.backward()
            self.opts[i].step()
            losses.append(loss.detach())
        self.steps += 1
        if self.steps % cfg.target_update_period == 0:
            for tnet, qnet in zip(self.targets, self.nets):
                tnet.load_state_dict(qnet.state_dict())
        return torch.stack(losses).cpu().numpy()


# ============================================================================ measurement
def make_replay(n_agents, obs_dim, n_actions, size, seed=0) -> MultiAgentReplayBuffer:
    rng = np.random.default_rng(seed)
    rb = MultiAgentReplayBuffer(n_agents, obs_dim, n_actions, size,
                                [np.random.default_rng([seed, i]) for i in range(n_agents)])
    chunk = 1000
    for start in range(0, size, chunk):
        t = min(chunk, size - start)
        masks = rng.random((t, n_agents, n_actions)) < 0.9
        masks[..., -1] = True
        rb.add_batch(rng.normal(size=(t, n_agents, obs_dim)).astype(np.float32),
                     rng.integers(0, n_actions, (t, n_agents)),
                     rng.normal(size=(t, n_agents)).astype(np.float32),
                     rng.normal(size=(t, n_agents, obs_dim)).astype(np.float32),
                     masks, rng.random(t) < 0.05)
    return rb


def _sync(device):
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def time_block(update, rb, batch_size, n_updates, device) -> float:
    """Updates per second over one block of n_updates (sampling included)."""
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(n_updates):
        update(rb.sample(batch_size))
    _sync(device)
    return n_updates / (time.perf_counter() - t0)


def build_variants(args, cfg) -> dict[str, Callable]:
    n, d, a, dev = args.n_agents, args.obs_dim, args.n_actions, args.device
    batched = BatchedC51(n, d, a, cfg, device=dev, seed=0)
    full = BatchedC51(n, d, a, cfg, device=dev, seed=0)
    full.chosen_logits_only = False
    singles = [BatchedC51(1, d, a, cfg, device=dev, seed=i) for i in range(n)]

    def singles_update(batch):
        return [s.update({k: v[i:i + 1] for k, v in batch.items()}) for i, s in enumerate(singles)]

    tuned = LoopC51(n, d, a, cfg, dev, fused_adam=True, cleanrl_projection=False)
    obvious = LoopC51(n, d, a, cfg, dev, fused_adam=False, cleanrl_projection=False)
    cleanrl = LoopC51(n, d, a, cfg, dev, fused_adam=False, cleanrl_projection=True)
    variants = {
        "batched": batched.update,
        "batched, full logits": full.update,
        "loop of 1-agent batched": singles_update,
        "loop, tuned": tuned.update,
        "loop, obvious (ref)": obvious.update,
        "loop, CleanRL projection": cleanrl.update,
    }
    if args.variants:
        keep = [v.strip() for v in args.variants.split(";")]
        variants = {k: v for k, v in variants.items() if k in keep or k == "loop, obvious (ref)"}
    return variants


def run(args) -> list[dict]:
    cfg = C51Config(batch_size=args.batch)
    rb = make_replay(args.n_agents, args.obs_dim, args.n_actions, args.replay_size)
    variants = build_variants(args, cfg)
    rows = []
    for threads in args.thread_list:
        torch.set_num_threads(threads)
        for upd in variants.values():  # warm-up (allocator, MKL/oneDNN kernels)
            for _ in range(args.warmup):
                upd(rb.sample(args.batch))
        rates = {name: [] for name in variants}
        for _ in range(args.repeats):  # interleave variants against drift on a shared machine
            for name, upd in variants.items():
                n_upd = args.updates if "CleanRL" not in name else max(2, args.updates // 4)
                rates[name].append(time_block(upd, rb, args.batch, n_upd, args.device))
        ref = statistics.median(rates["loop, obvious (ref)"])
        for name, r in rates.items():
            med = statistics.median(r)
            rows.append(dict(variant=name, threads=threads, updates_per_s=med,
                             min=min(r), max=max(r), ratio=med / ref))
    return rows


def print_table(rows, args):
    label = "[quick: CI-sized, noisy] " if args.quick else ""
    print(f"C51 training updates/s {label}(N={args.n_agents} agents, batch={args.batch}, "
          f"obs_dim={args.obs_dim}, actions={args.n_actions}, atoms=51, hidden=(128, 64), "
          f"device={args.device})")
    print(f"torch {torch.__version__}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs visible, interop threads {torch.get_num_interop_threads()}, "
          f"median of {args.repeats} blocks of {args.updates} updates (sampling included)")
    head = f"{'variant':<26} {'threads':>7} {'updates/s':>10} {'(min-max)':>15} {'vs loop':>8}"
    print(head)
    print("-" * len(head))
    for r in rows:
        rng = f"({r['min']:.0f}-{r['max']:.0f})"
        print(f"{r['variant']:<26} {r['threads']:>7d} {r['updates_per_s']:>10.1f} {rng:>15} "
              f"{r['ratio']:>7.2f}x")
    ok = True
    for r in rows:
        if r["variant"] == "batched":
            met = r["updates_per_s"] >= TARGET_UPDATES_PER_S and r["ratio"] >= TARGET_RATIO
            ok &= met
            print(f"target (>= {TARGET_UPDATES_PER_S:.0f} updates/s and >= {TARGET_RATIO:.0f}x the "
                  f"obvious loop) at {r['threads']} thread(s): {'met' if met else 'NOT met'}")
    return ok


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a few seconds, for CI")
    p.add_argument("--n-agents", type=int, default=3)
    p.add_argument("--obs-dim", type=int, default=112,
                   help="default env: 100 map cells + 3 drones x (2 pos + 1 budget) + 3 one-hot id")
    p.add_argument("--n-actions", type=int, default=101, help="100 cells + land")
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--threads", default="1,2", help="comma list of torch intra-op thread counts")
    p.add_argument("--device", default="cpu")
    p.add_argument("--updates", type=int, default=None, help="updates per timed block")
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--warmup", type=int, default=None)
    p.add_argument("--replay-size", type=int, default=None)
    p.add_argument("--variants", default=None, help="';'-separated subset (reference always kept)")
    p.add_argument("--check", action="store_true", help="exit 1 if the target is not met")
    args = p.parse_args(argv)
    q = args.quick
    args.updates = args.updates or (6 if q else 60)
    args.repeats = args.repeats or (3 if q else 5)
    args.warmup = args.warmup if args.warmup is not None else (2 if q else 10)
    args.replay_size = args.replay_size or (2_000 if q else 20_000)
    args.thread_list = [int(t) for t in args.threads.split(",") if t.strip()]
    return args


def env_random_stepper(seed: int = 0):
    """One joint step of the default SmogParallelEnv with random legal actions (the env alone:
    BLUE, counterfactuals and rewards included, no learner)."""
    from smog_planner.env import SmogParallelEnv
    env = SmogParallelEnv()
    rng = np.random.default_rng(seed)
    state = {'obs': env.reset(seed=seed)[0]}

    def step():
        if not env.agents:
            state['obs'] = env.reset()[0]
        acts = {a: int(rng.choice(np.flatnonzero(state['obs'][a]['action_mask'])))
                for a in env.agents}
        state['obs'] = env.step(acts)[0]
    return step


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already set in this process
        pass
    rows = run(args)
    ok = print_table(rows, args)
    rate = env_steps_per_second(env_random_stepper(), min_seconds=0.5 if args.quick else 3.0)
    print(f"env alone: SmogParallelEnv() default mission, random legal actions: "
          f"{rate:.0f} joint steps/s")
    return 0 if ok or not args.check else 1


if __name__ == "__main__":
    sys.exit(main())
