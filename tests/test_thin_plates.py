"""Thin plates and thick blocks: the object region is decided per region, and confirmed.

A 2 mm plate's excess path ``E = D - B1.V1`` (about 1 mm) is comparable to a
per-pixel significance threshold, which keeps only the pixels whose noise
raised ``E`` and biases the thickness up. The region test must keep the plate's
pixels whatever their own noise, leave the bare board out, and refuse an
excess path that the same pixels' direct excess ``D_obj - D_ref`` does not
confirm (swapped reference and object recordings).
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from glassgauge.capture import BoardPosition, CaptureSet, write_capture
from glassgauge.errors import GlassgaugeError
from glassgauge.pipeline import measure
from glassgauge.reconstruct import light_paths_from_capture
from glassgauge.reconstruct.board_calibration import calibrate_board_positions
from glassgauge.reconstruct.object_region import (
    RegionParams,
    attenuating_regions,
    object_region,
    window_median_excess,
)
from glassgauge.report.summary import summarize
from glassgauge.simulate import builtin_scene, simulate_capture
from glassgauge.verdict import ExitCode


def _plate(thickness_mm: float, n_frames: int, base: str = "plate30"):
    scene = builtin_scene(base).with_options(downsample=2, n_frames=n_frames)
    return simulate_capture(replace(scene, object=replace(scene.object, thickness_mm=thickness_mm)), seed=0)


def _through(capture: CaptureSet) -> np.ndarray:
    """Glass pixels whose light leaves through the back face to the board at every position, eroded 2 px."""
    gt = capture.ground_truth
    m = gt.masks
    through = m["object"] & np.isfinite(gt.thickness_mm) & m["transmitted"] & ~m["tir"]
    for pos in capture.positions:
        through &= m[f"board_{pos.name}"]
    return ndimage.binary_erosion(through, iterations=2)


def _swapped(capture: CaptureSet) -> CaptureSet:
    positions = [BoardPosition(p.name, p.stage_mm, p.object, p.reference) for p in capture.positions]
    return CaptureSet(capture.sensor, capture.material, capture.board, positions, capture.ground_truth,
                      capture.metadata)


@pytest.fixture(scope="module")
def thin_capture() -> CaptureSet:
    """plate30 made 2 mm thick, binned 2 x, 30 frames (the standard capture)."""
    return _plate(2.0, 30)


def test_region_keeps_the_thin_plate_without_selection_bias(thin_capture):
    gt = thin_capture.ground_truth
    lp = light_paths_from_capture(thin_capture)
    valid = np.asarray(lp.valid, bool)
    assert not (valid & ~gt.masks["object"]).any()
    excess = lp.path_mm - np.einsum("...i,...i->...", lp.board1_mm, lp.rays)
    usable = _through(thin_capture) & np.isfinite(excess) & ~ndimage.binary_dilation(gt.masks["hole"], iterations=2)
    assert (valid & usable).sum() >= 0.9 * usable.sum()
    # The kept pixels' mean excess is that of all the plate's pixels (one pixel's sigma is ~0.4 mm).
    assert abs(np.mean(excess[valid & usable]) - np.mean(excess[usable])) < 0.03


def test_thin_plate_measured_on_most_pixels_unbiased(thin_capture):
    m = measure(thin_capture)
    gt = thin_capture.ground_truth
    region = _through(thin_capture)
    measured = np.asarray(m.measured, bool) & region
    assert measured.sum() >= 0.7 * region.sum()
    err = (m.thickness_mm - gt.thickness_mm)[measured]
    # The bias within the stated uncertainty (the per-pixel selection gave +0.45 mm here).
    assert abs(err.mean()) < 0.5 * np.median(m.uncertainty_mm[measured])
    assert np.sqrt(np.mean(err**2)) < 0.15
    assert np.mean(np.abs(err) <= 1.96 * m.uncertainty_mm[measured]) >= 0.9
    lost = summarize(m)["unmeasured"]
    assert lost["basis"] == "truth" and lost["fraction"] <= 0.3
    assert sum(lost["parts"].values()) == pytest.approx(lost["fraction"])
    assert "unmeasured" in lost["reason"]


def test_swapped_thin_capture_refused(thin_capture):
    # Too thin for the capture-level hint (the glass changes the depth by 1 mm, not 3-160 mm).
    with pytest.raises(GlassgaugeError, match="direct excess"):
        measure(_swapped(thin_capture))


def test_swapped_thin_capture_exit_code(thin_capture, tmp_path: Path):
    cap = tmp_path / "swapped"
    write_capture(_swapped(thin_capture), cap)
    proc = subprocess.run(
        [sys.executable, "-m", "glassgauge", "measure", str(cap), "--out", str(tmp_path / "out"), "--quiet"],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == ExitCode.BAD_INPUT, proc.stderr
    assert "swapped" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_thick_block_measured_where_light_reaches_both_boards():
    capture = _plate(100.0, 30, "plate30_nomount")
    m = measure(capture)
    region = _through(capture)
    measured = np.asarray(m.measured, bool) & region
    assert measured.sum() >= 0.8 * region.sum()
    err = (m.thickness_mm - capture.ground_truth.thickness_mm)[measured]
    assert np.sqrt(np.mean(err**2)) < 0.15


def _synthetic(excess_true_mm: float, direct_sign: float, sigma_mm: float = 0.4, seed: int = 0):
    """A 60 x 80 bare board with a 30 x 40 px plate of excess ``excess_true_mm`` in the middle."""
    rng = np.random.default_rng(seed)
    shape = (60, 80)
    plate = np.zeros(shape, bool)
    plate[15:45, 20:60] = True
    e_true = np.where(plate, excess_true_mm, 0.0)
    e = e_true + rng.normal(0.0, sigma_mm, shape)
    direct = direct_sign * e_true + rng.normal(0.0, sigma_mm, shape)
    sig = np.full(shape, sigma_mm)
    return plate, e, sig, direct


def test_object_region_keeps_a_faint_plate_unbiased():
    plate, e, sig, direct = _synthetic(1.0, 1.0)
    mask, rejected = object_region(e, sig, np.ones(plate.shape, bool), direct, np.hypot(sig, sig))
    inner = ndimage.binary_erosion(plate, iterations=2)
    assert mask[inner].mean() > 0.95
    assert not (mask & ~ndimage.binary_dilation(plate, iterations=1)).any()
    assert abs(e[mask & inner].mean() - 1.0) < 0.03
    # The per-pixel test alone keeps a fraction and biases E up (the selection the region test removes).
    per_pixel = e > np.maximum(1.0, 5.0 * sig)
    assert per_pixel[inner].mean() < 0.6 and e[per_pixel & inner].mean() > 1.2
    assert not rejected.any()


def test_object_region_rejects_an_excess_the_direct_path_does_not_show():
    plate, e, sig, direct = _synthetic(1.5, -1.0)
    mask, rejected = object_region(e, sig, np.ones(plate.shape, bool), direct, np.hypot(sig, sig))
    assert not mask.any()
    assert rejected[ndimage.binary_erosion(plate, iterations=2)].mean() > 0.9


def test_object_region_rejects_a_calibration_bump():
    # The board plane biased by 1.5 mm: E rises, the direct excess stays 0.
    plate, e, sig, direct = _synthetic(1.5, 0.0)
    mask, _ = object_region(e, sig, np.ones(plate.shape, bool), direct, np.hypot(sig, sig))
    assert not mask.any()


def test_window_median_sigma_matches_the_scatter():
    rng = np.random.default_rng(1)
    e = rng.normal(0.0, 0.5, (200, 200))
    med, sig = window_median_excess(e, np.full(e.shape, 0.5), np.ones(e.shape, bool), 7)
    inner = (slice(10, -10), slice(10, -10))
    # Neighbouring windows overlap; their scatter still estimates one window's median sigma.
    assert np.std(med[inner]) == pytest.approx(float(np.median(sig[inner])), rel=0.1)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"window_px": 4}, "window_px"),
        ({"window_px": 1}, "window_px"),
        ({"grow_mm": 2.0}, "grow_mm"),
        ({"seed_mm": float("nan")}, "seed_mm"),
        ({"direct_tolerance": 1.0}, "direct_tolerance"),
        ({"max_ir_ratio": 0.0}, "max_ir_ratio"),
    ],
)
def test_bad_region_parameters(kwargs, name):
    with pytest.raises(GlassgaugeError, match=name):
        RegionParams(**kwargs)


def test_object_region_shapes_checked():
    with pytest.raises(GlassgaugeError, match="direct_excess_mm"):
        object_region(np.zeros((4, 4)), np.ones((4, 4)), np.ones((4, 4), bool), np.zeros((3, 4)), np.ones((4, 4)))


def test_board_calibration_stage(thin_capture):
    boards = calibrate_board_positions(thin_capture)
    k = len(thin_capture.positions)
    h, w = thin_capture.shape
    assert boards.board_mm.shape == (k, h, w, 3) and boards.decoded.shape == (k, h, w)
    # On the bare board, the board point a pixel sees lies on its own ray at the reference's range.
    bare = boards.decoded[0] & ~ndimage.binary_dilation(thin_capture.ground_truth.masks["object"], iterations=3)
    bare &= np.isfinite(boards.reference_path_mm[0])
    along = np.einsum("...i,...i->...", boards.board_mm[0], boards.rays)
    assert np.median(np.abs(along - boards.reference_path_mm[0])[bare]) < 0.5
    with pytest.raises(GlassgaugeError, match="object_decoded"):
        calibrate_board_positions(thin_capture, object_decoded=[])


def test_only_regions_that_dim_the_board_are_glass():
    mask = np.zeros((30, 40), bool)
    mask[2:10, 2:10] = True  # glass: the board at 0.85 of its bare IR
    mask[15:25, 20:35] = True  # a depth offset on the bare board: IR unchanged
    ratio = np.ones(mask.shape)
    ratio[2:10, 2:10] = 0.85
    kept, dropped = attenuating_regions(mask, ratio, 0.98)
    assert kept[2:10, 2:10].all() and not kept[15:25, 20:35].any()
    assert dropped[15:25, 20:35].all() and not dropped[2:10, 2:10].any()
    with pytest.raises(GlassgaugeError, match="ir_ratio"):
        attenuating_regions(mask, ratio[:5], 0.98)


def test_brighter_object_recording_keeps_the_glass(thin_capture):
    """An exposure or emitter change between the recordings is the gain, measured on the bare board."""
    brighter = []
    for p in thin_capture.positions:
        ir = np.minimum(np.asarray(p.object.ir, dtype=np.float64) * 1.25, 65000.0).astype(p.object.ir.dtype)
        brighter.append(replace(p, object=replace(p.object, ir=ir)))
    cap = CaptureSet(thin_capture.sensor, thin_capture.material, thin_capture.board, brighter,
                     thin_capture.ground_truth, thin_capture.metadata)
    base = light_paths_from_capture(thin_capture).valid
    lp = light_paths_from_capture(cap)
    assert lp.valid.sum() >= 0.95 * base.sum()
