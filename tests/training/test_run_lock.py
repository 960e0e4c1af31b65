"""One writer per run directory: a second train/resume is refused with the holder's pid, nothing is lost."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from mshuman.errors import MshumanError
from mshuman.training.rundir import LOCK_FILE, RunDirectory

HOLD = textwrap.dedent("""
    import sys, time
    from mshuman.training.rundir import RunDirectory
    run = RunDirectory.open(sys.argv[1], lock=True)
    print("locked", flush=True)
    time.sleep(60)
""")


def _holder(path):
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_live_writer_blocks_resume_and_force_and_a_killed_one_does_not(tmp_path):
    run = tmp_path / "run"
    RunDirectory.create(run).unlock()  # a finished run: lock released
    (run / "config.json").write_text("{}")
    (run / "eval.csv").write_text("mine\n")
    proc = _holder(run)
    try:
        with pytest.raises(MshumanError, match=rf"being written by process {proc.pid}"):
            RunDirectory.open(run, lock=True)
        with pytest.raises(MshumanError, match=rf"being written by process {proc.pid}"):
            RunDirectory.create(run, force=True)
        assert (run / "eval.csv").read_text() == "mine\n"  # --force of a live run removed nothing
        assert RunDirectory.open(run).path == run  # readers (eval, analyze) need no lock
    finally:
        proc.kill()
        proc.wait()
    resumed = RunDirectory.open(run, lock=True)  # SIGKILL released it
    assert (run / LOCK_FILE).read_text().strip() == str(__import__("os").getpid())
    resumed.unlock()


def test_an_empty_directory_with_only_a_stale_lock_is_new(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / LOCK_FILE).write_text("12345\n")
    created = RunDirectory.create(run)
    assert [p.name for p in run.iterdir()] == [LOCK_FILE]
    created.unlock()
