"""Atomic file writes: every file mshuman writes goes to a temporary name beside it and is moved into place.

A reader (or a run killed mid-write) therefore sees either the old file or the new one, never half of one.
:func:`atomic_path` is the one place that does it; the helpers below are its common cases. The temporary
name keeps the extension (``model.tmp.zip``, ``chunk_000001.tmp.npz``) because the writers of those formats
(SB3 ``save``, ``np.savez``, matplotlib ``savefig``) choose their format or append a suffix by extension.
If the write fails (a full or read-only disk), the temporary file is removed and the error propagates.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import zipfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from mshuman.errors import MshumanError


def temporary_name(path: Path) -> Path:
    """The temporary sibling of ``path``: ``name.tmp.ext`` (``name.tmp`` when there is no extension)."""
    return path.with_name(f"{path.stem}.tmp{path.suffix}" if path.suffix else f"{path.name}.tmp")


@contextlib.contextmanager
def atomic_path(path: str | Path, *, parents: bool = False) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path`` (``os.replace``), on error it goes."""
    path = Path(path)
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.filename is None or str(exc.filename) == str(tmp):  # name the file the user asked for (a
            exc.filename = str(path)  # stream writer may say nothing: zip, torch, numpy)
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | Path, text: str, *, parents: bool = False) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path, parents=parents) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json_atomic(path: str | Path, obj: Any, *, parents: bool = False) -> Path:
    """Write ``obj`` as indented JSON (numpy scalars and arrays, paths allowed) to ``path`` atomically."""
    return write_text_atomic(path, json.dumps(obj, indent=2, default=json_default) + "\n", parents=parents)


def save_npz_atomic(path: str | Path, *, compressed: bool = True, **arrays: np.ndarray) -> Path:
    """``np.savez_compressed`` (or ``np.savez``) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        (np.savez_compressed if compressed else np.savez)(tmp, **arrays)
    return Path(path)


def check_free_space(path: str | Path, need_bytes: int, what: str) -> None:
    """Raise :class:`MshumanError` unless the disk that holds (or will hold) ``path`` is writable and has
    ``need_bytes`` free; ``what`` names what needs them (e.g. "one checkpoint of this run")."""
    probe = Path(path).absolute()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if os.statvfs(probe).f_flag & os.ST_RDONLY:
        raise MshumanError(f"{path}: the file system of {probe} is read-only; give --out on a writable one")
    if not os.access(probe, os.W_OK):
        raise MshumanError(f"{path}: {probe} is not writable for this user; give a path you may write (--out)")
    free = shutil.disk_usage(probe).free
    if free < need_bytes:
        raise MshumanError(f"{path}: {free / 1e6:.1f} MB free on its disk, {what} needs about "
                           f"{need_bytes / 1e6:.0f} MB; free some space or give --out on another disk")


def json_default(o):
    """JSON for numpy scalars and arrays and paths (``json.dumps(default=...)``)."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# ---- checked reads: a damaged file names itself and the fix ------------------------------------------
DAMAGED_HINT = "the file is damaged (a full disk or a copy cut short?); restore it or start the run again"


def read_json(path: str | Path, expect: type | tuple = (dict, list), *, hint: str = DAMAGED_HINT):
    """The JSON in ``path``, which must parse and be of type ``expect``; else :class:`MshumanError` naming the
    file, what is wrong and ``hint``."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except FileNotFoundError:
        raise MshumanError(f"{path}: no such file; {hint}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MshumanError(f"{path}: not readable JSON ({exc}); {hint}") from None
    if not isinstance(obj, expect):
        names = " or ".join(t.__name__ for t in (expect if isinstance(expect, tuple) else (expect,)))
        raise MshumanError(f"{path}: holds a {type(obj).__name__} where a {names} belongs; {hint}")
    return obj


def read_npz(path: str | Path, members: tuple[str, ...] = (), *, hint: str = DAMAGED_HINT) -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` at ``path`` (loaded, checked by the zip's CRCs; members pickled as Python
    objects are left out), which must hold ``members``; else :class:`MshumanError` naming the file, what is
    wrong and ``hint``."""
    path = Path(path)
    if path.is_file() and not zipfile.is_zipfile(path):
        raise MshumanError(f"{path}: not a .npz file (no zip archive: empty, cut short or another format); {hint}")
    arrays, objects = {}, []
    try:
        with np.load(path, allow_pickle=False) as z:
            for k in z.files:
                try:
                    arrays[k] = z[k]
                except ValueError as exc:  # a pickled Python object: never loaded (no code runs from a file)
                    if "allow_pickle" not in str(exc):
                        raise
                    objects.append(k)
    except FileNotFoundError:
        raise MshumanError(f"{path}: no such file; {hint}") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise MshumanError(f"{path}: not a readable .npz ({exc}); {hint}") from None
    missing = [m for m in members if m not in arrays]
    if missing:
        pickled = [m for m in missing if m in objects]
        raise MshumanError(f"{path}: missing arrays {missing}"
                           + (f" ({pickled} are stored as Python objects, which are not loaded)" if pickled else "")
                           + f"; {hint}")
    return arrays
