"""Quality gates: checks of each recorded step, each with a message that says what to change.

Every gate is a pure function of the recorded arrays that returns a
:class:`GateResult` (``"pass"``, ``"warn"`` or ``"fail"``, the measured value,
the limit, and a message). Thresholds live in :class:`GateParams`. The session
(:mod:`glassgauge.acquire.session`) runs them after each step and stops at a
failure (the step is not marked done, so a rerun repeats it after the fix).

The board's pixels are those with IR contrast under the white and black
patterns, ``c = (I_white - I_black) / (I_white + I_black) > board_contrast``
(:func:`board_mask`), shrunk by ``erode_px`` so that edge pixels (flying
pixels, part board) do not count.

Gates, and what they measure:

- :func:`nir_modulation` (first, before anything else): the share of the image
  with that contrast; a display whose polariser passes 850 nm light shows none.
- :func:`saturation`: share of board pixels at the IR saturation level.
- :func:`pattern_contrast`: per Gray pattern ``|I_b - I_bi| / (I_white - I_black)``
  (median over the board); the two coarsest bits of each axis must be clear,
  finer ones may blur (a warning naming them).
- :func:`depth_validity`: share of board pixels with valid depth in at least
  half of the frames.
- :func:`decode_fraction`: share of board pixels that
  :func:`glassgauge.patterns.decode_board` decodes.
- :func:`board_flat`: robust plane through the board's mean depth: the spread
  of the residuals (a warped or sagging board) and the share of outliers
  (something in front of the board: the object must be absent from the
  reference).
- :func:`board_moved`: distance between the planes of two positions against
  the declared stage move, and their angle (the board tilted on the stage).
- :func:`depth_drift`: slope of the board's median depth over time (warm-up).
- :func:`object_present`: share of board pixels whose depth or IR changed
  between the reference and the object condition, and the median change of
  the others (the board or the camera moved between the two).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from glassgauge.camera import Intrinsics, pixel_rays
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns import BoardPatternSpec, DecodeParams, decode_board, fit_plane_robust, parse_pattern_name

__all__ = [
    "GateParams",
    "GateResult",
    "Plane",
    "board_flat",
    "board_mask",
    "board_moved",
    "board_plane",
    "decode_fraction",
    "depth_drift",
    "depth_validity",
    "nir_modulation",
    "object_present",
    "pattern_contrast",
    "saturation",
]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
B = NDArray[np.bool_]
Status = Literal["pass", "warn", "fail"]


@dataclass(frozen=True)
class GateParams:
    """Thresholds of the quality gates (lengths in mm).

    Parameters
    ----------
    board_contrast : float
        Least ``(W - B) / (W + B)`` of a board pixel, in (0, 1).
    erode_px : int
        Board mask erosion, pixels.
    min_board_fraction : float
        Least share of the image that must show board contrast (NIR check).
    max_saturated_fraction : float
        Most board pixels saturated in the white IR image.
    min_pattern_contrast : float
        Least Gray-pattern contrast relative to white - black.
    min_depth_valid : float
        Least share of board pixels with valid depth (reference condition).
    min_depth_valid_object : float
        The same in the object condition (the object's outline and specular
        spots are holes by nature; the pipeline patches them).
    min_decoded : float
        Least share of board pixels decoded (reference).
    min_decoded_object : float
        The same through the object.
    max_flat_rms_mm : float
        Largest robust spread (1.4826 MAD) of the board's plane residuals.
    outlier_mm : float
        Residual beyond which a board pixel is off the plane.
    max_outlier_fraction : float
        Most board pixels off the plane in the reference (object absent).
    move_tolerance_mm : float
        Largest difference between measured and declared board move ...
    move_tolerance_rel : float
        ... or this share of the declared move, whichever is larger.
    max_tilt_deg : float
        Largest angle between the board's planes at two positions.
    max_drift_mm_per_min : float
        Largest slope of the board's median depth over time.
    max_drift_mm : float
        Largest change of the board's median depth within one recording.
    change_mm : float
        Depth change that marks a board pixel as changed by the object.
    change_ir_rel : float
        Relative IR change that marks a board pixel as changed.
    min_object_fraction : float
        Least share of board pixels changed by the object.
    max_shift_mm : float
        Largest median depth change of the unchanged board pixels between the
        reference and the object condition.
    """

    board_contrast: float = 0.3
    erode_px: int = 2
    min_board_fraction: float = 0.02
    max_saturated_fraction: float = 0.01
    min_pattern_contrast: float = 0.25
    min_depth_valid: float = 0.9
    min_depth_valid_object: float = 0.6
    min_decoded: float = 0.8
    min_decoded_object: float = 0.5
    max_flat_rms_mm: float = 3.0
    outlier_mm: float = 4.0
    max_outlier_fraction: float = 0.02
    move_tolerance_mm: float = 5.0
    move_tolerance_rel: float = 0.03
    max_tilt_deg: float = 2.0
    max_drift_mm_per_min: float = 0.1
    max_drift_mm: float = 1.0
    change_mm: float = 3.0
    change_ir_rel: float = 0.05
    min_object_fraction: float = 0.005
    max_shift_mm: float = 1.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise GlassgaugeError(f"GateParams.{f.name}: expected a finite non-negative number, got {value!r}")
        for name in ("board_contrast", "min_board_fraction", "max_saturated_fraction", "min_depth_valid",
                     "min_depth_valid_object", "min_decoded", "min_decoded_object", "max_outlier_fraction",
                     "min_object_fraction", "min_pattern_contrast"):
            if not getattr(self, name) <= 1:
                raise GlassgaugeError(f"GateParams.{name}: expected a fraction in [0, 1], got {getattr(self, name)!r}")
        if not isinstance(self.erode_px, int):
            raise GlassgaugeError(f"GateParams.erode_px: expected an integer, got {self.erode_px!r}")

    def to_dict(self) -> dict[str, float]:
        """Plain-JSON form."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class GateResult:
    """Outcome of one gate.

    Parameters
    ----------
    gate : str
        Gate name.
    status : {"pass", "warn", "fail"}
    value : float
        What was measured (NaN when it could not be).
    limit : float
        The threshold it was compared with.
    message : str
        What was found and, unless it passed, what to change.
    """

    gate: str
    status: Status
    value: float
    limit: float
    message: str

    @property
    def failed(self) -> bool:
        """Whether the gate failed."""
        return self.status == "fail"

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form (NaN as null)."""
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"gate": self.gate, "status": self.status, "value": num(self.value), "limit": num(self.limit),
                "message": self.message}


def _image(arr: ArrayLike, name: str, ndim: int) -> NDArray[np.float64]:
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim != ndim:
        raise GlassgaugeError(f"{name}: expected a {ndim}-d array, got shape {a.shape}")
    return a


def _contrast(white: F64, black: F64) -> F64:
    with np.errstate(divide="ignore", invalid="ignore"):
        c = (white - black) / (white + black)
    return np.where(np.isfinite(c), c, 0.0)


def board_mask(white_ir: ArrayLike, black_ir: ArrayLike, params: GateParams | None = None) -> B:
    """Board pixels: ``(W - B) / (W + B) > board_contrast``, eroded by ``erode_px``.

    Parameters
    ----------
    white_ir, black_ir : array_like, shape (H, W)
        IR images under the white and black patterns.

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    p = params or GateParams()
    w = _image(white_ir, "white_ir", 2)
    b = _image(black_ir, "black_ir", 2)
    if w.shape != b.shape:
        raise GlassgaugeError(f"black_ir: expected the white image's shape {w.shape}, got {b.shape}")
    mask = _contrast(w, b) > p.board_contrast
    if p.erode_px:
        mask = ndimage.binary_erosion(mask, iterations=p.erode_px)
    return np.asarray(mask, dtype=bool)


