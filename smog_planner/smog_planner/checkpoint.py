"""What every checkpoint file of the planner shares (numpy only, no torch, no rclpy).

The learners (c51.py, `.pt`), the replay buffer (replay.py, `.npz`) and the trainer's state
(train.py, JSON) each have their own on-disk layout, but all are written by `write_atomic`,
carry a `format` name and `version` checked by `check_format`, and refuse a bad file with a
`CheckpointError` that names the file and the reason.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import IO, Any, Union

import numpy as np

__all__ = ["CheckpointError", "write_atomic", "check_format", "restore_rng"]


class CheckpointError(ValueError):
    """A checkpoint cannot be read or does not match what is expected."""


def write_atomic(path: Union[str, os.PathLike],
                 data: Union[bytes, str, Callable[[IO[bytes]], Any]]) -> None:
    """Write `data` to `path` so that `path` only ever holds the old or the complete new file.

    data: bytes, text (UTF-8) or a function that writes to the open binary file.  Written to
    `path + '.tmp'` (the same folder, so the rename cannot cross file systems), fsync'ed,
    then renamed over `path`; a failed write removes the temporary file.
    """
    path = os.fspath(path)
    tmp = path + ".tmp"
    try:
        with open(tmp, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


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
