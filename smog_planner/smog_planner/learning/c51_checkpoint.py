"""The file a `BatchedC51` is saved in (c51.py's `save` / `load`; torch, no rclpy).

File = 8-byte magic, payload length, SHA-256 of the payload, then a `torch.save` payload of
plain tensors/dicts (loadable with weights_only=True), written with
`checkpoint.write_atomic`.  The payload is `BatchedC51.state_dict()`.  Here: writing and
reading those bytes, checking the state against what the caller expects and against the
learner it is loaded into, and keeping some rows (agents) of it only.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import struct
from collections.abc import Iterator, Sequence
from typing import Any, Optional

import torch

from .c51_config import C51Config
from .checkpoint import CheckpointError, check_format, write_atomic

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "write_checkpoint",
           "read_checkpoint", "select_rows", "check_tensors", "inconsistent_is_error"]

CHECKPOINT_FORMAT = "smog_planner.c51.BatchedC51"
CHECKPOINT_VERSION = 1
_MAGIC = b"SMOGC51\x00"
_HEADER = struct.Struct("<8sQ32s")  # magic, payload length, sha256(payload)
_ADAM_MOMENTS = ("exp_avg", "exp_avg_sq")  # per-element Adam state; its "step" is shared
_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def write_checkpoint(path: str, state: dict[str, Any]) -> None:
    """Write `state` (a BatchedC51.state_dict()) as a checkpoint file, atomically."""
    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    write_atomic(path, _HEADER.pack(_MAGIC, len(payload), hashlib.sha256(payload).digest())
                 + payload)


@contextlib.contextmanager
def inconsistent_is_error(path: str) -> Iterator[None]:
    """Report the errors of a checkpoint's contents that do not fit together (a missing key,
    a wrong type or shape) as a CheckpointError naming `path`."""
    try:
        yield
    except CheckpointError:
        raise
    except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as e:
        raise CheckpointError(f"{path}: inconsistent checkpoint "
                              f"({type(e).__name__}: {e})") from e


def read_checkpoint(path: str, *, n_agents: Optional[int] = None,
                    obs_dim: Optional[int] = None, n_actions: Optional[int] = None,
                    config: Optional[C51Config] = None, agents: Optional[Sequence[int]] = None
                    ) -> tuple[dict[str, Any], C51Config, torch.dtype]:
    """The state saved in `path`, its config and dtype, checked against the caller's
    expectations and cut to rows `agents` (BatchedC51.load's arguments); the state's
    "agents" are 0..N-1 for files written before agent indices were saved."""
    state = _read_file(path)
    with inconsistent_is_error(path):
        check_format(state, path, CHECKPOINT_FORMAT, CHECKPOINT_VERSION,
                     "BatchedC51 checkpoint")
        try:
            cfg = C51Config.from_dict(dict(state["config"]))
        except (ValueError, TypeError) as e:
            raise CheckpointError(f"{path}: bad config in checkpoint ({e})") from e
        for name, want in (("n_agents", n_agents), ("obs_dim", obs_dim),
                           ("n_actions", n_actions)):
            if want is not None and int(state[name]) != int(want):
                raise CheckpointError(f"{path}: {name} mismatch: checkpoint has {state[name]}, "
                                      f"expected {want}")
        if config is not None and config != cfg:
            diff = {f.name: (getattr(cfg, f.name), getattr(config, f.name))
                    for f in dataclasses.fields(C51Config)
                    if getattr(cfg, f.name) != getattr(config, f.name)}
            raise CheckpointError(f"{path}: config mismatch (checkpoint, expected): {diff}")
        dtype = _DTYPES.get(state["dtype"])
        if dtype is None:
            raise CheckpointError(f"{path}: unsupported dtype {state['dtype']!r}")
        state = dict(state, agents=state.get("agents", range(int(state["n_agents"]))))
        if agents is not None:
            state = select_rows(state, agents, path)
    return state, cfg, dtype


def select_rows(state: dict[str, Any], rows: Sequence[int], path: str) -> dict[str, Any]:
    """The checkpoint state of rows `rows` of a checkpoint's learners only: their networks,
    targets and Adam moments (the step counts are shared) and their agent indices."""
    n = int(state["n_agents"])
    rows = [int(r) for r in rows]
    if not rows or len(set(rows)) != len(rows) or not all(0 <= r < n for r in rows):
        raise CheckpointError(f"{path}: cannot select rows {rows} of a checkpoint of {n} "
                              f"agents (need distinct rows in [0, {n}))")
    idx = torch.tensor(rows)
    opt = state["optimizer"]
    return dict(
        state, n_agents=len(rows), agents=[int(state["agents"][r]) for r in rows],
        params={k: t[idx] for k, t in state["params"].items()},
        target_params={k: t[idx] for k, t in state["target_params"].items()},
        optimizer=dict(opt, state={i: {k: v[idx] if k in _ADAM_MOMENTS else v
                                       for k, v in s.items()}
                                   for i, s in opt.get("state", {}).items()}))


def check_tensors(state: dict[str, Any], names: Sequence[str],
                  params: Sequence[torch.Tensor], target_params: Sequence[torch.Tensor],
                  path: str) -> None:
    """Refuse a state whose networks (tensors `names`) or Adam state do not fit the
    learner's `params` / `target_params` in shape and dtype."""
    for key, dst in (("params", params), ("target_params", target_params)):
        src = state[key]
        if set(src) != set(names):
            raise CheckpointError(f"{path}: {key} has tensors {sorted(src)}, "
                                  f"expected {list(names)}")
        for name, p in zip(names, dst):
            t = src[name]
            if (not isinstance(t, torch.Tensor) or tuple(t.shape) != tuple(p.shape)
                    or t.dtype != p.dtype):
                raise CheckpointError(
                    f"{path}: {key}.{name} is {getattr(t, 'dtype', type(t))} "
                    f"{tuple(getattr(t, 'shape', ()))}, expected {p.dtype} {tuple(p.shape)}")
    opt = state["optimizer"]
    groups = opt.get("param_groups", [])
    if len(groups) != 1 or len(groups[0]["params"]) != len(params):
        raise CheckpointError(f"{path}: optimizer state does not match the network")
    for idx, s in opt.get("state", {}).items():
        p = params[int(idx)]
        for k in _ADAM_MOMENTS:
            if k in s and tuple(s[k].shape) != tuple(p.shape):
                raise CheckpointError(f"{path}: optimizer {k} of parameter {idx} has shape "
                                      f"{tuple(s[k].shape)}, expected {tuple(p.shape)}")


def _read_file(path: str) -> dict[str, Any]:
    """The payload of the checkpoint file `path`, its container checked (magic, length,
    checksum)."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such file") from None
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read ({e})") from e
    if len(data) < _HEADER.size:
        raise CheckpointError(f"{path}: truncated ({len(data)} bytes, shorter than the header)")
    magic, length, digest = _HEADER.unpack_from(data)
    if magic != _MAGIC:
        raise CheckpointError(f"{path}: not a BatchedC51 checkpoint (bad magic bytes)")
    payload = data[_HEADER.size:]
    if len(payload) != length:
        raise CheckpointError(f"{path}: truncated or padded: payload is {len(payload)} bytes, "
                              f"header says {length}")
    if hashlib.sha256(payload).digest() != digest:
        raise CheckpointError(f"{path}: corrupt (SHA-256 of the payload does not match)")
    try:
        state = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for unreadable payloads
        raise CheckpointError(f"{path}: payload cannot be loaded ({type(e).__name__}: {e})") from e
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: payload is not a dict")
    return state
