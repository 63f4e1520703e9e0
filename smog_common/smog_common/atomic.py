"""One way to write a file that never leaves half of it: checkpoints, metrics, curves."""
from __future__ import annotations

import os
from collections.abc import Callable
from typing import IO, Any, Union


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
