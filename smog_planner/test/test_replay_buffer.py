"""Tests of the multi-agent replay buffer (smog_planner.learning.replay_buffer)."""

import json
import os

import numpy as np
import pytest

from smog_planner.learning.replay_buffer import BATCH_KEYS, CheckpointError, MultiAgentReplayBuffer

N, D, A = 3, 4, 6


def rngs(seed=0, n=N):
    return [np.random.default_rng([seed, i]) for i in range(n)]


def make(capacity, seed=0):
    return MultiAgentReplayBuffer(N, D, A, capacity, rngs(seed))


def transition(t, n=N, d=D, a=A, done=False):
    """A transition whose every field encodes its index t (to check row integrity)."""
    obs = np.full((n, d), t, np.float32) + np.arange(n)[:, None] * 1000
    masks = np.zeros((n, a), bool)
    masks[:, t % a] = True
    return dict(obs=obs, actions=np.full(n, t % a), rewards=np.arange(n) + 0.5 * t,
                next_obs=obs + 0.25, next_masks=masks, done=done)


def fill(buf, ts):
    for t in ts:
        buf.add(**transition(t, done=(t % 5 == 4)))


def test_shapes_dtypes_and_agent_major_layout():
    buf = make(50, 0)
    fill(buf, range(20))
    assert len(buf) == 20 and not buf.full and buf.total_added == 20
    b = buf.sample(32)
    assert set(b) == set(BATCH_KEYS)
    assert b["obs"].shape == (N, 32, D) and b["obs"].dtype == np.float32
    assert b["next_obs"].shape == (N, 32, D)
    assert b["actions"].shape == (N, 32) and b["actions"].dtype == np.int32
    assert b["rewards"].shape == (N, 32) and b["rewards"].dtype == np.float32
    assert b["next_masks"].shape == (N, 32, A) and b["next_masks"].dtype == np.bool_
    assert b["dones"].dtype == np.bool_ and b["truncated"].dtype == np.bool_
    # every field of one sampled row comes from the same stored transition, per agent
    for i in range(N):
        t = b["obs"][i, :, 0].astype(int) - 1000 * i
        assert np.array_equal(b["next_obs"][i, :, 1], t + 1000 * i + 0.25)
        assert np.array_equal(b["actions"][i], t % A)
        assert np.allclose(b["rewards"][i], i + 0.5 * t)   # each agent its own reward column
        assert np.array_equal(b["next_masks"][i].argmax(-1), t % A)
        assert np.array_equal(b["dones"][i], t % 5 == 4)


def test_ring_overwrites_oldest():
    buf = make(5, 0)
    fill(buf, range(7))
    assert len(buf) == 5 and buf.full and buf.total_added == 7
    stored = sorted(buf.get("obs")[0, :, 0].astype(int).tolist())
    assert stored == [2, 3, 4, 5, 6]
    seen = set(buf.sample(500)["obs"][0, :, 0].astype(int).tolist())
    assert seen == {2, 3, 4, 5, 6}
    with pytest.raises(ValueError):
        buf.get("obs")[0, 0, 0] = 1.0  # read-only view


def test_add_batch_matches_repeated_add_and_handles_more_than_capacity():
    a = make(8, 1)
    b = make(8, 1)
    ts = list(range(11))
    fill(a, ts)
    trs = [transition(t, done=(t % 5 == 4)) for t in ts]
    b.add_batch(np.stack([x["obs"] for x in trs]), np.stack([x["actions"] for x in trs]),
                np.stack([x["rewards"] for x in trs]), np.stack([x["next_obs"] for x in trs]),
                np.stack([x["next_masks"] for x in trs]), np.array([x["done"] for x in trs]))
    for k in BATCH_KEYS:
        assert np.array_equal(a.get(k), b.get(k)), k
    assert (a._ptr, a.size, a.total_added) == (b._ptr, b.size, b.total_added)
    assert np.array_equal(a.sample(20)["obs"], b.sample(20)["obs"])


def test_integer_masks_from_the_env_are_accepted():
    buf = make(4)
    tr = transition(1)
    buf.add(**{**tr, "next_masks": tr["next_masks"].astype(np.int8)})
    assert buf.get("next_masks").dtype == np.bool_
    assert np.array_equal(buf.get("next_masks")[:, 0], tr["next_masks"])


