"""Depth-map hole detection and patching.

``detect_holes`` builds the hole mask (``holes.py``); ``patch_depth`` fills it
with one of the methods in :data:`METHODS`:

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

Every method returns float32 mm with valid pixels bit-exact. See
``docs/patching.md`` for the rules and the benchmark.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.patching.classical import (
    fill_biharmonic,
    fill_bilateral,
    fill_fgs,
    fill_gaussian,
    fill_joint_bilateral,
    fill_median,
    fill_ns,
    fill_telea,
)
from glassgauge.patching.holes import detect_holes, detect_specular
from glassgauge.patching.params import DipParams

if TYPE_CHECKING:
    from glassgauge.patching.dip import DipNet, DipResult, fit_dip, patch_dip

__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "DipNet",
    "DipParams",
    "DipResult",
    "detect_holes",
    "detect_specular",
    "fit_dip",
    "patch_depth",
    "patch_dip",
]

Filler = Callable[..., NDArray[np.float32]]

_TORCH_NAMES = ("DipNet", "DipResult", "fit_dip", "patch_dip")


def __getattr__(name: str) -> Any:
    # torch takes seconds to import: load the CNN module on first use only.
    if name in _TORCH_NAMES:
        from glassgauge.patching import dip

        return getattr(dip, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _cnn_method(adjust: Callable[[DipParams, ArrayLike | None], DipParams], doc: str) -> Filler:
    """A CNN filler: :func:`glassgauge.patching.dip.patch_dip` with ``adjust(params, guide)``."""

    def fill(
        depth_mm: ArrayLike,
        holes: ArrayLike,
        guide: ArrayLike | None = None,
        *,
        params: DipParams | None = None,
        init_state: dict[str, Any] | None = None,
    ) -> NDArray[np.float32]:
        from glassgauge.patching.dip import patch_dip

        p = adjust(DipParams() if params is None else params, guide)
        return patch_dip(depth_mm, holes, guide, params=p, init_state=init_state)

    fill.__doc__ = doc
    return fill


def _guided(p: DipParams, guide: ArrayLike | None) -> DipParams:
    if guide is None:
        raise GlassgaugeError("guide: the guided CNN needs the IR amplitude image as guide")
    return replace(p, use_guide=True, guide_decoder=True)


def _hybrid(p: DipParams, guide: ArrayLike | None) -> DipParams:
    return p if p.base is not None else replace(p, base="biharmonic", base_sigma_px=2.0)


_cnn = _cnn_method(lambda p, g: p, "The CNN patcher, :func:`glassgauge.patching.dip.patch_dip`.")
_cnn_guided = _cnn_method(_guided, "The CNN with the IR guide at its input and at every decoder level.")
_cnn_hybrid = _cnn_method(_hybrid, "The CNN correcting a smoothed biharmonic fill (or ``params.base``).")


#: Hole fillers by name, each ``(depth_mm, holes, guide=None, **params) -> (H, W) float32``.
METHODS: dict[str, Filler] = {
    "median": fill_median,
    "gaussian": fill_gaussian,
    "bilateral": fill_bilateral,
    "joint_bilateral": fill_joint_bilateral,
    "telea": fill_telea,
    "ns": fill_ns,
    "biharmonic": fill_biharmonic,
    "fgs": fill_fgs,
    "cnn": _cnn,
    "cnn_guided": _cnn_guided,
    "cnn_hybrid": _cnn_hybrid,
}

#: Default of :func:`patch_depth` and ``glassgauge patch``: the most robust fill of the depth-domain
#: benchmark (1.55 x the best of each case in geometric mean; the CNNs 3.4-5.0) at 10-30 ms per frame
#: (bench/bench_patching.py; docs/patching.md); the pipeline's own default is ``pipeline.DEFAULT_PATCHER``.
DEFAULT_METHOD = "fgs"


def patch_depth(
    depth_mm: ArrayLike,
    holes: ArrayLike,
    *,
    method: str = DEFAULT_METHOD,
    guide: ArrayLike | None = None,
    params: DipParams | dict[str, Any] | None = None,
) -> NDArray[np.float32]:
    """Fill the holes of a depth map.

    Parameters
    ----------
    depth_mm : array_like, shape (H, W)
        Depth in mm; NaN, 0, inf and the pixels of ``holes`` are holes.
    holes : array_like of bool, shape (H, W)
        Hole mask (e.g. from :func:`detect_holes`).
    method : str
        A key of :data:`METHODS`.
    guide : array_like, shape (H, W), optional
        IR amplitude image (needed by ``joint_bilateral``; used by ``fgs`` and the CNN).
    params : DipParams or dict, optional
        ``DipParams`` for the CNN methods, or keyword parameters of a classical
        filler (e.g. ``{"size": 5}`` for ``median``).

    Returns
    -------
    ndarray of float32, shape (H, W)
        Valid pixels unchanged (bit-exact), holes filled, in mm.
    """
    if method not in METHODS:
        raise GlassgaugeError(f"method: expected one of {sorted(METHODS)}, got {method!r}")
    if method.startswith("cnn"):
        if params is not None and not isinstance(params, DipParams):
            raise GlassgaugeError(f"params: method {method!r} expects DipParams, got {type(params).__name__}")
        return METHODS[method](depth_mm, holes, guide, params=params)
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
    return func(depth_mm, holes, guide, **kwargs)
