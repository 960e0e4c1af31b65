"""Disk space is checked before a run starts: too little for one checkpoint is one message and no run directory.

A real full disk later in a run is probed by tools/fault_probe.py (tmpfs of 2, 25 and 38 MB; needs root).
"""

from __future__ import annotations

import shutil
from collections import namedtuple

import pytest

from mshuman.cli import main
from mshuman.errors import MshumanError
from mshuman.io import check_free_space
from mshuman.training.algorithms import ALGORITHMS
from mshuman.training.config import SacConfig, TrainConfig

Usage = namedtuple("Usage", "total used free")


def test_checkpoint_bytes_counts_nets_moments_and_new_rows():
    config = TrainConfig(sac=SacConfig(net_arch_pi=[4], net_arch_qf=[3]))
    checkpoint_bytes = ALGORITHMS["sac"].checkpoint_bytes
    # actor 2 -> 4 -> 2x1: (2+1)*4 + (4+1)*2 = 22; one critic 3 -> 3 -> 1: (3+1)*3 + (3+1)*1 = 16, two: 32
    params = 3 * 22 + 4 * 32
    assert checkpoint_bytes(config, obs_dim=2, act_dim=1, rows=0) == 4 * params
    assert checkpoint_bytes(config, obs_dim=2, act_dim=1, rows=10) == 4 * (params + 10 * (2 * 2 + 1 + 3))
    small = TrainConfig(sac=SacConfig(net_arch_pi=[4], net_arch_qf=[3], buffer_size=6))  # never more than the ring
    assert checkpoint_bytes(small, obs_dim=2, act_dim=1, rows=10) == 4 * (params + 6 * (2 * 2 + 1 + 3))


def test_check_free_space_walks_up_to_an_existing_parent(tmp_path, monkeypatch):
    seen = []

    def usage(p):
        seen.append(p)
        return Usage(10**9, 0, 5 * 10**6)

    monkeypatch.setattr(shutil, "disk_usage", usage)
    check_free_space(tmp_path / "a" / "b", 4 * 10**6, "x")  # enough
    assert seen[-1] == tmp_path
    with pytest.raises(MshumanError, match=r"a/b: 5.0 MB free on its disk, the thing needs about 6 MB"):
        check_free_space(tmp_path / "a" / "b", 6 * 10**6, "the thing")


def test_train_refuses_a_disk_without_room_for_a_checkpoint(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(10**9, 10**9 - 10**5, 10**5))  # 0.1 MB free
    out = tmp_path / "run"
    argv = ["train", "--preset", "quick", "--model", "myofullbody", "--collect-steps", "100", "--train-steps", "100",
            "--out", str(out), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "0.1 MB free on its disk, one checkpoint of this run needs about" in err[0]
    assert "Traceback" not in err[0] and not out.exists()


def test_a_failed_atomic_write_names_its_file_and_leaves_no_temporary(tmp_path):
    import errno

    from mshuman.cli import os_error_message
    from mshuman.io import atomic_path

    target = tmp_path / "model.zip"
    with pytest.raises(OSError) as info:
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise OSError(errno.ENOSPC, "No space left on device")  # a stream writer's error: no filename
    assert info.value.filename == str(target) and list(tmp_path.iterdir()) == []
    assert os_error_message(info.value).startswith(f"cannot use {target}: No space left on device; free some")


def test_check_free_space_says_read_only_first(tmp_path, monkeypatch):
    import os

    class Ro:
        f_flag = os.ST_RDONLY

    monkeypatch.setattr(os, "statvfs", lambda p: Ro())
    with pytest.raises(MshumanError, match="is read-only; give --out on a writable one"):
        check_free_space(tmp_path / "run", 1, "x")


def test_a_video_on_a_read_only_disk_is_one_message(tmp_path, monkeypatch):
    import errno

    import numpy as np

    from mshuman.models.rendering import write_video

    real = type(tmp_path).write_bytes

    def refuse(self, data):
        if self.suffix == ".mp4":
            raise OSError(errno.EROFS, "Read-only file system", str(self))
        return real(self, data)

    monkeypatch.setattr(type(tmp_path), "write_bytes", refuse)
    with pytest.raises(OSError, match="Read-only") as info:
        write_video([np.zeros((8, 8, 3), np.uint8)], tmp_path / "v.mp4")
    assert info.value.filename == str(tmp_path / "v.mp4") and list(tmp_path.iterdir()) == []
