"""Reference sources: everything a user can hand mshuman as motion, read into one :class:`Reference`.

1. The MS-Human-700 walking cycle (``.npz`` with ``qpos_traj``): :func:`mshuman.motion.shared_cycle`.
2. Named-joint files, what a user's own IK pipeline produces:

   * **CSV** — optional header lines ``# key: value`` (``units: degrees|radians``, ``cyclic: true|false``,
     ``period``, ``stride``, ``velocity``, ``leg_length``, ``foot_clearance``, ``model``: the model the
     coordinates were made for), then a header row with a
     ``time`` column (s) and one column per joint. Hinge angles are in ``units`` (the header, else the
     ``units=`` option; one of them is required when the file has hinge columns), slide joints (e.g.
     ``pelvis_tx``) in metres. Optional pelvis pose columns ``pelvis_pos_x/y/z`` (m) and
     ``pelvis_quat_w/x/y/z`` (walking frame, see :class:`Reference`).
   * **NPZ** — ``joint_names`` (str array), ``coords`` (T, J), ``framerate`` (Hz), optional ``units``
     (``"radians"`` when absent), ``cyclic``, ``period``, ``stride``, ``velocity``, ``forward``,
     ``root_pos`` (T, 3), ``root_quat`` (T, 4), ``leg_length``, ``foot_clearance``, ``linear`` (names of
     the slide coordinates), ``model``, ``marker_rms`` (T,).
     :func:`save_npz` writes it (``mshuman ik --out``), so a saved reference loads back unchanged.

3. Marker trajectories, **TRC** (text) and **C3D** (through ``ezc3d``), solved by inverse kinematics on a
   model (:mod:`mshuman.motion.ik`): :func:`read_trc`, :func:`read_c3d` give :class:`MarkerData`.
4. The built-in parametric gait: :func:`mshuman.motion.gait.parametric_gait`.

Names are checked against the model when one is given: unknown names are an error that lists them and
the closest names the model has.
"""

from __future__ import annotations

import csv
import difflib
from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np

from mshuman import paths
from mshuman.errors import MshumanError
from mshuman.io import read_npz as read_arrays
from mshuman.models.loading import compile_spec, load_spec, profile_for
from mshuman.models.registry import ModelSource, resolve
from mshuman.motion import ik
from mshuman.motion.kinematics import body_frame
from mshuman.motion.markers import MarkerData
from mshuman.motion.reference import SCALAR_JOINT_TYPES, Reference
from mshuman.motion.retarget import pelvis_poses, per_frame_lowest

ROOT_POSE_COLUMNS = ("pelvis_pos_x", "pelvis_pos_y", "pelvis_pos_z",
                     "pelvis_quat_w", "pelvis_quat_x", "pelvis_quat_y", "pelvis_quat_z")
UNIT_NAMES = {"deg": "degrees", "degree": "degrees", "degrees": "degrees",
              "rad": "radians", "radian": "radians", "radians": "radians"}
META_FLOATS = ("period", "stride", "velocity", "leg_length", "foot_clearance")


# ---- names and units -------------------------------------------------------------------------------
def model_coordinate_names(model: mujoco.MjModel, profile=None) -> dict[str, bool]:
    """Names a reference may use on ``model``: scalar joint (and profile alias) -> True for hinges."""
    out = {}
    for j in range(model.njnt):
        t = model.jnt_type[j]
        if int(t) in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            out[mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)] = t == mujoco.mjtJoint.mjJNT_HINGE
    if profile is not None:
        for canon, own in profile.joint_names.items():
            if own in out:
                out.setdefault(canon, out[own])
    return out


def check_names(names, known: dict[str, bool], where: str) -> None:
    """Raise listing every name in ``names`` the model does not have (with close matches)."""
    unknown = [n for n in names if n not in known]
    if not unknown:
        return
    hints = []
    for n in unknown[:8]:
        close = difflib.get_close_matches(n, list(known), n=2)
        hints.append(f"{n}" + (f" (did you mean {' or '.join(close)}?)" if close else ""))
    raise MshumanError(f"{where}: {len(unknown)} joint name(s) the model does not have: {', '.join(hints)}"
                       + (" ..." if len(unknown) > 8 else "") + f"; the model has {len(known)} joints, e.g. "
                       f"{', '.join(list(known)[:6])}")


