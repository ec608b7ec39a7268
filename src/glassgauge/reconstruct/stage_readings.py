"""The stage readings as a constraint on the separation of the board planes (docs/sensor-errors.md).

The translation stage moves the board along its normal, so the board planes
fitted to the reference recordings of positions ``1`` and ``k``, ``n . X = c``,
must satisfy ``c_k - c_1 = |s_k - s_1|`` for the readings ``s``. A discrepancy
``e_k`` (a drift between the reference recordings, wiggling at the two
distances, or a reading that is off: the data cannot tell them apart) tilts
every exit direction; every path of position ``k`` is shifted by
``-e_k / median(n . V1)``, which moves its plane by ``-e_k`` on average. What is
left is the readings' stated standard uncertainty (:func:`stage_std_mm`) and
the plane fits' standard errors.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from glassgauge.capture import CaptureSet
from glassgauge.patterns.board import fit_plane_robust
from glassgauge.reconstruct.recordings import RecordingPaths
from glassgauge.validation import number_in_range

if TYPE_CHECKING:
    from glassgauge.reconstruct.corrections import CorrectionParams, CorrectionReport

__all__ = ["DEFAULT_STAGE_STD_MM", "check_stage_std_mm", "correct_stage", "reference_planes", "stage_std_mm"]

F64 = NDArray[np.float64]


#: Standard uncertainty of a stage reading when neither the caller nor the capture states one, mm.
DEFAULT_STAGE_STD_MM = 0.02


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
        sig = math.sqrt(2.0 * float(params.stage_sigma_mm or 0.0) ** 2 + s1**2 + sk**2)
        offsets2.append(sig**2 if params.stage else offset**2 + sig**2)
        if params.stage:
            # A drift is a path offset common to the recording: one shift of every path that moves the
            # plane by -offset on average (a plane translation would bend it by 1 - cos(ray angle)).
            cos_k = float(np.median((work.rays @ n1)[np.isfinite(work.mean(k, "reference"))]))
            shift = np.full(work.to_depth.shape, -offset / cos_k)
            work.add_shift(k, "reference", shift)
            work.add_shift(k, "object", shift)
    stage_resid = math.sqrt(max(offsets2)) if offsets2 else 0.0
    report.applied["stage"] = params.stage and bool(report.stage_offset_mm)
    report.stage_sigma_mm = stage_resid
    report.residual_path_mm["stage"] = stage_resid
