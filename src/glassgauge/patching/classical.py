"""Classical hole fillers for scalar fields (depth maps, excess paths, offsets).

Every filler has the signature ``fill_x(values, holes, guide=None, **params)``
with an explicit hole mask and returns an ``(H, W)`` map of the input's float
dtype (integers give float64) in which

* every pixel outside ``holes`` is returned bit-exact;
* every hole pixel is filled from the pixels outside ``holes`` only: no value
  under a hole ever enters an average, and no value is a sentinel (a depth
  map's 0 is a hole only where depth images are read, :func:`patch_depth`).

The paper's four filters (median 4 x 4, Gaussian 10 x 10 with sigma 1,
bilateral radius 5 and joint bilateral) do not fill holes wider than their
window and, applied naively, average the zeros of holes into the result. Here
they are turned into hole fillers by *onion peeling*: in each pass, every hole
pixel whose window holds at least one known pixel gets the filter's estimate
computed from the known pixels of its window only; those pixels then count as
known and the next pass fills the next ring, until no hole is left. For the
linear filters this is normalised convolution (Knutsson and Westin 1993),

    d_hat(p) = sum_q w(p, q) m(q) d(q) / sum_q w(p, q) m(q),

with ``m`` the known-pixel mask and ``w`` the filter's weights.

The stronger fills (OpenCV Telea and Navier-Stokes inpainting, scikit-image
biharmonic inpainting, the fast global smoother) fill a whole hole at once;
their outputs are written into the holes only.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from skimage.restoration import inpaint_biharmonic

from glassgauge.errors import GlassgaugeError
from glassgauge.patching.field import as_field, check_holes

__all__ = [
    "as_field",
    "check_holes",
    "fill_biharmonic",
    "fill_bilateral",
    "fill_fgs",
    "fill_gaussian",
    "fill_joint_bilateral",
    "fill_median",
    "fill_ns",
    "fill_telea",
    "normalize_guide",
]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
#: A scalar field of float32 or float64; every filler returns the dtype it was given.
Field = NDArray[np.floating]
BoolArr = NDArray[np.bool_]


def normalize_guide(guide: ArrayLike, shape: tuple[int, int], holes: ArrayLike | None = None) -> F32:
    """Scale a guide image (e.g. the IR amplitude) to [0, 1] by its 1-99 % percentiles.

    With ``holes``, the glare inside them is filled first: hole pixels brighter than
    1.05 x the brightest valid pixel (or not finite), grown by 2 px inside the holes,
    are saturated or specular returns. Their brightness made the hole and says
    nothing of the geometry under it, and a saturated spot of over 1 % of the image
    would set the upper percentile and squeeze every other pixel into a few
    per cent of the range (on the simulated plate30 frame: into [0, 0.09]). They
    take the normalised-Gaussian fill of the guide (:func:`fill_gaussian`, a convex
    mean, no overshoot).

    Parameters
    ----------
    guide : array_like, shape (H, W)
        Guide image in any units; non-finite values are set to the median.
    shape : (int, int)
        Expected shape ``(H, W)``.
    holes : array_like of bool, shape (H, W), optional
        Hole mask of the depth map the guide serves.

    Returns
    -------
    ndarray of float32, shape (H, W), values in [0, 1]
    """
    g = np.asarray(guide, dtype=np.float64)
    if g.shape != shape:
        raise GlassgaugeError(f"guide: expected shape {shape} (same as the filled map), got {g.shape}")
    finite = np.isfinite(g)
    if not finite.any():
        raise GlassgaugeError("guide: no finite value")
    if holes is not None:
        g = _fill_glare(g, finite, np.asarray(holes, dtype=bool))
        finite = np.isfinite(g)
    g = np.where(finite, g, np.median(g[finite]))
    lo, hi = np.percentile(g, [1.0, 99.0])
    scale = hi - lo if hi > lo else 1.0
    return np.clip((g - lo) / scale, 0.0, 1.0).astype(np.float32)


def _fill_glare(g: F64, finite: BoolArr, hole: BoolArr, margin_px: int = 2) -> F64:
    """``g`` with the glare inside ``hole`` filled (see :func:`normalize_guide`)."""
    if hole.shape != g.shape:
        raise GlassgaugeError(f"holes: expected shape {g.shape}, got {hole.shape}")
    known = finite & ~hole
    if not known.any():
        return g
    glare = hole & ~(np.where(finite, g, np.inf) <= 1.05 * float(g[known].max()))
    if not glare.any():
        return g
    glare = ndimage.binary_dilation(glare, iterations=margin_px) & hole
    unknown = glare | ~finite
    return np.asarray(fill_gaussian(np.where(unknown, np.nan, g), unknown), dtype=np.float64)


def _setup(values: ArrayLike, holes: ArrayLike) -> tuple[Field, BoolArr]:
    field = as_field(values)
    return field, check_holes(field, holes)


def _finish(values: Field, holes: BoolArr, fill: NDArray[np.floating]) -> Field:
    """Pixels outside ``holes`` bit-exact from ``values``, holes from ``fill``, in the dtype of ``values``."""
    out = values.copy()
    out[holes] = fill[holes].astype(values.dtype)
    if not np.isfinite(out).all():
        raise GlassgaugeError("hole filling left non-finite values; check the input map")
    return out


def _positive_int(value: int, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise GlassgaugeError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def _positive_float(value: float, name: str) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise GlassgaugeError(f"{name}: expected a positive finite number, got {value!r}")
    return v


def _window_offsets(size: int) -> tuple[int, int]:
    """Offsets ``(lo, hi)`` of a ``size``-tap window anchored like OpenCV (anchor ``size // 2``)."""
    lo = -(size // 2)
    return lo, lo + size - 1


def _peel_windows(values: F64, known: BoolArr, size: int, estimate: Callable[[F64], F64]) -> F64:
    """Onion-peel fill with a per-window estimator evaluated at frontier pixels only.

    ``estimate`` receives the windows ``(n, size, size)`` of the current values
    (NaN where unknown) around ``n`` frontier pixels and returns ``n`` values.
    """
    lo, hi = _window_offsets(size)
    d = np.where(known, values, np.nan)
    known = known.copy()
    while not known.all():
        padded = np.pad(d, ((-lo, hi), (-lo, hi)), constant_values=np.nan)
        view = np.lib.stride_tricks.sliding_window_view(padded, (size, size))
        rows, cols = np.nonzero(~known)
        win = view[rows, cols]
        frontier = np.isfinite(win).any(axis=(1, 2))
        if not frontier.any():  # pragma: no cover - the grid is connected, so a frontier exists
            raise GlassgaugeError("hole filling made no progress")
        r, c = rows[frontier], cols[frontier]
        d[r, c] = estimate(win[frontier])
        known[r, c] = True
    return d


def _peel_linear(
    values: F64,
    known: BoolArr,
    reach: int,
    filt: Callable[[NDArray[np.floating], slice, slice], F64],
    min_weight: float = 1e-6,
    stacked: bool = False,
) -> F64:
    """Onion-peel normalised convolution ``filt(m d) / filt(m)``, on the holes' bounding box.

    ``filt(img, rows, cols)`` filters a crop; ``reach`` is the filter radius in px;
    a hole pixel is filled once ``filt(m) > min_weight``. ``stacked``: ``filt``
    takes both as the channels of one (h, w, 2) image (one pass of a guided
    filter computes its edge weights once for both).
    """
    d = np.where(known, values, 0.0)
    known = known.copy()
    h, w = d.shape
    while not known.all():
        rr, cc = np.nonzero(~known)
        rs = slice(max(rr.min() - 2 * reach, 0), min(rr.max() + 2 * reach + 1, h))
        cs = slice(max(cc.min() - 2 * reach, 0), min(cc.max() + 2 * reach + 1, w))
        m = known[rs, cs].astype(np.float64)
        if stacked:
            both = filt(np.dstack([d[rs, cs] * m, m]), rs, cs)
            num, den = both[..., 0], both[..., 1]
        else:
            num, den = filt(d[rs, cs] * m, rs, cs), filt(m, rs, cs)
        unknown = ~known[rs, cs]
        new = unknown & (den > min_weight)
        if not new.any():
            new = unknown & (den > 0)
        if not new.any():  # pragma: no cover - only if the weights underflow
            raise GlassgaugeError("hole filling made no progress (filter weights underflow)")
        crop = d[rs, cs]
        crop[new] = num[new] / den[new]
        known[rs, cs] |= new
    return d


def fill_median(values: ArrayLike, holes: ArrayLike, guide: ArrayLike | None = None, *, size: int = 4) -> Field:
    """Fill holes with the median of the known pixels of a ``size`` x ``size`` window.

    ``d_hat(p) = median{ d(q) : q in window(p), q known }``, onion-peeled
    (module docstring). The paper uses 4 x 4; an even window spans offsets
    ``-size//2 .. size//2 - 1`` like OpenCV's anchor. ``cv2.medianBlur`` on
    float32 accepts only sizes 3 and 5 and cannot exclude holes, hence numpy.

    Parameters
    ----------
    values : array_like, shape (H, W)
        The field (depth in mm, an excess path, ...); finite outside ``holes``.
    holes : array_like of bool, shape (H, W)
        Hole mask.
    guide : ignored
        Accepted for a uniform signature.
    size : int
        Window side in pixels.

    Returns
    -------
    ndarray, shape (H, W), the float dtype of ``values``
    """
    size = _positive_int(size, "size")
    field, hole = _setup(values, holes)
    if not hole.any():
        return field.copy()
    fill = _peel_windows(field.astype(np.float64), ~hole, size, lambda win: np.nanmedian(win, axis=(1, 2)))
    return _finish(field, hole, fill)


def _gaussian_taps(size: int, sigma: float) -> F64:
    lo, hi = _window_offsets(size)
    x = np.arange(lo, hi + 1, dtype=np.float64)
    return np.exp(-0.5 * (x / sigma) ** 2)


def fill_gaussian(values: ArrayLike,
    holes: ArrayLike,
    guide: ArrayLike | None = None,
    *,
    size: int = 10,
    sigma_px: float = 1.0,
) -> Field:
    """Fill holes by normalised Gaussian convolution over known pixels.

    ``d_hat(p) = sum_q g(p - q) m(q) d(q) / sum_q g(p - q) m(q)`` with
    ``g(x) = exp(-|x|^2 / (2 sigma^2))`` on a ``size`` x ``size`` window
    (paper: 10 x 10, sigma 1 px), onion-peeled. Filtering by ``cv2.sepFilter2D``.

    Parameters
    ----------
    values, holes, guide
        As for :func:`fill_median` (``guide`` ignored).
    size : int
        Window side in pixels.
    sigma_px : float
        Gaussian standard deviation in pixels.

    Returns
    -------
    ndarray, shape (H, W), the float dtype of ``values``
    """
    size = _positive_int(size, "size")
    sigma = _positive_float(sigma_px, "sigma_px")
    field, hole = _setup(values, holes)
    if not hole.any():
        return field.copy()
    taps = _gaussian_taps(size, sigma)

    def filt(img: NDArray[np.floating], rs: slice, cs: slice) -> F64:
        out = cv2.sepFilter2D(
            np.ascontiguousarray(img, np.float64),
            cv2.CV_64F,
            taps,
            taps,
            borderType=cv2.BORDER_CONSTANT,
        )
        return np.asarray(out, dtype=np.float64)

    fill = _peel_linear(field.astype(np.float64), ~hole, size // 2, filt)
    return _finish(field, hole, fill)


def fill_bilateral(values: ArrayLike,
    holes: ArrayLike,
    guide: ArrayLike | None = None,
    *,
    radius_px: int = 5,
    sigma_space_px: float = 5.0,
    range_variance: float = 0.5,
) -> Field:
    """Fill holes with a bilateral filter over known pixels.

    For a frontier pixel ``p`` (centre depth unknown) the reference depth is the
    spatially weighted mean ``d_ref = sum g m d / sum g m`` and

        d_hat(p) = sum_q g(p - q) r(d(q) - d_ref) m(q) d(q) / sum_q g r m,
        g(x) = exp(-|x|^2 / (2 sigma_s^2)),  r(e) = exp(-e^2 / (2 sigma_r^2)),

    over the ``(2 radius + 1)^2`` window, onion-peeled. The paper's "radius 5,
    variance 5, local variance 0.5" is read with MATLAB ``imbilatfilt``'s
    conventions: spatial sigma 5 px and range variance 0.5 on the depth scaled
    to [0, 1] over its valid range, i.e. ``sigma_r = sqrt(0.5) (max - min)``.

    Parameters
    ----------
    values, holes, guide
        As for :func:`fill_median` (``guide`` ignored).
    radius_px : int
        Window radius in pixels.
    sigma_space_px : float
        Spatial standard deviation in pixels.
    range_variance : float
        Range variance on the [0, 1]-scaled depth.

    Returns
    -------
    ndarray, shape (H, W), the float dtype of ``values``
    """
    radius = _positive_int(radius_px, "radius_px")
    sigma_s = _positive_float(sigma_space_px, "sigma_space_px")
    var_r = _positive_float(range_variance, "range_variance")
    field, hole = _setup(values, holes)
    if not hole.any():
        return field.copy()
    valid_vals = field[~hole].astype(np.float64)
    span = float(valid_vals.max() - valid_vals.min()) or 1.0
    two_sr2 = 2.0 * var_r * span**2
    y, x = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    g = np.exp(-(x**2 + y**2) / (2.0 * sigma_s**2))

    def estimate(win: F64) -> F64:
        m = np.isfinite(win)
        v = np.where(m, win, 0.0)
        gm = g * m
        ref = (gm * v).sum(axis=(1, 2)) / gm.sum(axis=(1, 2))
        wgt = gm * np.exp(-((v - ref[:, None, None]) ** 2) / two_sr2)
        return np.asarray((wgt * v).sum(axis=(1, 2)) / wgt.sum(axis=(1, 2)))

    fill = _peel_windows(field.astype(np.float64), ~hole, 2 * radius + 1, estimate)
    return _finish(field, hole, fill)


def fill_joint_bilateral(values: ArrayLike,
    holes: ArrayLike,
    guide: ArrayLike | None = None,
    *,
    radius_px: int = 5,
    sigma_space_px: float = 5.0,
    sigma_guide: float = 0.1,
) -> Field:
    """Fill holes with a joint bilateral filter guided by the IR amplitude image.

    ``d_hat(p) = sum_q g(p - q) r(I(p) - I(q)) m(q) d(q) / sum_q g r m`` with
    ``I`` the guide scaled to [0, 1] (:func:`normalize_guide`), computed as the
    ratio of two ``cv2.ximgproc.jointBilateralFilter`` calls (on ``m d`` and on
    ``m``; the weights depend on the guide only, so the ratio is exact),
    onion-peeled. The paper gives no parameters for it: the spatial ones follow
    its bilateral filter and ``sigma_guide = 0.1`` is MATLAB's default degree of
    smoothing (variance 0.01 of the range).

    Parameters
    ----------
    values, holes
        As for :func:`fill_median`.
    guide : array_like, shape (H, W)
        The IR amplitude image (required).
    radius_px : int
        Window radius in pixels (OpenCV diameter ``2 radius + 1``).
    sigma_space_px : float
        Spatial standard deviation in pixels.
    sigma_guide : float
        Range standard deviation on the [0, 1]-scaled guide.

    Returns
    -------
    ndarray, shape (H, W), the float dtype of ``values``
    """
    radius = _positive_int(radius_px, "radius_px")
    sigma_s = _positive_float(sigma_space_px, "sigma_space_px")
    sigma_g = _positive_float(sigma_guide, "sigma_guide")
    field, hole = _setup(values, holes)
    if guide is None:
        raise GlassgaugeError("guide: the joint bilateral filler needs the IR amplitude image as guide")
    gimg = normalize_guide(guide, field.shape, hole)
    if not hole.any():
        return field.copy()

    def filt(img: NDArray[np.floating], rs: slice, cs: slice) -> F64:
        out = cv2.ximgproc.jointBilateralFilter(
            np.ascontiguousarray(gimg[rs, cs]),
            np.ascontiguousarray(img, np.float32),
            2 * radius + 1,
            sigma_g,
            sigma_s,
        )
        return np.asarray(out, dtype=np.float64)

    fill = _peel_linear(field.astype(np.float64), ~hole, radius, filt)
    return _finish(field, hole, fill)


#: Amplitude the centred field is scaled to before ``cv2.inpaint`` (float32 keeps 7 digits of it).
_CV_AMPLITUDE = 1000.0


def _inpaint_cv(field: Field, hole: BoolArr, radius_px: float, flag: int) -> Field:
    # cv2.inpaint reads the masked values in its border gradients: centre them on the valid mean.
    offset = float(field[~hole].mean())
    centred = np.where(hole, 0.0, field.astype(np.float64) - offset)
    # Telea is not scale-invariant below an amplitude of about 100 (a plane of +-1 fills 140 % off): fix it at 1000.
    peak = float(np.abs(centred).max())
    scale = _CV_AMPLITUDE / peak if peak > 0 else 1.0
    fill = cv2.inpaint((centred * scale).astype(np.float32), hole.astype(np.uint8), float(radius_px), flag)
    return _finish(field, hole, np.asarray(fill, dtype=np.float64) / scale + offset)


def fill_telea(values: ArrayLike, holes: ArrayLike, guide: ArrayLike | None = None, *, radius_px: float = 5.0) -> Field:
    """Fill holes by Telea's fast-marching inpainting (``cv2.inpaint``, ``INPAINT_TELEA``).

    Each hole pixel, in order of distance to the hole border, gets a weighted
    first-order extrapolation from known pixels within ``radius_px``.

    Parameters
    ----------
    values, holes, guide
        As for :func:`fill_median` (``guide`` ignored).
    radius_px : float
        Neighbourhood radius in pixels.

    Returns
    -------
    ndarray, shape (H, W), the float dtype of ``values``
    """
    radius = _positive_float(radius_px, "radius_px")
    field, hole = _setup(values, holes)
    if not hole.any():
        return field.copy()
    return _inpaint_cv(field, hole, radius, cv2.INPAINT_TELEA)


def fill_ns(values: ArrayLike, holes: ArrayLike, guide: ArrayLike | None = None, *, radius_px: float = 5.0) -> Field:
    """Fill holes by Navier-Stokes inpainting (``cv2.inpaint``, ``INPAINT_NS``).

    Propagates isophotes of the depth into the holes (Bertalmio et al. 2001).

    Parameters
    ----------
    values, holes, guide
        As for :func:`fill_median` (``guide`` ignored).
    radius_px : float
        Neighbourhood radius in pixels.

    Returns
    -------
    ndarray, shape (H, W), the float dtype of ``values``
    """
    radius = _positive_float(radius_px, "radius_px")
    field, hole = _setup(values, holes)
    if not hole.any():
        return field.copy()
    return _inpaint_cv(field, hole, radius, cv2.INPAINT_NS)


def fill_biharmonic(values: ArrayLike, holes: ArrayLike, guide: ArrayLike | None = None) -> Field:
    """Fill holes with the biharmonic interpolant (``skimage.restoration.inpaint_biharmonic``).

    Solves ``Delta^2 d = 0`` in the holes with the known pixels as boundary
    values; reproduces planes exactly from noise-free data.

    Parameters
    ----------
    values, holes, guide
        As for :func:`fill_median` (``guide`` ignored).

    Returns
    -------
    ndarray, shape (H, W), the float dtype of ``values``
    """
    field, hole = _setup(values, holes)
    if not hole.any():
        return field.copy()
    # Subtract the mean so the sparse solve works on small numbers (mm offsets of ~1 m).
    offset = float(field[~hole].mean())
    src = np.where(hole, 0.0, field.astype(np.float64) - offset)
    fill = inpaint_biharmonic(src, hole) + offset
    return _finish(field, hole, fill)


def fill_fgs(values: ArrayLike,
    holes: ArrayLike,
    guide: ArrayLike | None = None,
    *,
    lambda_: float = 30.0,
    sigma_color: float = 8.0,
    min_weight: float = 0.05,
) -> Field:
    """Fill holes with a normalised fast global smoother (``cv2.ximgproc``).

    ``d_hat = FGS_I(m d) / FGS_I(m)``: the weighted-least-squares smoother of
    Min et al. (2014), with edge weights from the guide ``I``, applied to the
    masked depth and to the mask, onion-peeled: each pass fills the hole pixels
    with ``FGS_I(m) > min_weight`` (a small ``lambda_`` keeps the average local,
    so tilted surfaces are not biased towards far values). ``I`` is the IR image
    scaled to 8 bit when given, else the Telea fill of the depth scaled to 8 bit.

    Parameters
    ----------
    values, holes
        As for :func:`fill_median`.
    guide : array_like, shape (H, W), optional
        IR amplitude image.
    lambda_ : float
        Regularisation weight (the smoothing reach grows like ``sqrt(lambda_)`` px).
    sigma_color : float
        Edge sensitivity on the 8-bit guide.
    min_weight : float
        Fraction of known weight a hole pixel needs to be filled in a pass.

    Returns
    -------
    ndarray, shape (H, W), the float dtype of ``values``
    """
    lam = _positive_float(lambda_, "lambda_")
    sc = _positive_float(sigma_color, "sigma_color")
    mw = _positive_float(min_weight, "min_weight")
    field, hole = _setup(values, holes)
    gimg = None if guide is None else normalize_guide(guide, field.shape, hole)
    if not hole.any():
        return field.copy()
    if gimg is None:
        gimg = normalize_guide(_inpaint_cv(field, hole, 5.0, cv2.INPAINT_TELEA), field.shape)
    g8 = np.round(gimg * 255.0).astype(np.uint8)
    offset = float(field[~hole].mean())

    def filt(img: NDArray[np.floating], rs: slice, cs: slice) -> F64:
        out = cv2.ximgproc.fastGlobalSmootherFilter(
            np.ascontiguousarray(g8[rs, cs]), np.ascontiguousarray(img, np.float32), lam, sc
        )
        return np.asarray(out, dtype=np.float64)

    reach = int(np.ceil(3.0 * np.sqrt(lam)))
    fill = _peel_linear(field.astype(np.float64) - offset, ~hole, reach, filt, min_weight=mw, stacked=True) + offset
    return _finish(field, hole, fill)
