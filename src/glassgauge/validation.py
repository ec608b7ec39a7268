"""Checks of user-given values, written once, with messages that name the fix.

Every check takes the value and the ``name`` under which the user gave it
(a parameter, ``ToFProfile.gains``, a manifest field such as
``sensor.depth_scale_mm``) and either returns the value in its canonical
type (``float``, ``int``, a tuple of floats, an array of the asked dtype) or
raises :class:`ParameterError`, whose message reads
``"<name>: expected <what>, got <value>"``. ``expected=`` replaces the
generic description by a domain one (``"a finite positive focal length"``).

The checks are about plausibility, not only type: ``bool`` is never a number,
NaN and infinity are refused unless asked for, arrays are checked for rank,
shape and emptiness before anything reads them. The style follows
scikit-image's ``check_*`` helpers and kornia's ``KORNIA_CHECK_SHAPE``.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Collection, Sequence
from typing import TypeVar, overload

import numpy as np
from numpy.typing import NDArray

from glassgauge.errors import GlassgaugeError

__all__ = [
    "ParameterError",
    "array",
    "boolean",
    "choice",
    "finite_number",
    "float_tuple",
    "instance",
    "integer_in_range",
    "is_finite_real",
    "is_real",
    "literal_options",
    "number_in_range",
    "positive_number",
]

_T = TypeVar("_T")
_S = TypeVar("_S", bound=np.generic)

#: The Python and NumPy scalar types that count as a real number (``bool`` aside).
_REAL_TYPES = (int, float, np.integer, np.floating)


class ParameterError(GlassgaugeError):
    """A value that failed a check of this module.

    Parameters
    ----------
    field : str
        The parameter or field at fault, e.g. ``"ToFProfile.gains"``.
    expected : str
        What was expected and what was got, in words (``"expected ..., got ..."``).

    Notes
    -----
    A reader of a file catches it and re-raises it with the file's path
    (:class:`glassgauge.errors.CaptureFormatError` takes the same two fields).
    """

    def __init__(self, field: str, expected: str) -> None:
        self.field = field
        self.expected = expected
        super().__init__(f"{field}: {expected}")


def _fail(name: str, expected: str, value: object) -> ParameterError:
    return ParameterError(name, f"expected {expected}, got {value!r}")


def _as_float(value: object) -> float | None:
    """``float(value)`` for a real number, None for anything else (bools, and integers beyond the float range)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
        return None
    try:
        return float(value)
    except OverflowError:
        return None


def is_real(value: object) -> bool:
    """True for an ``int`` or ``float`` (NumPy scalars included), False for ``bool`` and anything else."""
    return not isinstance(value, bool | np.bool_) and isinstance(value, _REAL_TYPES)


def is_finite_real(value: object) -> bool:
    """:func:`is_real` and finite; integers beyond the float range are not."""
    v = _as_float(value)
    return v is not None and math.isfinite(v)


def finite_number(value: object, name: str, *, expected: str = "a finite number") -> float:
    """A finite real number as ``float``.

    Parameters
    ----------
    value : object
        What the user gave.
    name : str
        Its name, for the message.
    expected : str
        What a valid value is, in words.

    Returns
    -------
    float

    Raises
    ------
    ParameterError
        ``value`` is not a real number (``bool`` is not), or not finite.
    """
    v = _as_float(value)
    if v is None or not math.isfinite(v):
        raise _fail(name, expected, value)
    return v


def positive_number(
    value: object,
    name: str,
    *,
    allow_zero: bool = False,
    allow_inf: bool = False,
    expected: str | None = None,
) -> float:
    """A number ``> 0`` (``>= 0`` with ``allow_zero``), finite unless ``allow_inf``, as ``float``.

    Parameters
    ----------
    value : object
        What the user gave.
    name : str
        Its name, for the message.
    allow_zero : bool
        Accept 0.
    allow_inf : bool
        Accept ``+inf`` (e.g. "no shot noise").
    expected : str, optional
        What a valid value is, in words; default ``"a finite positive number"``.

    Raises
    ------
    ParameterError
        Not a real number, not positive, or not finite.
    """
    if expected is None:
        expected = f"a finite {'non-negative' if allow_zero else 'positive'} number"
    v = _as_float(value)
    if v is None or not (math.isfinite(v) or (allow_inf and v == math.inf)):
        raise _fail(name, expected, value)
    if not (v >= 0 if allow_zero else v > 0):
        raise _fail(name, expected, value)
    return v


