"""Hole detection in ToF depth maps.

A pixel is a hole (``True`` in the returned mask) when any of these holds:

1. its depth is not a finite positive number (0, negative, NaN, inf): what
   Kinect v2 drivers write for invalid pixels (docs/physics.md section 2);
2. its depth lies outside ``range_mm`` (libfreenect2 keeps 500-4500 mm);
3. the sensor's own validity flags mark it invalid (``valid`` is ``False``),
   e.g. ``ToFFrame.valid`` with saturation, low amplitude and unwrapping
   failures already folded in;
4. optionally, it is a flying pixel: with ``flying_threshold_mm`` set, a pixel
   whose depth differs from the median of its valid 3 x 3 neighbours by more
   than the threshold, ``|d(p) - median_{q in N8(p), valid} d(q)| > tau``.
   This flags isolated outliers, mixed foreground/background pixels on depth
   edges and the one-pixel rim on the minority side of an edge;
5. optionally, it lies within ``dilate_px`` pixels (chessboard distance) of a
   hole found by rules 1-4, because ToF pixels bordering saturated spots and
   depth edges are biased by light scattered from the neighbours.

:func:`detect_specular` adds the pixels contaminated by a glare (the emitter
mirrored by a glass surface), found in the IR stacks of both recordings.
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.decode import ir_levels
from glassgauge.patterns.spec import BoardPatternSpec

__all__ = ["IR_NOISE_FLOOR_REL", "as_depth_image", "depth_sentinels", "detect_holes", "detect_specular", "ir_gain"]

F64 = NDArray[np.float64]


def as_depth_image(depth_mm: ArrayLike, name: str = "depth_mm") -> NDArray[np.float32]:
    """Check and convert a depth map to a float32 ``(H, W)`` array.

    Parameters
    ----------
    depth_mm : array_like, shape (H, W)
        Depth in mm, any real dtype.
    name : str
        Parameter name used in error messages.

    Returns
    -------
    ndarray of float32, shape (H, W)
        The depth map (a copy only where conversion needs one).
    """
    arr = np.asarray(depth_mm)
    if arr.ndim != 2 or min(arr.shape) < 1:
        raise GlassgaugeError(f"{name}: expected a non-empty 2-D depth map (H, W), got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise GlassgaugeError(f"{name}: expected real numbers in mm, got dtype {arr.dtype}")
    return arr.astype(np.float32, copy=False)


def depth_sentinels(depth_mm: NDArray[np.floating]) -> NDArray[np.bool_]:
    """Pixels whose depth is a driver's "no depth" value: not finite, 0 or negative.

    ToF drivers write 0 (libfreenect2, the Kinect SDKs, pyk4a), NaN or inf
    for the pixels they could not measure, and no real depth is <= 0. This
    rule belongs to depth images only: the functions that read them
    (:func:`detect_holes`, :func:`glassgauge.patching.patch_depth`, the
    depth averages of :func:`detect_specular`) apply it, while the fillers
    (:func:`glassgauge.patching.fill`) take an explicit mask and treat every
    value, 0 and negative ones included, as data.

    Parameters
    ----------
    depth_mm : ndarray of float, shape (...)
        Depth in mm, any float dtype.

    Returns
    -------
    ndarray of bool, same shape
        ``True`` where the depth is a sentinel.
    """
    with np.errstate(invalid="ignore"):
        return np.asarray(~np.isfinite(depth_mm) | (depth_mm <= 0), dtype=bool)


def _nanmedian3x3(depth: NDArray[np.float64]) -> NDArray[np.float64]:
    """Median of the finite values among the 8 neighbours of every pixel (NaN if none)."""
    padded = np.pad(depth, 1, constant_values=np.nan)
    win = np.lib.stride_tricks.sliding_window_view(padded, (3, 3)).reshape(*depth.shape, 9)
    neighbours = np.delete(win, 4, axis=-1)
    with warnings.catch_warnings():
        # Pixels without any valid neighbour legitimately give NaN.
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(neighbours, axis=-1)


def detect_holes(
    depth_mm: ArrayLike,
    *,
    valid: ArrayLike | None = None,
    range_mm: tuple[float, float] | None = (500.0, 4500.0),
    flying_threshold_mm: float | None = None,
    dilate_px: int = 0,
) -> NDArray[np.bool_]:
    """Mask of the pixels of a depth map that carry no usable depth.

    The rules are listed in the module docstring.

    Parameters
    ----------
    depth_mm : array_like, shape (H, W)
        Depth map in mm; 0, negative, NaN and inf are the drivers' sentinels
        for "no depth" (:func:`depth_sentinels`).
    valid : array_like of bool, shape (H, W), optional
        The sensor's validity flags (``True`` = valid), where the capture has them.
    range_mm : (float, float) or None
        Valid depth interval ``[lo, hi]`` in mm; ``None`` disables the check.
    flying_threshold_mm : float or None
        Flying-pixel threshold ``tau`` in mm (e.g. 30-50 for a Kinect v2);
        ``None`` disables the check.
    dilate_px : int
        Grow the holes by this many pixels (0 = no growth).

    Returns
    -------
    ndarray of bool, shape (H, W)
        ``True`` where the depth is a hole.
    """
    depth = as_depth_image(depth_mm)
    holes = depth_sentinels(depth)
    if range_mm is not None:
        lo, hi = (float(r) for r in range_mm)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi):
            raise GlassgaugeError(f"range_mm: expected (lo, hi) with 0 <= lo < hi in mm, got {range_mm!r}")
        with np.errstate(invalid="ignore"):
            holes |= (depth < lo) | (depth > hi)
    if valid is not None:
        valid_arr = np.asarray(valid)
        if valid_arr.shape != depth.shape or valid_arr.dtype != np.bool_:
            raise GlassgaugeError(
                f"valid: expected a bool mask of shape {depth.shape}, got {valid_arr.dtype} {valid_arr.shape}"
            )
        holes |= ~valid_arr
    if flying_threshold_mm is not None:
        tau = float(flying_threshold_mm)
        if not (np.isfinite(tau) and tau > 0):
            raise GlassgaugeError(f"flying_threshold_mm: expected a positive number of mm, got {tau!r}")
        d = np.where(holes, np.nan, depth.astype(np.float64))
        med = _nanmedian3x3(d)
        with np.errstate(invalid="ignore"):
            holes |= np.abs(d - med) > tau
    if isinstance(dilate_px, bool) or not isinstance(dilate_px, int | np.integer) or dilate_px < 0:
        raise GlassgaugeError(f"dilate_px: expected a non-negative integer, got {dilate_px!r}")
    if dilate_px > 0 and holes.any():
        holes = ndimage.binary_dilation(holes, structure=np.ones((3, 3), bool), iterations=int(dilate_px))
    return np.asarray(holes, dtype=bool)


#: Relative floor of the IR noise (of the median white level): quantisation and model error, and
#: the margin that noise-free IR still needs.
IR_NOISE_FLOOR_REL = 1e-3


#: The gain is a median over the image: every 4th row and column of it are plenty, and 16 times faster.
_GAIN_STEP = 4


def _depth_mean_sigma(depth_mm: ArrayLike, name: str, shape: tuple[int, ...], step: int = 1) -> tuple[F64, F64]:
    """Mean of the valid (finite, > 0) frames and its standard error (0 for one frame), every ``step``-th pixel."""
    arr = np.asarray(depth_mm)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != shape:
        raise GlassgaugeError(
            f"{name}: expected depth of shape (N, H, W) or (H, W) with (H, W) = {shape}, got {arr.shape}"
        )
    arr = arr[:, ::step, ::step].astype(np.float64)
    ok = ~depth_sentinels(arr)
    n = ok.sum(axis=0)
    mean = np.where(ok, arr, 0.0).sum(axis=0) / np.maximum(n, 1)
    dev = np.where(ok, arr - mean, 0.0)
    sd = np.sqrt((dev**2).sum(axis=0) / np.maximum(n - 1, 1) / np.maximum(n, 1))
    return np.where(n > 0, mean, np.nan), sd


def ir_gain(
    white_object: F64,
    white_reference: F64,
    same_surface: NDArray[np.bool_],
    min_pixels: int = 100,
) -> float:
    """Gain ``g = median(I_obj / I_ref)`` over pixels that see the same surface in both recordings.

    1 (the documented assumption of equal gain and scale) when fewer than
    ``min_pixels`` such pixels are lit.
    """
    sel = same_surface & (white_reference > 0) & np.isfinite(white_object) & np.isfinite(white_reference)
    if sel.sum() < min_pixels:
        return 1.0
    g = float(np.median(white_object[sel] / white_reference[sel]))
    return g if np.isfinite(g) and g > 0 else 1.0


def detect_specular(
    ir_object: ArrayLike,
    ir_reference: ArrayLike,
    spec: BoardPatternSpec,
    *,
    depth_object_mm: ArrayLike | None = None,
    depth_reference_mm: ArrayLike | None = None,
    saturation: float | None = None,
    k_sigma: float = 5.0,
    dilate_px: int = 2,
) -> NDArray[np.bool_]:
    """Pixels whose depth is contaminated by a specular glass return (glare).

    A glare is light of the emitter mirrored by a glass surface: it adds the
    same amount ``S`` to every frame of the object recording, whatever the
    board shows, while the board's own return through the glass keeps the
    board's black/white ratio ``r``. With the object recording's white and
    black levels ``W``, ``K`` and modulation ``M = W - K``, the
    pattern-free light is

        S = K - r / (1 - r) M,    sigma_S = sigma_I sqrt(1 + 2 (r / (1 - r))^2),

    (``r`` from the reference recording: the larger of its median over the
    board and its local 5 x 5 mean). A pixel is a glare *seed* when it is
    saturated, or when its pattern-free light is significant (``M > k
    sqrt(2) sigma_I`` and ``S > k sigma_S``) and it is brighter than the
    reference, ``W > g W_ref + k sqrt(sigma_I^2 + g^2 sigma_ref^2)``: glass
    alone only darkens (transmission ``T^2 < 1``), and a lens that
    concentrates the board's light scales ``W`` and ``K`` alike (``S = 0``).
    The glare is the 8-connected region around the seeds of pixels with
    significant pattern-free light or brighter than the reference without
    any pattern (a saturated core); it is grown by ``dilate_px`` pixels for
    the lens blur's tail below the noise. A dark mount or matte stickers add
    pattern-free light too, but are darker than the reference or not
    connected to a seed.

    ``g`` is the gain between the recordings, the median ``W / W_ref`` where
    both recordings see the same surface (depths within 4 standard errors
    plus 0.5 mm; :func:`ir_gain`), 1 without depth. ``sigma_I`` is the
    per-frame IR noise estimated from each stack
    (:func:`glassgauge.patterns.ir_levels`), at least
    :data:`IR_NOISE_FLOOR_REL` of the median white level.

    Parameters
    ----------
    ir_object, ir_reference : array_like, shape (P, H, W)
        IR stacks of the same board position with and without the object, in
        ``spec.pattern_names()`` order, same gain and scale up to ``g``.
    spec : BoardPatternSpec
        What the board showed (needs white/black frames or inverses).
    depth_object_mm, depth_reference_mm : array_like, shape (N, H, W) or (H, W), optional
        Depth of both recordings (0 or NaN invalid), for the gain.
    saturation : float or None
        IR value at or above which a pixel is saturated (``sensor.ir_saturation``);
        None: no saturation level known (saturated cores are still found as
        bright pattern-free light next to a seed).
    k_sigma : float
        Significance of the tests, in noise standard deviations (> 0).
    dilate_px : int
        Growth of the glare region, pixels (chessboard distance); 2 at 512 x
        424 covers the lens blur's tail on the simulator.

    Returns
    -------
    ndarray of bool, shape (H, W)
        ``True`` where the depth should be treated as a hole.
    """
    obj = np.asarray(ir_object)
    ref = np.asarray(ir_reference)
    if obj.ndim != 3 or ref.shape != obj.shape:
        raise GlassgaugeError(
            f"ir_reference: expected IR stacks (P, H, W) of the same shape, got {obj.shape} and {ref.shape}"
        )
    if not (np.isfinite(k_sigma) and k_sigma > 0):
        raise GlassgaugeError(f"k_sigma: expected a positive number of standard deviations, got {k_sigma!r}")
    if saturation is not None and not (np.isfinite(saturation) and saturation > 0):
        raise GlassgaugeError(f"saturation: expected a positive IR level or None, got {saturation!r}")
    if isinstance(dilate_px, bool) or not isinstance(dilate_px, int | np.integer) or dilate_px < 0:
        raise GlassgaugeError(f"dilate_px: expected a non-negative integer, got {dilate_px!r}")
    lo, lr = ir_levels(obj, spec), ir_levels(ref, spec)
    w, b = lo.white.astype(np.float64), lo.black.astype(np.float64)
    wr, br = lr.white.astype(np.float64), lr.black.astype(np.float64)
    lit = wr[wr > 0]
    floor = IR_NOISE_FLOOR_REL * float(np.median(lit)) if lit.size else 0.0
    no = np.maximum(lo.noise.astype(np.float64), floor)
    nr = np.maximum(lr.noise.astype(np.float64), floor)
    k = float(k_sigma)
    patterned = (wr - br) > k * np.sqrt(2.0) * nr
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(patterned, br / wr, np.nan)
    r_board = float(np.nanmedian(ratio)) if patterned.any() else 0.0
    valid_ratio = np.isfinite(ratio)
    local_num = ndimage.uniform_filter(np.where(valid_ratio, ratio, 0.0), 5, mode="nearest")
    local_den = ndimage.uniform_filter(valid_ratio.astype(np.float64), 5, mode="nearest")
    with np.errstate(divide="ignore", invalid="ignore"):
        r_local = np.where(local_den > 0, local_num / local_den, r_board)
    r = np.clip(np.maximum(r_board, r_local), 0.0, 0.9)
    q = r / (1.0 - r)
    mod = w - b
    pattern_free = b - q * mod
    sigma_s = no * np.sqrt(1.0 + 2.0 * q * q)
    modulated = mod > k * np.sqrt(2.0) * no
    offset = modulated & (pattern_free > k * sigma_s)

    gain = 1.0
    if depth_object_mm is not None and depth_reference_mm is not None:
        zo, so = _depth_mean_sigma(depth_object_mm, "depth_object_mm", w.shape, _GAIN_STEP)
        zr, sr = _depth_mean_sigma(depth_reference_mm, "depth_reference_mm", w.shape, _GAIN_STEP)
        with np.errstate(invalid="ignore"):
            same = np.abs(zo - zr) <= 4.0 * np.hypot(so, sr) + 0.5
        sub = (slice(None, None, _GAIN_STEP),) * 2
        gain = ir_gain(w[sub], wr[sub], same & patterned[sub])
    brighter = w > gain * wr + k * np.sqrt(no**2 + (gain * nr) ** 2)
    saturated = np.zeros(w.shape, dtype=bool)
    if saturation is not None:
        saturated = np.asarray((obj >= saturation).any(axis=0), dtype=bool)
    seeds = saturated | (offset & brighter)
    if not seeds.any():
        return np.zeros(w.shape, dtype=bool)
    region = seeds | offset | (brighter & ~modulated)
    labels, _ = ndimage.label(region, structure=np.ones((3, 3), dtype=bool))
    glare = np.isin(labels, np.unique(labels[seeds])) & (labels > 0)
    if dilate_px > 0:
        glare = ndimage.binary_dilation(glare, structure=np.ones((3, 3), bool), iterations=int(dilate_px))
    return np.asarray(glare, dtype=bool)
