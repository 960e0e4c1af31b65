"""Virtual marker sets: marker name -> body and offset in the body frame, stored as JSON.

File format (``*.markers.json``; offsets in metres, in the body's own frame)::

    {
      "model": "ms-human-700",
      "description": "...",
      "markers": {
        "RASI": {"body": "pelvis", "offset": [0.05, 0.09, 0.11]},
        ...
      }
    }

Packaged sets (``mshuman/motion/data/<model>.markers.json``) exist for MS-Human-700 and MyoFullBody:
26 markers in the Plug-in-Gait style (pelvis ASIS/PSIS, thigh, lateral and medial knee, tibia, lateral and
medial malleolus, heel, toe and fifth metatarsal per side; C7, T10, clavicle and sternum on the thorax).
They were made by :func:`derive_marker_set`, which places each marker relative to the model's joint centres
at its neutral pose (:data:`LANDMARKS`), so the same rules fit any model with the usual joint names.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from mshuman.errors import MshumanError
from mshuman.motion.kinematics import body_frame

MARKER_SIDES = {"r": ("R", -1.0), "l": ("L", 1.0)}  # marker prefix, lateral sign in the walking frame (y is left)

# Landmark rules, per side, in the walking frame at the neutral pose (x forward, y lateral-positive on that
# side, z up), metres. anchor: joint centre the marker is placed from ("mid_hip": the hips' midpoint,
# "torso": the torso key body); along: (joint, fraction) to move part way to another joint centre first.
LANDMARKS: dict[str, dict] = {
    "ASI": {"body": "pelvis", "anchor": "hip_flexion", "offset": (0.06, 0.035, 0.09)},
    "PSI": {"body": "pelvis", "anchor": "mid_hip", "offset": (-0.11, 0.045, 0.11)},
    "THI": {"body": "femur", "anchor": "hip_flexion", "along": ("knee_angle", 0.45), "offset": (0.0, 0.075, 0.0)},
    "KNE": {"body": "femur", "anchor": "knee_angle", "offset": (0.0, 0.05, 0.01)},
    "KNM": {"body": "femur", "anchor": "knee_angle", "offset": (0.0, -0.05, 0.01)},
    "TIB": {"body": "tibia", "anchor": "knee_angle", "along": ("ankle_angle", 0.5), "offset": (0.0, 0.05, 0.0)},
    "ANK": {"body": "tibia", "anchor": "ankle_angle", "offset": (0.0, 0.035, 0.0)},
    "MED": {"body": "tibia", "anchor": "ankle_angle", "offset": (0.0, -0.035, 0.0)},
    "HEE": {"body": "calcn", "anchor": "subtalar_angle", "offset": (-0.025, 0.0, 0.01)},
    "MT5": {"body": "calcn", "anchor": "mtp_angle", "offset": (-0.01, 0.035, 0.005)},
    "TOE": {"body": "toes", "anchor": "mtp_angle", "offset": (0.045, 0.0, 0.015)},
}
TRUNK_LANDMARKS: dict[str, tuple[float, float, float]] = {  # on the torso key body, from its origin
    "C7": (-0.04, 0.0, 0.02), "T10": (-0.09, 0.0, -0.25), "CLAV": (0.10, 0.0, -0.03), "STRN": (0.12, 0.0, -0.20),
}


@dataclass
class MarkerData:
    """Marker trajectories: ``positions`` (T, M, 3) in metres (NaN where a marker is missing), ``names``
    (M,), ``framerate`` (Hz), ``source`` file."""

    names: list[str]
    positions: np.ndarray
    framerate: float
    source: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    def to_z_up(self, up: str = "z") -> MarkerData:
        """The same markers in a z-up frame, from a lab whose vertical axis is ``up`` ("x", "y" or "z").

        y-up labs (OpenSim: x forward, y up, z right) map to x forward, y left, z up: ``(x, -z, y)``; x-up
        labs cycle the axes ``(y, z, x)``.
        """
        p = self.positions
        if up == "z":
            return self
        if up == "y":
            q = np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)
        elif up == "x":
            q = np.stack([p[..., 1], p[..., 2], p[..., 0]], axis=-1)
        else:
            raise MshumanError(f"up axis must be x, y or z, not {up!r}")
        return MarkerData(list(self.names), q, self.framerate, self.source, dict(self.meta, up=up))

    def frames(self, index: slice) -> MarkerData:
        """A slice of the frames (the frame rate divides by the slice's step)."""
        step = index.step or 1
        if step < 1:
            raise MshumanError("frame step must be positive")
        pos = self.positions[index]
        if len(pos) == 0:
            raise MshumanError(f"{self.source}: no frames in {index.start}:{index.stop} (the file has {self.n_frames})")
        return MarkerData(list(self.names), pos, self.framerate / step, self.source, dict(self.meta))

    def subset(self, names: list[str]) -> MarkerData:
        idx = [self.names.index(n) for n in names]
        return MarkerData(list(names), self.positions[:, idx], self.framerate, self.source, dict(self.meta))


@dataclass
class MarkerSet:
    """Virtual markers: ``markers`` name -> (body name, offset (3,) in the body frame, m)."""

    markers: dict[str, tuple[str, np.ndarray]]
    model: str = ""
    description: str = ""
    source: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return list(self.markers)

    def validate(self, model: mujoco.MjModel) -> None:
        """Raise naming every marker whose body the model lacks."""
        bad = [f"{n} (body {b})" for n, (b, _) in self.markers.items()
               if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) < 0]
        if bad:
            raise MshumanError(f"marker set {self.source or self.model}: the model has no body for "
                               f"{len(bad)} marker(s): {', '.join(bad)}")

    def to_dict(self) -> dict:
        return {"model": self.model, "description": self.description,
                "markers": {n: {"body": b, "offset": [round(float(x), 6) for x in off]}
                            for n, (b, off) in self.markers.items()}}

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        d = self.to_dict()
        lines = [f'  {json.dumps(n)}: {json.dumps(spec)}' for n, spec in d["markers"].items()]
        path.write_text(f'{{\n "model": {json.dumps(d["model"])},\n "description": {json.dumps(d["description"])},\n'
                        ' "markers": {\n' + ",\n".join(lines) + "\n }\n}\n")
        return path

    @classmethod
    def from_dict(cls, d: dict, source: str = "") -> MarkerSet:
        if not isinstance(d, dict) or "markers" not in d or not isinstance(d["markers"], dict):
            raise MshumanError(f"marker set {source}: needs an object 'markers' of name -> {{body, offset}}")
        unknown = set(d) - {"model", "description", "markers"}
        if unknown:
            raise MshumanError(f"marker set {source}: unknown keys {sorted(unknown)}; allowed: model, "
                               f"description, markers")
        markers = {}
        for name, spec in d["markers"].items():
            if not isinstance(spec, dict) or "body" not in spec or "offset" not in spec:
                raise MshumanError(f"marker set {source}: marker {name} needs 'body' and 'offset' [x, y, z]")
            off = np.asarray(spec["offset"], dtype=float)
            if off.shape != (3,):
                raise MshumanError(f"marker set {source}: marker {name} offset must be 3 numbers (m)")
            markers[name] = (str(spec["body"]), off)
        return cls(markers, d.get("model", ""), d.get("description", ""), source)

    @classmethod
    def load(cls, path: str | Path) -> MarkerSet:
        path = Path(path)
        if not path.is_file():
            raise MshumanError(f"marker set {path} not found")
        try:
            return cls.from_dict(json.loads(path.read_text()), source=str(path))
        except json.JSONDecodeError as exc:
            raise MshumanError(f"marker set {path} is not valid JSON: {exc}") from exc


