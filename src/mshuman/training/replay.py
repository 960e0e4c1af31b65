"""Replay-buffer checkpoints that write only what is new (SB3's NumPy ``ReplayBuffer`` and the device one).

SB3's ``save_replay_buffer`` pickles the whole buffer at every checkpoint: with the paper's 1M transitions of
3140-float observations that is 25 GB per checkpoint (computed: 1M x 3140 x 4 B x 2, observations and next), and in a 200k-step run of MS-Human-700 checkpoints took
27 % of the wall time. :class:`ReplayStore` instead appends, at each checkpoint, the rows added since the
previous one (``chunk_<seq>.npz``: their ring positions and the arrays SB3's ``ReplayBuffer`` keeps), and
writes a full snapshot only when the chunks since the last one would hold more rows than the buffer itself.
Loading replays the snapshot and the chunks in order into a fresh buffer, which then equals the saved one
exactly (the same rows at the same positions, the same ``pos`` and ``full``).

A checkpoint records the last chunk it includes (``state.json["replay_seq"]``); chunks a killed attempt wrote
after it are ignored and removed when the run goes on, and the files a new snapshot replaces are removed only
at the next save, once a checkpoint that holds the snapshot exists: a kill at any moment loses nothing.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from mshuman.errors import MshumanError
from mshuman.io import read_json, save_npz_atomic, write_json_atomic

FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
INDEX_FILE = "replay.json"  # seq -> rows of that file, and which files are snapshots


class ReplayStore:
    """Incremental saves of one SB3 ``ReplayBuffer`` into ``directory`` (module docstring)."""

    def __init__(self, directory: str | Path):
        self.dir = Path(directory)

    # ---- index --------------------------------------------------------------------------------------
    def _index(self) -> dict:
        path = self.dir / INDEX_FILE
        if not path.is_file():
            return {"files": []}
        hint = "resume from an earlier copy of the run or retrain the stage"
        index = read_json(path, dict, hint=hint)
        files = index.get("files")
        kinds = {"seq": int, "rows": int, "total_rows": int, "snapshot": bool, "pos": int, "full": bool}
        if not isinstance(files, list) or not all(
                isinstance(f, dict) and all(type(f.get(k)) is t for k, t in kinds.items()) for f in files):
            raise MshumanError(f"{path}: its 'files' must list the chunks, each with {', '.join(kinds)} "
                               f"(whole numbers and true/false); the file is damaged — {hint}")
        return index

    def _write_index(self, index: dict) -> None:
        write_json_atomic(self.dir / INDEX_FILE, index)

    # ---- saving -------------------------------------------------------------------------------------
    def save(self, buffer, total_rows: int, upto_seq: int = -1) -> int:
        """Write the rows of ``buffer`` added since the last save; returns the new file's sequence number.

        ``total_rows``: rows the buffer has received since the stage began (SB3 adds one row of ``n_envs``
        transitions per vector step: ``num_timesteps // n_envs``). ``upto_seq``: the last file the current
        checkpoint holds (-1: none, a stage starting afresh); later files (of a killed attempt) are dropped.
        """
        self.dir.mkdir(parents=True, exist_ok=True)
        index = self._index()
        files = [f for f in index["files"] if f["seq"] <= upto_seq]
        first = self._last_snapshot(files)  # files before the committed checkpoint's snapshot are not needed
        for f in index["files"]:
            if f["seq"] > upto_seq or f in files[:first]:
                (self.dir / f"chunk_{f['seq']:06d}.npz").unlink(missing_ok=True)
        files = files[first:]
        saved = files[-1]["total_rows"] if files else 0
        new = int(total_rows) - saved
        if new < 0:
            raise MshumanError(f"replay store {self.dir}: {total_rows} rows given, {saved} already saved")
        since_snapshot = sum(f["rows"] for f in files[self._last_snapshot(files) + 1:])  # chunk rows after it
        size = int(buffer.buffer_size)
        snapshot = not files or new >= size or since_snapshot + new > size
        if snapshot:
            n_valid = size if buffer.full else int(buffer.pos)
            positions = np.arange(n_valid)
        else:
            positions = (saved + np.arange(new)) % size
        seq = (files[-1]["seq"] + 1) if files else 0
        arrays = {name: _host(getattr(buffer, name)[positions]) for name in FIELDS
                  if getattr(buffer, name, None) is not None}
        save_npz_atomic(self.dir / f"chunk_{seq:06d}.npz", compressed=False, positions=positions, **arrays)
        files.append({"seq": seq, "rows": int(len(positions)), "total_rows": int(total_rows), "snapshot": snapshot,
                      "pos": int(buffer.pos), "full": bool(buffer.full)})
        index["files"] = files  # files before a new snapshot go at the next save, once a checkpoint holds it
        self._write_index(index)
        return seq

    @staticmethod
    def _last_snapshot(files: list[dict]) -> int:
        return max((i for i, f in enumerate(files) if f["snapshot"]), default=0)

    # ---- loading ------------------------------------------------------------------------------------
    def load_into(self, buffer, upto_seq: int) -> int:
        """Fill the fresh ``buffer`` with the saved rows up to file ``upto_seq``; returns its total rows."""
        files = [f for f in self._index()["files"] if f["seq"] <= upto_seq]
        if not files or files[-1]["seq"] != upto_seq:
            raise MshumanError(f"replay store {self.dir} has no file {upto_seq} (the checkpoint's); the checkpoint "
                               "is damaged — retrain the stage")
        for f in files[self._last_snapshot(files):]:
            path = self.dir / f"chunk_{f['seq']:06d}.npz"
            try:
                with np.load(path) as data:
                    pos = data["positions"]
                    for name in FIELDS:
                        if name in data.files and getattr(buffer, name, None) is not None:
                            values = data[name]
                            if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
                                raise ValueError(f"its {name} hold NaN or inf values")
                            _put(getattr(buffer, name), pos, values)
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
                raise MshumanError(f"cannot read the replay-buffer file {path}: {exc}; the checkpoint is damaged — "
                                   "retrain the stage") from exc
        buffer.pos, buffer.full = files[-1]["pos"], files[-1]["full"]
        return files[-1]["total_rows"]


def _host(rows):
    """Rows of a buffer field as a NumPy array (a device buffer's are torch tensors)."""
    return rows.cpu().numpy() if hasattr(rows, "cpu") else rows


def _put(field, positions: np.ndarray, values: np.ndarray) -> None:
    """``field[positions] = values`` for a NumPy array or a torch tensor (:class:`~mshuman.training.device.
    DeviceReplayBuffer`)."""
    if hasattr(field, "cpu"):
        import torch

        field[torch.as_tensor(positions, device=field.device)] = torch.as_tensor(values, device=field.device).to(field.dtype)
    else:
        field[positions] = values
