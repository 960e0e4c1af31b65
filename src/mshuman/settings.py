"""Type and range checks of settings dataclasses (task configs, training configs), written once.

A settings class is a plain dataclass whose annotations say each field's type; a table of bounds says the
allowed range of its numbers. :func:`check_fields` walks a config (nested dataclasses included) and raises
one :class:`~mshuman.errors.MshumanError` naming the first bad field by its dotted name, its value and what is
allowed, so a bad ``--set`` or keyword fails before any work starts instead of deep inside a run.

Types understood: ``bool`` (only ``True``/``False``), ``int`` (a whole number, not ``2.7`` or ``3.0``),
``float`` (any finite number), ``str``, ``X | None``, ``str | float`` (either), ``list[int]`` (whole
numbers >= 1, e.g. network widths) and ``dict[str, float]`` (finite numbers); other annotations
(``dict[str, Any]``) are left to their consumer.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any

from mshuman.errors import MshumanError

# (low, high, low_open, high_open); None: unbounded on that side
Bounds = tuple
POSITIVE: Bounds = (0.0, None, True, False)
NON_NEGATIVE: Bounds = (0.0, None, False, False)
AT_LEAST_ONE: Bounds = (1, None, False, False)
FRACTION: Bounds = (0.0, 1.0, False, False)


def check_fields(config, bounds: dict[str, dict[str, Bounds]], label: str = "setting", prefix: str = ""):
    """Return ``config`` when each field has its annotated type and lies in ``bounds[class name][field]``
    (the first class of the MRO that names the field); else raise :class:`MshumanError`."""
    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        value, name = getattr(config, f.name), f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            check_fields(value, bounds, label, f"{name}.")
            continue
        limit = next((bounds[c.__name__][f.name] for c in type(config).__mro__
                      if f.name in bounds.get(c.__name__, {})), None)
        check_value(f"{label} {name}", value, hints.get(f.name, Any), limit)
    return config


def check_value(name: str, value, kind, limit: Bounds | None = None) -> None:
    """One value against its annotation ``kind`` and range ``limit`` (see the module docstring)."""
    args = typing.get_args(kind)
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):  # X | None, str | float
        if value is None and type(None) in args:
            return
        options = [a for a in args if a is not type(None)]
        if str in options and isinstance(value, str):
            return
        numeric = [a for a in options if a in (int, float)]
        if len(options) == 1 or numeric:
            check_value(name, value, options[0] if len(options) == 1 else numeric[0], limit)
        return
    if kind is bool:
        if not isinstance(value, bool):
            raise MshumanError(f"{name} = {value!r}: give true or false")
    elif kind in (int, float):
        whole = kind is int
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and (not whole or isinstance(value, int))
        if not ok or not math.isfinite(value):
            raise MshumanError(f"{name} = {value!r}: give {'a whole number' if whole else 'a finite number'}")
        _check_range(name, value, limit)
    elif kind is str:
        if not isinstance(value, str):
            raise MshumanError(f"{name} = {value!r}: give a text value")
    elif origin is list and args == (int,):
        if not isinstance(value, list) or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1
                                                  for v in value):
            raise MshumanError(f"{name} = {value!r}: give a list of whole numbers >= 1 (e.g. [256, 256])")
    elif origin is dict and len(args) == 2 and args[1] is float:
        if not isinstance(value, dict):
            raise MshumanError(f"{name} = {value!r}: give a table of numbers (e.g. {{\"hip\": 1.0}})")
        for k, v in value.items():
            check_value(f"{name}.{k}", v, float, limit or NON_NEGATIVE)


def _check_range(name: str, value, limit: Bounds | None) -> None:
    if limit is None:
        return
    lo, hi, lo_open, hi_open = limit
    v = float(value)
    if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and (v > hi or (hi_open and v == hi))):
        left = f"{'(' if lo_open else '['}{lo:g}" if lo is not None else "(-inf"
        right = f"{hi:g}{')' if hi_open else ']'}" if hi is not None else "inf)"
        raise MshumanError(f"{name} = {value!r} is out of range; allowed: {left}, {right}")
