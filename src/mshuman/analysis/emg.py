"""EMG envelopes over the gait cycle, and how simulated muscle activations compare with them.

EMG file (CSV): a first column with the gait percent (``gait_percent``/``percent``/``cycle``, 0-100) or the
time (``time``/``t``/``time_s``, s; one gait cycle from heel strike to heel strike, rescaled to 0-100 %),
then one column per muscle group, any units (each envelope is normalised to its peak). Lines starting with
``#`` are comments; one of the form ``# map: TA=tibialis_anterior, SOL=soleus, X=glmax1_r+glmax2_r`` maps
columns to model muscles. Mapping targets are muscle groups of :mod:`mshuman.analysis.muscle_groups` (or
their aliases, with ``_l`` for the left leg; right by default) or muscle names joined by ``+``. Columns that
are named like a group (``TA``, ``vasti`` ...) need no mapping; ``--emg-map`` overrides the header.

Comparison, per column, on peak-normalised curves over 0-100 %:

* dynamic time warping distance (``dtaidistance``: square root of the summed squared differences along the
  optimal warping path), optionally within a Sakoe-Chiba band of ``window`` % of the cycle;
* on/off timing agreement: a muscle is "on" where its curve is at least ``threshold`` x its peak; the
  agreement is the fraction of the cycle in which simulation and EMG are in the same state.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mshuman.errors import MshumanError

PERCENT_COLUMNS = ("gait_percent", "percent", "gait_cycle", "cycle", "%", "pct", "gait_cycle_percent", "phase_percent")
TIME_COLUMNS = ("time", "t", "time_s", "seconds", "s")
_MAP_LINE = re.compile(r"^#\s*(?:map|mapping|muscles)\s*:\s*(.*)$", re.IGNORECASE)


@dataclass
class EmgData:
    """EMG envelopes of one gait cycle.

    ``percent``: (n,) gait percent of the samples (0-100); ``envelopes``: column -> (n,) values;
    ``mapping``: column -> target (group or ``+``-joined muscles) from the file header and options.
    """

    percent: np.ndarray
    envelopes: dict[str, np.ndarray]
    mapping: dict[str, str] = field(default_factory=dict)
    source: str = ""

    def resampled(self, grid: np.ndarray) -> dict[str, np.ndarray]:
        """Envelopes interpolated onto ``grid`` (gait percent), periodically (0 % = 100 %)."""
        return {k: np.interp(grid, self.percent, v, period=100.0) for k, v in self.envelopes.items()}

    def target(self, column: str) -> str:
        """What ``column`` stands for: its mapping, else the column name itself (a group name or alias)."""
        return self.mapping.get(column, column)


def parse_mapping(items: str | list[str] | None) -> dict[str, str]:
    """``"TA=tibialis_anterior, RF=rectus_femoris"`` (or a list of ``COL=TARGET``) -> dict."""
    if not items:
        return {}
    if isinstance(items, str):
        items = [items]
    out = {}
    for item in items:
        for part in re.split(r"[,;]", item):
            part = part.strip()
            if not part:
                continue
            if "=" not in part:
                raise MshumanError(f"EMG mapping {part!r} is not COLUMN=TARGET (e.g. TA=tibialis_anterior)")
            col, target = (s.strip() for s in part.split("=", 1))
            if not col or not target:
                raise MshumanError(f"EMG mapping {part!r} has an empty column or target")
            out[col] = target
    return out


def load_emg_csv(path: str | Path, mapping: dict[str, str] | None = None) -> EmgData:
    """Read an EMG CSV (see the module docstring); ``mapping`` overrides the file's ``# map:`` line."""
    path = Path(path)
    if not path.is_file():
        raise MshumanError(f"EMG file {path} not found")
    header_map: dict[str, str] = {}
    rows: list[list[str]] = []
    with path.open(newline="") as fh:
        for line in fh:
            stripped = line.strip()
            if not stripped:
                continue
            if stripped.startswith("#"):
                m = _MAP_LINE.match(stripped)
                if m:
                    header_map.update(parse_mapping(m.group(1)))
                continue
            rows.append(next(csv.reader([stripped])))
    if len(rows) < 3:
        raise MshumanError(f"EMG file {path}: needs a header row and at least 2 data rows")
    header = [h.strip() for h in rows[0]]
    if len(header) < 2:
        raise MshumanError(f"EMG file {path}: needs a time or gait-percent column and at least one muscle column")
    try:
        table = np.array([[float(x) for x in r] for r in rows[1:]], dtype=float)
    except ValueError as exc:
        raise MshumanError(f"EMG file {path}: non-numeric value ({exc})") from exc
    if table.shape[1] != len(header):
        raise MshumanError(f"EMG file {path}: {table.shape[1]} values per row, the header names {len(header)} columns")
    if not np.isfinite(table).all():
        raise MshumanError(f"EMG file {path}: contains NaN or infinite values")
    first = header[0].lower()
    x = table[:, 0]
    if np.any(np.diff(x) <= 0):
        raise MshumanError(f"EMG file {path}: the first column ({header[0]}) must increase")
    if first in PERCENT_COLUMNS:
        if x[0] < 0 or x[-1] > 100:
            raise MshumanError(f"EMG file {path}: gait percent must lie in 0-100, got {x[0]:g}-{x[-1]:g}")
        percent = x
    elif first in TIME_COLUMNS:
        percent = 100.0 * (x - x[0]) / (x[-1] - x[0])
    else:
        raise MshumanError(f"EMG file {path}: first column {header[0]!r} is neither a gait percent "
                           f"({', '.join(PERCENT_COLUMNS[:3])}) nor a time ({', '.join(TIME_COLUMNS[:3])})")
    columns = header[1:]
    if len(set(columns)) != len(columns):
        raise MshumanError(f"EMG file {path}: duplicate column names")
    merged = {**header_map, **(mapping or {})}
    unknown = sorted(set(merged) - set(columns))
    if unknown:
        raise MshumanError(f"EMG mapping names columns {', '.join(unknown)} that {path} lacks; its columns: "
                           f"{', '.join(columns)}")
    envelopes = {c: table[:, k + 1] for k, c in enumerate(columns)}
    return EmgData(percent=percent, envelopes=envelopes, mapping=merged, source=str(path))


