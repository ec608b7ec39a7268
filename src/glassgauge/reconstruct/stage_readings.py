"""The stage readings as a constraint on the separation of the board planes (docs/sensor-errors.md).

The translation stage moves the board along its normal without turning it,
so the board planes fitted to the reference recordings of positions ``1`` and
``k``, ``n . X = c``, must be parallel and satisfy ``c_k - c_1 = |s_k - s_1|``
for the readings ``s``. A discrepancy (a drift between the reference
recordings, which is a path offset that may vary across the image, wiggling at
the two distances, or a reading that is off: the data cannot tell them apart)
tilts every exit direction. Every path of position ``k`` is shifted by the
field ``a + b x_u + c y_u`` (normalised image coordinates) that brings its
plane, in least squares, onto ``n_1 . X = c_1 + |s_k - s_1|``: the offset
``e_k`` and the relative turn of the planes together (a drift's tilt across
the image reads as a turn; before 2026-12-17 only the offset was taken out,
and the realistic preset's 0.5 mm drift tilt left the far plane turned by
0.26 mrad). What is left is the readings' stated standard uncertainty
(:func:`stage_std_mm`), a real turn of the stage between readings (its pitch
and yaw, :data:`DEFAULT_STAGE_TURN_MRAD`), which the correction would take
for a drift, and the plane fits' standard errors.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from glassgauge.capture import CaptureSet
from glassgauge.patterns.board import fit_plane_robust
from glassgauge.reconstruct.recordings import RecordingPaths, fit_difference_plane
from glassgauge.validation import number_in_range

if TYPE_CHECKING:
    from glassgauge.reconstruct.corrections import CorrectionParams, CorrectionReport

__all__ = [
    "DEFAULT_STAGE_STD_MM",
    "DEFAULT_STAGE_TURN_MRAD",
    "check_stage_std_mm",
    "correct_stage",
    "reference_planes",
    "stage_std_mm",
]

F64 = NDArray[np.float64]


#: Standard uncertainty of a stage reading when neither the caller nor the capture states one, mm.
DEFAULT_STAGE_STD_MM = 0.02

#: Standard uncertainty of the board's turn between stage readings (a linear stage's pitch and yaw), mrad.
DEFAULT_STAGE_TURN_MRAD = 0.05


def check_stage_std_mm(value: object, name: str) -> float:
    """``value`` as a stage reading's standard uncertainty: a finite number of mm in 0..50."""
    return number_in_range(value, name, 0.0, 50.0, expected="a standard uncertainty of 0-50 mm")


def stage_std_mm(capture: CaptureSet, params: CorrectionParams) -> float:
    """The stage readings' standard uncertainty: the caller's, else the capture's record, else the default, mm."""
    if params.stage_sigma_mm is not None:
        return float(params.stage_sigma_mm)
    recorded = capture.metadata.get("stage_std_mm")
    if recorded is None:
        return DEFAULT_STAGE_STD_MM
    return check_stage_std_mm(recorded, "metadata.stage_std_mm")


def reference_planes(work: RecordingPaths) -> list[tuple[F64, float, float]]:
    """Robust board plane ``(normal, offset, offset's standard error)`` of every reference recording."""
    planes: list[tuple[F64, float, float]] = []
    for k in range(len(work.positions)):
        path = work.mean(k, "reference")
        ok = np.isfinite(path)
        if ok.sum() < 100:
            return []
        pts = path[ok, None] * work.rays[ok]
        # The robust fit on every 4th point finds the inliers; one total least squares on all of them refines it.
        normal, d_mm, w_fit = fit_plane_robust(pts[::4], n_trials=50)
        res = pts @ normal - d_mm
        scale = 1.4826 * float(np.median(np.abs(res[::4][w_fit > 0]))) + 1e-9
        inl = pts[np.abs(res) <= 3.0 * scale]
        centre = inl.mean(axis=0)
        normal = np.linalg.svd(np.cov((inl - centre).T))[0][:, 2]
        normal = normal if normal[2] >= 0 else -normal
        d_mm = float(normal @ centre)
        res = inl @ normal - d_mm
        planes.append((normal, d_mm, float(np.std(res) / math.sqrt(max(len(inl), 1)))))
    return planes