def _median_valid(depth: F64) -> F64:
    """Per-pixel median of the valid frames of ``(N, H, W)`` depth; NaN where none is valid."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels (no valid frame) stay NaN
        return np.asarray(np.nanmedian(np.where(np.isfinite(depth) & (depth > 0), depth, np.nan), axis=0))


def _status(ok: bool) -> Status:
    return "pass" if ok else "fail"


def nir_modulation(white_ir: ArrayLike, black_ir: ArrayLike, params: GateParams | None = None) -> GateResult:
    """Does the display modulate the camera's 850 nm light? Share of the image with board contrast."""
    p = params or GateParams()
    w = _image(white_ir, "white_ir", 2)
    b = _image(black_ir, "black_ir", 2)
    c = _contrast(w, b)
    frac = float(np.mean(c > p.board_contrast))
    ok = frac >= p.min_board_fraction
    msg = (f"{100 * frac:.1f}% of the image shows white-black IR contrast above {p.board_contrast:g} "
           f"(median contrast {float(np.median(c)):.3f})")
    if not ok:
        msg += (
            ": the board's white and black look the same to the camera at 850 nm. Most likely the display "
            "does not modulate near-infrared light (many LCD polarisers pass it unmodulated): use printed "
            "sheets (--display sheets), e-paper or a panel checked in the camera's IR view; otherwise the "
            "board is out of view or the display is off"
        )
    return GateResult("nir_modulation", _status(ok), frac, p.min_board_fraction, msg)


