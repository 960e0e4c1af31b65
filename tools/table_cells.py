"""Keep a comparison grid's finished cells where git keeps them, and put them back into a grid to continue it.

A grid (``mshuman compare --out GRID``) holds every run's weights, checkpoints and replay buffers: far too much
for a repository, and lost with the machine when the machine is lent for one session. What a table needs of a
finished run is small: its configuration, progress, metrics, evaluations, log and cached score card. So:

    python tools/table_cells.py keep GRID docs/table1      # finished runs' small files -> docs/table1/cells/<run>/,
                                                           # then the table and curves of every kept cell
    python tools/table_cells.py restore docs/table1 GRID   # cells -> GRID/runs/<run>/ (a run already there is
                                                           # left as it is)

then the same ``mshuman compare ... --out GRID --card-episodes N`` skips the restored runs (their
``metrics.json`` says complete), trains the rest and writes the table of all of them (the restored cards are
used as cached: they were made with the same episodes, seed and length).

A restored run has no policy files: it cannot be evaluated again, branched or filmed; for those, the run itself.
Written by hand: a copy of named files, nothing a library does for us.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

CELL_FILES = ("config.json", "progress.json", "metrics.json", "eval.json", "eval.csv", "train.log", "scorecard.json")


def _complete(run: Path) -> bool:
    try:
        return bool(json.loads((run / "metrics.json").read_text()).get("complete"))
    except (OSError, ValueError):
        return False


def keep(grid: Path, dest: Path) -> list[str]:
    """Copy every complete run of ``grid`` (its :data:`CELL_FILES`) into ``dest/cells/<run>/`` (a cell already
    kept is updated), then write ``dest``'s table files and curves from all the kept cells with this checkout's
    ``mshuman`` (so the table has every kept cell, in this version's format, whatever version ran the grid);
    returns the runs kept."""
    runs = sorted(p for p in (grid / "runs").iterdir() if p.is_dir() and _complete(p))
    for run in runs:
        cell = dest / "cells" / run.name
        cell.mkdir(parents=True, exist_ok=True)
        for name in CELL_FILES:
            if (run / name).is_file():
                shutil.copy2(run / name, cell / name)
    write_table(dest)
    return [r.name for r in runs]


def write_table(dest: Path) -> None:
    """``dest``'s table (``table.md``, ``table.csv``, ``table.json``) and learning curves from its kept cells, with
    the cells' cached score cards when every cell has one made with the same episodes (a kept cell has no
    policy to make one with)."""
    from mshuman.analysis.comparison import write_comparison

    cells = sorted(p for p in (dest / "cells").glob("*") if p.is_dir())
    keys = set()
    for cell in cells:
        try:
            keys.add(json.dumps(json.loads((cell / "scorecard.json").read_text()).get("card_key"), sort_keys=True))
        except (OSError, ValueError):
            keys.add("none")
    episodes = (json.loads(keys.pop()) or {}).get("episodes", 0) if len(keys) == 1 and "none" not in keys else 0
    if cells:
        write_comparison(cells, dest, card_episodes=episodes)


def restore(source: Path, grid: Path) -> list[str]:
    """Copy each kept cell of ``source/cells`` into ``grid/runs/<run>/`` unless that run exists there; returns
    the runs restored."""
    done = []
    for cell in sorted(p for p in (source / "cells").glob("*") if p.is_dir()):
        run = grid / "runs" / cell.name
        if run.exists():
            continue
        run.mkdir(parents=True)
        for f in cell.iterdir():
            shutil.copy2(f, run / f.name)
        done.append(cell.name)
    return done


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    k = sub.add_parser("keep", help="a grid's finished cells into a kept directory")
    k.add_argument("grid", type=Path)
    k.add_argument("dest", type=Path)
    r = sub.add_parser("restore", help="kept cells into a grid")
    r.add_argument("source", type=Path)
    r.add_argument("grid", type=Path)
    args = ap.parse_args()
    if args.command == "keep":
        if not (args.grid / "runs").is_dir():
            sys.exit(f"{args.grid} holds no runs/: give the --out of mshuman compare")
        print(f"kept {', '.join(keep(args.grid, args.dest)) or 'nothing (no complete run)'} in {args.dest}")
    else:
        if not (args.source / "cells").is_dir():
            sys.exit(f"{args.source} holds no cells/: give the directory tools/table_cells.py keep wrote")
        print(f"restored {', '.join(restore(args.source, args.grid)) or 'nothing new'} into {args.grid}/runs")


if __name__ == "__main__":
    main()