def _is_hinge(name: str, known: dict[str, bool] | None) -> bool:
    """Whether coordinate ``name`` is an angle: from the model when known, else by name (``pelvis_tx/ty/tz``
    and ``*translation*`` are slides)."""
    if known is not None and name in known:
        return known[name]
    return not ((name.startswith("pelvis_t") and len(name) == 9) or "translation" in name)


def normalise_units(value: str | None, where: str) -> str | None:
    if value is None:
        return None
    unit = UNIT_NAMES.get(str(value).strip().lower())
    if unit is None:
        raise MshumanError(f"{where}: unknown angle units {value!r}; use degrees or radians")
    return unit


# ---- named-joint CSV -------------------------------------------------------------------------------
def read_csv(path: str | Path, model: mujoco.MjModel | None = None, profile=None, units: str | None = None,
             cyclic: bool | None = None, target_model: str | None = None) -> Reference:
    """A named-joint CSV file (format in the module docstring) as a :class:`Reference`.

    Joint names are checked against ``model``: unknown names are an error, unless the header names
    another model (``# model: NAME``, ``target_model`` being the loaded one), when only the shared names
    are used (the others are listed in ``meta['ignored_names']``).
    """
    path = Path(path)
    if not path.is_file():
        raise MshumanError(f"reference file {path} not found")
    header: dict[str, str] = {}
    rows: list[list[str]] = []
    with path.open(newline="") as f:
        for line in f:
            if line.startswith("#"):
                key, _, value = line[1:].partition(":")
                if value:
                    header[key.strip().lower()] = value.strip()
                continue
            if line.strip():
                rows.append(next(csv.reader([line])))
    if len(rows) < 2:
        raise MshumanError(f"{path}: needs a header row and at least one data row")
    columns = [c.strip() for c in rows[0]]
    try:
        data = np.array([[float(x) for x in r] for r in rows[1:]], dtype=float)
    except ValueError as exc:
        raise MshumanError(f"{path}: a data row is not numeric ({exc})") from exc
    if data.shape[1] != len(columns):
        raise MshumanError(f"{path}: {len(columns)} column names but {data.shape[1]} values per row")
    if "time" not in columns:
        raise MshumanError(f"{path}: no 'time' column (seconds); columns are {', '.join(columns[:8])} ...")
    table = dict(zip(columns, data.T))
    file_units = normalise_units(header.get("units"), str(path))
    units = normalise_units(units, "units option")
    if file_units and units and file_units != units:
        raise MshumanError(f"{path}: the header says units {file_units}, the option says {units}")
    units = file_units or units
    meta = {k: float(header[k]) for k in META_FLOATS if k in header}
    if cyclic is None:
        cyclic = header.get("cyclic", "false").strip().lower() in ("1", "true", "yes")
    return _build(path, table.pop("time"), table, model, profile, units, cyclic, meta,
                  file_model=header.get("model"), target_model=target_model)


def _build(path: Path, time: np.ndarray, table: dict[str, np.ndarray], model, profile, units: str | None,
           cyclic: bool, meta: dict, root_pos=None, root_quat=None, forward: str | None = None,
           file_model: str | None = None, target_model: str | None = None,
           linear: set[str] | None = None) -> Reference:
    time = np.asarray(time, dtype=float)
    if len(time) < 4:
        raise MshumanError(f"{path}: needs at least 4 frames, has {len(time)}")
    dt = np.diff(time)
    if np.any(dt <= 0) or np.ptp(dt) > 1e-3 * np.mean(dt) + 1e-9:
        raise MshumanError(f"{path}: the time column must increase in equal steps (found steps from "
                           f"{dt.min():.6g} to {dt.max():.6g} s); resample the file")
    framerate = 1.0 / float(np.mean(dt))
    pose_cols = [c for c in ROOT_POSE_COLUMNS if c in table]
    if pose_cols:
        if len(pose_cols) != len(ROOT_POSE_COLUMNS):
            missing = sorted(set(ROOT_POSE_COLUMNS) - set(pose_cols))
            raise MshumanError(f"{path}: pelvis pose columns incomplete, missing {', '.join(missing)}")
        root_pos = np.column_stack([table.pop(c) for c in ROOT_POSE_COLUMNS[:3]])
        root_quat = np.column_stack([table.pop(c) for c in ROOT_POSE_COLUMNS[3:]])
    known = model_coordinate_names(model, profile) if model is not None else None
    if known is not None:
        if file_model and target_model and file_model.split("+")[0] != target_model.split("+")[0]:
            # made for another model: use the names both share, keep a note of the rest
            ignored = sorted(n for n in table if n not in known)
            if len(ignored) == len(table):
                check_names(table, known, f"{path} (made for {file_model})")
            meta["ignored_names"] = ignored
            known = {n: known.get(n, _is_hinge(n, None)) for n in table}
        else:
            check_names(table, known, str(path))
    if known is None and linear is not None:  # the file says which coordinates are slides
        known = {n: n not in linear for n in table}
    hinges = [n for n in table if _is_hinge(n, known)]
    if hinges and units is None:
        raise MshumanError(f"{path}: angle units unknown; add a header line '# units: degrees' (or radians) "
                           f"or pass units='degrees' (--units on the command line)")
    coords = {n: (np.radians(v) if units == "degrees" and n in hinges else np.asarray(v, dtype=float))
              for n, v in table.items()}
    if cyclic and "period" not in meta:
        meta["period"] = len(time) / framerate
    if forward is None and "pelvis_tx" in coords:
        forward = "pelvis_tx"
    return Reference(coords, framerate, cyclic=cyclic, period=meta.pop("period", None),
                     velocity=meta.pop("velocity", None), stride=meta.pop("stride", None), forward=forward,
                     root_pos=root_pos, root_quat=root_quat, source=str(path), meta=meta,
                     linear=tuple(n for n in coords if n not in hinges))


