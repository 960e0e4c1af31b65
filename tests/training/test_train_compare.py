"""compare runs the grid in parallel processes and writes Table I (Markdown + CSV) and the learning curves."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from training_helpers import TINY, best_model

from mshuman.analysis.comparison import RunSummary, comparison_rows, markdown_table
from mshuman.cli import main


@pytest.mark.slow
def test_compare_quick_grid_writes_table_and_curves(tmp_path, capsys):
    out = tmp_path / "cmp"
    model = best_model()
    args = ["compare", "--tasks", "walk,exo", "--methods", "tsht,e2e", "--seeds", "1", "--preset", "quick",
            "--jobs", "2", "--out", str(out), "--model", model["model"]]
    args += ["--model-dir", model["model_dir"]] if "model_dir" in model else []
    for k, v in TINY.items():
        args += ["--set", f"{k}={json.dumps(v)}"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    md = (out / "table.md").read_text()
    header = md.splitlines()[0]
    assert header == "| task | Ours (TSHT) | E2E | Passive (u = 0) | Random u |"
    rows = [line for line in md.splitlines()[2:] if line.startswith("| ")]
    assert [r.split("|")[1].strip() for r in rows] == ["Walking forward", "Human-Exo interaction"]
    assert all(r.count("(1 seed)") == 2 for r in rows) and md in printed
    table = list(csv.DictReader((out / "table.csv").open()))
    assert [(r["task"], r["method"], r["n_seeds"]) for r in table] == [
        ("walk", "tsht", "1"), ("walk", "e2e", "1"), ("walk", "passive", "2"), ("walk", "random", "2"),
        ("exo", "tsht", "1"), ("exo", "e2e", "1"), ("exo", "passive", "2"), ("exo", "random", "2")]
    for r in table:
        if r["method"] in ("passive", "random"):  # each run evaluated them on its own evaluation episodes
            runs = [json.loads((out / "runs" / f"{r['task']}-{m}-seed0" / "metrics.json").read_text())
                    for m in ("tsht", "e2e")]
            mean = sum(m["baselines"][r["method"]]["return_mean"] for m in runs) / 2
            assert float(r["max_return_mean"]) == pytest.approx(mean, rel=1e-6)
            continue
        metrics = json.loads((out / "runs" / f"{r['task']}-{r['method']}-seed0" / "metrics.json").read_text())
        assert float(r["max_return_mean"]) == pytest.approx(metrics["max_eval_return"], rel=1e-6)
        assert metrics["env_steps"] == 192
    assert (out / "learning_curves.png").stat().st_size > 5000
    grid = json.loads((out / "grid.json").read_text())
    assert {s["status"] for s in grid["runs"].values()} == {"complete"}
    # again into the same directory: nothing is retrained, the table is rewritten
    assert main(args) == 0
    grid = json.loads((out / "grid.json").read_text())
    assert all(s.get("skipped") for s in grid["runs"].values())


def _summary(task, method, seed, best, steps=(0, 100, 200)):
    return RunSummary(path=None, task=task, method=method, seed=seed, model="m", complete=True, max_eval_return=best,
                      final_eval_return=best, env_steps=200, curve_steps=np.array(steps, float),
                      curve_returns=np.array([0.0, best / 2, best]))


def test_table_is_mean_and_std_over_seeds_with_the_best_in_bold():
    runs = [_summary("walk", "tsht", 0, 10.0), _summary("walk", "tsht", 1, 14.0), _summary("walk", "sar", 0, 3.0),
            _summary("prosthetic", "e2e", 0, 1.0), _summary("walk", "e2e", 0, 2.0)]
    rows = comparison_rows(runs)
    tsht = next(r for r in rows if r["method"] == "tsht")
    assert (tsht["n_seeds"], tsht["max_return_mean"], tsht["max_return_std"]) == (2, 12.0, 2.0)
    md = markdown_table(rows)
    lines = md.splitlines()
    assert lines[0] == "| task | Ours (TSHT) | E2E | SAR |"  # the paper's column order, methods present only
    assert lines[2] == "| Walking forward | **12.00 ± 2.00** | 2.00 (1 seed) | 3.00 (1 seed) |"
    assert lines[3] == "| Prosthetic walking | — | 1.00 (1 seed) | — |"


def test_passive_and_random_are_columns_of_the_table_and_lines_of_the_curves(tmp_path):
    runs = [_summary("walk", "tsht", 0, 10.0), _summary("walk", "tsht", 1, 14.0), _summary("walk", "e2e", 0, 2.0)]
    runs[0].baselines = {"passive": {"return_mean": 30.0}, "random": {"return_mean": 1.0}}
    runs[1].baselines = {"passive": {"return_mean": 34.0}, "random": {"return_mean": 3.0}}
    rows = comparison_rows(runs)
    passive = next(r for r in rows if r["method"] == "passive")
    assert (passive["n_seeds"], passive["max_return_mean"], passive["max_return_std"]) == (2, 32.0, 2.0)
    lines = markdown_table(rows).splitlines()
    assert lines[0] == "| task | Ours (TSHT) | E2E | Passive (u = 0) | Random u |"
    # the best trained method is bold, not the passive body that beats it
    assert lines[2] == "| Walking forward | **12.00 ± 2.00** | 2.00 (1 seed) | 32.00 ± 2.00 | 2.00 ± 1.00 |"
    assert any(line.startswith("Passive: every excitation zero") for line in lines)
    import matplotlib

    matplotlib.use("Agg")
    from mshuman.analysis.comparison import plot_learning_curves

    png = plot_learning_curves(runs, tmp_path / "curves.png")
    assert png.stat().st_size > 1000


def test_each_panel_of_the_curves_names_its_own_methods_and_levels(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mshuman.analysis.comparison import plot_learning_curves

    runs = [_summary("walk", "tsht", 0, 10.0), _summary("walk", "tsht", 1, 14.0), _summary("walk", "sar", 0, 3.0),
            _summary("prosthetic", "e2e", 0, 1.0)]
    runs[3].baselines = {"passive": {"return_mean": 30.0}}
    figures = []
    monkeypatch.setattr(plt, "close", figures.append)
    plot_learning_curves(runs, tmp_path / "curves.png")
    walk, prosthetic = ([t.get_text() for t in ax.get_legend().get_texts()] for ax in figures[0].axes)
    assert walk == ["Ours (TSHT) (n=2)", "SAR (n=1)"]
    assert prosthetic[0] == "E2E (n=1)" and "30.0" in prosthetic[1]


def test_table_json_cells_carry_returns_stage_bests_and_card_figures(tmp_path):
    from mshuman.analysis.comparison import table_json

    runs = []
    for seed, (collect, train) in enumerate([(5.0, 12.0), (6.0, 4.0)]):  # seed 1: the second stage did worse
        d = tmp_path / f"walk-tsht-seed{seed}"
        d.mkdir()
        evals = [{"stage": "collect", "return_mean": collect / 2}, {"stage": "collect", "return_mean": collect},
                 {"stage": "train", "return_mean": train}]
        (d / "eval.json").write_text(json.dumps(evals))
        r = _summary("walk", "tsht", seed, max(collect, train))
        r.path = d
        r.baselines = {"passive": {"return_mean": 30.0 + seed}, "random": {"return_mean": 1.0}}
        runs.append(r)
    cards = {runs[0].path: {"fall_only": {"policy": {"upright_s_mean": 8.0, "gait_cycles_mean": 5.0},
                                          "passive": {"upright_s_mean": 0.3, "gait_cycles_mean": 0.0},
                                          "random": {"upright_s_mean": 1.1, "gait_cycles_mean": 0.0}},
                             "task_settings": {"policy": {"returns": [9.0, 7.0]}, "passive": {"returns": [29.0]},
                                               "random": {"returns": [0.5, 1.5]}},
                             "card_key": {"episodes": 10, "seed": 7, "seconds": 20.0}}}
    table = table_json(runs, cards)
    cells = table["cells"]["walk"]
    tsht = cells["tsht"]
    assert tsht["returns"] == [12.0, 6.0] and tsht["mean"] == 9.0 and tsht["sd"] == 3.0 and tsht["seeds"] == [0, 1]
    assert tsht["stage_best"] == [{"collect": 5.0, "train": 12.0}, {"collect": 6.0, "train": 4.0}]
    assert tsht["upright_s"] == 8.0 and tsht["upright_s_per_seed"] == [8.0, None]  # seed 1 has no card
    assert cells["passive"]["returns"] == [30.5] and cells["passive"]["upright_s"] == 0.3
    assert cells["random"]["gait_cycles"] == 0.0
    # the fresh episodes' returns (the card's task-settings part) beside the selecting ones
    assert tsht["fresh_returns"] == [8.0, None] and tsht["fresh_mean"] == 8.0 and tsht["fresh_sd"] == 0.0
    assert cells["passive"]["fresh_mean"] == 29.0 and cells["random"]["fresh_mean"] == 1.0
    from mshuman.analysis.comparison import fresh_markdown

    lines = fresh_markdown(table).splitlines()
    assert "did not select the policy, 10 per run" in lines[1]
    assert lines[-1] == "| Walking forward | 8.00 (8.00 s, 5.0 cycles) | 29.00 (0.30 s, 0.0 cycles) | " \
                        "1.00 (1.10 s, 0.0 cycles) |"
    assert fresh_markdown(table_json(runs, {})) == ""  # no card, no second table


@pytest.mark.slow
def test_compare_runs_writes_table_json_with_cached_cards(tmp_path):
    from training_helpers import tiny_config

    from mshuman.analysis.comparison import CARD_FILE, write_comparison
    from mshuman.training import train

    run = tmp_path / "walk-tsht-seed0"
    train(tiny_config("walk", "tsht"), run, progress=False)
    result = write_comparison([run], tmp_path / "cmp", card_episodes=1)
    table = json.loads((tmp_path / "cmp" / "table.json").read_text())
    cell = table["cells"]["walk"]["tsht"]
    card = json.loads((run / CARD_FILE).read_text())
    assert cell["upright_s"] == card["fall_only"]["policy"]["upright_s_mean"] and cell["gait_cycles"] is not None
    assert set(cell["stage_best"][0]) == {"collect", "train"} and result["table_json"].endswith("table.json")
    assert table["card"] == [{"episodes": 1, "seed": 7, "seconds": 20.0}]
    stamp = (run / CARD_FILE).stat().st_mtime_ns
    write_comparison([run], tmp_path / "cmp", card_episodes=1)  # cached: not made again
    assert (run / CARD_FILE).stat().st_mtime_ns == stamp


@pytest.mark.slow
def test_a_grid_run_stops_at_the_grids_time_limit_and_the_same_call_continues_it(tmp_path, monkeypatch):
    import time

    from training_helpers import tiny_config

    from mshuman.training.compare import _worker
    from mshuman.training.sac import StopCallback

    run = tmp_path / "walk-e2e-seed0"
    cfg = tiny_config("walk", "e2e").to_dict()
    assert _worker(cfg, str(run), deadline=time.time() - 1.0) == {"status": "stopped", "reason": "time limit",
                                                                   "wall_time_s": 0.0}
    assert not run.exists()  # nothing started after the deadline
    monkeypatch.setattr(StopCallback, "expired", lambda self: self.model.num_timesteps >= 56)
    first = _worker(cfg, str(run), deadline=time.time() + 3600.0)
    assert first["status"] == "stopped" and first["reason"] == "time limit" and first["env_steps"] == 56
    monkeypatch.undo()
    done = _worker(cfg, str(run))
    assert done["status"] == "complete"
    assert json.loads((run / "metrics.json").read_text())["env_steps"] == 192


@pytest.mark.slow
def test_sar_ours_starts_from_tshts_finished_first_stage(tmp_path):
    """SAR-Ours' first stage is TSHT's (the same SAC on the synergies, seed and settings): the grid branches the
    TSHT run's first stage instead of training it again, and the table's first-stage bests agree."""
    from mshuman.training.compare import run_grid

    out = tmp_path / "cmp"
    result = run_grid(["walk"], ["tsht", "sar-ours"], [0], out, overrides={**TINY, **best_model()}, jobs=1,
                      progress=False)
    assert not result["failed"]
    tsht, ours = out / "runs" / "walk-tsht-seed0", out / "runs" / "walk-sar-ours-seed0"
    progress = json.loads((ours / "progress.json").read_text())
    assert progress["branched_from"]["run"] == str(tsht.resolve())
    first = [r for r in json.loads((tsht / "eval.json").read_text()) if r["stage"] == "collect"]
    assert [r for r in json.loads((ours / "eval.json").read_text()) if r["stage"] == "collect"] == first
    assert json.loads((ours / "config.json").read_text())["method"] == "sar-ours"
    assert json.loads((ours / "metrics.json").read_text())["complete"]


@pytest.mark.slow
@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM", "SIGINT, started with &"])
def test_a_signal_to_compare_alone_stops_the_running_run_at_a_checkpoint_and_starts_no_other(tmp_path, how):
    """`kill -INT` or `kill -TERM` of the compare process only (a scheduler, a script): it passes the interrupt to
    the run in progress, which stops at a checkpoint, and no queued run starts; the same command continues. Also
    for a compare started in the background by a script (``cmd &``), which inherits SIGINT ignored."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "cmp"
    model = best_model()
    sets = {**TINY, "collect_steps": 4000, "train_steps": 960, "checkpoint_freq": 48, "eval.freq": 96}
    cmd = [sys.executable, "-m", "mshuman", "compare", "--tasks", "walk", "--methods", "e2e", "--seeds", "2",
           "--jobs", "1", "--out", str(out), "--model", model["model"]]
    cmd += ["--model-dir", model["model_dir"]] if "model_dir" in model else []
    for k, v in sets.items():
        cmd += ["--set", f"{k}={json.dumps(v)}"]
    background = how.endswith("&")
    inherited = signal.signal(signal.SIGINT, signal.SIG_IGN if background else signal.default_int_handler)
    try:  # the child inherits this process's SIGINT disposition, as one started by a shell inherits the shell's
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
    finally:
        signal.signal(signal.SIGINT, inherited)
    first = out / "runs" / "walk-e2e-seed0"
    deadline = time.time() + 300
    while not list((first / "train").glob("checkpoints/step_*")) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
    os.kill(proc.pid, getattr(signal, how.split(",")[0]))  # this process alone, not its group
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130 and "Traceback" not in err, err[-2000:]
    assert "stopped at a checkpoint" in (first / "train.log").read_text()
    assert not (out / "runs" / "walk-e2e-seed1" / "config.json").exists()  # the queued run never started


