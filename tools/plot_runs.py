"""Evaluation return against env steps of several runs, one labelled line each, with the passive and random
baselines of the first run: the figures of docs/training.md ("The learning recipe") and the README.

    python tools/plot_runs.py runs/a=LABEL runs/b=LABEL --title "..." --out docs/images/x.png

(``mshuman compare --runs`` groups runs by task and method as seeds; this draws runs of one method with
different settings apart.)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mshuman.analysis.comparison import BASELINE_ORDER, draw_baselines, load_run  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", metavar="RUN=LABEL")
    p.add_argument("--title", default="")
    p.add_argument("--out", required=True)
    p.add_argument("--lengths", action="store_true", help="also a panel of the mean episode length")
    p.add_argument("--cycle", type=float, metavar="STEPS",
                   help="with --lengths: a line at one gait cycle of this many env steps")
    args = p.parse_args()
    pairs = [item.split("=", 1) if "=" in item else (item, Path(item).name) for item in args.runs]
    runs = [(load_run(path), label) for path, label in pairs]
    evals = {label: json.loads((Path(path) / "eval.json").read_text()) for path, label in pairs}
    panels = 2 if args.lengths else 1
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 3.6), squeeze=False)
    for k, key in enumerate(("return_mean", "length_mean")[:panels]):
        ax = axes[0][k]
        for run, label in runs:
            rows = evals[label]
            ax.plot([r["env_steps"] for r in rows], [r[key] for r in rows], label=label, linewidth=1.4)
        base = runs[0][0].baselines
        draw_baselines(ax, {name: base[name][key] for name in BASELINE_ORDER if name in base})
        if key == "length_mean" and args.cycle:
            ax.axhline(args.cycle, color="tab:green", linestyle=":", linewidth=1.2,
                       label=f"one gait cycle: {args.cycle:g} steps")
            ax.legend(fontsize=7, loc="best")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("evaluation return" if key == "return_mean" else "episode length (steps)")
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
    axes[0][0].legend(fontsize=7, loc="best")
    if args.title:
        fig.suptitle(args.title, fontsize=10)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(args.out)


if __name__ == "__main__":
    main()