def save_csv(reference: Reference, path: str | Path, units: str = "degrees", model: str | None = None) -> Path:
    """Write ``reference`` as a named-joint CSV (angles in ``units``; slides in metres); ``model`` names
    the model the coordinates belong to (a ``# model:`` header line)."""
    units = normalise_units(units, "units")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = {"time": reference.times}
    for n, v in reference.coords.items():
        cols[n] = np.degrees(v) if units == "degrees" and n not in reference.linear else v
    if reference.root_pos is not None:
        for k, c in enumerate(ROOT_POSE_COLUMNS):
            cols[c] = (reference.root_pos[:, k] if k < 3 else reference.root_quat[:, k - 3])
    with path.open("w", newline="") as f:
        f.write(f"# units: {units}\n# cyclic: {str(reference.cyclic).lower()}\n")
        if model:
            f.write(f"# model: {model}\n")
        for k in ("period", "stride", "velocity"):
            if getattr(reference, k):
                f.write(f"# {k}: {getattr(reference, k):.9g}\n")
        for k in ("leg_length", "foot_clearance"):
            if k in reference.meta:
                f.write(f"# {k}: {reference.meta[k]:.9g}\n")
        w = csv.writer(f)
        w.writerow(list(cols))
        for row in np.column_stack(list(cols.values())):
            w.writerow([f"{x:.9g}" for x in row])
    return path


# ---- named-joint NPZ -------------------------------------------------------------------------------
def read_npz(path: str | Path, model: mujoco.MjModel | None = None, profile=None, units: str | None = None,
             cyclic: bool | None = None, target_model: str | None = None) -> Reference:
    """A named-joint NPZ file (format in the module docstring) as a :class:`Reference`; names are checked
    as in :func:`read_csv` (the file's ``model`` array names the model it was made for)."""
    path = Path(path)
    z = read_arrays(path, hint=REFERENCE_HINT)
    files = set(z)
    missing = {"joint_names", "coords"} - files
    if missing:
        raise MshumanError(f"{path}: not a named-joint reference (missing {', '.join(sorted(missing))}; "
                           f"a qpos cycle has 'qpos_traj')")
    names = [str(n) for n in z["joint_names"]]
    values = np.asarray(z["coords"], dtype=float)
    if values.ndim != 2 or values.shape[1] != len(names):
        raise MshumanError(f"{path}: coords has shape {values.shape}, expected (T, {len(names)})")
    if "time" in files:
        time = np.asarray(z["time"], dtype=float)
    elif "framerate" in files:
        rate = float(z["framerate"])
        if not np.isfinite(rate) or rate <= 0:
            raise MshumanError(f"{path}: framerate {rate:g} must be a finite number of frames per second > 0")
        time = np.arange(len(values)) / rate
    else:
        raise MshumanError(f"{path}: needs 'framerate' (Hz) or 'time' (s)")
    file_units = normalise_units(str(z["units"]), str(path)) if "units" in files else "radians"
    meta = {k: float(z[k]) for k in META_FLOATS if k in files}
    if "marker_rms" in files:
        meta["marker_rms"] = np.asarray(z["marker_rms"], dtype=float)
    if cyclic is None:
        cyclic = bool(z["cyclic"]) if "cyclic" in files else False
    root_pos = np.asarray(z["root_pos"], dtype=float) if "root_pos" in files else None
    root_quat = np.asarray(z["root_quat"], dtype=float) if "root_quat" in files else None
    forward = str(z["forward"]) if "forward" in files and str(z["forward"]) else None
    file_model = str(z["model"]) if "model" in files else None
    linear = {str(n) for n in z["linear"]} if "linear" in files else None
    units = normalise_units(units, "units option") or file_units
    return _build(path, time, dict(zip(names, values.T)), model, profile, units, cyclic, meta,
                  root_pos=root_pos, root_quat=root_quat, forward=forward, file_model=file_model,
                  target_model=target_model, linear=linear)