def test_done_scalar_per_agent_and_truncated():
    buf = make(10, 0)
    tr = transition(0)
    buf.add(**{**tr, "done": True})
    buf.add(**{**tr, "done": np.array([True, False, True])}, truncated=True)
    assert buf.get("dones").T.tolist() == [[True] * 3, [True, False, True]]
    assert buf.get("truncated").T.tolist() == [[False] * 3, [True] * 3]


@pytest.mark.parametrize("field,value,msg", [
    ("obs", np.zeros((N, D + 1)), "obs"),
    ("next_obs", np.zeros((N + 1, D)), "next_obs"),
    ("actions", np.full(N, A), r"\[0, 6\)"),
    ("actions", np.full(N, -1), r"\[0, 6\)"),
    ("actions", np.full(N, 1.5), "integers"),
    ("rewards", np.zeros(N + 1), "rewards"),
    ("rewards", np.array([0.0, np.nan, 0.0]), "NaN"),
    ("obs", np.full((N, D), np.inf), "NaN or inf"),
    ("next_masks", np.full((N, A), 2, np.int8), "integer 0/1"),
    ("next_masks", np.ones((N, A), np.float32), "bool or integer"),
    ("next_masks", np.ones((N, A + 1), bool), "next_masks"),
    ("done", np.array([True, False]), "dones"),
    ("done", 2, "boolean"),
])
def test_bad_inputs_are_refused_and_leave_the_buffer_unchanged(field, value, msg):
    buf = make(10, 0)
    fill(buf, range(3))
    before = {k: buf.get(k).copy() for k in BATCH_KEYS}
    with pytest.raises(ValueError, match=msg):
        buf.add(**{**transition(9), field: value})
    assert len(buf) == 3 and buf.total_added == 3
    for k in BATCH_KEYS:
        assert np.array_equal(before[k], buf.get(k))


def test_constructor_and_sample_errors():
    with pytest.raises(ValueError):
        MultiAgentReplayBuffer(0, D, A, 4, [])
    with pytest.raises(ValueError):
        make(0)
    with pytest.raises(ValueError, match="one Generator per agent"):
        MultiAgentReplayBuffer(N, D, A, 4, rngs(n=N - 1))
    buf = make(4)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(2)
    fill(buf, range(2))
    with pytest.raises(ValueError, match="batch_size"):
        buf.sample(0)


def test_sampling_is_seeded_and_uniform():
    def draws(seed):
        buf = make(10, seed)
        fill(buf, range(10))
        return np.concatenate([buf.sample(100)["obs"][0, :, 0] for _ in range(50)]).astype(int)
    d1, d2 = draws(5), draws(5)
    assert np.array_equal(d1, d2) and not np.array_equal(d1, draws(6))
    counts = np.bincount(d1, minlength=10)
    assert counts.min() > 400 and counts.max() < 600  # 5000 draws over 10 slots


def test_each_agent_samples_from_its_own_stream_as_a_one_agent_buffer():
    """Row j of an N-agent buffer samples what a 1-agent buffer of agent j's rows with
    agent j's Generator samples (a drone's learner in its own process)."""
    buf = make(10, 4)
    singles = [MultiAgentReplayBuffer(1, D, A, 10, [g]) for g in rngs(4)]
    for t in range(13):
        tr = transition(t, done=t % 5 == 4)
        buf.add(**tr)
        for j, one in enumerate(singles):
            one.add(**{k: v[j:j + 1] if k != "done" else v for k, v in tr.items()})
    for _ in range(5):
        b = buf.sample(9)
        for j, one in enumerate(singles):
            bj = one.sample(9)
            for k in BATCH_KEYS:
                assert np.array_equal(b[k][j], bj[k][0]), k
    assert not np.array_equal(b["obs"][0, :, 0], b["obs"][1, :, 0] - 1000)  # own indices


def test_memory_accounting_and_paper_size():
    buf = make(123)
    assert buf.nbytes == MultiAgentReplayBuffer.bytes_needed(123, N, D, A)
    paper = MultiAgentReplayBuffer.bytes_needed(300_000, 3, 112, 101)
    assert 0.85e9 < paper < 0.95e9  # ~0.9 GB at the paper's capacity (documented)
    assert buf.get("obs").dtype == np.float32


