"""The shared checkpoint helpers (smog_planner.learning.checkpoint): atomic writes, format checks,
RNG restore, and one CheckpointError for every checkpoint kind."""
import os

import numpy as np
import pytest

from smog_planner.learning import c51, replay_buffer, train
from smog_planner.learning.checkpoint import (
    CheckpointError,
    check_format,
    restore_rng,
    write_atomic,
)


def test_write_atomic_bytes_text_and_writer(tmp_path):
    p = str(tmp_path / "f.bin")
    write_atomic(p, b"\x00\x01")
    assert open(p, "rb").read() == b"\x00\x01"
    write_atomic(p, "text ✓\n")
    assert open(p, encoding="utf-8").read() == "text ✓\n"
    write_atomic(tmp_path / "g.npz", lambda f: np.savez(f, x=np.arange(3)))
    assert np.load(tmp_path / "g.npz")["x"].tolist() == [0, 1, 2]  # under exactly that name
    assert sorted(os.listdir(tmp_path)) == ["f.bin", "g.npz"]  # no temporary left behind


def test_write_atomic_failure_keeps_the_old_file(tmp_path):
    p = str(tmp_path / "f.json")
    write_atomic(p, "old")

    def fails(f):
        f.write(b"half")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        write_atomic(p, fails)
    assert open(p).read() == "old" and os.listdir(tmp_path) == ["f.json"]


def test_check_format_names_file_kind_and_version():
    check_format({"format": "x.Y", "version": 2}, "p", "x.Y", 2, "Y file")
    with pytest.raises(CheckpointError, match=r"p: not a Y file \(format 'z'\)"):
        check_format({"format": "z", "version": 2}, "p", "x.Y", 2, "Y file")
    with pytest.raises(CheckpointError, match=r"not a Y file \(format 'list'\)"):
        check_format([1, 2], "p", "x.Y", 2, "Y file")
    with pytest.raises(CheckpointError, match=r"Y file version 3 is not supported \(expected 2\)"):
        check_format({"format": "x.Y", "version": 3}, "p", "x.Y", 2, "Y file")


def test_restore_rng_continues_the_stream():
    g = np.random.default_rng(5)
    g.random(3)
    h = restore_rng(g.bit_generator.state, "p")
    assert np.array_equal(g.random(4), h.random(4))
    for bad in ({"bit_generator": "NoSuchBitGen"}, {"bit_generator": "seed"}, {}, None,
                {"bit_generator": "PCG64", "state": "garbage"}):
        with pytest.raises(CheckpointError, match="p: bad RNG state"):
            restore_rng(bad, "p")


def test_one_error_type_for_every_checkpoint():
    assert c51.CheckpointError is replay_buffer.CheckpointError is train.CheckpointError \
        is CheckpointError
    assert issubclass(CheckpointError, ValueError)