def packaged_marker_set(model_name: str) -> MarkerSet | None:
    """The marker set shipped for ``model_name`` (the base name, variants share it), or None."""
    base = model_name.split("+")[0]
    res = resources.files("mshuman.motion").joinpath("data", f"{base}.markers.json")
    if not res.is_file():
        return None
    return MarkerSet.from_dict(json.loads(res.read_text()), source=f"mshuman/motion/data/{base}.markers.json")


def marker_set_for(loaded, marker_set=None) -> MarkerSet:
    """A :class:`MarkerSet` from a path, an instance, or (None) the packaged/derived set of ``loaded``."""
    if isinstance(marker_set, MarkerSet):
        ms = marker_set
    elif marker_set is not None:
        ms = MarkerSet.load(marker_set)
    else:
        base = loaded.source.name
        ms = packaged_marker_set(base)
        if ms is None and base.startswith("ms-human-700"):
            ms = packaged_marker_set("ms-human-700")
        if ms is None:
            ms = derive_marker_set(loaded.model, loaded.profile, name=loaded.name)
    ms.validate(loaded.model)
    return ms


def derive_marker_set(model: mujoco.MjModel, profile=None, name: str = "") -> MarkerSet:
    """Place :data:`LANDMARKS` and :data:`TRUNK_LANDMARKS` on ``model`` from its joint centres at qpos0."""
    frame = body_frame(model, profile)
    w = frame.to_walking_frame  # world -> walking frame
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    mujoco.mj_kinematics(model, data)
    names = profile.joint_names if profile is not None else {}

    def anchor(joint: str, side: str) -> np.ndarray:
        canon = f"{joint}_{side}"
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, names.get(canon, canon))
        if jid < 0:
            raise MshumanError(f"derive_marker_set: the model has no joint {canon}")
        return w @ data.xanchor[jid]

    def body_id(role: str, side: str | None) -> int:
        key = f"foot_{side}" if role == "calcn" else (f"toes_{side}" if role == "toes" else None)
        bname = profile.key_bodies.get(key) if (profile is not None and key) else None
        bname = bname or (f"{role}_{side}" if side else role)
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, bname)
        if bid < 0:
            raise MshumanError(f"derive_marker_set: the model has no body {bname}")
        return bid

    def to_body(bid: int, p_walk: np.ndarray) -> np.ndarray:
        p_world = w.T @ p_walk
        return data.xmat[bid].reshape(3, 3).T @ (p_world - data.xpos[bid])

    markers: dict[str, tuple[str, np.ndarray]] = {}
    mid_hip = 0.5 * (anchor("hip_flexion", "r") + anchor("hip_flexion", "l"))
    for side, (prefix, lateral) in MARKER_SIDES.items():
        for key, rule in LANDMARKS.items():
            base = mid_hip if rule["anchor"] == "mid_hip" else anchor(rule["anchor"], side)
            if "along" in rule:
                other, frac = rule["along"]
                base = base + frac * (anchor(other, side) - base)
            dx, dy, dz = rule["offset"]
            p = base + np.array([dx, lateral * dy, dz])
            bid = frame.pelvis if rule["body"] == "pelvis" else body_id(rule["body"], side)
            markers[prefix + key] = (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, bid), to_body(bid, p))
    torso_name = profile.key_bodies.get("torso") if profile is not None else None
    torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, torso_name or "torso")
    if torso >= 0:
        origin = w @ data.xpos[torso]
        for key, off in TRUNK_LANDMARKS.items():
            markers[key] = (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, torso), to_body(torso, origin + off))
    return MarkerSet(markers, model=name, description=(
        "Plug-in-Gait-style lower-body and trunk markers placed by mshuman.motion.markers.derive_marker_set "
        "from the joint centres at the neutral pose"), source=f"derived for {name or 'the model'}")
