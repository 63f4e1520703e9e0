"""What every checkpoint file of the planner shares (numpy only, no torch, no rclpy).

The learners (c51_checkpoint.py, `.pt`), the replay buffer (replay_buffer.py, `.npz`) and the
trainer's state (train_state.py, JSON) each have their own on-disk layout, but all are
written by `write_atomic`, carry a `format` name and `version` checked by `check_format`,
and refuse a bad file with a `CheckpointError` that names the file and the reason.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from smog_common.atomic import write_atomic

__all__ = ["CheckpointError", "write_atomic", "check_format", "restore_rng"]


class CheckpointError(ValueError):
    """A checkpoint cannot be read or does not match what is expected."""


def check_format(header: Any, path, fmt: str, version: int, what: str) -> None:
    """Refuse a checkpoint whose `header` (a dict with "format" and "version") is not `fmt`
    at `version`; `what` names the kind of file in the message."""
    found = header.get("format") if isinstance(header, Mapping) else type(header).__name__
    if found != fmt:
        raise CheckpointError(f"{path}: not a {what} (format {found!r})")
    if header.get("version") != version:
        raise CheckpointError(f"{path}: {what} version {header.get('version')} is not supported "
                              f"(expected {version})")


def restore_rng(state: Any, path) -> np.random.Generator:
    """The numpy Generator whose `bit_generator.state` was saved in the checkpoint `path`."""
    try:
        cls = getattr(np.random, state["bit_generator"])
        if not (isinstance(cls, type) and issubclass(cls, np.random.BitGenerator)):
            raise TypeError(f"{state['bit_generator']!r} is not a bit generator")
        bg = cls()
        bg.state = state
    except (AttributeError, KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: bad RNG state ({e})") from e
    return np.random.Generator(bg)