def correct_stage(work: RecordingPaths, params: CorrectionParams, report: CorrectionReport) -> None:
    """The stage readings fix the board planes' separation (module docstring); ``report`` updated in place."""
    positions = work.positions
    stages = [pos.stage_mm for pos in positions]
    stage_resid = 0.0
    planes = reference_planes(work) if all(s is not None for s in stages) else []
    if not planes:
        report.notes.append("stage readings missing; board-plane separation not constrained")
    offsets2 = []
    for k in range(1, len(planes)):
        (n1, c1, s1), (nk, ck, sk) = planes[0], planes[k]
        angle = math.degrees(math.acos(min(1.0, abs(float(nk @ n1)))))
        if angle > 2.0:
            report.notes.append(
                f"{positions[k].name}: board plane turned {angle:.1f} deg against position 1; "
                "stage constraint not applied"
            )
            continue
        # fit_plane_robust orients every normal with n_z >= 0: the offsets compare directly.
        measured = ck - c1
        offset = measured - math.copysign(abs(float(stages[k] or 0.0) - float(stages[0] or 0.0)), measured)
        report.stage_offset_mm[positions[k].name] = offset
        # A real turn of the stage (axis unknown) moves the plane by about its RMS lever over the board.
        turn_mm = 1e-3 * DEFAULT_STAGE_TURN_MRAD * _board_lever_mm(work, k)
        sig = math.sqrt(2.0 * float(params.stage_sigma_mm or 0.0) ** 2 + s1**2 + sk**2 + turn_mm**2)
        offsets2.append(sig**2 if params.stage else offset**2 + sig**2)
        report.stage_turn_mrad[positions[k].name] = 1e3 * math.radians(angle)
        if params.stage:
            shift = _parallel_shift(work, k, (nk, ck), (n1, ck - offset))
            work.add_shift(k, "reference", shift)
            work.add_shift(k, "object", shift)
    stage_resid = math.sqrt(max(offsets2)) if offsets2 else 0.0
    report.applied["stage"] = params.stage and bool(report.stage_offset_mm)
    report.stage_sigma_mm = stage_resid
    report.residual_path_mm["stage"] = stage_resid


def _parallel_shift(
    work: RecordingPaths, k: int, measured: tuple[F64, float], target: tuple[F64, float], window_mm: float = 20.0
) -> F64:
    """Path shift ``a + b x_u + c y_u`` (H, W) that brings recording ``k``'s reference onto the ``target`` plane.

    A drift is a path offset of the recording (varying slowly across the
    image), so the shift is fitted along the rays, in least squares over the
    board's pixels: within ``window_mm`` of the ``measured`` plane ``(n, c)``
    (what lies beside the board stays out), then within 3 robust sigmas of
    the fit (:func:`~glassgauge.reconstruct.recordings.fit_difference_plane`,
    the drift's plane fit). On a plane ``d* = c / (n . V)``, for a small turn and offset the
    field is linear in the image coordinates to well below the noise.
    """
    path = work.mean(k, "reference")
    with np.errstate(invalid="ignore", divide="ignore"):
        on_board = np.abs(path * (work.rays @ measured[0]) - measured[1]) <= window_mm
        need = target[1] / (work.rays @ target[0]) - path
    ok = np.isfinite(need) & on_board
    if ok.sum() < 100:
        return np.zeros(path.shape)
    coef = fit_difference_plane(need, ok, work.x_u, work.y_u, clip=3.0)[0]
    return np.asarray(coef[0] + coef[1] * work.x_u + coef[2] * work.y_u, dtype=np.float64)


def _board_lever_mm(work: RecordingPaths, k: int) -> float:
    """RMS distance of recording ``k``'s reference points from their centroid, mm (a turn's lever)."""
    path = work.mean(k, "reference")
    ok = np.isfinite(path)
    if not ok.any():
        return 0.0
    pts = path[ok, None] * work.rays[ok]
    return float(np.sqrt(np.mean(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1))))