def number_in_range(
    value: object, name: str, lo: float, hi: float, *, expected: str | None = None
) -> float:
    """A finite number with ``lo <= value <= hi``, as ``float``.

    Parameters
    ----------
    value : object
        What the user gave.
    name : str
        Its name, for the message.
    lo, hi : float
        Closed range of plausible values.
    expected : str, optional
        What a valid value is, in words; default ``"a number in lo..hi"``.

    Raises
    ------
    ParameterError
        Not a finite real number, or outside the range.
    """
    if expected is None:
        expected = f"a number in {lo:g}..{hi:g}"
    v = _as_float(value)
    if v is None or not lo <= v <= hi:
        raise _fail(name, expected, value)
    return v


def integer_in_range(
    value: object,
    name: str,
    lo: int | None = None,
    hi: int | None = None,
    *,
    numpy: bool = True,
    expected: str | None = None,
) -> int:
    """An integer (not ``bool``, not a float) with ``lo <= value <= hi``, as ``int``.

    Parameters
    ----------
    value : object
        What the user gave.
    name : str
        Its name, for the message.
    lo, hi : int, optional
        Closed bounds; None: unbounded on that side.
    numpy : bool
        Accept NumPy integers too (False for values parsed from JSON).
    expected : str, optional
        What a valid value is, in words; default ``"an integer in lo..hi"``.

    Raises
    ------
    ParameterError
        Not an integer, or outside the bounds.
    """
    if expected is None:
        if lo is not None and hi is not None:
            expected = f"an integer in {lo}..{hi}"
        elif lo is not None:
            expected = f"an integer >= {lo}"
        elif hi is not None:
            expected = f"an integer <= {hi}"
        else:
            expected = "an integer"
    types = (int, np.integer) if numpy else (int,)
    if isinstance(value, bool | np.bool_) or not isinstance(value, types):
        raise _fail(name, expected, value)
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise _fail(name, expected, value)
    return v


def float_tuple(
    value: object, name: str, *, length: int | None = None, expected: str | None = None
) -> tuple[float, ...]:
    """A sequence of finite real numbers as a tuple of ``float``, of ``length`` items if given.

    Parameters
    ----------
    value : object
        What the user gave (a list, tuple or 1-d array; not a string).
    name : str
        Its name, for the message.
    length : int, optional
        Required number of items.
    expected : str, optional
        What a valid value is, in words; default ``"a sequence of finite numbers"``
        (``"N finite numbers"`` with ``length``).

    Raises
    ------
    ParameterError
        Not a sequence, an item not a finite real number, or the wrong length.
    """
    if expected is None:
        expected = "a sequence of finite numbers" if length is None else f"{length} finite numbers"
    items: Sequence[object]
    if isinstance(value, np.ndarray) and value.ndim == 1:
        items = value.tolist()
    elif isinstance(value, Sequence) and not isinstance(value, str | bytes):
        items = value
    else:
        raise _fail(name, expected, value)
    floats = [_as_float(v) for v in items]
    out = tuple(v for v in floats if v is not None and math.isfinite(v))
    if len(out) != len(floats) or (length is not None and len(out) != length):
        raise _fail(name, expected, value)
    return out


def boolean(value: object, name: str, *, expected: str = "True or False") -> bool:
    """A ``bool`` (or NumPy bool) as ``bool``; 0 and 1 are not booleans.

    Raises
    ------
    ParameterError
        Anything else.
    """
    if not isinstance(value, bool | np.bool_):
        raise _fail(name, expected, value)
    return bool(value)


