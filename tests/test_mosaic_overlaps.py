"""Mosaic: each part of a tile's uncertainty with its own correlation (overlap test, combination, panel mean)."""

import math

import numpy as np
import pytest
from scipy import ndimage

from glassgauge.camera import Intrinsics, pixel_rays
from glassgauge.errors import GlassgaugeError
from glassgauge.mosaic import MosaicResult, MosaicSpec, MosaicTile, TileMap, stitch_tiles
from glassgauge.mosaic.edges import edge_offsets
from glassgauge.mosaic.overlaps import tile_offsets
from glassgauge.mosaic.stitch import lateral_term
from glassgauge.mosaic.summary import _mean_uncertainty
from glassgauge.mosaic.terms import STATION_TERMS, TILE_TERMS, TileParts, _budget_parts
from glassgauge.pipeline import MeasureParams

AXIS = np.array([1.0, 0.0, 0.0])
CAM = Intrinsics(width=96, height=72, fx=70.0, fy=70.0, cx=47.5, cy=35.5)
NORMAL = np.array([0.0, np.sin(np.radians(4.0)), np.cos(np.radians(4.0))])


def make_tile(displacement, sigma, rng, *, bias=0.0, name="t", tile_mm=0.0, station_mm=0.0):
    """A tile of a tilted panel with a 2e-3 wedge along camera x, displaced by ``displacement``.

    ``sigma`` is the pixel part of the stated uncertainty (errors correlated
    over a 5 px window, as the solver's window mean makes them); ``bias`` is
    a tile-wise error and ``tile_mm``, ``station_mm`` the common parts stated.
    """
    rays = pixel_rays(CAM)
    origin = np.array([0.0, 0.0, 650.0]) + displacement
    s = (origin @ NORMAL) / (rays @ NORMAL)
    front = rays * s[..., None]
    truth = 10.0 + 2e-3 * (front - displacement)[..., 0]
    noise = ndimage.uniform_filter(rng.normal(0.0, 1.0, truth.shape), 5, mode="reflect")
    valid = np.ones(truth.shape, dtype=bool)
    return TileMap(
        thickness_mm=truth + bias + sigma * noise / noise.std(),
        uncertainty_mm=np.full(truth.shape, math.sqrt(sigma**2 + tile_mm**2 + station_mm**2)),
        front_mm=front,
        valid=valid,
        intrinsics=CAM,
        displacement_mm=np.asarray(displacement, dtype=float),
        truth_mm=truth,
        name=name,
        tile_mm=tile_mm,
        station_mm=station_mm,
    )


def stitch(tiles, spacing_mm=4.0, independent_mm=50.0):
    return stitch_tiles(tiles, AXIS, spacing_mm=spacing_mm, independent_mm=independent_mm)


def test_budget_terms_are_split_by_what_they_share():
    assert set(TILE_TERMS) == {"drift", "stage", "multipath"}
    assert "index" in STATION_TERMS and not set(STATION_TERMS) & set(TILE_TERMS)
    budget = {"drift": 0.03, "stage": 0.04, "multipath": 0.12, "index": 0.05, "depth_curve": 0.02,
              "amplitude": 0.0, "position": 0.01, "depth_noise": 0.5}
    parts = _budget_parts(budget, position_mm=0.0)
    assert parts.tile_mm == pytest.approx(math.sqrt(0.03**2 + 0.04**2 + 0.12**2))
    assert parts.station_mm == pytest.approx(math.hypot(0.05, 0.02))
    assert parts.mean_only_mm == pytest.approx(0.01)
    # The front distance's thickness term scales the whole tile: a tile part.
    assert _budget_parts(budget, position_mm=0.1).tile_mm == pytest.approx(math.hypot(parts.tile_mm, 0.1))


@pytest.mark.parametrize("value", [-0.1, float("nan"), float("inf")])
def test_parts_must_be_standard_uncertainties(value):
    with pytest.raises(GlassgaugeError, match=r"TileParts\.tile_mm"):
        TileParts(tile_mm=value)
    rng = np.random.default_rng(0)
    tile = make_tile(np.zeros(3), 0.05, rng)
    with pytest.raises(GlassgaugeError, match="standard uncertainties"):
        TileMap(tile.thickness_mm, tile.uncertainty_mm, tile.front_mm, tile.valid, tile.intrinsics,
                tile.displacement_mm, station_mm=value)