def saturation(
    white_ir: ArrayLike, mask: ArrayLike, saturation_level: float, params: GateParams | None = None
) -> GateResult:
    """Share of board pixels at or above the IR saturation level under the white pattern."""
    p = params or GateParams()
    w = _image(white_ir, "white_ir", 2)
    m = np.asarray(mask, dtype=bool)
    sat = w >= saturation_level
    n = int(m.sum())
    frac = float(sat[m].mean()) if n else float(sat.mean())
    ok = frac <= p.max_saturated_fraction
    msg = f"{100 * frac:.2f}% of the board saturates the IR (level {saturation_level:g})"
    if not ok:
        msg += (": move the board farther away, tilt it a few degrees so that no glossy reflection points "
                "back at the camera, dim the display, or use a less reflective white")
    return GateResult("saturation", _status(ok), frac, p.max_saturated_fraction, msg)


def pattern_contrast(
    ir: ArrayLike, spec: BoardPatternSpec, mask: ArrayLike, params: GateParams | None = None
) -> GateResult:
    """Contrast of every Gray pattern relative to white - black, median over the board.

    With inverses ``|I_b - I_bi| / (I_W - I_B)``, otherwise ``2 |I_b - (I_W + I_B) / 2| / (I_W - I_B)``.
    Fails when one of the two coarsest bits of an axis is below ``min_pattern_contrast``
    (those are wide stripes: the display, the pattern order or the board is wrong); warns
    naming the finer bits that are (stripes too narrow for the camera's pixels).
    """
    p = params or GateParams()
    stack = _image(ir, "ir", 3)
    names = spec.pattern_names()
    if stack.shape[0] != len(names):
        raise GlassgaugeError(f"ir: expected {len(names)} images (one per pattern), got {stack.shape[0]}")
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return GateResult("pattern_contrast", "fail", math.nan, p.min_pattern_contrast,
                          "no board pixels to measure the pattern contrast on: see nir_modulation")
    w, b = stack[names.index("white")], stack[names.index("black")]
    mod = np.maximum(w - b, 1e-9)[m]
    contrast: dict[str, float] = {}
    for i, name in enumerate(names):
        pn = parse_pattern_name(spec, name)
        if pn.kind != "gray" or pn.inverse:
            continue
        img = stack[i][m]
        if spec.inverse:
            d = np.abs(img - stack[names.index(name + "i")][m])
        else:
            d = 2.0 * np.abs(img - 0.5 * (w + b)[m])
        contrast[name] = float(np.median(d / mod))
    coarse = [n for n in contrast if parse_pattern_name(spec, n).index < 2]
    bad_coarse = [n for n in coarse if contrast[n] < p.min_pattern_contrast]
    bad_fine = [n for n in contrast if n not in coarse and contrast[n] < p.min_pattern_contrast]
    worst = min(contrast[n] for n in coarse) if coarse else math.nan
    listing = ", ".join(f"{n} {v:.2f}" for n, v in contrast.items())
    if bad_coarse:
        return GateResult(
            "pattern_contrast", "fail", worst, p.min_pattern_contrast,
            f"coarse patterns {', '.join(bad_coarse)} have contrast below {p.min_pattern_contrast:g} ({listing}): "
            "wide stripes must be clear, so the display did not show the pattern the session asked for "
            "(wrong monitor, too short --settle-s, patterns out of order) or the board is not in view",
        )
    if bad_fine:
        return GateResult(
            "pattern_contrast", "warn", worst, p.min_pattern_contrast,
            f"fine patterns {', '.join(bad_fine)} are blurred (contrast below {p.min_pattern_contrast:g}; "
            f"{listing}): their stripes are too narrow for the camera's pixels at this distance; the decode "
            "gate says whether that matters (bring the board closer, focus, or use fewer bits)",
        )
    return GateResult("pattern_contrast", "pass", worst, p.min_pattern_contrast, f"pattern contrast: {listing}")