@pytest.mark.slow
def test_a_killed_grid_resumes_to_the_table_of_an_uninterrupted_one(tmp_path, monkeypatch):
    """Two runs, the second killed after a checkpoint (nothing after it runs), then the same call again: the
    table equals the uninterrupted grid's; the kept cells (tools/table_cells.py) make that table, and restoring
    the first run's kept cell instead of the run itself gives it too."""
    import importlib.util
    import shutil

    from mshuman.analysis.comparison import compare_grid
    from mshuman.training.rundir import RunDirectory

    class Killed(BaseException):
        pass

    def grid(out):
        return compare_grid(["walk"], ["e2e", "tsht"], [0], out, preset_name="quick", jobs=1, executor="process",
                            overrides={**TINY, **best_model(), "checkpoint_freq": 48, "eval.freq": 48}, progress=False)

    def cells(out):
        table = json.loads((out / "table.json").read_text())["cells"]["walk"]
        return {m: {k: c[k] for k in ("returns", "mean", "sd", "stage_best") if k in c} for m, c in table.items()}

    grid(tmp_path / "whole")
    save, calls = RunDirectory.save_checkpoint, []

    def save_then_die(self, stage, step, *args, **kwargs):
        out = save(self, stage, step, *args, **kwargs)
        if self.path.name == "walk-tsht-seed0":
            calls.append(step)
            if len(calls) == 2:
                raise Killed
        return out

    monkeypatch.setattr(RunDirectory, "save_checkpoint", save_then_die)
    monkeypatch.setattr("mshuman.training.compare._process_results", _in_process_results)
    with pytest.raises(Killed):
        grid(tmp_path / "killed")
    monkeypatch.undo()
    assert json.loads((tmp_path / "killed" / "runs" / "walk-e2e-seed0" / "metrics.json").read_text())["complete"]
    written = json.loads((tmp_path / "killed" / "table.json").read_text())["cells"]["walk"]  # cell by cell
    assert len(written["e2e"]["returns"]) == 1 and "tsht" not in written
    grid(tmp_path / "killed")
    assert cells(tmp_path / "killed") == cells(tmp_path / "whole")

    spec = importlib.util.spec_from_file_location("table_cells", Path(__file__).resolve().parents[2] / "tools" /
                                                  "table_cells.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert tool.keep(tmp_path / "whole", tmp_path / "kept") == ["walk-e2e-seed0", "walk-tsht-seed0"]
    assert not list((tmp_path / "kept" / "cells").rglob("*.zip"))  # no weights kept
    assert cells(tmp_path / "kept") == cells(tmp_path / "whole")  # the kept cells' own table, made anew
    shutil.rmtree(tmp_path / "whole" / "runs" / "walk-e2e-seed0")
    assert tool.restore(tmp_path / "kept", tmp_path / "whole") == ["walk-e2e-seed0"]
    grid(tmp_path / "whole")
    assert cells(tmp_path / "whole") == cells(tmp_path / "killed")


def _in_process_results(todo, jobs, deadline=None):
    """compare's runs one after the other in this process (so a monkeypatched kill reaches them)."""
    from mshuman.training.compare import _worker

    for name, cfg, run_dir in todo:
        yield name, _worker(cfg.to_dict(), str(run_dir), deadline)
