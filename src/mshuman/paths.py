"""Where mshuman looks for data: ``$MSHUMAN_HOME``, the user cache and the committed policies.

``MSHUMAN_HOME`` names a directory holding ``MS-Human-700.xml`` (the released MJCF, with its ``assets/``).
Walking-gait data is looked for next to it (``$MSHUMAN_HOME/../../motion`` as laid out in the shared data
folder), in ``$MSHUMAN_MOTION_DIR``, or in the cache. ``$MSHUMAN_CACHE`` overrides the cache root
(default ``~/.cache/mshuman``).
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """Root of mshuman's user cache (``$MSHUMAN_CACHE`` or ``$XDG_CACHE_HOME/mshuman``)."""
    if os.environ.get("MSHUMAN_CACHE"):
        return Path(os.environ["MSHUMAN_CACHE"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "mshuman"


def mshuman_home() -> Path | None:
    """The directory named by ``$MSHUMAN_HOME``, or None when unset."""
    value = os.environ.get("MSHUMAN_HOME")
    return Path(value).expanduser() if value else None


def motion_dirs() -> list[Path]:
    """Directories searched, in order, for motion files such as ``ms_human_700_walking_gait.npz``."""
    dirs: list[Path] = []
    if os.environ.get("MSHUMAN_MOTION_DIR"):
        dirs.append(Path(os.environ["MSHUMAN_MOTION_DIR"]).expanduser())
    home = mshuman_home()
    if home is not None:
        dirs += [home / "motion", home.parent / "motion", home.parent.parent / "motion"]
    dirs.append(cache_dir() / "motion")
    return dirs


def find_motion_file(name: str) -> Path | None:
    """First existing ``name`` in :func:`motion_dirs`, or None."""
    for d in motion_dirs():
        if (d / name).is_file():
            return d / name
    return None


def committed_policy(name: str) -> Path | None:
    """``policies/<name>`` of the source checkout mshuman runs from (the trained policies the repository ships,
    README "Results"), or None when it is not there (an installed wheel has none)."""
    path = Path(__file__).resolve().parents[2] / "policies" / name
    return path if (path / "config.json").is_file() else None
