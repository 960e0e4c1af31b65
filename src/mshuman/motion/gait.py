"""A built-in parametric walking gait: a reference for any model with no motion data downloaded.

One gait cycle from right initial contact (phase 0) to the next, built from normative adult gait data:

* **Joint angles** (right side; the left side is the same curve half a cycle later): periodic cubic splines
  through the values at the gait events tabulated below (degrees; hip flexion, hip adduction, knee
  flexion, ankle dorsiflexion positive, as in MS-Human-700/OpenSim). The event values are read from the
  normative curves of level walking at natural cadence in
  Perry J, Burnfield JM, *Gait Analysis: Normal and Pathological Function*, 2nd ed., SLACK 2010
  (sagittal hip, knee and ankle angles at the gait phases; the hip as the thigh's angle to the vertical) and
  Kadaba MP, Ramakrishnan HK, Wootten ME, "Measurement of lower extremity kinematics during level walking",
  J Orthop Res 8(3):383-392, 1990 (sagittal and frontal hip angles, pelvic tilt, obliquity and rotation;
  40 adults at free speed). They are rounded to a degree: the shape and timing of the normative curves,
  not one subject's data. mshuman then moved a few values by a few degrees within the normative ranges
  (hip at 50, 62 and 70 %, knee at 56, 62 and 71 %, ankle at 56, 62 and 72 %) and added toe extension in
  late stance, by a small search that keeps the stance foot on the floor and the swing foot about 1 cm above
  it on the MyoFullBody skeleton; the remaining misfit is what ``mshuman play`` reports.
* **Pelvis** (relative to the standing pose, walking frame x forward, y left, z up): tilt +-2 deg twice a
  cycle (anterior peaks at terminal stance), obliquity +-4 deg (swing side drops in loading response),
  rotation +-5 deg (the leading side forward at initial contact), lateral sway +-2 cm toward the stance
  limb (Kadaba 1990; Perry & Burnfield 2010).
* **Speed**: the stride length follows Alexander's relation between stride length, hip height and speed,
  ``stride / h = 2.3 (v^2 / (g h))^0.3`` (Alexander RMcN, "Estimates of speeds of dinosaurs", Nature
  261:129-130, 1976), so the period is ``stride / v``. The tabled angles are for ``NOMINAL_SPEED``; at
  another speed the sagittal hip excursion, the pelvis amplitudes and the sway scale with the stride ratio
  (a kinematic choice of mshuman, so that steps stay as long as the legs make them; the knee and ankle
  curves keep their normative shape).
* **Planted feet**: the reference marks itself ``meta['feet'] = 'planted'``: retargeting computes, on the
  target model's own legs, the pelvis height that puts the lowest foot point on the floor in every frame
  and the forward pelvis motion that keeps the stance foot still (smoothed to the first harmonics of the
  cycle). The vertical oscillation of walking comes from there; the root ``z`` and ``x`` stored here are
  only the initial guess. The stride is then what the model's legs make of the angles (close to
  Alexander's) and the period is set so that the speed is ``speed``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from mshuman.errors import MshumanError
from mshuman.motion.reference import Reference

G = 9.81  # m/s^2
NOMINAL_SPEED = 1.3  # m/s: natural-cadence walking of the normative curves below
NOMINAL_LEG = 0.9  # m: hip height of an adult of about 1.75 m

# Right-side joint angles at gait events: (percent of the cycle from right initial contact, degrees).
# Perry & Burnfield 2010 (sagittal), Kadaba et al. 1990 (sagittal and frontal); see the module docstring.
EVENTS: dict[str, tuple[tuple[float, float], ...]] = {
    # initial contact 0 %, loading response ends 12 %, mid stance 12-31 %, terminal stance 31-50 %,
    # pre-swing 50-62 % (toe off at 62 %), initial swing 62-75 %, mid swing 75-87 %, terminal swing 87-100 %
    # hip flexion is the thigh's angle to the vertical (Perry & Burnfield's convention): the pelvis here stays
    # near its neutral tilt, so hip angle and thigh angle coincide
    "hip_flexion": ((0, 20), (12, 20), (31, 0), (50, -18), (62, -9), (70, 8), (80, 24), (90, 24)),
    "hip_adduction": ((0, 3), (15, 8), (40, 3), (62, -5), (75, -6), (90, 0)),
    "knee_angle": ((0, 5), (13, 18), (40, 5), (50, 8), (56, 40), (62, 49), (71, 65), (85, 30), (96, 3)),
    "ankle_angle": ((0, 0), (8, -7), (31, 5), (48, 10), (56, 4), (62, -14), (72, 5), (82, 3), (92, 1)),
    # toe extension (negative in MS-Human-700 and MyoFullBody) while the heel rises in terminal stance and
    # pre-swing, so the trailing forefoot stays flat instead of digging into the floor
    "mtp_angle": ((0, 0), (40, 0), (50, -15), (58, -25), (64, -15), (70, 0)),
}


@dataclass
class GaitParameters:
    """Parameters of :func:`parametric_gait`.

    speed: mean forward speed (m/s); leg_length: hip height of the subject (m), sets the stride length;
    framerate: samples per second of the returned reference (Hz); pelvis_tilt/obliquity/rotation:
    amplitudes (deg) at ``NOMINAL_SPEED``; sway: lateral pelvis amplitude (m).
    """

    speed: float = 1.2
    leg_length: float = NOMINAL_LEG
    framerate: float = 100.0
    pelvis_tilt: float = 2.0
    pelvis_obliquity: float = 4.0
    pelvis_rotation: float = 5.0
    sway: float = 0.02


def stride_length(speed: float, leg_length: float) -> float:
    """Stride length (m) at ``speed`` (m/s) for hip height ``leg_length`` (m): Alexander (1976)."""
    return 2.3 * leg_length * (speed ** 2 / (G * leg_length)) ** 0.3


def _curve(name: str) -> CubicSpline:
    pts = np.array(EVENTS[name], dtype=float)
    x = np.append(pts[:, 0] / 100.0, 1.0 + pts[0, 0] / 100.0)
    y = np.radians(np.append(pts[:, 1], pts[0, 1]))
    return CubicSpline(x, y, bc_type="periodic")


def parametric_gait(params: GaitParameters | None = None, **overrides) -> Reference:
    """The built-in walking cycle (see module docstring) as a :class:`Reference` on canonical joint names.

    ``overrides`` set fields of :class:`GaitParameters`, e.g. ``parametric_gait(speed=1.0, leg_length=0.85)``.
    """
    p = params or GaitParameters()
    if overrides:
        unknown = set(overrides) - set(GaitParameters.__dataclass_fields__)
        if unknown:
            raise MshumanError(f"parametric_gait: unknown parameters {sorted(unknown)}; "
                               f"known: {sorted(GaitParameters.__dataclass_fields__)}")
        p = GaitParameters(**{**p.__dict__, **overrides})
    if not 0.3 <= p.speed <= 2.5:
        raise MshumanError(f"parametric_gait: speed {p.speed} m/s is outside walking speeds (0.3 to 2.5 m/s)")
    if not 0.3 <= p.leg_length <= 1.5:
        raise MshumanError(f"parametric_gait: leg_length {p.leg_length} m is not a human hip height")
    stride = stride_length(p.speed, p.leg_length)
    k = stride / stride_length(NOMINAL_SPEED, p.leg_length)  # stride ratio to the tabled gait
    period = stride / p.speed
    n = max(round(period * p.framerate), 8)
    framerate = n / period
    phase = np.arange(n) / n
    coords = {}
    for name in EVENTS:
        curve = _curve(name)
        for side, shift in (("r", 0.0), ("l", 0.5)):
            values = curve(np.mod(phase - shift, 1.0))
            if name == "hip_flexion":
                mean = curve.integrate(0.0, 1.0)
                values = mean + k * (values - mean)
            coords[f"{name}_{side}"] = values
    two_pi = 2 * np.pi
    tilt = np.radians(p.pelvis_tilt * k) * np.cos(2 * two_pi * (phase - 0.45))
    obliquity = -np.radians(p.pelvis_obliquity * k) * np.sin(two_pi * (phase + 0.10))
    rotation = np.radians(p.pelvis_rotation * k) * np.cos(two_pi * phase)
    # walking frame: rotation (about z, + turns left), obliquity (about x, + left side up), tilt (about y,
    # + anterior: the top of the pelvis forward)
    rot = Rotation.from_euler("ZXY", np.column_stack([rotation, obliquity, tilt]))
    quat = rot.as_quat()[:, [3, 0, 1, 2]]
    pos = np.column_stack([
        stride * phase,
        -p.sway * k * np.sin(two_pi * (phase - 0.05)),  # toward the right (-y) in right stance
        np.full(n, p.leg_length),
    ])
    return Reference(coords, framerate, cyclic=True, period=period, velocity=p.speed, stride=stride,
                     forward=None, root_pos=pos, root_quat=quat, source=f"parametric gait {p.speed:g} m/s",
                     meta={"leg_length": p.leg_length, "foot_clearance": 0.0, "feet": "planted", "first_contact": "r",
                           "parameters": p.__dict__.copy()})
