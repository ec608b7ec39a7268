"""Front-surface markers: detection from the pattern-independent IR, unmixing of their paths, the range estimator.

Closed forms on synthetic maps, then the detection on a small simulated
capture with markers and on the same scene without them.
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from scipy import ndimage

from glassgauge.camera import Intrinsics
from glassgauge.errors import GlassgaugeError
from glassgauge.metrics import coverage
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.pipeline import MeasureParams, measure
from glassgauge.reconstruct import SolverParams, detect_markers, light_paths_from_capture
from glassgauge.reconstruct.cues import DistanceCue, MarkerCue, _marker_range
from glassgauge.reconstruct.opaque import unmix_marker_paths
from glassgauge.reconstruct.solver_default import _determination, _Front
from glassgauge.simulate import SensorSpec, builtin_scene, simulate_capture
from glassgauge.simulate.mount import MarkerSpec

H, W = 60, 80
CAMERA = Intrinsics(width=128, height=106, fx=150.0, fy=150.0, cx=63.5, cy=52.5)
D_GLASS, D_MARKER, D_REF = 880.0, 654.0, 860.0
WHITE, RATIO = 5000.0, 10.0  # board through the glass: white level and white/black ratio


def _scene(beta_edge: float = 0.3):
    """Glass seen against a board, with a 4 x 4 marker whose edge pixels mix in ``beta_edge`` of the board.

    A pixel with board share ``beta`` of amplitude ``A``: ``I_w = A``,
    ``I_b = (1 - beta) A + beta A / RATIO``, ``D = (1 - beta) D_m + beta D_g``.
    """
    glass = np.zeros((H, W), bool)
    glass[10:50, 10:70] = True
    beta = np.ones((H, W))
    beta[24:28, 30:34] = beta_edge
    beta[25:27, 31:33] = 0.0
    amp = np.full((H, W), WHITE)
    amp[24:28, 30:34] = 9000.0
    ir_w = amp
    ir_b = (1.0 - beta) * amp + beta * amp / RATIO
    path = (1.0 - beta) * D_MARKER + beta * D_GLASS
    ref = np.full((H, W), D_REF)
    marker = beta < 1.0
    return path, ref, glass & ~marker, ir_w, ir_b, marker


def test_unmixing_recovers_the_marker_path_and_covers_its_correction():
    path, _, glass, ir_w, ir_b, marker = _scene()
    sigma = np.full((H, W), 0.2)
    d_m, s_m = unmix_marker_paths(path, sigma, marker, glass, ir_w, ir_b)
    np.testing.assert_allclose(d_m[marker], D_MARKER, atol=1e-9)
    # The uncertainty holds the whole correction: 0.3 (880 - 654) mm on the edge, the noise in the interior.
    np.testing.assert_allclose(s_m[25:27, 31:33], 0.2)
    np.testing.assert_allclose(s_m[24, 30], np.hypot(0.2, 0.3 * (D_GLASS - D_MARKER)))
    np.testing.assert_array_equal(d_m[~marker], path[~marker])
    # A pixel mostly board is not unmixed.
    path2, _, glass2, ir_w2, ir_b2, marker2 = _scene(beta_edge=0.8)
    d2, _ = unmix_marker_paths(path2, sigma, marker2, glass2, ir_w2, ir_b2)
    assert np.isnan(d2[24, 30]) and np.isfinite(d2[25, 31])
    with pytest.raises(GlassgaugeError, match="shape"):
        unmix_marker_paths(path, sigma[:-1], marker, glass, ir_w, ir_b)


def test_detect_markers_needs_a_return_that_ignores_the_board_pattern():
    path, ref, glass, ir_w, ir_b, marker = _scene()
    found = detect_markers(path, ref, glass, ir_white=ir_w, ir_black=ir_b)
    np.testing.assert_array_equal(found, marker & (path < ref - 30.0))
    assert found[25, 31]
    # A near blob whose IR follows the pattern like the glass (a reflection of the board, not a sticker).
    ir_b_pattern = ir_b.copy()
    ir_b_pattern[marker] = ir_w[marker] / RATIO
    assert not detect_markers(path, ref, glass, ir_white=ir_w, ir_black=ir_b_pattern).any()
    # Next to saturated glare (the camera's light mirrored by the front surface) nothing is a marker.
    glare = np.zeros((H, W), bool)
    glare[22, 30:34] = True
    assert not detect_markers(path, ref, glass, ir_white=ir_w, ir_black=ir_b, exclude=glare).any()
    # Off the glass (no object within 12 pixels around it) nothing is a marker.
    assert not detect_markers(path, ref, np.zeros((H, W), bool), ir_white=ir_w, ir_black=ir_b).any()
    with pytest.raises(GlassgaugeError, match="ir_white"):
        detect_markers(path, ref, glass, ir_white=ir_w)


def test_marker_range_is_the_weighted_mean_of_its_interior():
    rows, cols = np.nonzero(np.ones((4, 4), bool))
    sigma = np.full(16, 30.0)
    inner = ((rows == 1) | (rows == 2)) & ((cols == 1) | (cols == 2))
    sigma[inner] = [0.2, 0.3, 0.25, 0.35]
    path = np.where(inner, 654.0, 600.0)  # the edge is far off: it must not count
    est = _marker_range(path, sigma, rows, cols)
    assert est is not None
    rng, u, centre = est
    assert rng == pytest.approx(654.0)
    w = 1.0 / sigma[inner] ** 2
    # Not averaged down: the interior's typical sigma.
    assert u == pytest.approx(np.sqrt(4.0 / w.sum()))
    assert centre == pytest.approx((float(np.sum(w * rows[inner]) / w.sum()), float(np.sum(w * cols[inner]) / w.sum())))
    # Disagreeing interior pixels: the scatter is the uncertainty.
    path2 = path.copy()
    path2[inner] += [-2.0, 2.0, 2.0, -2.0]
    est2 = _marker_range(path2, np.where(inner, 0.2, 30.0), rows, cols)
    assert est2 is not None and est2[1] == pytest.approx(2.0)
    assert _marker_range(np.full(16, np.nan), sigma, rows, cols) is None


def test_marker_thickness_is_validated():
    with pytest.raises(GlassgaugeError, match="marker_thickness_mm"):
        SolverParams(marker_thickness_mm=-0.1)


@cache
def _plate_capture(with_markers: bool):
    """plate30 on a 128 x 106 camera (5 frames) with 20 mm markers (about 4.6 pixels): one interior pixel each."""
    scene = replace(
        builtin_scene("plate30_nomount"),
        sensor=SensorSpec(intrinsics=CAMERA, supersample=1, lens_blur_sigma_px=0.5),
        board=BoardPatternSpec(bits_x=6, bits_y=6, phase_steps=4),
        n_frames=5,
    )
    if with_markers:
        spec = MarkerSpec(xy_mm=scene.object.default_marker_xy_mm(20.0), size_mm=20.0)
        scene = replace(scene, markers=spec)
    return simulate_capture(scene, seed=3)


@pytest.mark.parametrize("with_markers", [True, False])
def test_markers_found_on_a_simulated_plate_and_none_without(with_markers):
    cap = _plate_capture(with_markers)
    lp = light_paths_from_capture(cap)
    if not with_markers:
        assert lp.markers is None
        return
    truth = cap.ground_truth.masks["marker"]
    assert lp.markers is not None
    labels, n = ndimage.label(lp.markers)
    assert n == ndimage.label(truth)[1] == 4
    # Each found blob holds a true marker; its best pixels read the marker's range within their uncertainty.
    for k in range(1, n + 1):
        blob = labels == k
        assert (blob & truth).any()
        rows, cols = np.nonzero(blob)
        est = _marker_range(lp.path_mm[blob], lp.sigma_path_mm[blob], rows, cols)
        assert est is not None
        r, c = (round(x) for x in est[2])
        assert abs(est[0] - cap.ground_truth.path_mm[0][r, c]) <= 3.0 * est[1]


def test_markers_place_a_simulated_plate_and_the_interval_covers_the_truth():
    cap = _plate_capture(True)
    m = measure(cap, MeasureParams())
    assert m.position_source == "markers"
    # 20 mm markers hold unmixed pixels: the cue is a few mm at most, and it is in the budget.
    assert m.position_std_mm is not None and 0.2 < m.position_std_mm < 5.0
    truth = cap.ground_truth
    region = truth.masks["object"] & m.valid
    assert region.sum() > 200
    assert coverage(m.thickness_mm, truth.thickness_mm, m.uncertainty_mm, 0.95, mask=region) >= 0.9


def test_an_unsettled_marker_solve_of_a_measured_exit_is_not_determined():
    """Markers hold a curved front at a few points; unsettled, its thickness is not claimed (a distance's is)."""
    valid = np.ones((4, 5), dtype=bool)
    pos_sigma = np.full(valid.shape, 0.01)
    params = SolverParams()
    for converged in (True, False):
        front = _Front(s=np.full(valid.shape, 650.0), iterations=8, converged=converged, position_std_mm=0.3,
                       bounded=False)
        markers = _determination(front, MarkerCue(), "measured", pos_sigma, valid, params)
        distance = _determination(front, DistanceCue(distance_mm=650.0), "measured", pos_sigma, valid, params)
        parallel = _determination(front, MarkerCue(), "parallel", pos_sigma, valid, params)
        assert markers[3] is converged and distance[3] and parallel[3]
        assert converged or "did not settle" in markers[4]
