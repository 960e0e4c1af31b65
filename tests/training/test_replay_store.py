"""Incremental replay-buffer checkpoints: the loaded buffer equals the saved one, through wrap-around,
snapshots and killed attempts, while each checkpoint writes only its new rows."""

import json

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.buffers import ReplayBuffer

from mshuman.errors import MshumanError
from mshuman.training.replay import FIELDS, INDEX_FILE, ReplayStore

OBS = gym.spaces.Box(-10, 10, (5,), np.float32)
ACT = gym.spaces.Box(-1, 1, (2,), np.float32)


def _buffer(size=100, n_envs=2):  # SB3 keeps size // n_envs rows of n_envs transitions: 50
    return ReplayBuffer(size, OBS, ACT, device="cpu", n_envs=n_envs)


def _add(buf, rng, rows):
    for _ in range(rows):
        n = buf.n_envs
        buf.add(rng.normal(size=(n, 5)).astype(np.float32), rng.normal(size=(n, 5)).astype(np.float32),
                rng.uniform(-1, 1, (n, 2)).astype(np.float32), rng.normal(size=n), rng.uniform(size=n) < 0.1,
                [{"TimeLimit.truncated": bool(rng.uniform() < 0.05)} for _ in range(n)])


def _same(a, b):
    assert (a.pos, a.full) == (b.pos, b.full)
    for name in FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_loading_gives_the_saved_buffer_through_wraps_and_snapshots(tmp_path):
    rng = np.random.default_rng(0)
    buf, store = _buffer(), ReplayStore(tmp_path)
    total, seq = 0, -1
    written = []
    for rows in (7, 13, 20, 31, 4, 60, 9, 18, 18, 18):  # wraps the 50-row ring several times
        _add(buf, rng, rows)
        total += rows
        seq = store.save(buf, total, seq)
        info = json.loads((tmp_path / INDEX_FILE).read_text())["files"][-1]
        written.append((rows, info["rows"], info["snapshot"]))
        fresh = _buffer()
        assert store.load_into(fresh, seq) == total
        _same(fresh, buf)
    # only new rows are written, except when the ring turned over or the chunks would outgrow the buffer
    assert written[0] == (7, 7, True) and written[1] == (13, 13, False) and written[2] == (20, 20, False)
    assert written[5] == (60, 50, True)  # more new rows than the buffer holds: a snapshot of the whole ring
    assert written[6] == (9, 9, False)
    assert all(n <= 50 for _, n, _ in written)
    files = json.loads((tmp_path / INDEX_FILE).read_text())["files"]
    # disk stays bounded: the last committed snapshot, at most a buffer of chunks, and a new snapshot whose
    # predecessors go at the next save
    assert sum(f["rows"] for f in files) <= 3 * 50
    assert sorted(p.name for p in tmp_path.glob("chunk_*.npz")) == [f"chunk_{f['seq']:06d}.npz" for f in files]


def test_a_killed_attempt_after_the_checkpoint_is_ignored_and_replaced(tmp_path):
    rng = np.random.default_rng(1)
    buf, store = _buffer(), ReplayStore(tmp_path)
    _add(buf, rng, 30)
    committed = store.save(buf, 30, -1)
    state = {k: getattr(buf, k).copy() for k in FIELDS}
    pos, full = buf.pos, buf.full
    _add(buf, rng, 45)  # the killed attempt goes on and saves a snapshot (30 + 45 > 50) its checkpoint never names
    store.save(buf, 75, committed)
    resumed = _buffer()
    assert store.load_into(resumed, committed) == 30  # the committed checkpoint still loads: nothing was deleted
    assert (resumed.pos, resumed.full) == (pos, full)
    for k in FIELDS:
        assert np.array_equal(getattr(resumed, k), state[k])
    _add(resumed, np.random.default_rng(2), 10)  # the resumed run saves from its own checkpoint on
    seq = store.save(resumed, 40, committed)
    again = _buffer()
    store.load_into(again, seq)
    _same(again, resumed)
    with pytest.raises(MshumanError, match="has no file 99"):
        store.load_into(_buffer(), 99)
    (tmp_path / f"chunk_{seq:06d}.npz").write_bytes(b"broken")
    with pytest.raises(MshumanError, match="cannot read the replay-buffer file"):
        store.load_into(_buffer(), seq)


@pytest.mark.parametrize("index", [{"files": "x"}, {"files": [{"seq": "0"}]}, {}])
def test_a_damaged_replay_index_is_refused_by_name(tmp_path, index):
    (tmp_path / INDEX_FILE).write_text(json.dumps(index))
    with pytest.raises(MshumanError, match=r"replay.json: its 'files' must list the chunks"):
        ReplayStore(tmp_path).load_into(None, 0)