@pytest.mark.parametrize("n_added", [0, 3, 7, 12])
def test_save_load_round_trip_continues_identically(tmp_path, n_added):
    buf = make(7, 9)
    fill(buf, range(n_added))
    if n_added:
        buf.sample(5)  # advance the RNG before saving
    path = str(tmp_path / "replay.npz")
    buf.save(path)
    assert not os.path.exists(path + ".tmp")
    back = MultiAgentReplayBuffer.load(path, expect={"n_agents": N, "capacity": 7})
    assert (back.size, back._ptr, back.total_added, back.capacity) == \
        (buf.size, buf._ptr, buf.total_added, buf.capacity)
    for k in BATCH_KEYS:
        assert np.array_equal(back.get(k), buf.get(k))
    fill(buf, range(100, 104))
    fill(back, range(100, 104))
    for _ in range(3):
        s1, s2 = buf.sample(6), back.sample(6)
        for k in BATCH_KEYS:
            assert np.array_equal(s1[k], s2[k])


def test_load_errors_are_clear(tmp_path):
    buf = make(20, 0)
    fill(buf, range(15))
    path = str(tmp_path / "r.npz")
    buf.save(path)
    data = open(path, "rb").read()

    def write(name, content):
        p = str(tmp_path / name)
        open(p, "wb").write(content)
        return p

    with pytest.raises(CheckpointError, match="no such file"):
        MultiAgentReplayBuffer.load(str(tmp_path / "missing.npz"))
    with pytest.raises(CheckpointError, match="corrupt|unreadable"):
        MultiAgentReplayBuffer.load(write("trunc.npz", data[: len(data) // 2]))
    with pytest.raises(CheckpointError, match="corrupt|unreadable"):
        MultiAgentReplayBuffer.load(write("garbage.npz", b"not a zip file at all" * 10))
    # flip one byte inside the stored obs values -> the zip member's CRC-32 no longer matches
    off = data.find(np.float32(1000.0).tobytes())  # agent 1's first obs value
    assert off > 0
    bad = data[:off] + bytes([data[off] ^ 0xFF]) + data[off + 1:]
    with pytest.raises(CheckpointError, match="CRC"):
        MultiAgentReplayBuffer.load(write("flip.npz", bad))
    np.savez(str(tmp_path / "foreign.npz"), x=np.zeros(3))
    with pytest.raises(CheckpointError, match="not a replay checkpoint"):
        MultiAgentReplayBuffer.load(str(tmp_path / "foreign.npz"))
    with pytest.raises(CheckpointError, match="n_actions mismatch"):
        MultiAgentReplayBuffer.load(path, expect={"n_actions": A + 1})
    with pytest.raises(CheckpointError, match="capacity mismatch"):
        MultiAgentReplayBuffer.load(path, expect={"capacity": 21})
    with np.load(path, allow_pickle=False) as z:  # the arrays, with metadata that is no dict
        arrays = {k: z[k] for k in z.files if k != "meta"}
    np.savez(str(tmp_path / "list.npz"), meta=np.array("[1, 2]"), **arrays)
    with pytest.raises(CheckpointError, match=r"not a replay checkpoint \(format 'list'\)"):
        MultiAgentReplayBuffer.load(str(tmp_path / "list.npz"))


def _rewrite(path, out, meta_changes=None, array_changes=None):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("meta")))
    meta.update(meta_changes or {})
    arrays.update(array_changes or {})
    np.savez(out, meta=np.array(json.dumps(meta)), **arrays)
    return out


def test_load_refuses_inconsistent_content(tmp_path):
    buf = make(20, 0)
    fill(buf, range(15))
    path = str(tmp_path / "r.npz")
    buf.save(path)
    cases = [
        ({"version": 1}, None, "version 1"),
        ({"size": 30}, None, "inconsistent ring"),
        ({"ptr": 3}, None, "inconsistent ring"),
        ({"obs_dim": D + 1}, None, "array obs has shape"),
        (None, {"rewards": np.zeros((N, 15), np.float64)}, "dtype"),
        ({"rng_states": [{"bit_generator": "NoSuchBitGen"}] * N}, None, "RNG"),
        ({"rng_states": [buf.rngs[0].bit_generator.state]}, None, "1 RNG states for 3"),
    ]
    for j, (meta, arrays, msg) in enumerate(cases):
        p = _rewrite(path, str(tmp_path / f"bad{j}.npz"), meta, arrays)
        with pytest.raises(CheckpointError, match=msg):
            MultiAgentReplayBuffer.load(p)
