"""The method comparison: the paper's Table I (maximum evaluation return per task and method, mean ± std
over seeds) and Fig. 5 (evaluation return against environment steps, one panel per task).

Inputs are run directories written by ``mshuman train`` / ``mshuman compare`` (their ``config.json``,
``metrics.json`` and ``eval.json``). Outputs: ``table.md`` (tasks as rows, methods as columns, like Table I),
``table.csv`` (one row per task and method: n_seeds, mean, std, the per-seed values), ``table.json`` (the same
cells keyed ``cells.<task>.<method>`` with the per-seed returns, each two-stage run's best evaluation per stage
and, when the score card was asked for, its seconds upright and complete gait cycles) and
``learning_curves.png``. Colours per method come from :mod:`mshuman.analysis.style`, so a method has the
same colour in every figure.

Every table and figure carries the two baselines each run evaluated under its own task settings and
evaluation seeds (``metrics.json["baselines"]``): a *passive* policy (zero excitation) and a *random* one
(uniform excitations). They are extra columns of the table (rows ``passive`` / ``random`` in the CSV) and
horizontal lines on the learning curves.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mshuman.analysis.scorecard import DEFAULT_SECONDS, scorecard
from mshuman.analysis.style import BAND_ALPHA, method_color
from mshuman.envs import TASKS
from mshuman.errors import MshumanError
from mshuman.io import atomic_path, write_json_atomic, write_text_atomic
from mshuman.training.compare import run_grid
from mshuman.training.evaluation import BASELINES
from mshuman.training.methods import METHODS

BASELINE_ORDER = tuple(BASELINES)
BASELINE_TITLES = {"passive": "Passive (u = 0)", "random": "Random u"}  # how the table and the curves name them
BASELINE_STYLES = {"passive": "--", "random": ":"}


def _method_title(method: str) -> str:
    return METHODS[method].title if method in METHODS else method


def draw_baselines(ax, values: dict[str, float]) -> None:
    """The baselines' levels (name -> value) as labelled horizontal lines on a learning-curve axis."""
    for name, value in values.items():
        ax.axhline(value, color="0.25", linestyle=BASELINE_STYLES[name], linewidth=1.2,
                   label=f"{BASELINE_TITLES[name]}: {value:.1f}")
CSV_FIELDS = ("task", "method", "n_seeds", "max_return_mean", "max_return_std", "final_return_mean",
              "env_steps", "model", "values")


@dataclass
class RunSummary:
    """What the comparison needs from one run directory."""

    path: Path
    task: str
    method: str
    seed: int
    model: str
    complete: bool
    max_eval_return: float | None
    final_eval_return: float | None
    env_steps: int
    second_stage_at: int | None = None  # global env step where a two-stage method's second stage starts
    curve_steps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    curve_returns: np.ndarray = field(default_factory=lambda: np.zeros(0))
    baselines: dict = field(default_factory=dict)  # passive/random -> {"return_mean", "length_mean", ...}


def load_run(path: str | Path) -> RunSummary:
    """Summary of one run directory (``config.json`` required; metrics and evaluations when present)."""
    path = Path(path)
    cfg_file = path / "config.json"
    if not cfg_file.is_file():
        raise MshumanError(f"{path} is not a run directory (no config.json)")
    cfg = json.loads(cfg_file.read_text())
    metrics = json.loads((path / "metrics.json").read_text()) if (path / "metrics.json").is_file() else {}
    evals = json.loads((path / "eval.json").read_text()) if (path / "eval.json").is_file() else []
    progress = json.loads((path / "progress.json").read_text()) if (path / "progress.json").is_file() else {}
    returns = [r["return_mean"] for r in evals]  # a run still in its first stage has evaluations, no metrics yet
    return RunSummary(
        path=path, task=cfg["task"], method=cfg["method"], seed=int(cfg.get("seed", 0)),
        model=str(metrics.get("model", cfg.get("model") or "?")), complete=bool(metrics.get("complete", False)),
        max_eval_return=metrics.get("max_eval_return", max(returns) if returns else None),
        final_eval_return=metrics.get("final_eval_return", returns[-1] if returns else None),
        env_steps=int(metrics.get("env_steps", evals[-1]["env_steps"] if evals else 0)),
        second_stage_at=_second_stage_at(metrics),
        curve_steps=np.array([r["env_steps"] for r in evals], dtype=float),
        curve_returns=np.array([r["return_mean"] for r in evals], dtype=float),
        baselines=dict(metrics.get("baselines") or progress.get("baselines") or {}),
    )