def depth_validity(depth_mm: ArrayLike, mask: ArrayLike, minimum: float) -> GateResult:
    """Share of board pixels with valid depth (> 0, finite) in at least half of the frames."""
    d = _image(depth_mm, "depth_mm", 3)
    m = np.asarray(mask, dtype=bool)
    valid = (np.isfinite(d) & (d > 0)).mean(axis=0) >= 0.5
    frac = float(valid[m].mean()) if m.any() else 0.0
    ok = frac >= minimum
    msg = f"{100 * frac:.1f}% of the board has valid depth"
    if not ok:
        msg += (f" (at least {100 * minimum:.0f}% needed): bring the board into the sensor's range "
                "(Kinect v2: 0.5-4.5 m), brighten its white (more IR return), keep it out of direct sunlight, "
                "or cover shiny surroundings that cause multipath")
    return GateResult("depth_validity", _status(ok), frac, minimum, msg)


def decode_fraction(
    ir: ArrayLike, spec: BoardPatternSpec, mask: ArrayLike, minimum: float, saturation_level: float | None = 65535.0
) -> GateResult:
    """Share of board pixels that :func:`glassgauge.patterns.decode_board` decodes."""
    m = np.asarray(mask, dtype=bool)
    try:
        dec = decode_board(ir, spec, DecodeParams(saturation_level=saturation_level))
    except GlassgaugeError as exc:
        return GateResult("decode_fraction", "fail", 0.0, minimum,
                          f"the IR stack does not decode ({exc}): check the pattern order, the display and the "
                          "board spec the session uses")
    frac = float(dec.valid[m].mean()) if m.any() else 0.0
    ok = frac >= minimum
    msg = f"{100 * frac:.1f}% of the board pixels decode"
    if not ok:
        msg += (f" (at least {100 * minimum:.0f}% needed): raise the white-black contrast (darker room, "
                "brighter display), lengthen --settle-s, refocus, or use fewer Gray bits if the finest stripes "
                "blur")
    return GateResult("decode_fraction", _status(ok), frac, minimum, msg)


