"""Corrections of a real sensor's systematic depth errors from the capture itself (docs/sensor-errors.md).

The thickness comes from the difference between the object recording and the
reference recordings, so any distance error that differs between recordings
enters it directly (about 2 mm of thickness per mm of path for glass). Three
things in an ordinary capture expose such errors:

1. **Drift and common-mode offset** (warm-up, temperature): the board pixels
   seen *directly*, outside the object and its mount, are the same board
   point in the reference and the object recording of one position. Their
   path difference ``Delta = D_obj - D_ref`` is the recording's error; a
   plane ``Delta = c0 + c1 x_u + c2 y_u`` (normalised image coordinates) is
   fitted robustly and subtracted from every object frame. Direct pixels are
   found without any depth threshold: the white-board IR is the same in both
   recordings there (ratio within ``ir_ratio_tol`` of 1; through glass it is
   the two-way Fresnel transmission, about 0.85-0.92).
2. **The stage reading** ``stage_mm`` fixes the separation of the board
   planes (the stage moves the board along its normal): the fitted plane of
   position ``k``, ``n . X = c_k``, must satisfy
   ``c_k - c_1 = |s_k - s_1|``. A discrepancy ``e_k`` (drift between the
   reference recordings, wiggling at the two distances) shifts one board
   plane against the other and tilts every exit direction, which the solver's
   exit-model test then takes for a wedge. Every path of position ``k``
   (reference and object) is shifted by ``-e_k / median(n . V1)``, which
   moves its plane by ``-e_k`` on average (a drift is a path offset common to
   the recording, not a translation of the plane).
3. **A depth-correction curve** (``glassgauge calibrate-depth``, wiggling)
   ``D <- D - w(D)`` is applied to every frame first, when the capture
   references one (``metadata["depth_correction"]``) or the caller gives one.

:func:`correct_capture` returns the corrected capture (depth frames changed,
nothing else) and a :class:`CorrectionReport` with what was estimated, the
standard uncertainty left after each correction (path mm), and the size of
each error when the correction is switched off (so that the uncertainty
budget stays honest before correction too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.camera import ray_norm_factor
from glassgauge.capture import CaptureSet, Condition, depth_to_path_mm
from glassgauge.errors import GlassgaugeError
from glassgauge.reconstruct.depth_curve import DepthCurve, read_depth_curve
from glassgauge.reconstruct.multipath_model import curve_wiggle_mm
from glassgauge.reconstruct.recordings import RecordingPaths, fit_difference_plane, shift_condition
from glassgauge.reconstruct.stage_readings import (
    DEFAULT_STAGE_STD_MM,
    check_stage_std_mm,
    correct_stage,
    stage_std_mm,
)

__all__ = [
    "DEFAULT_STAGE_STD_MM",
    "CorrectionParams",
    "CorrectionReport",
    "correct_capture",
    "direct_board_mask",
    "drift_offset_sigma_mm",
    "fit_difference_plane",
    "stage_std_mm",
]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]
Mask = NDArray[np.bool_]

@dataclass(frozen=True)
class CorrectionParams:
    """What :func:`correct_capture` corrects.

    Parameters
    ----------
    drift : bool
        Subtract the object-minus-reference plane of the directly seen board.
    stage : bool
        Constrain the board planes' separation to the stage readings.
    amplitude : bool
        Correct the amplitude-related offset where the reference has a
        dark-pattern depth (``Condition.depth_dark_mm``).
    multipath : bool
        Fit and remove the board-glass multipath (``reconstruct.multipath``)
        where the object's position is determined.
    reference_residual : bool
        Subtract from the object recording the reference's smoothed per-pixel
        departure from its own fitted board plane (common path offset,
        fixed-pattern errors): the object path then agrees with the plane
        the board points lie on.
    residual_sigma_px : float
        Gaussian smoothing of that departure, pixels of a 256 px wide image
        (scaled with the width; keeps the reference's noise out).
    depth_curve : DepthCurve, str, Path or None
        Depth-correction curve (or its file); None: the one the capture's
        metadata references, if any.
    use_capture_curve : bool
        Honour ``metadata["depth_correction"]`` when ``depth_curve`` is None.
    stage_sigma_mm : float or None
        Standard uncertainty of a stage reading, mm. None: the capture's
        ``metadata.stage_std_mm`` where it records one, else
        :data:`DEFAULT_STAGE_STD_MM` (a motorised stage's reading). A reading
        that is off by more than this tilts every exit direction, so state a
        manual rail's real accuracy.
    wiggle_slope_prior : float
        Standard uncertainty of the wiggling slope ``dw/dd`` assumed when no
        depth curve is applied (dimensionless, budget term
        ``wiggle_uncalibrated``; 0: none stated).
    ir_ratio_tol : float
        Direct board pixels: white IR ratio object/reference within ``1 +- tol``.
    min_direct_px : int
        Fewest direct board pixels for the drift plane.
    multipath_max_strength : float or None
        Ceiling of the board-glass return's strength where the object's
        position is not determined (``reconstruct.multipath_profile``); None:
        the glass's hemispherical reflectance (about 0.09). A retroreflective
        board or a measured bound justifies less.
    """

    drift: bool = True
    stage: bool = True
    depth_curve: DepthCurve | str | Path | None = None
    use_capture_curve: bool = True
    amplitude: bool = True
    multipath: bool = True
    reference_residual: bool = True
    residual_sigma_px: float = 8.0
    stage_sigma_mm: float | None = None
    wiggle_slope_prior: float = 0.0
    ir_ratio_tol: float = 0.04
    min_direct_px: int = 200
    multipath_max_strength: float | None = None

    def __post_init__(self) -> None:
        for name in ("drift", "stage", "amplitude", "multipath", "reference_residual", "use_capture_curve"):
            if not isinstance(getattr(self, name), bool):
                raise GlassgaugeError(f"CorrectionParams.{name}: expected true or false, got {getattr(self, name)!r}")
        if self.stage_sigma_mm is not None:
            check_stage_std_mm(self.stage_sigma_mm, "CorrectionParams.stage_sigma_mm")
        if not (math.isfinite(self.wiggle_slope_prior) and 0 <= self.wiggle_slope_prior < 1):
            raise GlassgaugeError(
                f"CorrectionParams.wiggle_slope_prior: expected a value in [0, 1), got {self.wiggle_slope_prior!r}"
            )
        if not (0 < self.ir_ratio_tol < 0.5):
            raise GlassgaugeError(
                f"CorrectionParams.ir_ratio_tol: expected a value in (0, 0.5), got {self.ir_ratio_tol!r}"
            )
        if isinstance(self.min_direct_px, bool) or not isinstance(self.min_direct_px, int) or self.min_direct_px < 10:
            raise GlassgaugeError(
                f"CorrectionParams.min_direct_px: expected an integer >= 10, got {self.min_direct_px!r}"
            )
        cap = self.multipath_max_strength
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int | float) or not 0 < cap < 1):
            raise GlassgaugeError(
                f"CorrectionParams.multipath_max_strength: expected None or a value in (0, 1), got {cap!r}"
            )


@dataclass
class CorrectionReport:
    """What :func:`correct_capture` found and did.

    Attributes
    ----------
    drift_plane_mm : dict
        Per position name, the fitted ``(c0, c1, c2)`` of ``D_obj - D_ref`` (path mm).
    drift_at_object_mm : dict
        Per position, the plane's mean over the object region (path mm).
    drift_sigma_mm : dict
        Per position, the standard uncertainty of that mean after the fit (path mm).
    direct_px : dict
        Per position, direct board pixels used.
    stage_offset_mm : dict
        Per position ``k >= 2``, the measured minus the stage separation, mm
        (before the correction).
    stage_turn_mrad : dict
        Per position ``k >= 2``, the angle between its reference plane and
        position 1's, mrad (before the correction).
    amplitude_slope_mm : dict
        Per position, the fitted slope ``k`` of the amplitude offset
        ``k ln(a_ref / a)``, mm per e-fold (from the dark-pattern depth).
    multipath_disagreement_mm : float
        RMS of the smoothed ``E_K - E_1`` over the object (excess path at the
        last minus the first position), mm.
    multipath_strength : float
        Estimated relative amplitude of the board-glass second return (the
        value applied, ``r >= 0``).
    multipath_strength_sigma : float
        Its standard uncertainty.
    multipath_model : str
        The strength field the fit chose (``constant`` or ``linear``; ``profile``
        where the position was not determined and the gap was profiled; "" if
        not fitted).
    reference_residual_mm : dict
        Per position, RMS of the reference's smoothed departure from its board plane, mm.
    stage_sigma_mm : float
        Standard uncertainty of the board planes' separation left (after the
        correction: stage reading and plane fits; without it: the offset itself).
    curve : str
        The depth-correction curve applied ("" if none).
    curve_sigma_mm : float
        Its stated residual, path mm.
    depth_curve : DepthCurve or None
        The curve itself (the multipath model wiggles both returns with it); not in :meth:`to_dict`.
    residual_path_mm : dict
        Term -> standard uncertainty of the object path relative to the
        board (mm) that is left after what was corrected (the measured error
        itself where a correction was off).
    first_position_gain : float
        Factor on the errors of position 1 alone (its drift fit, the depth
        curve's error in its excess) in the budget: an applied multipath
        return reads them in ``m`` as well and adds ``L`` times each, ``L =
        RMS G(t_1) / mean dG``, with the same sign; ``u(r)`` holds the
        ``L^2`` part, this the cross term: ``sqrt(1 + 2 L)`` (1 where no
        return is applied).
    applied : dict
        Which corrections were applied.
    notes : list of str
    """

    drift_plane_mm: dict[str, list[float]] = field(default_factory=dict)
    drift_at_object_mm: dict[str, float] = field(default_factory=dict)
    drift_sigma_mm: dict[str, float] = field(default_factory=dict)
    direct_px: dict[str, int] = field(default_factory=dict)
    stage_offset_mm: dict[str, float] = field(default_factory=dict)
    stage_turn_mrad: dict[str, float] = field(default_factory=dict)
    stage_sigma_mm: float = 0.0
    reference_residual_mm: dict[str, float] = field(default_factory=dict)
    amplitude_slope_mm: dict[str, float] = field(default_factory=dict)
    multipath_disagreement_mm: float = 0.0
    multipath_strength: float = 0.0
    multipath_strength_sigma: float = 0.0
    multipath_model: str = ""
    curve: str = ""
    curve_sigma_mm: float = 0.0
    residual_path_mm: dict[str, float] = field(default_factory=dict)
    first_position_gain: float = 1.0
    applied: dict[str, bool] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    depth_curve: DepthCurve | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form (the curve by its ``curve`` and ``curve_sigma_mm``)."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__ if name != "depth_curve"}


def direct_board_mask(
    ir_object: F64, ir_reference: F64, path_object: F64, path_reference: F64, *, tol: float = 0.04, erode_px: int = 2
) -> Mask:
    """Pixels that see the bare board in both recordings of one position.

    The white-board IR is unchanged there (``|I_obj / I_ref - 1| <= tol``);
    through glass it falls by the two-way Fresnel transmission, on the mount
    and in specular spots it differs entirely. The mask is eroded by
    ``erode_px`` so that pixels beside the object's outline (mixed returns)
    stay out.

    Parameters
    ----------
    ir_object, ir_reference : ndarray, shape (H, W)
        White-board IR images of the object and the reference recording.
    path_object, path_reference : ndarray, shape (H, W)
        Averaged path lengths, mm (NaN invalid).
    tol : float
        Allowed relative IR change.
    erode_px : int
        Erosion, pixels.

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.asarray(ir_object, dtype=np.float64) / np.asarray(ir_reference, dtype=np.float64)
        ok = np.isfinite(ratio) & (np.abs(ratio - 1.0) <= tol)
    ok &= np.isfinite(path_object) & np.isfinite(path_reference)
    if erode_px > 0 and ok.any():
        ok = ndimage.binary_erosion(ok, structure=np.ones((3, 3), bool), iterations=erode_px)
    return np.asarray(ok, dtype=bool)


def _amplitude_slope(work: RecordingPaths, k: int) -> tuple[float, float] | None:
    """Slope ``k`` of the offset ``k ln(a_ref / a)`` from a reference's dark-pattern depth, and its sigma, mm."""
    names = work.capture.board.pattern_names()
    if work.positions[k].reference.depth_dark_mm is None or "white" not in names or "black" not in names:
        return None
    ref = work.positions[k].reference
    white_ir = np.asarray(ref.ir[names.index("white")], dtype=np.float64)
    black_ir = np.asarray(ref.ir[names.index("black")], dtype=np.float64)
    dark, white = work.mean(k, "dark"), work.mean(k, "reference")
    with np.errstate(invalid="ignore", divide="ignore"):
        log_ratio = np.log(white_ir / black_ir)
        ok = np.isfinite(dark) & np.isfinite(white) & np.isfinite(log_ratio) & (log_ratio > 0.5)
    if ok.sum() < 100:
        return None
    per_px = (dark[ok] - white[ok]) / log_ratio[ok]
    k_mm = float(np.median(per_px))
    spread = 1.4826 * float(np.median(np.abs(per_px - k_mm)))
    return k_mm, 1.253 * spread / math.sqrt(ok.sum())


def _resolve_curve(capture: CaptureSet, params: CorrectionParams, base_dir: Path | None) -> DepthCurve | None:
    curve = params.depth_curve
    if curve is None and params.use_capture_curve:
        ref = capture.metadata.get("depth_correction")
        if isinstance(ref, str) and ref:
            curve = Path(ref) if Path(ref).is_absolute() or base_dir is None else base_dir / ref
    if curve is None or isinstance(curve, DepthCurve):
        return curve
    return read_depth_curve(curve)


def _apply_curve(capture: CaptureSet, curve: DepthCurve, to_depth: F64) -> CaptureSet:
    """Every depth frame (dark-pattern frames too) corrected as ``d - w(d)``."""
    sensor = capture.sensor
    linear = sensor.baseline_corrected or sensor.emitter_baseline_mm == 0.0

    def shift(stack: F32) -> F64:
        # Without an emitter offset the path is the depth times a per-pixel factor (no undistortion per stack).
        with np.errstate(invalid="ignore"):
            path = np.where(stack > 0, stack * to_depth, np.nan) if linear else depth_to_path_mm(stack, sensor)
        return np.nan_to_num(-curve.correction_mm(path))

    def corrected(cond: Condition) -> Condition:
        dark = None if cond.depth_dark_mm is None else shift(cond.depth_dark_mm)
        return shift_condition(cond, shift(cond.depth_mm), to_depth, dark)

    new = [replace(pos, reference=corrected(pos.reference), object=corrected(pos.object)) for pos in capture.positions]
    return replace(capture, positions=new)


def _log_ratio(numerator: F64, denominator: F64) -> F64:
    """``ln(numerator / denominator)``, 0 where it is not finite or beyond 1.5 (not the same surface)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.log(numerator / denominator)
    return np.where(np.isfinite(ratio) & (np.abs(ratio) < 1.5), ratio, 0.0)


def _board_level(work: RecordingPaths, k: int, ir_white: F64) -> float:
    """Median white IR of the board in position ``k``'s reference (white over black above e^0.5)."""
    names = work.capture.board.pattern_names()
    black = np.asarray(work.positions[k].reference.ir[names.index("black")], dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        board = np.isfinite(ir_white) & (np.log(ir_white / black) > 0.5)
    return float(np.median(ir_white[board])) if board.any() else float(np.nanmedian(ir_white))


def _correct_amplitude(work: RecordingPaths, params: CorrectionParams, report: CorrectionReport) -> None:
    """Amplitude-related offset: the slope per e-fold from the dark-pattern depth, the amplitude change from the IR.

    Every recording is brought to one amplitude ``I0`` (the median white IR
    of the first reference's board): the reference by ``-k ln(I0 / I_ref)``, the
    object by that and ``-k ln(I_ref / I_obj)``. The reference's own offset
    varies over the board with the light's fall-off and between the board
    distances; left in, it bends the board plane and reads as a range slope
    (wiggling) and as a stage offset.
    """
    amp_resid = 0.0
    level = None
    for k, pos in enumerate(work.positions):
        slope = _amplitude_slope(work, k)
        if slope is None:
            continue
        k_mm, k_sigma = slope
        report.amplitude_slope_mm[pos.name] = k_mm
        ir_o, ir_r = work.white(k, "object"), work.white(k, "reference")
        if ir_o is None or ir_r is None:
            continue
        if level is None:
            level = _board_level(work, k, ir_r)
        log_ratio = _log_ratio(ir_r, ir_o)
        if k == 0:
            glass = np.abs(log_ratio) > 2 * params.ir_ratio_tol
            typical = float(np.median(np.abs(log_ratio[glass]))) if glass.any() else 0.0
            amp_resid = k_sigma * typical if params.amplitude else abs(k_mm) * typical
        if params.amplitude:
            common = -k_mm * _log_ratio(np.full(ir_r.shape, level), ir_r)
            work.add_shift(k, "reference", common)
            work.add_shift(k, "object", common - k_mm * log_ratio)
    if not report.amplitude_slope_mm:
        report.notes.append("no dark-pattern depth: the amplitude-related offset is neither corrected nor assessed")
    report.applied["amplitude"] = params.amplitude and bool(report.amplitude_slope_mm)
    report.residual_path_mm["amplitude"] = amp_resid


def _sector_jackknife(coef: F64, inliers: Mask, diff: F64, work: RecordingPaths, g: F64, n_sectors: int = 8) -> float:
    """Block-jackknife standard error of the drift plane at the object, sectors of direct pixels about it.

    Neighbouring direct pixels share their errors (the board's texture, the
    light through the object's edge), which the fit's own covariance does not
    know; leaving out one angular sector at a time shows it.
    """
    x, y = work.x_u[inliers], work.y_u[inliers]
    angle = np.arctan2(y - g[2], x - g[1])
    sector = np.minimum(((angle + math.pi) / (2 * math.pi) * n_sectors).astype(int), n_sectors - 1)
    values = []
    for s in range(n_sectors):
        keep = sector != s
        if keep.sum() < 10 or keep.all():
            continue
        a = np.stack([np.ones(int(keep.sum())), x[keep], y[keep]], axis=1)
        values.append(float(g @ np.linalg.lstsq(a, diff[inliers][keep], rcond=None)[0]))
    if len(values) < 3:
        return 0.0
    vals = np.asarray(values)
    return float(math.sqrt((len(vals) - 1) / len(vals) * float(np.sum((vals - vals.mean()) ** 2))))


def _as_measured(curve: DepthCurve | None, path_mm: F64) -> F64:
    """The path as measured, ``d_m = p + W(p)``, from one corrected by the curve (``p = d_m - w(d_m)``)."""
    return path_mm if curve is None else path_mm + np.nan_to_num(curve_wiggle_mm(curve, path_mm))


def _reindexed_curve_mm(curve: DepthCurve | None, measured_mm: F64, drift_mm: F64) -> F64:
    """``w(d_m) - w(d_m - delta)``: the curve read where the recording would have measured without its drift, mm.

    The curve is a function of the path the sweep measured; a recording
    that drifted by ``delta`` against its reference was corrected with ``w``
    at the drifted path, ``w' delta`` off (up to 0.02 x 1.7 mm on the
    realistic preset). The drift plane itself is fitted to the measured
    paths' difference, where the board is at one distance in both
    recordings and the curve cancels; fitted to the corrected paths it held
    ``-w' delta`` at the direct pixels' distances, which vary across the
    image, and reached the object extrapolated.
    """
    if curve is None:
        return np.zeros(measured_mm.shape)
    fix = curve.correction_mm(measured_mm) - curve.correction_mm(measured_mm - drift_mm)
    return np.asarray(np.nan_to_num(fix), dtype=np.float64)


def _correct_drift(work: RecordingPaths, params: CorrectionParams, report: CorrectionReport) -> None:
    """Drift / common-mode offset between the object and the reference recording of each position."""
    drift_resid2 = 0.0
    for k, pos in enumerate(work.positions):
        ref_path, obj_path = work.mean(k, "reference"), work.mean(k, "object")
        ir_o, ir_r = work.white(k, "object"), work.white(k, "reference")
        if ir_o is None or ir_r is None:
            report.notes.append(f"{pos.name}: no white IR image; drift not estimated")
            continue
        direct = direct_board_mask(ir_o, ir_r, obj_path, ref_path, tol=params.ir_ratio_tol)
        if direct.sum() < params.min_direct_px:
            report.notes.append(
                f"{pos.name}: only {int(direct.sum())} board pixels seen directly in both recordings; "
                "drift not estimated"
            )
            continue
        curve = report.depth_curve
        # Against the paths as measured: a drift is an offset of the measured path, the curve a function of it.
        raw_obj = _as_measured(curve, obj_path)
        diff = raw_obj - _as_measured(curve, ref_path)
        coef, cov, inliers, count = fit_difference_plane(diff, direct, work.x_u, work.y_u)
        # The object's region: pixels the object changes (IR ratio far from 1) where both have depth.
        with np.errstate(invalid="ignore", divide="ignore"):
            changed = np.isfinite(obj_path) & np.isfinite(ref_path) & (np.abs(ir_o / ir_r - 1.0) > 0.08)
        region = changed if changed.sum() >= 10 else np.isfinite(obj_path)
        g = np.array([1.0, float(np.mean(work.x_u[region])), float(np.mean(work.y_u[region]))])
        at_obj = float(g @ coef)
        sig = max(math.sqrt(max(float(g @ cov @ g), 0.0)), _sector_jackknife(coef, inliers, diff, work, g))
        report.drift_plane_mm[pos.name] = [float(c) for c in coef]
        report.drift_at_object_mm[pos.name] = at_obj
        report.drift_sigma_mm[pos.name] = sig
        report.direct_px[pos.name] = count
        if k == 0:
            drift_resid2 = sig**2 if params.drift else at_obj**2 + sig**2
        if params.drift:
            plane = coef[0] + coef[1] * work.x_u + coef[2] * work.y_u
            work.add_shift(k, "object", _reindexed_curve_mm(curve, raw_obj, plane) - plane)
    report.applied["drift"] = params.drift and bool(report.drift_plane_mm)
    report.residual_path_mm["drift"] = float(np.sqrt(drift_resid2))


def correct_capture(
    capture: CaptureSet, params: CorrectionParams | None = None, *, base_dir: str | Path | None = None
) -> tuple[CaptureSet, CorrectionReport]:
    """Correct the depth frames of a capture for drift, board-plane offsets and wiggling.

    Parameters
    ----------
    capture : CaptureSet
        At least two board positions with reference and object recordings.
    params : CorrectionParams, optional
    base_dir : str or Path, optional
        Directory that a relative ``metadata["depth_correction"]`` is relative
        to (the capture directory); default the working directory.

    Returns
    -------
    (CaptureSet, CorrectionReport)
        The capture with corrected depth frames (everything else shared) and
        the report (module docstring). The report's ``residual_path_mm`` has
        the terms ``depth_curve``, ``amplitude``, ``drift``, ``stage`` and
        ``multipath`` (the disagreement between the positions; the multipath
        fit of the measurement replaces it).
    """
    params = CorrectionParams() if params is None else params
    if not isinstance(capture, CaptureSet):
        raise GlassgaugeError(f"capture: expected a CaptureSet, got {type(capture).__name__}")
    report = CorrectionReport()
    params = replace(params, stage_sigma_mm=stage_std_mm(capture, params))
    curve = _resolve_curve(capture, params, None if base_dir is None else Path(base_dir))
    if curve is not None:
        intr = capture.sensor.intrinsics
        to_depth = ray_norm_factor(intr) if capture.sensor.depth_convention == "z" else np.ones(intr.shape)
        capture = _apply_curve(capture, curve, to_depth)
        report.curve = curve.source or "given"
        report.curve_sigma_mm = float(curve.sigma_mm)
        report.depth_curve = curve
    report.applied["depth_curve"] = curve is not None
    report.residual_path_mm["depth_curve"] = float(curve.sigma_mm) if curve is not None else 0.0
    work = RecordingPaths(capture)
    _correct_amplitude(work, params, report)
    _correct_drift(work, params, report)
    correct_stage(work, params, report)
    # The reference's departure from its own board plane is removed in the light paths
    # (``light_paths_from_capture(reference_residual_sigma_px=...)``), against the calibration's plane.
    report.applied["reference_residual"] = params.reference_residual
    report.residual_path_mm["multipath"] = _multipath_disagreement(work, params, report)
    report.applied["multipath"] = False
    return work.corrected(), report


#: RMS over the gap of the fused distance error per unit relative strength of a second return, mm
#: (sum over the three frequencies of weight x c / (4 pi f) x sin, random phases: about 135 mm).
_MULTIPATH_RMS_PER_UNIT_MM = 135.0


def _multipath_disagreement(work: RecordingPaths, params: CorrectionParams, report: CorrectionReport) -> float:
    """Standard uncertainty of the position-1 path from multipath, from ``E_K - E_1`` over the object, mm.

    ``E_k`` is taken as the object path minus the reference path of the same
    pixel (the board is nearly fronto-parallel, so the exit ray's lateral
    offset changes it by far less than the noise). If the errors at the two
    positions are alike in size and independent in phase, the disagreement's
    variance is twice each one's; the noise of the smoothed maps is taken off.
    """
    last = len(work.positions) - 1
    ir_o, ir_r = work.white(0, "object"), work.white(0, "reference")
    if ir_o is None or ir_r is None:
        return 0.0
    e1 = work.mean(0, "object") - work.mean(0, "reference")
    e2 = work.mean(last, "object") - work.mean(last, "reference")
    with np.errstate(invalid="ignore", divide="ignore"):
        glass = np.isfinite(e1) & np.isfinite(e2) & (np.abs(ir_o / ir_r - 1.0) > 2 * params.ir_ratio_tol) & (e1 > 1.0)
    glass = ndimage.binary_erosion(glass, structure=np.ones((3, 3), bool), iterations=3)
    if glass.sum() < params.min_direct_px:
        return 0.0
    diff = e2 - e1
    med = float(np.median(diff[glass]))
    dev = np.abs(diff - med)
    keep = glass & (dev < 5.0 * 1.4826 * float(np.median(dev[glass])) + 1e-6)
    smooth = _masked_gaussian(np.where(keep, diff, 0.0), keep, params.residual_sigma_px)
    raw = diff[keep] - smooth[keep]
    n_eff = 4.0 * math.pi * params.residual_sigma_px**2
    noise2 = float(np.mean(raw**2)) / n_eff
    power = float(np.mean(smooth[keep] ** 2))
    sigma = math.sqrt(max(power - noise2, 0.0) / 2.0)
    report.multipath_disagreement_mm = float(math.sqrt(power))
    report.multipath_strength = sigma / _MULTIPATH_RMS_PER_UNIT_MM
    return sigma


def _masked_gaussian(values: F64, mask: Mask, sigma_px: float) -> F64:
    """Gaussian mean of ``values`` over ``mask`` (normalised convolution), NaN where no mask pixel is near."""
    if sigma_px <= 0:
        return np.where(mask, values, np.nan)
    num = ndimage.gaussian_filter(np.where(mask, values, 0.0), sigma_px, mode="nearest")
    den = ndimage.gaussian_filter(mask.astype(np.float64), sigma_px, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 1e-3, num / den, np.nan)


def drift_offset_sigma_mm(capture: CaptureSet, report: CorrectionReport) -> float:
    """Standard uncertainty of the offset between the first and last positions' object paths after the drift step.

    The root sum of squares of the two drift fits' standard errors at the
    object (where the drift was not corrected: of the measured drift too);
    0 where a position's drift was not estimated.
    """
    total = 0.0
    applied = bool(report.applied.get("drift"))
    for pos in (capture.positions[0], capture.positions[-1]):
        sig = report.drift_sigma_mm.get(pos.name, 0.0)
        at_obj = 0.0 if applied else report.drift_at_object_mm.get(pos.name, 0.0)
        total += sig**2 + at_obj**2
    return math.sqrt(total)