def _second_stage_at(metrics: dict) -> int | None:
    stages = metrics.get("stages") or {}
    if "collect" in stages and "train" in stages:
        return int(stages["collect"]["env_steps"])
    return None


def _ordered(values, order):
    return [v for v in order if v in values] + sorted(v for v in values if v not in order)


def comparison_rows(runs: list[RunSummary]) -> list[dict]:
    """One row per (task, method): statistics of the runs' maximum evaluation returns over seeds."""
    rows = []
    tasks = _ordered({r.task for r in runs}, tuple(TASKS))
    methods = _ordered({r.method for r in runs}, tuple(METHODS))
    for task in tasks:
        for method in methods:
            group = [r for r in runs if r.task == task and r.method == method and r.max_eval_return is not None]
            if not group:
                continue
            vals = np.array([r.max_eval_return for r in group], dtype=float)
            finals = np.array([r.final_eval_return for r in group if r.final_eval_return is not None], dtype=float)
            rows.append({
                "task": task, "method": method, "n_seeds": len(group),
                "max_return_mean": float(vals.mean()), "max_return_std": float(vals.std(ddof=0)),
                "final_return_mean": float(finals.mean()) if len(finals) else float("nan"),
                "env_steps": int(np.mean([r.env_steps for r in group])),
                "model": ",".join(sorted({r.model for r in group})),
                "values": ";".join(f"{v:.4g}" for v in vals),
            })
        for name in BASELINE_ORDER:  # the same evaluation of the passive and random policies, per run
            group = [r for r in runs if r.task == task and name in r.baselines]
            if not group:
                continue
            vals = np.array([r.baselines[name]["return_mean"] for r in group], dtype=float)
            rows.append({
                "task": task, "method": name, "n_seeds": len(group),
                "max_return_mean": float(vals.mean()), "max_return_std": float(vals.std(ddof=0)),
                "final_return_mean": float(vals.mean()), "env_steps": 0,
                "model": ",".join(sorted({r.model for r in group})),
                "values": ";".join(f"{v:.4g}" for v in vals),
            })
    return rows


def markdown_table(rows: list[dict]) -> str:
    """Table I layout: a row per task, a column per method, cells ``mean ± std`` (best per task in bold)."""
    tasks = _ordered({r["task"] for r in rows}, tuple(TASKS))
    baselines = [b for b in BASELINE_ORDER if any(r["method"] == b for r in rows)]
    methods = _ordered({r["method"] for r in rows} - set(BASELINE_ORDER), tuple(METHODS))
    cell = {(r["task"], r["method"]): r for r in rows}
    titles = [_method_title(m) for m in methods] + [BASELINE_TITLES[b] for b in baselines]
    lines = ["| task | " + " | ".join(titles) + " |", "|---|" + "---|" * len(titles)]
    for task in tasks:
        present = [cell[(task, m)]["max_return_mean"] for m in methods if (task, m) in cell]
        best = max(present) if present else None
        cells = []
        for m in methods:
            r = cell.get((task, m))
            if r is None:
                cells.append("—")
                continue
            cells.append(_mean_sd(r))
            if r["max_return_mean"] == best and len(present) > 1:
                cells[-1] = f"**{cells[-1]}**"
        cells += [_mean_sd(cell[(task, b)]) if (task, b) in cell else "—" for b in baselines]
        lines.append(f"| {TASKS[task].title if task in TASKS else task} | " + " | ".join(cells) + " |")
    trained = [r for r in rows if r["method"] not in BASELINE_ORDER]
    seeds = sorted({r["n_seeds"] for r in trained})
    steps = sorted({r["env_steps"] for r in trained})
    lines += ["", (f"Maximum deterministic evaluation return, mean ± sd over {'/'.join(map(str, seeds))} seed(s); "
              f"env steps per run: {', '.join(map(str, steps))}; models: {', '.join(sorted({r['model'] for r in rows}))}.")]
    if baselines:
        lines.append("Passive: every excitation zero; random: uniform excitations; each evaluated by every run on its "
                     "own evaluation episodes and task settings (mean ± sd over runs).")
    return "\n".join(lines) + "\n"


def _mean_sd(row: dict) -> str:
    """``mean ± sd``, or the mean alone with "(1 seed)" when there is nothing to spread."""
    if row["n_seeds"] < 2:
        return f"{row['max_return_mean']:.2f} (1 seed)" if row["method"] not in BASELINE_ORDER else \
            f"{row['max_return_mean']:.2f}"
    return f"{row['max_return_mean']:.2f} ± {row['max_return_std']:.2f}"


