"""``mshuman models download``: fetch the official MS-Human-700 release (and its walking cycle) into the cache.

The archive is downloaded to a temporary file, checked to hold ``MS-Human-700.xml``, and extracted into a
temporary directory next to the destination, which is then renamed into place (atomic on one filesystem).
The destination must be new or an empty directory: a download never deletes or renames what a user put there.
Members with absolute paths, ``..`` components, or links that point outside the destination are refused.
"""

from __future__ import annotations

import os
import shutil
import tarfile
import tempfile
import urllib.request
import zipfile
from pathlib import Path, PurePosixPath

from mshuman import paths
from mshuman.errors import MshumanError
from mshuman.io import atomic_path
from mshuman.models.registry import ms_human_cache_dir

MS_HUMAN_700_URL = "https://github.com/LNSGroup/MS-Human-700/archive/refs/heads/main.tar.gz"
WALKING_GAIT_URL = "https://raw.githubusercontent.com/LNSGroup/msgym/main/msgym/motion_data/walking_gait.npz"
WALKING_GAIT_FILE = "ms_human_700_walking_gait.npz"
REQUIRED_FILE = "MS-Human-700.xml"


def fetch(url: str, dest: Path, progress=None, timeout: float = 60.0) -> Path:
    """Download ``url`` to ``dest`` through a temporary file in the same directory."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_path(dest) as tmp, urllib.request.urlopen(url, timeout=timeout) as resp, open(tmp, "wb") as out:
            total = int(resp.headers.get("Content-Length") or 0)
            done = 0
            while chunk := resp.read(1 << 20):
                out.write(chunk)
                done += len(chunk)
                if progress:
                    progress(done, total)
    except Exception as exc:
        if isinstance(exc, MshumanError):
            raise
        raise MshumanError(f"download of {url} failed: {exc}; use --url for a mirror or a local file:// URL") from exc
    return dest


def _safe_member(name: str) -> PurePosixPath:
    p = PurePosixPath(name)
    if p.is_absolute() or name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":"):
        raise MshumanError(f"archive member {name!r} has an absolute path; refusing to extract")
    if ".." in p.parts:
        raise MshumanError(f"archive member {name!r} has a '..' component; refusing to extract")
    return p


def _link_stays_inside(member: PurePosixPath, target: str) -> bool:
    if target.startswith("/"):
        return False
    parts: list[str] = list(member.parent.parts)
    for part in PurePosixPath(target).parts:
        if part == "..":
            if not parts:
                return False
            parts.pop()
        elif part != ".":
            parts.append(part)
    return True


def _archive_names(archive: Path) -> list[str]:
    if zipfile.is_zipfile(archive):
        with zipfile.ZipFile(archive) as z:
            return z.namelist()
    if tarfile.is_tarfile(archive):
        with tarfile.open(archive) as t:
            return t.getnames()
    raise MshumanError(f"{archive} is neither a zip nor a tar archive")


def _model_root(names: list[str], required: str) -> PurePosixPath:
    """The directory inside the archive that holds ``required`` (the shallowest one)."""
    hits = sorted((PurePosixPath(n) for n in names if PurePosixPath(n).name == required), key=lambda p: len(p.parts))
    if not hits:
        raise MshumanError(f"the archive does not contain {required}; is the URL the MS-Human-700 release?")
    return hits[0].parent


def check_destination(dest: Path) -> None:
    """Refuse a destination that is a file or a directory with anything in it (nothing is ever deleted)."""
    if dest.exists() and not dest.is_dir():
        raise MshumanError(f"download destination {dest} is a file; name a new or empty directory")
    if dest.is_dir() and any(dest.iterdir()):
        held = "a copy of MS-Human-700" if (dest / REQUIRED_FILE).is_file() else "files"
        raise MshumanError(f"download destination {dest} already holds {held}; name a new or empty directory "
                           "(mshuman never deletes what a directory holds: remove it yourself to download again)")


def safe_extract(archive: Path, dest: Path, required: str = REQUIRED_FILE) -> Path:
    """Extract the subtree of ``archive`` that holds ``required`` into ``dest`` (new or empty), atomically."""
    check_destination(dest)
    names = _archive_names(archive)
    for n in names:
        _safe_member(n)
    root = _model_root(names, required)
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}-"))
    try:
        if zipfile.is_zipfile(archive):
            with zipfile.ZipFile(archive) as z:
                for info in z.infolist():
                    rel = _relative(info.filename, root)
                    if rel is None or info.is_dir():
                        continue
                    if (info.external_attr >> 16) & 0o170000 == 0o120000:  # a symlink stored in the zip
                        target = z.read(info).decode()
                        if not _link_stays_inside(rel, target):
                            raise MshumanError(f"archive link {info.filename} -> {target} points outside; refusing")
                    out = staging / rel
                    out.parent.mkdir(parents=True, exist_ok=True)
                    with z.open(info) as src, open(out, "wb") as dst:
                        shutil.copyfileobj(src, dst)
        else:
            with tarfile.open(archive) as t:
                for member in t.getmembers():
                    rel = _relative(member.name, root)
                    if rel is None:
                        continue
                    if member.issym() or member.islnk():
                        target = member.linkname
                        inside = _link_stays_inside(rel, target) if member.issym() else _relative(target, root) is not None
                        if not inside or PurePosixPath(target).is_absolute():
                            raise MshumanError(f"archive link {member.name} -> {target} points outside; refusing")
                        continue  # links are not needed by the model; skip them once checked
                    if member.isdir():
                        (staging / rel).mkdir(parents=True, exist_ok=True)
                        continue
                    if not member.isfile():
                        continue
                    out = staging / rel
                    out.parent.mkdir(parents=True, exist_ok=True)
                    with t.extractfile(member) as src, open(out, "wb") as dst:
                        shutil.copyfileobj(src, dst)
        if not (staging / required).is_file():
            raise MshumanError(f"extraction did not produce {required}")
        check_destination(dest)
        if dest.exists():
            dest.rmdir()  # empty (checked): the staging directory takes its place
        os.replace(staging, dest)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return dest


def _relative(name: str, root: PurePosixPath) -> PurePosixPath | None:
    p = _safe_member(name)
    try:
        rel = p.relative_to(root)
    except ValueError:
        return None
    return rel if rel.parts else None


def download_ms_human_700(url: str | None = None, motion_url: str | None = None, dest: Path | None = None,
                          with_motion: bool = True, progress=None) -> dict:
    """Download and install MS-Human-700 (and the msgym walking cycle) into the cache; return the paths."""
    dest = dest or ms_human_cache_dir()
    check_destination(dest)  # before the download, not after it
    url = url or MS_HUMAN_700_URL
    with tempfile.TemporaryDirectory(dir=_ensure(dest.parent)) as tmp:
        suffix = ".zip" if url.endswith(".zip") else ".tar.gz"
        archive = fetch(url, Path(tmp) / f"archive{suffix}", progress)
        safe_extract(archive, dest)
    result = {"model_dir": str(dest), "model_file": str(dest / REQUIRED_FILE)}
    if with_motion:
        motion = paths.cache_dir() / "motion" / WALKING_GAIT_FILE
        fetch(motion_url or WALKING_GAIT_URL, motion, progress)
        result["motion_file"] = str(motion)
    return result


def _ensure(p: Path) -> Path:
    p.mkdir(parents=True, exist_ok=True)
    return p