def test_a_tile_part_is_tested_by_the_overlap_mean_not_by_its_scatter():
    rng = np.random.default_rng(4)
    step = np.array([400.0, 0.0, 0.0])
    # Tile b is off by one standard deviation of its stated tile part (0.1 mm): consistent.
    tiles = [make_tile(np.zeros(3), 0.05, rng, name="a", tile_mm=0.1),
             make_tile(step, 0.05, rng, name="b", tile_mm=0.1, bias=0.1)]
    (o,) = stitch(tiles).overlaps
    assert 0.6 < o.chi2_reduced < 1.5
    assert o.mean_difference_mm == pytest.approx(-0.1, abs=0.02)
    assert o.mean_difference_std_mm == pytest.approx(math.hypot(o.mean_difference_noise_std_mm, 0.1 * math.sqrt(2)))
    assert o.consistent
    # Against the per-point uncertainty alone the same offset would be many standard errors.
    assert abs(o.mean_difference_mm) / o.mean_difference_noise_std_mm > 5
    # Six standard deviations of the difference of two tile parts: inconsistent.
    tiles[1] = make_tile(step, 0.05, rng, name="b", tile_mm=0.1, bias=0.85)
    (o,) = stitch(tiles).overlaps
    assert not o.consistent and o.mean_p_value < 1e-3 and 0.6 < o.chi2_reduced < 1.5


def test_parts_shared_by_tiles_do_not_average_where_they_overlap():
    rng = np.random.default_rng(5)
    step = np.array([400.0, 0.0, 0.0])
    p, c, s = 0.05, 0.04, 0.08
    tiles = [make_tile(np.zeros(3), p, rng, name="a", tile_mm=c, station_mm=s),
             make_tile(step, p, rng, name="b", tile_mm=c, station_mm=s)]
    panel = stitch(tiles)
    both, one = panel.tile_count == 2, panel.tile_count == 1
    # Independent parts (pixel and tile) shrink by sqrt(2), the station part stays.
    assert np.allclose(panel.uncertainty_mm[both], math.sqrt((p**2 + c**2) / 2 + s**2), rtol=0.02)
    assert np.allclose(panel.uncertainty_mm[one], math.sqrt(p**2 + c**2 + s**2), rtol=0.02)
    assert np.allclose(panel.pixel_mm[both], p / math.sqrt(2), rtol=0.02)
    assert panel.station_mm == s


def test_panel_mean_averages_tile_parts_over_tiles_but_not_the_station_part():
    rng = np.random.default_rng(6)
    step = np.array([400.0, 0.0, 0.0])
    p, c, s = 0.05, 0.1, 0.03
    tiles = [make_tile(np.zeros(3), p, rng, name="a", tile_mm=c, station_mm=s),
             make_tile(step, p, rng, name="b", tile_mm=c, station_mm=s)]
    panel = stitch(tiles)
    spec = MosaicSpec((MosaicTile("a", (0.0, 0.0)), MosaicTile("b", (400.0, 0.0))))
    summary = _mean_uncertainty(MosaicResult(spec, panel, (), MeasureParams(), independent_mm=50.0))
    shares = [float(np.mean(w[panel.valid])) for w in panel.tile_share]
    assert sum(shares) == pytest.approx(1.0)
    # Two independent tile errors weighted by their shares of the panel: sqrt(sum (share c)^2) < c.
    expected = c * math.sqrt(sum(f * f for f in shares))
    assert summary["thickness_mean_u_tile_mm"] == pytest.approx(expected, rel=0.02)
    assert c / 2 < summary["thickness_mean_u_tile_mm"] < c
    assert summary["thickness_mean_u_station_mm"] == pytest.approx(s)
    assert summary["thickness_mean_u_noise_mm"] < p


def test_tile_offsets_network_recovers_relative_offsets_and_tests_the_loop():
    rng = np.random.default_rng(7)
    biases = [0.0, 0.1, -0.05]
    tiles = [make_tile(np.array([200.0 * k, 0.0, 0.0]), 0.05, rng, name=f"t{k}", bias=b)
             for k, b in enumerate(biases)]
    panel = stitch(tiles)
    net = panel.tile_offsets
    assert len(panel.overlaps) == 3 and net.dof == 1
    want = np.array(biases) - np.mean(biases)
    assert np.all(np.abs(net.offset_mm - want) < 4 * net.std_mm + 1e-3)
    assert net.offset_mm.sum() == pytest.approx(0.0, abs=1e-9)
    assert net.p_value > 1e-3
    # A tile in no overlap has no offset and no information.
    alone = tile_offsets(["t0", "t1", "t2"], [o for o in panel.overlaps if o.tile_a == "t0" and o.tile_b == "t1"])
    assert alone.dof == 0 and math.isnan(alone.p_value)
    assert alone.offset_mm[2] == 0.0 and alone.std_mm[2] == 0.0