def write_table(rows: list[dict], md_path: str | Path, csv_path: str | Path) -> tuple[Path, Path]:
    """Write the Markdown and CSV tables (atomically)."""
    md_path, csv_path = Path(md_path), Path(csv_path)
    write_text_atomic(md_path, markdown_table(rows), parents=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS)
    w.writeheader()
    for r in rows:
        w.writerow(r)
    write_text_atomic(csv_path, buf.getvalue(), parents=True)
    return md_path, csv_path


def mean_curve(runs: list[RunSummary], n_points: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Evaluation return of several seeds on a common step grid (linear interpolation within each run's
    range): (steps, mean, std)."""
    curves = [(r.curve_steps, r.curve_returns) for r in runs if len(r.curve_steps)]
    if not curves:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    if len(curves) == 1:
        s, v = curves[0]
        return s, v, np.zeros_like(v)
    lo = max(c[0][0] for c in curves)
    hi = min(c[0][-1] for c in curves)
    grid = np.linspace(lo, hi, n_points) if hi > lo else np.array([hi])
    ys = np.array([np.interp(grid, s, v) for s, v in curves])
    return grid, ys.mean(axis=0), ys.std(axis=0)


def plot_learning_curves(runs: list[RunSummary], path: str | Path, dpi: int = 120) -> Path:
    """Evaluation return against env steps, one panel per task, one line (mean ± std band over seeds) per
    method, like the paper's Fig. 5; a dotted vertical line marks where two-stage methods start their second
    stage (M)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = _ordered({r.task for r in runs}, tuple(TASKS))
    methods = _ordered({r.method for r in runs}, tuple(METHODS))
    if not tasks:
        raise MshumanError("no runs to plot")
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.6 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for method in methods:
            group = [r for r in runs if r.task == task and r.method == method]
            steps, mean, std = mean_curve(group)
            if not len(steps):
                continue
            color = method_color(method)
            ax.plot(steps, mean, color=color, label=f"{_method_title(method)} (n={len(group)})",
                    marker="o" if len(steps) < 12 else None, markersize=3)
            if np.any(std > 0):
                ax.fill_between(steps, mean - std, mean + std, color=color, alpha=BAND_ALPHA, linewidth=0)
        levels = {}  # the baselines of the same evaluations, mean over the task's runs
        for name in BASELINE_ORDER:
            vals = [r.baselines[name]["return_mean"] for r in runs if r.task == task and name in r.baselines]
            if vals:
                levels[name] = float(np.mean(vals))
        draw_baselines(ax, levels)
        boundaries = {r.second_stage_at for r in runs if r.task == task and r.second_stage_at}
        for b in sorted(boundaries):  # where two-stage methods switch representation (M)
            ax.axvline(b, color="0.6", linestyle=":", linewidth=1.0)
        ax.set_title(TASKS[task].title if task in TASKS else task)
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
        ax.legend(fontsize=7, loc="best")  # each panel its own: its methods, seed counts and baseline levels
    axes[0][0].set_ylabel("evaluation return")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return path


# ---- score cards of the cells and table.json ---------------------------------------------------------------
CARD_FILE = "scorecard.json"  # a run's cached card (fall test only) of its best-evaluated policy
CARD_SEED = 7  # the first episode seed of the cells' cards (disjoint from every run's own evaluations)


def stage_best(path: str | Path) -> dict[str, float]:
    """The best evaluation return of each stage of a run (its ``eval.json``, the same episodes throughout)."""
    evals = json.loads((Path(path) / "eval.json").read_text()) if (Path(path) / "eval.json").is_file() else []
    best: dict[str, float] = {}
    for row in evals:
        best[row["stage"]] = max(best.get(row["stage"], -np.inf), float(row["return_mean"]))
    return best


def run_card(path: str | Path, episodes: int, seed: int = CARD_SEED, seconds: float | None = None,
             progress: bool = False) -> dict:
    """The walking score card of the run's best-evaluated policy (the stage whose ``best/`` scored highest: the
    policy behind its maximum return), cached as the run's ``scorecard.json`` and made again when the cached
    one was made with other episodes, seed or length."""
    path = Path(path)
    seconds = DEFAULT_SECONDS if seconds is None else float(seconds)
    key = {"episodes": int(episodes), "seed": int(seed), "seconds": seconds}
    cached = path / CARD_FILE
    if cached.is_file():
        try:
            old = json.loads(cached.read_text())
        except (OSError, ValueError):
            old = {}
        if old.get("card_key") == key:
            return old
    bests = {name: json.loads((path / name / "best" / "best.json").read_text())["return_mean"]
             for name in ("collect", "train") if (path / name / "best" / "best.json").is_file()}
    stage = max(bests, key=bests.get) if bests else None
    card = scorecard(path, episodes=episodes, seed=seed, seconds=seconds, stage=stage, best=stage is not None,
                     progress=progress)
    card["card_key"] = key
    write_json_atomic(cached, card)
    return card


def _fall_only(card: dict, name: str, key: str):
    value = ((card.get("fall_only") or {}).get(name) or {}).get(key)
    return None if value is None else float(value)


def _fresh_return(card: dict, name: str) -> float | None:
    """The mean episode return of ``name`` (policy, passive, random) on the card's fresh episodes under the
    run's own task settings (the card's ``task_settings`` part), None without it."""
    returns = ((card.get("task_settings") or {}).get(name) or {}).get("returns")
    return float(np.mean(returns)) if returns else None


def table_json(runs: list[RunSummary], cards: dict[Path, dict] | None = None) -> dict:
    """Table I as data: ``cells.<task>.<method>`` with ``returns`` (each seed's maximum evaluation return),
    ``mean``, ``sd`` (population sd over seeds, as ``table.md``), ``seeds``, ``upright_s`` and ``gait_cycles``
    (mean over seeds of the card's fall-test-only seconds upright and complete gait cycles, None without cards;
    per seed under ``upright_s_per_seed``, ``gait_cycles_per_seed``) and, for two-stage methods, ``stage_best``
    (one ``{"collect": x, "train": y}`` per seed); ``passive`` and ``random`` the same from every run's
    baselines (``returns`` one value: their mean over the task's runs)."""
    cards = cards or {}

    def mean(values):
        values = [v for v in values if v is not None]
        return float(np.mean(values)) if values else None

    cells: dict[str, dict] = {}
    for task in _ordered({r.task for r in runs}, tuple(TASKS)):
        cell = cells.setdefault(task, {})
        for method in _ordered({r.method for r in runs if r.task == task}, tuple(METHODS)):
            group = sorted((r for r in runs if r.task == task and r.method == method and r.max_eval_return is not None),
                           key=lambda r: r.seed)
            if not group:
                continue
            vals = [float(r.max_eval_return) for r in group]
            up = [_fall_only(cards[r.path], "policy", "upright_s_mean") if r.path in cards else None for r in group]
            gc = [_fall_only(cards[r.path], "policy", "gait_cycles_mean") if r.path in cards else None for r in group]
            fresh = [_fresh_return(cards[r.path], "policy") if r.path in cards else None for r in group]
            known = [v for v in fresh if v is not None]
            entry = {"seeds": [r.seed for r in group], "returns": vals, "mean": float(np.mean(vals)),
                     "sd": float(np.std(vals)), "complete": [r.complete for r in group],
                     "upright_s": mean(up), "gait_cycles": mean(gc), "upright_s_per_seed": up,
                     "gait_cycles_per_seed": gc, "fresh_returns": fresh, "fresh_mean": mean(known),
                     "fresh_sd": float(np.std(known)) if known else None}
            if method in METHODS and METHODS[method].two_stage:
                entry["stage_best"] = [{k: v for k, v in stage_best(r.path).items()} for r in group]
            cell[method] = entry
        for name in BASELINE_ORDER:
            group = [r for r in runs if r.task == task and name in r.baselines]
            if not group:
                continue
            vals = [float(r.baselines[name]["return_mean"]) for r in group]
            with_card = [r for r in runs if r.task == task and r.path in cards]
            cell[name] = {"returns": [float(np.mean(vals))], "mean": float(np.mean(vals)), "sd": float(np.std(vals)),
                          "upright_s": mean([_fall_only(cards[r.path], name, "upright_s_mean") for r in with_card]),
                          "gait_cycles": mean([_fall_only(cards[r.path], name, "gait_cycles_mean")
                                               for r in with_card]),
                          "fresh_mean": mean([_fresh_return(cards[r.path], name) for r in with_card])}
    card_keys = sorted({json.dumps(c.get("card_key"), sort_keys=True) for c in cards.values()})
    return {"cells": cells, "card": [json.loads(k) for k in card_keys],
            "note": "returns: maximum deterministic evaluation return of each run on its own evaluation episodes "
                    "(the episodes that selected the policy); fresh_returns, fresh_mean, fresh_sd: the mean episode "
                    "return of each run's best-evaluated policy on the card's fresh episodes under the run's task "
                    "settings; upright_s, gait_cycles: the walking score card, fall test only, on fresh episodes "
                    "(card)"}


def fresh_markdown(table: dict) -> str:
    """The Table I layout again on the score card's fresh episodes (:func:`table_json`'s ``fresh_*``, upright
    seconds and gait cycles), for the runs that have a card; empty when none has."""
    cells = table["cells"]
    methods = _ordered({m for c in cells.values() for m in c} - set(BASELINE_ORDER), tuple(METHODS))
    baselines = [b for b in BASELINE_ORDER if any(b in c for c in cells.values())]
    if not any(c.get(m, {}).get("fresh_mean") is not None for c in cells.values() for m in methods):
        return ""

    def show(entry: dict | None) -> str:
        if not entry or entry.get("fresh_mean") is None:
            return "—"
        known = [v for v in entry.get("fresh_returns") or [] if v is not None]
        head = f"{entry['fresh_mean']:.2f}" + (f" ± {entry['fresh_sd']:.2f}" if len(known) > 1 else "")
        if entry.get("upright_s") is not None:
            head += f" ({entry['upright_s']:.2f} s, {entry['gait_cycles']:.1f} cycles)"
        return head

    titles = [_method_title(m) for m in methods] + [BASELINE_TITLES[b] for b in baselines]
    lines = ["| task | " + " | ".join(titles) + " |", "|---|" + "---|" * len(titles)]
    for task, cell in cells.items():
        lines.append(f"| {TASKS[task].title if task in TASKS else task} | "
                     + " | ".join(show(cell.get(m)) for m in methods + baselines) + " |")
    episodes = sorted({k.get("episodes") for k in table.get("card", []) if k})
    return "\n".join([
        "", "On fresh episodes (the walking score card: episodes that did not select the policy, "
        f"{'/'.join(map(str, episodes))} per run): mean return under the run's task settings, mean ± sd over "
        "seeds; in brackets seconds upright and complete gait cycles with the fall test only.", "", *lines]) + "\n"


def write_comparison(run_dirs: list[str | Path], out: str | Path, card_episodes: int = 0,
                     progress: bool = False) -> dict:
    """Table (Markdown, CSV, JSON) and learning curves of ``run_dirs`` into ``out``; with ``card_episodes`` the
    score card of each finished run's best policy too (:func:`run_card`, cached in the run). Returns the paths
    and rows."""
    runs = [load_run(p) for p in run_dirs]
    if not runs:
        raise MshumanError("no run directories to compare")
    out = Path(out)
    rows = comparison_rows(runs)
    md, csv_path = write_table(rows, out / "table.md", out / "table.csv")
    cards = {r.path: run_card(r.path, card_episodes, progress=progress) for r in runs if card_episodes > 0
             and r.complete}
    data = table_json(runs, cards)
    table = write_json_atomic(out / "table.json", data, parents=True)
    if fresh := fresh_markdown(data):
        write_text_atomic(md, markdown_table(rows) + fresh)
    png = plot_learning_curves(runs, out / "learning_curves.png")
    return {"table_md": str(md), "table_csv": str(csv_path), "table_json": str(table),
            "learning_curves": str(png), "rows": rows, "incomplete": [str(r.path) for r in runs if not r.complete]}


def compare_grid(tasks: list[str], methods: list[str], seeds: list[int], out: str | Path, **options) -> dict:
    """``mshuman compare``: run the grid (:func:`mshuman.training.compare.run_grid`, ``options`` go there),
    writing the table, the cards and the learning curves of the runs finished so far into ``out`` after each
    run that finishes, and once more at the end.

    Returns :func:`write_comparison`'s paths and rows (``rows`` empty when no run finished) with the grid's
    ``runs`` and ``failed``.
    """
    card_episodes = int(options.pop("card_episodes", 0) or 0)
    progress = bool(options.get("progress", True))

    def cell_by_cell(run_dirs: list[Path]) -> None:  # the table of the runs finished so far, as each finishes
        write_comparison(run_dirs, out, card_episodes=card_episodes, progress=progress)

    grid = run_grid(tasks, methods, seeds, out, on_finished=cell_by_cell, **options)
    result = write_comparison(grid["run_dirs"], out, card_episodes=card_episodes,
                              progress=progress) if grid["run_dirs"] else {"rows": []}
    result.update(runs=grid["runs"], failed=grid["failed"], stopped=grid.get("stopped", []))
    return result
