"""Validation of the simulator's specification fields (numbers, vectors, JSON objects).

One home for the checks that every frozen specification of
:mod:`glassgauge.simulate` runs in ``__post_init__`` and ``from_dict``; the
messages name the field and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import numpy as np

from glassgauge.errors import GlassgaugeError

__all__ = ["finite_float", "from_json_object", "int_at_least", "positive_float", "tuple_if_list", "vec3"]

T = TypeVar("T")


def finite_float(
    value: object, name: str, *, lo: float = -math.inf, hi: float = math.inf, open_lo: bool = False
) -> float:
    """``value`` as a float in ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``), else a :class:`GlassgaugeError`."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise GlassgaugeError(f"{name}: expected a finite number, got {value!r}")
    v = float(value)
    if v < lo or v > hi or (open_lo and v == lo):
        bound = f"({lo}, {hi}]" if open_lo else f"[{lo}, {hi}]"
        raise GlassgaugeError(f"{name}: expected a value in {bound}, got {v}")
    return v


def positive_float(value: object, name: str) -> float:
    """``value`` as a finite float ``> 0``, else a :class:`GlassgaugeError`."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        raise GlassgaugeError(f"{name}: expected a finite positive number, got {value!r}")
    return float(value)


def int_at_least(value: object, name: str, lo: int) -> int:
    """``value`` as an int ``>= lo`` (bools refused), else a :class:`GlassgaugeError`."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lo:
        raise GlassgaugeError(f"{name}: expected an integer >= {lo}, got {value!r}")
    return int(value)


def vec3(value: object, name: str) -> tuple[float, float, float]:
    """``value`` (list, tuple or array of 3 finite numbers) as a tuple of floats."""
    if not isinstance(value, list | tuple | np.ndarray):
        raise GlassgaugeError(f"{name}: expected 3 numbers, got {value!r}")
    seq = tuple(value)
    if len(seq) != 3:
        raise GlassgaugeError(f"{name}: expected 3 numbers, got {value!r}")
    x, y, z = (finite_float(v, name) for v in seq)
    return (x, y, z)


def tuple_if_list(value: object) -> object:
    """A JSON list as a tuple (the specifications hold tuples); anything else unchanged."""
    return tuple(value) if isinstance(value, list) else value


def from_json_object(
    cls: type[T], data: object, where: str, parsers: Mapping[str, Callable[..., object]] | None = None
) -> T:
    """Build the dataclass ``cls`` from the JSON object ``data``.

    Every key must be a field of ``cls`` (else a :class:`GlassgaugeError`
    naming ``where`` and the known fields); the values of the keys in
    ``parsers`` are converted first, and ``cls.__post_init__`` validates the rest.
    """
    if not isinstance(data, dict):
        raise GlassgaugeError(f"{where}: expected a JSON object, got {type(data).__name__}")
    known = set(cls.__dataclass_fields__)  # type: ignore[attr-defined]
    unknown = set(data) - known
    if unknown:
        raise GlassgaugeError(f"{where}: unknown field(s) {sorted(unknown)}; expected some of {sorted(known)}")
    # The values are still raw JSON here: the constructor checks them.
    fields: dict[str, Any] = dict(data)
    for key, parse in (parsers or {}).items():
        if key in fields:
            fields[key] = parse(fields[key])
    return cls(**fields)