def save_npz(reference: Reference, path: str | Path, **extra) -> Path:
    """Write ``reference`` as a named-joint NPZ (radians, metres); ``extra`` arrays are stored too."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {
        "joint_names": np.array(reference.joint_names, dtype=str),
        "coords": np.column_stack([reference.coords[n] for n in reference.joint_names]),
        "framerate": np.float64(reference.framerate), "units": np.array("radians"),
        "cyclic": np.bool_(reference.cyclic), "forward": np.array(reference.forward or ""),
        "linear": np.array(list(reference.linear), dtype=str),
    }
    for k in ("period", "stride", "velocity"):
        if getattr(reference, k):
            arrays[k] = np.float64(getattr(reference, k))
    for k in ("leg_length", "foot_clearance"):
        if k in reference.meta:
            arrays[k] = np.float64(reference.meta[k])
    if reference.root_pos is not None:
        arrays["root_pos"], arrays["root_quat"] = reference.root_pos, reference.root_quat
    arrays.update(extra)
    with path.open("wb") as f:
        np.savez(f, **arrays)
    return path


# ---- markers ---------------------------------------------------------------------------------------
_LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "dm": 0.1, "in": 0.0254}


def _length_scale(unit: str, where: str) -> float:
    scale = _LENGTH_UNITS.get(unit.strip().lower())
    if scale is None:
        raise MshumanError(f"{where}: unknown length units {unit!r}; known: {', '.join(_LENGTH_UNITS)}")
    return scale


def read_trc(path: str | Path, units: str | None = None) -> MarkerData:
    """A TRC marker file (OpenSim/Motion Analysis text format) -> :class:`MarkerData` in metres.

    Line 3 holds ``DataRate ... NumFrames NumMarkers Units ...`` values, line 4 ``Frame# Time M1 (blank)
    (blank) M2 ...``, line 5 ``X1 Y1 Z1 ...``, data from line 6; empty cells are missing markers.
    ``units`` overrides the file's ``Units``.
    """
    path = Path(path)
    if not path.is_file():
        raise MshumanError(f"marker file {path} not found")
    lines = path.read_text().splitlines()
    if len(lines) < 6:
        raise MshumanError(f"{path}: too short for a TRC file (needs 5 header lines)")
    keys, values = lines[1].split("\t"), lines[2].split("\t")
    info = {k.strip(): v.strip() for k, v in zip(keys, values)}
    try:
        rate = float(info.get("DataRate") or info["CameraRate"])
    except (KeyError, ValueError) as exc:
        raise MshumanError(f"{path}: no DataRate in the TRC header line 3") from exc
    scale = _length_scale(units or info.get("Units", "mm"), str(path))
    name_row = lines[3].split("\t")
    names = [n.strip() for n in name_row[2:] if n.strip()]
    rows = []
    for line in lines[5:]:
        if not line.strip():
            continue
        cells = line.split("\t")
        vals = [float(c) if c.strip() else np.nan for c in cells[2:2 + 3 * len(names)]]
        vals += [np.nan] * (3 * len(names) - len(vals))
        rows.append(vals)
    if not rows:
        raise MshumanError(f"{path}: no data rows")
    pos = np.array(rows, dtype=float).reshape(len(rows), len(names), 3) * scale
    return MarkerData(names, pos, rate, str(path), {"units": info.get("Units", "mm")})


def write_trc(markers: MarkerData, path: str | Path, units: str = "mm") -> Path:
    """Write :class:`MarkerData` as a TRC file (positions converted to ``units``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scale = _length_scale(units, "write_trc")
    t, m = markers.positions.shape[:2]
    out = [f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
           "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
           f"{markers.framerate:g}\t{markers.framerate:g}\t{t}\t{m}\t{units}\t{markers.framerate:g}\t1\t{t}",
           "Frame#\tTime\t" + "\t\t\t".join(markers.names) + "\t\t",
           "\t\t" + "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(m))]
    data = markers.positions / scale
    for i in range(t):
        cells = ["" if np.isnan(x) else f"{x:.6f}" for x in data[i].ravel()]
        out.append(f"{i + 1}\t{i / markers.framerate:.6f}\t" + "\t".join(cells))
    path.write_text("\n".join(out) + "\n")
    return path


def read_c3d(path: str | Path, units: str | None = None) -> MarkerData:
    """Marker trajectories of a C3D file (through ``ezc3d``) -> :class:`MarkerData` in metres.

    Units come from the file's ``POINT:UNITS`` parameter unless ``units`` is given; markers whose
    residual is negative (invalid) are NaN.
    """
    path = Path(path)
    if not path.is_file():
        raise MshumanError(f"marker file {path} not found")
    import ezc3d

    try:
        c3d = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises RuntimeError/ValueError on unreadable files
        raise MshumanError(f"{path} could not be read as C3D: {exc}") from exc
    point = c3d["parameters"]["POINT"]
    names = [str(n).strip() for n in point["LABELS"]["value"]]
    rate = float(np.ravel(point["RATE"]["value"])[0])
    file_units = str(np.ravel(point["UNITS"]["value"])[0]) if "UNITS" in point else "mm"
    scale = _length_scale(units or file_units, str(path))
    pts = np.asarray(c3d["data"]["points"], dtype=float)[:3]  # (3, M, T)
    pos = np.transpose(pts, (2, 1, 0)) * scale
    residuals = c3d["data"]["meta_points"].get("residuals") if "meta_points" in c3d["data"] else None
    if residuals is not None:
        bad = np.transpose(np.asarray(residuals)[0], (1, 0)) < 0
        pos[bad] = np.nan
    return MarkerData(names, pos, rate, str(path), {"units": file_units})


def write_c3d(markers: MarkerData, path: str | Path) -> Path:
    """Write :class:`MarkerData` as a C3D file in millimetres (through ``ezc3d``)."""
    import ezc3d

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [markers.framerate]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(markers.names)
    c3d.add_parameter("POINT", "UNITS", ["mm"])
    pts = np.ones((4, len(markers.names), markers.n_frames))
    pts[:3] = np.transpose(np.nan_to_num(markers.positions * 1000.0), (2, 1, 0))
    c3d["data"]["points"] = pts
    c3d.write(str(path))
    return path


def read_markers(path: str | Path, units: str | None = None) -> MarkerData:
    """TRC or C3D by extension."""
    suffix = Path(path).suffix.lower()
    if suffix == ".trc":
        return read_trc(path, units)
    if suffix == ".c3d":
        return read_c3d(path, units)
    raise MshumanError(f"{path}: marker files must be .trc or .c3d")


# ---- dispatch --------------------------------------------------------------------------------------
def load_reference(path: str | Path, loaded=None, *, units: str | None = None, cyclic: bool | None = None,
                   marker_set=None, progress: bool = False) -> Reference:
    """Any reference file as a :class:`Reference` (names checked against ``loaded``'s model when given).

    ``.npz``: the MS-Human-700 cycle (``qpos_traj``) or a named-joint NPZ; ``.csv``: named-joint CSV;
    ``.trc``/``.c3d``: markers solved by IK on ``loaded`` with ``marker_set`` (default: the packaged set
    of the model).
    """
    path = Path(path)
    if not path.is_file():
        raise MshumanError(f"reference file {path} not found")
    model = loaded.model if loaded is not None else None
    profile = loaded.profile if loaded is not None else None
    target = loaded.name if loaded is not None else None
    suffix = path.suffix.lower()
    if suffix == ".npz":
        is_cycle = "qpos_traj" in read_arrays(path, hint=REFERENCE_HINT)
        if is_cycle:
            return shared_cycle(loaded, path)
        return read_npz(path, model, profile, units=units, cyclic=cyclic, target_model=target)
    if suffix == ".csv":
        return read_csv(path, model, profile, units=units, cyclic=cyclic, target_model=target)
    if suffix in (".trc", ".c3d"):
        if loaded is None:
            raise MshumanError(f"{path}: marker files need a model to solve inverse kinematics on")
        markers = read_markers(path, units=None)
        result = ik.solve(loaded, markers, marker_set=marker_set, progress=progress)
        ref = result.reference
        if cyclic is not None:
            ref.cyclic = cyclic
        return ref
    raise MshumanError(f"{path}: unknown reference format {suffix!r}; use .npz, .csv, .trc or .c3d")


# ---- the MS-Human-700 walking cycle (qpos_traj in MS-Human-700.xml's layout) --------------------------
WALKING_CYCLE = "ms_human_700_walking_gait.npz"
REFERENCE_HINT = "check the reference file (the formats: docs/motion.md)"
MS_HUMAN_FILE = "MS-Human-700.xml"


def load_qpos_cycle(path: str | Path, model: mujoco.MjModel, forward: str = "pelvis_tx", profile=None) -> Reference:
    """The MS-Human-700 walking cycle (``qpos_traj`` in ``model``'s qpos order, 100 Hz) as a Reference.

    Besides the named coordinates, the pelvis pose of every frame is computed by forward kinematics on
    ``model`` (``root_pos``/``root_quat``), with ``meta`` ``leg_length`` and ``foot_clearance``, so that the
    cycle can be retargeted onto models with another root (``profile`` gives the foot geoms; optional).
    """
    path = Path(path)
    if not path.is_file():
        raise MshumanError(f"motion file {path} not found; `mshuman models download ms-human-700` fetches it")
    z = read_arrays(path, ("qpos_traj", "framerate"), hint=REFERENCE_HINT)
    q = z["qpos_traj"]
    meta = {k: float(z[k]) for k in ("velocity", "period", "stride") if k in z}
    rate = float(z["framerate"])
    if q.ndim != 2 or q.shape[1] != model.nq:
        raise MshumanError(f"{path}: qpos_traj has shape {q.shape}, the model has nq = {model.nq}")
    coords, linear = {}, []
    for j in range(model.njnt):
        if int(model.jnt_type[j]) in SCALAR_JOINT_TYPES:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
            coords[name] = q[:, model.jnt_qposadr[j]]
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE:
                linear.append(name)
    frame = body_frame(model, profile)
    root_pos, root_quat = pelvis_poses(model, frame, q)
    extra = {"leg_length": frame.leg_length, "foot_clearance": float(np.mean(per_frame_lowest(model, frame, q)))}
    return Reference(coords, rate, cyclic=True, period=meta.get("period"), velocity=meta.get("velocity"),
                     stride=meta.get("stride"), forward=forward, root_pos=root_pos, root_quat=root_quat,
                     source=str(path), meta=extra, linear=tuple(linear))


def is_ms_human(loaded) -> bool:
    """True for MS-Human-700 and its family (legs/arm models, exo/prosthesis variants)."""
    return loaded.source.name.startswith("ms-human-700")


@lru_cache(maxsize=4)
def _cycle_for(cycle_path: str, model_path: str) -> Reference:
    spec = load_spec(model_path)
    model = compile_spec(spec, model_path)
    profile = profile_for(ModelSource("ms-human-700", Path(model_path), "motion"), model)
    return load_qpos_cycle(cycle_path, model, profile=profile)


def shared_cycle(loaded=None, path: str | Path | None = None) -> Reference | None:
    """The shared MS-Human-700 walking cycle as a :class:`Reference`, or None when the file is absent.

    The cycle's ``qpos_traj`` is in the qpos order of ``MS-Human-700.xml``; it is read with that model
    (next to ``loaded``'s file when ``loaded`` is an MS-Human-700-family model, else the one the registry
    finds). Loaded once per process.
    """
    path = Path(path) if path else paths.find_motion_file(WALKING_CYCLE)
    if path is None:
        return None
    model_path = None
    if loaded is not None and is_ms_human(loaded) and (loaded.source.path.parent / MS_HUMAN_FILE).is_file():
        model_path = loaded.source.path.parent / MS_HUMAN_FILE
    else:
        try:
            source = resolve("ms-human-700")
        except MshumanError as exc:
            raise MshumanError(f"the walking cycle {path} is in the joint order of MS-Human-700.xml, which was "
                               f"not found: {exc}") from exc
        model_path = source.path
    return _cycle_for(str(path), str(model_path))
