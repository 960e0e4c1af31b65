"""compare --executor ray: each run a Ray task with its CPU/GPU request, gathered into the same table and curves."""

import csv
import json
import sys

import pytest
from training_helpers import TINY, best_model

from mshuman.cli import main
from mshuman.errors import MshumanError
from mshuman.training import compare, preset
from mshuman.training.compare import run_grid, run_resources


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance of 2 CPUs for this module (compare uses a connection made by its caller as it is)."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.slow  # 9 s under load: starts and stops Ray
def test_a_request_a_local_instance_cannot_hold_is_refused(tmp_path):
    """compare's own local instance (``jobs`` runs' CPUs, the GPUs it finds) never grows: a run asking for more
    than it has is an error, not a task that waits forever. (First in the module: before ``local_ray`` connects.)"""
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        pytest.skip("needs compare to start its own Ray instance")
    with pytest.raises(MshumanError, match="asks for 64 GPU"):
        run_grid(["walk"], ["e2e"], [0], tmp_path / "cmp", overrides=TINY, executor="ray", num_gpus=64, jobs=1,
                 progress=False)
    assert not ray.is_initialized()  # compare shut its instance down


@pytest.mark.slow
def test_ray_grid_writes_the_same_table_and_curves(local_ray, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(compare, "ProcessPoolExecutor", None)  # the runs must go through Ray, not processes
    out = tmp_path / "cmp"
    model = best_model()
    args = ["compare", "--tasks", "walk", "--methods", "tsht,e2e", "--seeds", "1", "--preset", "quick",
            "--executor", "ray", "--num-cpus", "1", "--out", str(out), "--model", model["model"]]
    args += ["--model-dir", model["model_dir"]] if "model_dir" in model else []
    for k, v in TINY.items():
        args += ["--set", f"{k}={json.dumps(v)}"]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "as Ray tasks on the connected cluster (2 CPUs, 0 GPUs)" in captured.err
    assert captured.err.count("max eval return") == 2  # one progress line per run, as with processes
    md = (out / "table.md").read_text()
    assert md.splitlines()[0] == "| task | Ours (TSHT) | E2E | Passive (u = 0) | Random u |"
    assert [r.split("|")[1].strip() for r in md.splitlines()[2:] if r.startswith("| ")] == ["Walking forward"]
    table = list(csv.DictReader((out / "table.csv").open()))
    assert [(r["task"], r["method"], r["n_seeds"]) for r in table] == [
        ("walk", "tsht", "1"), ("walk", "e2e", "1"), ("walk", "passive", "2"), ("walk", "random", "2")]
    for r in table[:2]:
        metrics = json.loads((out / "runs" / f"walk-{r['method']}-seed0" / "metrics.json").read_text())
        assert metrics["complete"] and metrics["env_steps"] == 192
        assert float(r["max_return_mean"]) == pytest.approx(metrics["max_eval_return"], rel=1e-6)
    assert (out / "learning_curves.png").stat().st_size > 5000
    grid = json.loads((out / "grid.json").read_text())
    assert grid["executor"] == "ray" and {s["status"] for s in grid["runs"].values()} == {"complete"}
    assert local_ray.available_resources().get("CPU") == 2.0  # every task gave its CPU back


def test_resources_follow_the_run_config():
    cfg = preset("quick", "walk", "tsht")
    assert run_resources(cfg) == {"num_cpus": 2.0, "num_gpus": 0.0}  # the quick preset's 2 worker processes
    cfg.vec_env = "dummy"
    assert run_resources(cfg) == {"num_cpus": 1.0, "num_gpus": 0.0}
    cfg.device, cfg.vec_env, cfg.n_envs = "cuda", "subproc", 3
    assert run_resources(cfg) == {"num_cpus": 3.0, "num_gpus": 1.0}
    assert run_resources(cfg, num_cpus=2, num_gpus=0.5) == {"num_cpus": 2.0, "num_gpus": 0.5}
    with pytest.raises(MshumanError, match="num_cpus > 0"):
        run_resources(cfg, num_cpus=0)


def test_ray_options_need_the_ray_executor_and_ray(tmp_path, monkeypatch):
    with pytest.raises(MshumanError, match="--executor ray"):
        run_grid(["walk"], ["e2e"], [0], tmp_path / "a", address="auto")
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(MshumanError, match=r'pip install "mshuman\[ray\]"'):
        run_grid(["walk"], ["e2e"], [0], tmp_path / "b", executor="ray")
    assert not (tmp_path / "b").exists()
