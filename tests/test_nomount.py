"""A plate seen against the bare board (no mount): rim kept, pixels measured, uncertainty covering (issue 12)."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
from scipy import ndimage

from glassgauge.camera import Intrinsics
from glassgauge.capture import BoardPosition, CaptureSet, Condition
from glassgauge.patching import detect_specular
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.pipeline import MeasureParams, measure
from glassgauge.reconstruct import light_paths_from_capture
from glassgauge.reconstruct.result import SolverParams
from glassgauge.simulate import SensorSpec, builtin_scene, simulate_capture

# A narrow 128 x 106 camera (4.3 mm per pixel at the plate), a coarser board, 5 frames: a few seconds.
SMALL_CAMERA = Intrinsics(width=128, height=106, fx=150.0, fy=150.0, cx=63.5, cy=52.5)


@cache
def nomount_plate(seed: int = 3) -> CaptureSet:
    scene = replace(
        builtin_scene("plate30_nomount"),
        sensor=SensorSpec(intrinsics=SMALL_CAMERA, supersample=1, lens_blur_sigma_px=0.5),
        board=BoardPatternSpec(bits_x=6, bits_y=6, phase_steps=4),
        n_frames=5,
    )
    return simulate_capture(scene, seed=seed)


def _through(capture: CaptureSet) -> np.ndarray:
    """Pixels whose light passes through the plate to the board at both positions."""
    assert capture.ground_truth is not None
    m = capture.ground_truth.masks
    return np.asarray(m["transmitted"] & m["board_near"] & m["board_far"], dtype=bool)


def test_nomount_scene_has_no_mount_and_sees_the_bare_board():
    capture = nomount_plate()
    assert capture.metadata["mount"]["kind"] == "none"
    m = capture.ground_truth.masks
    assert not m["mount"].any()
    # Around the plate the camera sees the board directly.
    ring = ndimage.binary_dilation(m["object"], iterations=3) & ~ndimage.binary_dilation(m["object"])
    assert m["board_near"][ring].mean() > 0.95


def _rough_distance(capture: CaptureSet, off_mm: float) -> SolverParams:
    """A distance cue ``off_mm`` from the true mean front range, stated at 20 mm (a tape measure's guess)."""
    truth = capture.ground_truth
    assert truth is not None
    rng = np.linalg.norm(np.asarray(truth.front_mm), axis=-1)
    obj = np.asarray(truth.masks["object"], dtype=bool) & np.isfinite(rng)
    return SolverParams(position_cue="distance", distance_mm=float(rng[obj].mean()) + off_mm, distance_std_mm=20.0)


def test_nomount_plate_keeps_its_rim_and_is_measured_with_covering_uncertainty():
    capture = nomount_plate()
    truth = capture.ground_truth
    assert truth is not None
    bare = measure(capture, MeasureParams())
    # Nothing fixes the distance, so the board-glass gap is unknown and two board positions cannot
    # exclude a multipath return there: not determined, and the reason says what fixes it.
    assert not bare.thickness_determined
    assert "multipath" in bare.reconstruction.not_determined_reason
    assert "--front-distance-mm" in bare.reconstruction.not_determined_reason
    result = measure(capture, MeasureParams(solver=_rough_distance(capture, 10.0)))
    assert result.thickness_determined
    obj = np.asarray(truth.masks["object"], dtype=bool)
    inside = ndimage.distance_transform_cdt(obj, metric="chessboard")
    rim = obj & (inside >= 3) & (inside <= 6) & ~ndimage.binary_dilation(truth.masks["specular"], iterations=2)
    # The bare board beside the plate is no glare: the holes stage leaves the rim (3-6 px inside) alone.
    assert result.holes[rim].mean() < 0.02
    through = _through(capture)
    ok = through & result.valid
    # Measured on 0.80 of the pixels whose light reaches both boards (0.71 with the former 1.0-ratio test).
    assert ok.sum() >= 0.75 * through.sum()
    err = (result.thickness_mm - truth.thickness_mm)[ok]
    sigma = result.uncertainty_mm[ok]
    coverage = float(np.mean(np.abs(err) <= 1.96 * sigma))
    # Measured with the rough distance: 0.976 / 0.933 / 0.953 (seeds 3 / 4 / 5); issue 12's target: 0.93-0.98.
    assert 0.93 <= coverage <= 1.0
    assert np.sqrt(np.mean(err**2)) < 0.3


def test_noise_free_ir_scaled_to_one_with_unlit_pixels_at_zero():
    """Noise-free IR in 0-1 with what sees no board at exactly 0: decoded, no false glare (issue 12)."""
    scene = replace(
        builtin_scene("plate30_nomount"),
        sensor=SensorSpec(intrinsics=SMALL_CAMERA, supersample=1, lens_blur_sigma_px=0.5),
        board=BoardPatternSpec(bits_x=6, bits_y=6, phase_steps=4),
        n_frames=2,
    ).with_options(noise=False)
    cap = simulate_capture(scene, seed=3)
    positions = []
    for p in cap.positions:
        dark = p.reference.ir[0] < 0.3 * np.median(p.reference.ir[0])
        assert dark.any()
        ref, obj = (
            Condition(c.depth_mm, np.where(dark, 0.0, c.ir / 65535.0).astype(np.float32))
            for c in (p.reference, p.object)
        )
        positions.append(BoardPosition(p.name, p.stage_mm, ref, obj))
    scaled = CaptureSet(
        replace(cap.sensor, ir_saturation=1.0), cap.material, cap.board, positions,
        ground_truth=cap.ground_truth, metadata=cap.metadata,
    )
    through = _through(scaled)
    paths = light_paths_from_capture(scaled)
    assert np.asarray(paths.valid)[through].mean() > 0.85
    first = scaled.positions[0]
    # Grown by 1 px, as the pipeline does at 128 px width.
    glare = detect_specular(first.object.ir, first.reference.ir, scaled.board, saturation=1.0, dilate_px=1)
    truth = scaled.ground_truth.masks
    # The glare is found, and nothing beyond its lens-blur reach.
    assert glare[truth["specular"]].mean() > 0.95
    assert not (glare & ~ndimage.binary_dilation(truth["specular"], iterations=3)).any()