@dataclass(frozen=True)
class Plane:
    """Plane ``normal . X = d_mm`` of the board in the camera frame (``normal_z >= 0``)."""

    normal: tuple[float, float, float]
    d_mm: float
    spread_mm: float
    outlier_fraction: float

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form."""
        return {"normal": list(self.normal), "d_mm": self.d_mm, "spread_mm": self.spread_mm,
                "outlier_fraction": self.outlier_fraction}


def board_plane(
    depth_mm: ArrayLike,
    mask: ArrayLike,
    intrinsics: Intrinsics,
    depth_convention: str = "z",
    params: GateParams | None = None,
) -> Plane | None:
    """Robust plane through the board's median depth (:func:`glassgauge.patterns.fit_plane_robust`).

    Points ``X = z (x_u, y_u, 1)`` (``"z"`` depth) or ``X = D V`` (``"path"``),
    from the per-pixel median of the valid frames. None when fewer than 50
    board pixels have depth.
    """
    p = params or GateParams()
    d = _image(depth_mm, "depth_mm", 3)
    m = np.asarray(mask, dtype=bool)
    med = _median_valid(d)
    ok = m & np.isfinite(med)
    if ok.sum() < 50:
        return None
    rays = pixel_rays(intrinsics)[ok]
    if depth_convention == "z":
        pts = rays / rays[:, 2:3] * med[ok][:, None]
    else:
        pts = rays * med[ok][:, None]
    normal, d_mm, _ = fit_plane_robust(pts)
    resid = pts @ normal - d_mm
    mad = 1.4826 * float(np.median(np.abs(resid - np.median(resid))))
    out = float(np.mean(np.abs(resid) > max(p.outlier_mm, 4.0 * mad)))
    return Plane((float(normal[0]), float(normal[1]), float(normal[2])), float(d_mm), mad, out)


def board_flat(plane: Plane | None, params: GateParams | None = None, *, reference: bool = True) -> GateResult:
    """Board flat (residual spread) and, in the reference, nothing in front of it (outliers)."""
    p = params or GateParams()
    if plane is None:
        return GateResult("board_flat", "fail", math.nan, p.max_flat_rms_mm,
                          "too few board pixels with depth to fit the board's plane: see depth_validity")
    if plane.spread_mm > p.max_flat_rms_mm:
        return GateResult(
            "board_flat", "fail", plane.spread_mm, p.max_flat_rms_mm,
            f"the board's depth scatters {plane.spread_mm:.2f} mm about its plane (at most {p.max_flat_rms_mm:g}): "
            "the board is warped or sagging, or the sensor suffers multipath: stiffen the board (glass or "
            "aluminium composite backing), cover shiny surfaces beside it (retroreflective or black matte sheet)",
        )
    if reference and plane.outlier_fraction > p.max_outlier_fraction:
        return GateResult(
            "object_absent", "fail", plane.outlier_fraction, p.max_outlier_fraction,
            f"{100 * plane.outlier_fraction:.1f}% of the board lies off its plane by more than {p.outlier_mm:g} mm "
            "in the reference condition: something stands in front of the board; remove the object and its "
            "holder for the reference",
        )
    return GateResult("board_flat", "pass", plane.spread_mm, p.max_flat_rms_mm,
                      f"board flat: spread {plane.spread_mm:.2f} mm, {100 * plane.outlier_fraction:.1f}% off the plane")


def board_moved(
    first: Plane | None, second: Plane | None, declared_mm: float, params: GateParams | None = None
) -> GateResult:
    """Measured board move (plane distance along the normal) against the declared stage move.

    ``declared_mm`` is positive for a move away from the camera.
    """
    p = params or GateParams()
    tol = max(p.move_tolerance_mm, p.move_tolerance_rel * abs(declared_mm))
    if first is None or second is None:
        return GateResult("board_moved", "fail", math.nan, tol,
                          "a board plane is missing (too little depth on the board): see depth_validity")
    n1, n2 = np.asarray(first.normal), np.asarray(second.normal)
    tilt = math.degrees(math.acos(float(np.clip(abs(n1 @ n2), -1.0, 1.0))))
    # Distance of the second plane from the first along their mean normal at the first plane's foot.
    n = n1 + n2
    n /= np.linalg.norm(n)
    measured = float(second.d_mm / (n2 @ n) - first.d_mm / (n1 @ n))
    if tilt > p.max_tilt_deg:
        return GateResult(
            "board_moved", "fail", tilt, p.max_tilt_deg,
            f"the board turned by {tilt:.2f} degrees between the positions (at most {p.max_tilt_deg:g}): "
            "the stage carriage rocks or the board is loose on it; fix the board and the rail",
        )
    err = measured - declared_mm
    ok = abs(err) <= tol
    msg = f"board moved {measured:.1f} mm (declared {declared_mm:.1f} mm, tilt {tilt:.2f} deg)"
    if not ok:
        msg += (f": {err:+.1f} mm off (tolerance {tol:.1f}): the stage reading is wrong (units, sign: "
                "--stage-direction), the stage slipped, or the board is not square to the camera's axis")
    return GateResult("board_moved", _status(ok), err, tol, msg)


def depth_drift(median_depth_mm: ArrayLike, times_s: ArrayLike, params: GateParams | None = None) -> GateResult:
    """Drift of the board's median depth: slope over time and change over the recording.

    ``median_depth_mm[k]`` is the board's median depth in frame ``k`` at ``times_s[k]``.
    A least-squares line gives the slope (mm/min) and its change across the span.
    """
    p = params or GateParams()
    z = np.asarray(median_depth_mm, dtype=np.float64)
    t = np.asarray(times_s, dtype=np.float64)
    if z.ndim != 1 or z.shape != t.shape:
        raise GlassgaugeError(f"median_depth_mm, times_s: expected two 1-d arrays of one length, got {z.shape}, "
                              f"{t.shape}")
    ok = np.isfinite(z) & np.isfinite(t)
    z, t = z[ok], t[ok]
    span = float(t.max() - t.min()) if t.size else 0.0
    if t.size < 3 or span <= 0:
        return GateResult("depth_drift", "pass", 0.0, p.max_drift_mm, "too few frames to measure a drift")
    slope = float(np.polyfit(t - t.mean(), z, 1)[0])
    change = abs(slope) * span
    rate = abs(slope) * 60.0
    # Within a short recording a rate cannot be resolved above the noise: judge it by the change.
    limit_rate = p.max_drift_mm_per_min if span >= 60.0 else math.inf
    failed = change > p.max_drift_mm or rate > limit_rate
    msg = (f"board depth drifts {rate:.3f} mm/min ({change:.2f} mm over {span:.1f} s)" if span >= 60.0
           else f"board depth changes {change:.2f} mm over {span:.1f} s")
    if failed:
        msg += (": the sensor has not warmed up (an Azure Kinect needs 40-50 minutes after power-on, a Kinect v2 "
                "about 30) or the board or camera moves: wait, then rerun the session (it resumes)")
    return GateResult("depth_drift", _status(not failed), rate if span >= 60.0 else change,
                      p.max_drift_mm_per_min if span >= 60.0 else p.max_drift_mm, msg)


def median_depths(depth_mm: ArrayLike, mask: ArrayLike) -> F64:
    """Median valid depth of the board in each frame, shape ``(N,)`` (NaN where none)."""
    d = _image(depth_mm, "depth_mm", 3)
    m = np.asarray(mask, dtype=bool)
    out = np.full(d.shape[0], np.nan)
    for k in range(d.shape[0]):
        v = d[k][m]
        v = v[np.isfinite(v) & (v > 0)]
        if v.size:
            out[k] = float(np.median(v))
    return out


def object_present(
    ref_depth_mm: ArrayLike,
    obj_depth_mm: ArrayLike,
    ref_white_ir: ArrayLike,
    obj_white_ir: ArrayLike,
    mask: ArrayLike,
    params: GateParams | None = None,
) -> GateResult:
    """The object changes part of the board's view, and nothing else moved.

    A board pixel (reference mask) changed when its median depth moved by more
    than ``change_mm`` or its white IR by more than ``change_ir_rel``. The
    unchanged ones must keep their depth (median change within ``max_shift_mm``).
    """
    p = params or GateParams()
    m = np.asarray(mask, dtype=bool)

    zr = _median_valid(_image(ref_depth_mm, "ref_depth_mm", 3))
    zo = _median_valid(_image(obj_depth_mm, "obj_depth_mm", 3))
    wr, wo = _image(ref_white_ir, "ref_white_ir", 2), _image(obj_white_ir, "obj_white_ir", 2)
    n = int(m.sum())
    if n == 0:
        return GateResult("object_present", "fail", math.nan, p.min_object_fraction,
                          "no board pixels to compare: see nir_modulation")
    both = np.isfinite(zr) & np.isfinite(zo)
    dz = np.where(both, zo - zr, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        dir_ = np.abs(wo - wr) / np.maximum(wr, 1e-9)
    changed = m & ((np.isfinite(zr) != np.isfinite(zo)) | (np.abs(np.nan_to_num(dz)) > p.change_mm)
                   | (dir_ > p.change_ir_rel))
    frac = float(changed.sum() / n)
    steady = m & both & ~changed
    shift = float(np.median(dz[steady])) if steady.any() else math.nan
    if frac < p.min_object_fraction:
        return GateResult(
            "object_present", "fail", frac, p.min_object_fraction,
            f"only {100 * frac:.2f}% of the board looks different with the object: the object is not in view; "
            "put it between the camera and the board, inside the board's outline",
        )
    if not abs(shift) <= p.max_shift_mm:
        return GateResult(
            "object_present", "fail", shift, p.max_shift_mm,
            f"the board's depth away from the object changed by {shift:+.2f} mm between the reference and the "
            "object condition: the board or the camera was moved (or bumped) while the object was placed; "
            "fix both and rerun the position",
        )
    return GateResult("object_present", "pass", frac, p.min_object_fraction,
                      f"object seen on {100 * frac:.1f}% of the board; the rest moved {shift:+.2f} mm")
