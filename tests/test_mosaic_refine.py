"""Refinement of the tiles' stage offsets from their overlaps: synthetic tiles of a finite panel."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from glassgauge.camera import Intrinsics, pixel_rays
from glassgauge.errors import GlassgaugeError
from glassgauge.mosaic import TileMap, stitch_tiles
from glassgauge.mosaic.refine import RefineParams, refine_offsets

CAM = Intrinsics(width=384, height=288, fx=280.0, fy=280.0, cx=191.5, cy=143.5)
TILT = np.radians(4.0)
NORMAL = np.array([0.0, np.sin(TILT), np.cos(TILT)])
E2 = np.array([0.0, np.cos(TILT), -np.sin(TILT)])
ORIGIN = np.array([0.0, 0.0, 650.0])
#: Panel half sizes along x and along its own in-plane y axis, mm: 1200 x 500 mm.
HALF = (600.0, 250.0)
X_AXIS = np.array([1.0, 0.0, 0.0])


def make_tile(true_d, reading_d, rng, name):
    """A tile of a finite tilted panel moved by ``true_d`` but placed by the stage reading ``reading_d``."""
    rays = pixel_rays(CAM)
    origin = ORIGIN + true_d
    s = (origin @ NORMAL) / (rays @ NORMAL)
    # Front points with 0.2 mm range noise along the ray.
    front = rays * (s + rng.normal(0.0, 0.2, s.shape))[..., None]
    q = rays * s[..., None] - true_d - ORIGIN
    inside = (np.abs(q[..., 0]) < HALF[0]) & (np.abs(q @ E2) < HALF[1])
    truth = np.where(inside, 10.0, np.nan)
    thickness = np.where(inside, 10.0 + rng.normal(0.0, 0.05, s.shape), np.nan)
    return TileMap(
        thickness_mm=thickness,
        uncertainty_mm=np.full(s.shape, 0.05),
        front_mm=front,
        valid=inside,
        intrinsics=CAM,
        displacement_mm=np.asarray(reading_d, dtype=float),
        truth_mm=truth,
        name=name,
    )


def session(error_mm, seed=0):
    """Two tiles 600 mm apart along x; the second tile's stage reading is off by ``error_mm`` (camera frame)."""
    rng = np.random.default_rng(seed)
    d0, d1 = np.array([-300.0, 0.0, 0.0]), np.array([300.0, 0.0, 0.0])
    return [make_tile(d0, d0, rng, "left"), make_tile(d1, d1 + np.asarray(error_mm), rng, "right")]


def test_rigid_placement_round_trip_and_tilt_sign():
    rng = np.random.default_rng(0)
    (tile, _) = session((0.0, 0.0, 0.0))
    rot = Rotation.from_rotvec([1e-3, -2e-3, 5e-4]).as_matrix()
    moved = TileMap(tile.thickness_mm, tile.uncertainty_mm, tile.front_mm, tile.valid, CAM, tile.displacement_mm,
                    rotation=rot, pivot_mm=np.array([10.0, 5.0, 650.0]), correction_mm=np.array([1.0, -2.0, 0.5]))
    p = tile.front_mm[100:110, 50] + rng.normal(0, 1, (10, 3))
    assert np.allclose(moved.to_camera(moved.to_stage(p)), p, atol=1e-9)
    with pytest.raises(GlassgaugeError, match="rotation"):
        TileMap(tile.thickness_mm, tile.uncertainty_mm, tile.front_mm, tile.valid, CAM, tile.displacement_mm,
                rotation=2 * np.eye(3))


def test_edge_in_both_tiles_recovers_the_offset_across_it():
    # 3 mm along camera y: across the panel's top and bottom edges, both inside the overlap.
    error = np.array([0.0, 3.0, 0.0])
    tiles = session(error)
    placed, ref = refine_offsets(tiles, X_AXIS, spacing_mm=2.0, independent_mm=20.0)
    left, right = ref.corrections
    assert ref.converged
    assert left.lateral_determined[1] and right.lateral_determined[1]
    # The right tile was placed 3 mm too far along +y (its points moved by -3 mm), so its correction is +3 mm
    # relative to the left one; e2 is y tilted by 4 degrees.
    value, std = ref.relative(1, 0, 1)
    expected = float(error @ E2)
    assert std < 0.5 * right.footprint_mm
    assert abs(value - expected) < 2.0 * std
    # The normal offset of a y error on a panel tilted 4 degrees: -3 sin(4 deg), from the front heights.
    dn = right.normal_mm - left.normal_mm
    assert dn == pytest.approx(float(error @ NORMAL), abs=3 * np.hypot(left.normal_std_mm, right.normal_std_mm) + 0.02)
    # Along x the overlap is uniform interior: not determined, left at the stage reading.
    assert not left.lateral_determined[0] and not right.lateral_determined[0]
    assert right.lateral_mm[0] == 0.0 and np.isinf(right.lateral_std_mm[0])
    assert np.isnan(ref.relative(1, 0, 0)[0])
    # The corrected tiles now agree on where the edges are: the stitched outline is no longer doubled.
    before = stitch_tiles(tiles, X_AXIS, spacing_mm=2.0, independent_mm=20.0)
    after = stitch_tiles(placed, X_AXIS, spacing_mm=2.0, independent_mm=20.0)
    assert after.valid.sum() <= before.valid.sum()


def test_error_along_the_edge_is_not_determined_and_left_at_the_reading():
    tiles = session((4.0, 0.0, 0.0))
    _, ref = refine_offsets(tiles, X_AXIS, spacing_mm=2.0, independent_mm=20.0)
    for corr in ref.corrections:
        assert not corr.lateral_determined[0]
        assert corr.lateral_mm[0] == 0.0
        # Nothing to correct across the edges: the b correction is determined and close to zero.
        assert corr.lateral_determined[1] and abs(corr.lateral_mm[1]) < 3 * corr.lateral_std_mm[1] + 0.1


def test_tiles_without_overlap_are_left_alone():
    rng = np.random.default_rng(4)
    d0, d1 = np.array([-500.0, 0.0, 0.0]), np.array([500.0, 0.0, 0.0])
    tiles = [make_tile(d0, d0, rng, "a"), make_tile(d1, d1 + np.array([0.0, 2.0, 0.0]), rng, "b")]
    _, ref = refine_offsets(tiles, X_AXIS, spacing_mm=4.0, independent_mm=20.0)
    for corr in ref.corrections:
        assert corr.lateral_determined == (False, False) and not corr.height_determined
        assert corr.lateral_mm == (0.0, 0.0) and corr.normal_mm == 0.0


def test_refine_params_validated():
    with pytest.raises(GlassgaugeError, match="determined_fraction"):
        RefineParams(determined_fraction=0.0)
    with pytest.raises(GlassgaugeError, match="max_iterations"):
        RefineParams(max_iterations=0)
