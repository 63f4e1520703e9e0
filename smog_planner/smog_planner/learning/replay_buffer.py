"""Multi-agent replay buffer for the independent C51 learners (numpy only, no torch, no rclpy).

One *transition* is one slot of the team: every agent i stores its own observation row
obs[i] (all rows are built from the same global state s_t), its action a_i, its own reward
column r_i (equal split or difference rewards, already computed by the credit assignment),
the next observation rows, the legal-action masks of the NEXT state (used to restrict the
target argmax) and the termination flag (no bootstrap).  `truncated` (time limit / aborted
episode: *does* bootstrap) is stored for bookkeeping and n-step extensions; the 1-step C51
update ignores it, which is exactly "truncated bootstraps".

Layout and memory
-----------------
Arrays are preallocated once, agent-major, so that a sampled batch comes out already in the
(N, B, ...) layout the batched learner consumes (no transpose on the hot path):

    obs, next_obs : (N, capacity, obs_dim) float32
    actions       : (N, capacity)          int32
    rewards       : (N, capacity)          float32
    next_masks    : (N, capacity, A)       bool
    dones         : (N, capacity)          bool   (terminated: no bootstrap)
    truncated     : (N, capacity)          bool

`np.zeros` memory is committed lazily by the OS, so resident memory grows with the fill
level; `nbytes` / `bytes_needed()` give the full-capacity figure.  With the paper's 3e5
capacity, 3 agents, obs_dim 112 and 101 actions that is ~0.9 GB, of which obs+next_obs are
~0.8 GB: per-agent rows repeat the shared global state N times and next_obs repeats the next
transition's obs.  Storing the state once plus agent ids would cut this ~3x, but ties the
buffer to the env's observation layout; kept general here.  Masks may be given as bool or
as the env's int8 0/1 `action_mask`.

Sampling is uniform with replacement (as TF-Agents' TFUniformReplayBuffer and SB3/CleanRL),
separately for each agent: agent j draws its own indices from its own `numpy.random.Generator`
rngs[j].  Every agent still learns from the team's joint transitions (all rows of a slot are
stored together), but not from the same ones in a batch, so that a drone's learner alone in
its own process (a 1-agent buffer with that agent's Generator) samples exactly what its row
of the N-agent buffer samples.  The Generators are part of the buffer's saved state, so a run
resumed from `save()`/`load()` draws exactly the batches the uninterrupted run would have
drawn.

Checkpoints are plain `.npz` files (no pickle: loaded with allow_pickle=False), written with
`checkpoint.write_atomic`.  Unreadable, truncated, corrupted (zip CRC) or inconsistent files
raise `CheckpointError` with the reason.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from typing import Optional

import numpy as np

from .checkpoint import CheckpointError, check_format, restore_rng, write_atomic

__all__ = ["CheckpointError", "MultiAgentReplayBuffer", "BATCH_KEYS", "as_bool_mask"]

REPLAY_FORMAT = "smog_planner.replay.MultiAgentReplayBuffer"  # the module's old name, as saved
REPLAY_FORMAT_VERSION = 2  # 2: one sampling Generator per agent

#: keys of the dict returned by `MultiAgentReplayBuffer.sample` (all agent-major, (N, B, ...)).
BATCH_KEYS = ("obs", "actions", "rewards", "next_obs", "next_masks", "dones", "truncated")

_DTYPES = {
    "obs": np.float32,
    "actions": np.int32,
    "rewards": np.float32,
    "next_obs": np.float32,
    "next_masks": np.bool_,
    "dones": np.bool_,
    "truncated": np.bool_,
}


def as_bool_mask(x, name: str = "mask") -> np.ndarray:
    """Legal-action mask as bool: bool arrays pass, integer 0/1 arrays (the env's int8
    `action_mask`) are converted, anything else is refused."""
    x = np.asarray(x)
    if x.dtype == np.bool_:
        return x
    if np.issubdtype(x.dtype, np.integer) and np.all((x == 0) | (x == 1)):
        return x.astype(np.bool_)
    raise ValueError(f"{name} must be bool or integer 0/1, got {x.dtype}"
                     + (" with other values" if np.issubdtype(x.dtype, np.integer) else ""))


class MultiAgentReplayBuffer:
    """Ring buffer of joint transitions of N independent learners.

    Args:
        n_agents: N.
        obs_dim: length of one agent's observation vector.
        n_actions: A (size of the legal-action masks).
        capacity: number of joint transitions kept (paper Table I: 3e5).
        rngs: one `numpy.random.Generator` per agent, that agent's sampling stream (their
            states are saved in checkpoints); `learner.agent_streams` makes them.
    """

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int, capacity: int,
                 rngs: Sequence[np.random.Generator]):
        for name, v in (("n_agents", n_agents), ("obs_dim", obs_dim), ("n_actions", n_actions),
                        ("capacity", capacity)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        self.n_agents = int(n_agents)
        self.obs_dim = int(obs_dim)
        self.n_actions = int(n_actions)
        self.capacity = int(capacity)
        self.rngs = list(rngs)
        if len(self.rngs) != self.n_agents:
            raise ValueError(f"need one Generator per agent ({self.n_agents}), "
                             f"got {len(self.rngs)}")
        n, c = self.n_agents, self.capacity
        self._data: dict[str, np.ndarray] = {
            "obs": np.zeros((n, c, self.obs_dim), np.float32),
            "actions": np.zeros((n, c), np.int32),
            "rewards": np.zeros((n, c), np.float32),
            "next_obs": np.zeros((n, c, self.obs_dim), np.float32),
            "next_masks": np.zeros((n, c, self.n_actions), np.bool_),
            "dones": np.zeros((n, c), np.bool_),
            "truncated": np.zeros((n, c), np.bool_),
        }
        self._ptr = 0      # next slot to write
        self._size = 0     # number of valid slots
        self.total_added = 0  # transitions ever added (not capped by capacity)

    # ------------------------------------------------------------------ sizes
    def __len__(self) -> int:
        return self._size

    @property
    def size(self) -> int:
        return self._size

    @property
    def full(self) -> bool:
        return self._size == self.capacity

    @property
    def nbytes(self) -> int:
        """Bytes of the preallocated arrays at full capacity."""
        return int(sum(a.nbytes for a in self._data.values()))

    @staticmethod
    def bytes_needed(capacity: int, n_agents: int, obs_dim: int, n_actions: int) -> int:
        """Bytes a buffer of this shape needs when full (to size capacity before allocating)."""
        per = n_agents * (2 * obs_dim * 4 + 4 + 4 + n_actions + 1 + 1)
        return int(capacity) * per

    # ------------------------------------------------------------------ writing
    def add(self, obs, actions, rewards, next_obs, next_masks, done, truncated=False) -> None:
        """Store one joint transition.

        obs, next_obs: (N, obs_dim); actions, rewards: (N,); next_masks: (N, A) bool;
        done / truncated: scalar (whole team) or (N,) per agent.  done=True: agent i's return
        after this transition is 0 (terminated, no bootstrap); truncated does bootstrap.
        """
        def lead(x):
            x = np.asarray(x)
            return x.reshape(1) if x.ndim == 0 else x[None]
        self.add_batch(lead(obs), lead(actions), lead(rewards), lead(next_obs), lead(next_masks),
                       lead(done), lead(truncated))

    def add_batch(self, obs, actions, rewards, next_obs, next_masks, dones, truncated=None) -> None:
        """Store T joint transitions at once (leading axis T, then the shapes of `add`).

        dones / truncated: (T,) (whole team) or (T, N).  Inputs are validated (shapes,
        action range, finite floats) before anything is written, so a bad call leaves the
        buffer unchanged.
        """
        n, d, a = self.n_agents, self.obs_dim, self.n_actions
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 3 or obs.shape[1:] != (n, d):
            raise ValueError(f"obs must have shape (T, {n}, {d}), got {obs.shape}")
        t = obs.shape[0]
        next_obs = np.asarray(next_obs, dtype=np.float32)
        if next_obs.shape != (t, n, d):
            raise ValueError(f"next_obs must have shape ({t}, {n}, {d}), got {next_obs.shape}")
        actions_in = np.asarray(actions)
        if actions_in.shape != (t, n):
            raise ValueError(f"actions must have shape ({t}, {n}), got {actions_in.shape}")
        if not np.issubdtype(actions_in.dtype, np.integer):
            if not np.all(np.equal(np.mod(actions_in, 1), 0)):
                raise ValueError("actions must be integers")
        actions_i = actions_in.astype(np.int64)
        if actions_i.size and (actions_i.min() < 0 or actions_i.max() >= a):
            raise ValueError(f"actions must lie in [0, {a}), got range "
                             f"[{actions_i.min()}, {actions_i.max()}]")
        rewards = np.asarray(rewards, dtype=np.float32)
        if rewards.shape != (t, n):
            raise ValueError(f"rewards must have shape ({t}, {n}), got {rewards.shape}")
        next_masks_in = as_bool_mask(next_masks, "next_masks")
        if next_masks_in.shape != (t, n, a):
            raise ValueError(f"next_masks must have shape ({t}, {n}, {a}), "
                             f"got {next_masks_in.shape}")
        dones = self._flags(dones, t, "dones")
        truncated = (np.zeros((t, n), np.bool_) if truncated is None
                     else self._flags(truncated, t, "truncated"))
        for name, arr in (("obs", obs), ("next_obs", next_obs), ("rewards", rewards)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} contains NaN or inf")
        if t == 0:
            return
        if t > self.capacity:  # only the newest `capacity` survive; same slots as T single adds
            cut = t - self.capacity
            obs, actions_i, rewards = obs[cut:], actions_i[cut:], rewards[cut:]
            next_obs, next_masks_in = next_obs[cut:], next_masks_in[cut:]
            dones, truncated = dones[cut:], truncated[cut:]
            self._ptr = int((self._ptr + cut) % self.capacity)
            self.total_added += cut
            t = self.capacity
        idx = (self._ptr + np.arange(t)) % self.capacity
        # (T, N, ...) -> agent-major (N, T, ...)
        self._data["obs"][:, idx] = obs.swapaxes(0, 1)
        self._data["actions"][:, idx] = actions_i.T
        self._data["rewards"][:, idx] = rewards.T
        self._data["next_obs"][:, idx] = next_obs.swapaxes(0, 1)
        self._data["next_masks"][:, idx] = next_masks_in.swapaxes(0, 1)
        self._data["dones"][:, idx] = dones.T
        self._data["truncated"][:, idx] = truncated.T
        self._ptr = int((self._ptr + t) % self.capacity)
        self._size = int(min(self.capacity, self._size + t))
        self.total_added += t

    def _flags(self, x, t: int, name: str) -> np.ndarray:
        x = np.asarray(x)
        if x.dtype != np.bool_:
            if not np.all((x == 0) | (x == 1)):
                raise ValueError(f"{name} must be boolean")
            x = x.astype(np.bool_)
        if x.shape == (t,):
            x = np.repeat(x[:, None], self.n_agents, axis=1)
        if x.shape != (t, self.n_agents):
            raise ValueError(f"{name} must have shape ({t},) or ({t}, {self.n_agents}), "
                             f"got {x.shape}")
        return x

    # ------------------------------------------------------------------ reading
    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """Uniformly sample `batch_size` stored transitions (with replacement) for each agent.

        Agent j's indices are rngs[j].integers(0, size, size=batch_size): each agent samples
        its own transitions from its own stream (module doc).  Returns a dict with keys
        `BATCH_KEYS`, agent-major, row j holding agent j's samples: obs (N, B, obs_dim)
        float32, actions (N, B) int32, rewards (N, B) float32, next_obs (N, B, obs_dim),
        next_masks (N, B, A) bool, dones (N, B) bool, truncated (N, B) bool.
        """
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        idx = np.stack([g.integers(0, self._size, size=int(batch_size)) for g in self.rngs])
        rows = np.arange(self.n_agents)[:, None]
        return {k: v[rows, idx] for k, v in self._data.items()}

    def get(self, k: str) -> np.ndarray:
        """Read-only view of the valid part of one stored array (agent-major)."""
        v = self._data[k][:, : self._size]
        v = v.view()
        v.flags.writeable = False
        return v

    # ------------------------------------------------------------------ checkpoints
    def state_meta(self) -> dict:
        """The JSON metadata saved next to the arrays: format, shapes, ring state, RNG states."""
        return {
            "format": REPLAY_FORMAT, "version": REPLAY_FORMAT_VERSION,
            "n_agents": self.n_agents, "obs_dim": self.obs_dim, "n_actions": self.n_actions,
            "capacity": self.capacity, "size": self._size, "ptr": self._ptr,
            "total_added": self.total_added,
            "rng_states": [g.bit_generator.state for g in self.rngs],
        }

    def save(self, path: str) -> None:
        """Write the buffer (valid slots only, plus ring pointer and RNG states) to `path`, an
        .npz file under exactly that name (atomically: a crash never leaves half a file)."""
        meta = json.dumps(self.state_meta())
        arrays = {k: v[:, : self._size] for k, v in self._data.items()}
        write_atomic(path, lambda f: np.savez(f, meta=np.array(meta), **arrays))

    @classmethod
    def load(cls, path: str, *, expect: Optional[dict] = None) -> MultiAgentReplayBuffer:
        """Read a buffer written by `save`.

        expect: optional dict with any of n_agents / obs_dim / n_actions / capacity that the
        caller requires; a mismatch raises CheckpointError (so a checkpoint of another
        scenario is never silently mixed into a run).
        """
        try:
            with np.load(path, allow_pickle=False) as z:
                files = set(z.files)
                missing = ({"meta"} | set(_DTYPES)) - files
                if missing:
                    raise CheckpointError(f"{path}: not a replay checkpoint "
                                          f"(missing {sorted(missing)})")
                meta = json.loads(str(z["meta"]))
                arrays = {k: z[k] for k in _DTYPES}
        except CheckpointError:
            raise
        except FileNotFoundError:
            raise CheckpointError(f"{path}: no such file") from None
        except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as e:
            raise CheckpointError(f"{path}: unreadable or corrupt replay checkpoint ({e})") from e
        check_format(meta, path, REPLAY_FORMAT, REPLAY_FORMAT_VERSION, "replay checkpoint")
        try:
            n, d, a, c = (int(meta[k]) for k in ("n_agents", "obs_dim", "n_actions", "capacity"))
            size, ptr, total = int(meta["size"]), int(meta["ptr"]), int(meta["total_added"])
            rng_states = list(meta["rng_states"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"{path}: incomplete replay metadata ({e})") from e
        for k, v in (expect or {}).items():
            if k not in ("n_agents", "obs_dim", "n_actions", "capacity"):
                raise ValueError(f"unknown expectation {k!r}")
            if int(meta[k]) != int(v):
                raise CheckpointError(f"{path}: {k} mismatch: checkpoint has {meta[k]}, "
                                      f"expected {v}")
        if not (0 <= size <= c and 0 <= ptr < max(c, 1) and (size == c or ptr == size % c)):
            raise CheckpointError(f"{path}: inconsistent ring state size={size} ptr={ptr} "
                                  f"capacity={c}")
        shapes = {"obs": (n, size, d), "next_obs": (n, size, d), "actions": (n, size),
                  "rewards": (n, size), "next_masks": (n, size, a), "dones": (n, size),
                  "truncated": (n, size)}
        for k, shp in shapes.items():
            if arrays[k].shape != shp:
                raise CheckpointError(f"{path}: array {k} has shape {arrays[k].shape}, "
                                      f"expected {shp}")
            if arrays[k].dtype != _DTYPES[k]:
                raise CheckpointError(f"{path}: array {k} has dtype {arrays[k].dtype}, "
                                      f"expected {np.dtype(_DTYPES[k])}")
        if len(rng_states) != n:
            raise CheckpointError(f"{path}: {len(rng_states)} RNG states for {n} agents")
        buf = cls(n, d, a, c, [restore_rng(st, path) for st in rng_states])
        for k in _DTYPES:
            buf._data[k][:, :size] = arrays[k]
        buf._size, buf._ptr, buf.total_added = size, ptr, total
        return buf
