"""Depth-map hole detection and hole filling of scalar fields.

``detect_holes`` builds the hole mask of a depth map (``holes.py``);
:func:`fill` fills the holes of any scalar field (an explicit mask, the
input's float dtype, no sentinel value) with one of the methods in
:data:`METHODS`; :func:`patch_depth` is the same for depth images, where 0,
negative and non-finite depths are holes too:

``median``, ``gaussian``, ``bilateral``, ``joint_bilateral``
    The paper's four baselines, made into hole fillers by onion-peeled
    normalised filtering (``classical.py``).
``telea``, ``ns``, ``biharmonic``, ``fgs``
    OpenCV and scikit-image inpainting and the fast global smoother.
``cnn``
    The paper's untrained encoder-decoder (Deep Image Prior, ``dip.py``).
``cnn_guided``
    The same network with the IR amplitude image as an input channel and fed,
    average-pooled, to every decoder level (``use_guide=True``,
    ``guide_decoder=True``); needs ``guide``.
``cnn_hybrid``
    The same network fed with the biharmonic fill, fitting a correction to the
    smoothed fill (``base="biharmonic"``, ``base_sigma_px=2`` unless ``params``
    sets a base).

Every method returns the input's float dtype with the pixels outside the
holes bit-exact. See ``docs/patching.md`` for the rules and the benchmark.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import replace
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.patching.field import as_field
from glassgauge.patching.holes import depth_sentinels, detect_holes, detect_specular
from glassgauge.patching.params import DipParams
from glassgauge.patching.registry import CLASSICAL_METHODS, Filler

if TYPE_CHECKING:
    from glassgauge.patching.dip import DipNet, DipResult, fit_dip, patch_dip

__all__ = [
    "CNN_METHODS",
    "DEFAULT_METHOD",
    "METHODS",
    "DipNet",
    "DipParams",
    "DipResult",
    "detect_holes",
    "detect_specular",
    "fill",
    "fit_dip",
    "patch_depth",
    "patch_dip",
]

_TORCH_NAMES = ("DipNet", "DipResult", "fit_dip", "patch_dip")


def _dip() -> ModuleType:
    """The CNN module, imported on first use: torch takes seconds to import."""
    from glassgauge.patching import dip

    return dip


def __getattr__(name: str) -> object:
    if name in _TORCH_NAMES:
        return getattr(_dip(), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _cnn_method(adjust: Callable[[DipParams, ArrayLike | None], DipParams], doc: str) -> Filler:
    """A CNN filler: :func:`glassgauge.patching.dip.patch_dip` with ``adjust(params, guide)``."""

    def cnn_fill(
        values: ArrayLike,
        holes: ArrayLike,
        guide: ArrayLike | None = None,
        *,
        params: DipParams | None = None,
        init_state: dict[str, object] | None = None,
    ) -> NDArray[np.floating]:
        p = adjust(DipParams() if params is None else params, guide)
        result: NDArray[np.floating] = _dip().patch_dip(values, holes, guide, params=p, init_state=init_state)
        return result

    cnn_fill.__doc__ = doc
    return cnn_fill


def _guided(p: DipParams, guide: ArrayLike | None) -> DipParams:
    if guide is None:
        raise GlassgaugeError("guide: the guided CNN needs the IR amplitude image as guide")
    return replace(p, use_guide=True, guide_decoder=True)


def _hybrid(p: DipParams, guide: ArrayLike | None) -> DipParams:
    return p if p.base is not None else replace(p, base="biharmonic", base_sigma_px=2.0)


_cnn = _cnn_method(lambda p, g: p, "The CNN patcher, :func:`glassgauge.patching.dip.patch_dip`.")
_cnn_guided = _cnn_method(_guided, "The CNN with the IR guide at its input and at every decoder level.")
_cnn_hybrid = _cnn_method(_hybrid, "The CNN correcting a smoothed biharmonic fill (or ``params.base``).")


#: Hole fillers by name, each ``(values, holes, guide=None, **params) -> (H, W)`` in the dtype of ``values``.
METHODS: dict[str, Filler] = {
    **CLASSICAL_METHODS,
    "cnn": _cnn,
    "cnn_guided": _cnn_guided,
    "cnn_hybrid": _cnn_hybrid,
}

#: The methods that fit the untrained CNN (they take ``DipParams`` and torch).
CNN_METHODS = frozenset({"cnn", "cnn_guided", "cnn_hybrid"})

#: Default of :func:`patch_depth` and ``glassgauge patch``: the most robust fill of the depth-domain
#: benchmark (1.55 x the best of each case in geometric mean; the CNNs 3.4-5.0) at 10-30 ms per frame
#: (bench/bench_patching.py; docs/patching.md); the pipeline's own default is ``pipeline.DEFAULT_PATCHER``.
DEFAULT_METHOD = "fgs"


def fill(
    values: ArrayLike,
    holes: ArrayLike,
    *,
    method: str = DEFAULT_METHOD,
    guide: ArrayLike | None = None,
    params: DipParams | dict[str, object] | None = None,
) -> NDArray[np.floating]:
    """Fill the holes of a scalar field.

    Parameters
    ----------
    values : array_like, shape (H, W)
        The field (depth, excess path, board offset...); finite outside
        ``holes``, any value under them. No value is a sentinel.
    holes : array_like of bool, shape (H, W)
        The pixels to fill.
    method : str
        A key of :data:`METHODS`.
    guide : array_like, shape (H, W), optional
        IR amplitude image (needed by ``joint_bilateral`` and ``cnn_guided``;
        used by ``fgs`` and the CNN).
    params : DipParams or dict, optional
        ``DipParams`` for the CNN methods, or keyword parameters of a classical
        filler (e.g. ``{"size": 5}`` for ``median``).

    Returns
    -------
    ndarray, shape (H, W)
        float32 for float32 input, else float64: the pixels outside ``holes``
        bit-exact, the holes filled.
    """
    if method not in METHODS:
        raise GlassgaugeError(f"method: expected one of {sorted(METHODS)}, got {method!r}")
    field = as_field(values)
    if method in CNN_METHODS:
        if params is not None and not isinstance(params, DipParams):
            raise GlassgaugeError(f"params: method {method!r} expects DipParams, got {type(params).__name__}")
        return METHODS[method](field, holes, guide, params=params)
    if isinstance(params, DipParams):
        raise GlassgaugeError(f"params: DipParams given for the classical method {method!r}")
    kwargs = dict(params or {})
    func = METHODS[method]
    accepted = [
        name for name, par in inspect.signature(func).parameters.items() if par.kind is inspect.Parameter.KEYWORD_ONLY
    ]
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise GlassgaugeError(f"params: method {method!r} takes {accepted}, got unknown {unknown}")
    return func(field, holes, guide, **kwargs)


def patch_depth(
    depth_mm: ArrayLike,
    holes: ArrayLike,
    *,
    method: str = DEFAULT_METHOD,
    guide: ArrayLike | None = None,
    params: DipParams | dict[str, object] | None = None,
) -> NDArray[np.floating]:
    """Fill the holes of a depth image.

    A depth image is where the drivers' sentinels live: its 0, negative and
    non-finite depths are holes too (:func:`~glassgauge.patching.holes.depth_sentinels`),
    united with ``holes``; then :func:`fill` does the work, in the image's dtype.

    Parameters
    ----------
    depth_mm : array_like, shape (H, W)
        Depth in mm; NaN, inf, values <= 0 and the pixels of ``holes`` are holes.
    holes : array_like of bool, shape (H, W)
        Hole mask (e.g. from :func:`detect_holes`).
    method, guide, params
        As for :func:`fill`.

    Returns
    -------
    ndarray, shape (H, W)
        The float dtype of ``depth_mm`` (float32 stays float32, float64 stays
        float64, integers give float64): valid pixels unchanged (bit-exact),
        holes filled, in mm.
    """
    depth = as_field(depth_mm, "depth_mm")
    mask = np.asarray(holes)
    if mask.shape != depth.shape or mask.dtype != np.bool_:
        raise GlassgaugeError(f"holes: expected a bool mask of shape {depth.shape}, got {mask.dtype} {mask.shape}")
    return fill(depth, mask | depth_sentinels(depth), method=method, guide=guide, params=params)