def test_lateral_term_is_the_thickness_gradient_times_the_placement_uncertainty():
    a = np.arange(200) * 2.0
    wedge = np.tile(10.0 + 2e-3 * a, (80, 1))
    # Beyond the Gaussian's reach (4 sigma = 32 samples) of the map's ends the slope is exact.
    term = lateral_term(wedge, 2.0, 16.0, (1.0, 3.0))
    assert np.allclose(term[:, 40:-40], 2e-3, rtol=1e-6)
    # Near the edge of what was measured the slope is the one-sided mean's: the right order, no step.
    assert np.all((term > 0.5e-3) & (term < 3e-3))
    term = lateral_term(wedge.T, 2.0, 16.0, (1.0, 3.0))
    assert np.allclose(term[40:-40], 6e-3, rtol=1e-6)
    holes = wedge.copy()
    holes[:, :20] = np.nan
    assert np.allclose(lateral_term(holes, 2.0, 16.0, (1.0, 1.0))[:, 60:-40], 2e-3, rtol=1e-6)
    assert np.all(np.isnan(lateral_term(holes, 2.0, 16.0, (1.0, 1.0))[:, :20]))
    assert np.all(lateral_term(np.full((50, 50), 10.0), 2.0, 16.0, (1.0, 1.0)) < 1e-12)


def test_placement_uncertainty_enters_the_tile_part_on_a_wedge():
    rng = np.random.default_rng(8)
    step = np.array([400.0, 0.0, 0.0])
    tiles = [make_tile(np.zeros(3), 0.05, rng, name="a"), make_tile(step, 0.05, rng, name="b")]
    plain = stitch(tiles)
    moved = stitch([TileMap(t.thickness_mm, t.uncertainty_mm, t.front_mm, t.valid, t.intrinsics,
                            t.displacement_mm, t.truth_mm, t.name, lateral_std_mm=(10.0, 10.0)) for t in tiles])
    one = (plain.tile_count == 1) & (moved.tile_count == 1)
    # The synthetic panel's slope is 2e-3 along camera x: 10 mm of placement uncertainty is 0.02 mm of thickness.
    part = moved.tile_part_mm.max(axis=0)[one]
    assert np.median(part) == pytest.approx(0.02, rel=0.1)
    assert np.median(moved.uncertainty_mm[one]) == pytest.approx(math.hypot(0.05, 0.02), rel=0.05)
    assert np.all(plain.tile_part_mm == 0.0)


def edge_points(rng, offset_b, a_range, *, view_end_a=None, fp=1.8):
    """Boundary points of one tile: the panel's top edge b = 400 + 0.005 a seen over ``a_range``, pixel-rounded."""
    a = np.arange(a_range[0], a_range[1], fp)
    b = 400.0 + 0.005 * a + offset_b
    pts = [np.column_stack([a, np.round(b / fp) * fp + rng.uniform(-0.1, 0.1, a.size)])]
    if view_end_a is not None:
        # The end of the view: a boundary across the panel, inside it, that only this tile has.
        b_end = np.arange(100.0, 400.0, fp)
        pts.append(np.column_stack([np.full(b_end.size, view_end_a), b_end]))
    return np.concatenate(pts)


def test_edge_offset_across_a_shared_straight_edge_to_a_fraction_of_a_pixel():
    rng = np.random.default_rng(9)
    points = [edge_points(rng, 0.0, (-500.0, 150.0), view_end_a=150.0),
              edge_points(rng, 2.0, (-150.0, 500.0), view_end_a=-150.0)]
    (e,) = edge_offsets(points, np.array([1.8, 1.8]), band_mm=10.0, trim_mm=30.0, min_length_mm=36.0,
                        correlation_px=9.0)
    assert (e.j, e.k, e.axis) == (0, 1, 1)
    # Tile 0 sees the edge 2 mm lower along b than tile 1: its misplacement against tile 1 is -2 mm.
    assert abs(e.offset_mm + 2.0) < 2.0 * e.std_mm
    # The pixel-rounding floor, (1.8^2 + 1.8^2) / 12, bounds the standard deviation from below.
    assert math.sqrt(2 * 1.8**2 / 12) <= e.std_mm < 1.0
    # Tiles that do not see a common stretch of the edge give nothing.
    apart = [edge_points(rng, 0.0, (-500.0, -100.0)), edge_points(rng, 0.0, (100.0, 500.0))]
    assert edge_offsets(apart, np.array([1.8, 1.8]), band_mm=10.0, trim_mm=30.0, min_length_mm=36.0,
                        correlation_px=9.0) == []