def choice(value: object, name: str, options: Collection[_T]) -> _T:
    """One of ``options`` (e.g. the values of a ``Literal`` set, :func:`literal_options`).

    Raises
    ------
    ParameterError
        ``"<name>: expected one of 'a', 'b', got 'c'"``.
    """
    for option in options:
        if type(value) is type(option) and value == option:
            return option
    listed = ", ".join(repr(o) for o in options)
    raise _fail(name, f"one of {listed}", value)


def literal_options(literal: object) -> tuple[str, ...]:
    """The strings of a ``Literal["a", "b"]`` type, in order: one spelling of a choice set.

    Raises
    ------
    TypeError
        ``literal`` is not a ``Literal`` of strings (a programming error, not user input).
    """
    args = typing.get_args(literal)
    if typing.get_origin(literal) is not typing.Literal or not all(isinstance(a, str) for a in args):
        raise TypeError(f"expected a Literal of strings, got {literal!r}")
    return tuple(args)


def instance(value: object, name: str, cls: type[_T]) -> _T:
    """``value`` if it is a ``cls``.

    Raises
    ------
    ParameterError
        ``"<name>: expected a <cls>, got <type of value>"``.
    """
    if not isinstance(value, cls):
        raise ParameterError(name, f"expected a {cls.__name__}, got {type(value).__name__}")
    return value


@overload
def array(
    value: object,
    name: str,
    *,
    dtype: type[_S],
    ndim: int | None = None,
    shape: Sequence[int | None] | None = None,
    nonempty: bool = False,
    finite: bool = False,
) -> NDArray[_S]: ...


@overload
def array(
    value: object,
    name: str,
    *,
    dtype: None = None,
    ndim: int | None = None,
    shape: Sequence[int | None] | None = None,
    nonempty: bool = False,
    finite: bool = False,
) -> NDArray[np.generic]: ...


def array(
    value: object,
    name: str,
    *,
    dtype: type[np.generic] | None = None,
    ndim: int | None = None,
    shape: Sequence[int | None] | None = None,
    nonempty: bool = False,
    finite: bool = False,
) -> NDArray[np.generic]:
    """A real-valued numeric array of the given rank and shape, converted to ``dtype``.

    Checked in this order, each with its own message: real-valued numeric
    dtype (``bool``, complex, strings and objects are refused), ``ndim``,
    ``shape`` (None entries match any size), non-empty, finite values.

    Parameters
    ----------
    value : array_like
        What the user gave.
    name : str
        Its name, for the message.
    dtype : numpy scalar type, optional
        Convert to this type (no copy when it already is); None keeps the input's.
    ndim : int, optional
        Required number of dimensions.
    shape : sequence of int or None, optional
        Required shape; implies ``ndim``.
    nonempty : bool
        Refuse arrays with a zero-length axis.
    finite : bool
        Refuse NaN and infinity.

    Returns
    -------
    ndarray

    Raises
    ------
    ParameterError
        Naming the array, what was expected and its dtype or shape.
    """
    arr = np.asarray(value)
    real = np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    if arr.dtype == np.bool_ or not real:
        raise ParameterError(name, f"expected a real-valued numeric array, got dtype {arr.dtype}")
    if shape is not None:
        ndim = len(shape)
    if ndim is not None and arr.ndim != ndim:
        raise ParameterError(name, f"expected a {ndim}-d array, got shape {arr.shape}")
    if shape is not None and any(s is not None and s != got for s, got in zip(shape, arr.shape, strict=True)):
        wanted = tuple("any" if s is None else s for s in shape)
        raise ParameterError(name, f"expected shape {wanted}, got {arr.shape}")
    if nonempty and arr.size == 0:
        raise ParameterError(name, f"expected a non-empty array, got shape {arr.shape}")
    out = arr if dtype is None else arr.astype(dtype, copy=False)
    if finite and not np.isfinite(out).all():
        raise ParameterError(name, "expected finite values (no NaN or inf)")
    return out