# ---- comparison ------------------------------------------------------------------------------------
def peak_normalise(x: np.ndarray) -> np.ndarray:
    """``x`` divided by its peak absolute value (all zeros stay zeros)."""
    x = np.asarray(x, dtype=float)
    peak = np.max(np.abs(x)) if len(x) else 0.0
    return x / peak if peak > 0 else np.zeros_like(x)


def dtw_distance(a: np.ndarray, b: np.ndarray, window: int | None = None) -> float:
    """Dynamic time warping distance between two 1-D signals (``dtaidistance``, C implementation).

    ``window``: Sakoe-Chiba band half-width in samples (None: unconstrained). Same units as the signals.
    """
    from dtaidistance import dtw

    a = np.ascontiguousarray(a, dtype=np.double)
    b = np.ascontiguousarray(b, dtype=np.double)
    kwargs = {"window": int(window) + 1} if window is not None else {}  # dtaidistance counts the diagonal
    return float(dtw.distance(a, b, use_c=True, **kwargs))


def on_off(x: np.ndarray, threshold: float = 0.3) -> np.ndarray:
    """Bool "on" where ``x`` is at least ``threshold`` x its peak."""
    x = np.asarray(x, dtype=float)
    peak = np.max(x) if len(x) else 0.0
    return x >= threshold * peak if peak > 0 else np.zeros(len(x), dtype=bool)


def on_off_agreement(a: np.ndarray, b: np.ndarray, threshold: float = 0.3) -> float:
    """Fraction (0-1) of samples where ``a`` and ``b`` are both on or both off (see :func:`on_off`)."""
    return float(np.mean(on_off(a, threshold) == on_off(b, threshold)))


@dataclass
class EmgComparison:
    """One EMG column against the simulated activation of the muscles it maps to (peak-normalised curves)."""

    column: str
    target: str
    muscles: list[str]
    dtw: float
    agreement: float
    emg: np.ndarray
    simulated: np.ndarray

    def to_dict(self) -> dict:
        return {"column": self.column, "target": self.target, "muscles": self.muscles, "dtw": self.dtw,
                "on_off_agreement": self.agreement}


def compare(column: str, target: str, muscles: list[str], simulated: np.ndarray, emg: np.ndarray,
            threshold: float = 0.3, window: int | None = None) -> EmgComparison:
    """Peak-normalise both curves (same grid) and compute the DTW distance and on/off agreement."""
    s, e = peak_normalise(simulated), peak_normalise(emg)
    return EmgComparison(column, target, muscles, dtw_distance(s, e, window), on_off_agreement(s, e, threshold), e, s)
