"""Mosaic: stitching synthetic tiles of a known panel, the overlap test, the description file, the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

from glassgauge.camera import Intrinsics, pixel_rays
from glassgauge.errors import GlassgaugeError
from glassgauge.mosaic import MosaicSpec, MosaicTile, TileMap, load_mosaic, stitch_tiles, tile_grid_offsets
from glassgauge.mosaic.spec import write_mosaic_spec
from glassgauge.mosaic.stitch import fit_panel_frame

CAM = Intrinsics(width=96, height=72, fx=70.0, fy=70.0, cx=47.5, cy=35.5)
NORMAL = np.array([0.0, np.sin(np.radians(4.0)), np.cos(np.radians(4.0))])
ORIGIN = np.array([0.0, 0.0, 650.0])


def truth_thickness(q):
    """A panel 10 mm thick with a gentle wedge along camera x, mm."""
    return 10.0 + 2e-3 * q[..., 0]


def make_tile(displacement, sigma, rng, *, bias=0.0, name="t"):
    """A tile of a tilted planar panel displaced by ``displacement``: exact front points, noisy thickness."""
    rays = pixel_rays(CAM)
    origin = ORIGIN + displacement
    s = (origin @ NORMAL) / (rays @ NORMAL)
    front = rays * s[..., None]
    q = front - displacement
    truth = truth_thickness(q)
    # Errors correlated over a 5 px window, as the solver's window mean makes them.
    noise = ndimage.uniform_filter(rng.normal(0.0, 1.0, truth.shape), 5, mode="reflect")
    thickness = truth + bias + sigma * noise / noise.std()
    valid = np.ones(truth.shape, dtype=bool)
    valid[:3] = False
    return TileMap(
        thickness_mm=thickness,
        uncertainty_mm=np.full(truth.shape, sigma),
        front_mm=front,
        valid=valid,
        intrinsics=CAM,
        displacement_mm=np.asarray(displacement, dtype=float),
        truth_mm=truth,
        name=name,
    )


def two_tiles(rng, sigma=0.05, bias=0.0):
    step = np.array([400.0, 0.0, 0.0])
    return [make_tile(np.zeros(3), sigma, rng, name="a"), make_tile(step, sigma, rng, bias=bias, name="b")]


def test_fit_panel_frame_recovers_plane():
    rng = np.random.default_rng(0)
    pts = np.concatenate([t.panel_points() for t in two_tiles(rng)])
    frame = fit_panel_frame(pts, np.array([1.0, 0.0, 0.0]))
    assert np.allclose(frame.normal, NORMAL, atol=1e-9)
    assert abs(frame.e1 @ frame.normal) < 1e-12 and abs(frame.e2 @ frame.normal) < 1e-12
    assert frame.e1[0] > 0.99 and frame.e2[1] > 0.99
    assert np.allclose(frame.height(pts), 0.0, atol=1e-9)


def test_stitch_places_tiles_on_truth():
    rng = np.random.default_rng(1)
    panel = stitch_tiles(two_tiles(rng), np.array([1.0, 0.0, 0.0]), spacing_mm=4.0, independent_mm=8.0)
    region = panel.valid & np.isfinite(panel.truth_mm)
    err = (panel.thickness_mm - panel.truth_mm)[region]
    # Tiles sampled at the right panel point: the 2e-3 slope over 400 mm would show as 0.8 mm.
    assert abs(err.mean()) < 0.01
    assert np.sqrt(np.mean(err**2)) < 0.06
    both = panel.tile_count == 2
    assert both.any() and (panel.tile_count == 1).any()
    # Two independent tiles: the combined sigma shrinks by sqrt(2) where they overlap.
    assert np.allclose(panel.uncertainty_mm[both], 0.05 / np.sqrt(2), rtol=0.05)


def test_overlap_chi2_near_one_with_right_sigma_and_a_biased_tile_fails_the_mean_test():
    rng = np.random.default_rng(2)
    good = stitch_tiles(two_tiles(rng), np.array([1.0, 0.0, 0.0]), spacing_mm=4.0, independent_mm=50.0)
    (o,) = good.overlaps
    assert o.n_points > 20
    assert 0.6 < o.chi2_reduced < 1.5
    assert o.consistent and o.mean_p_value > 1e-3
    bad = stitch_tiles(two_tiles(rng, bias=0.3), np.array([1.0, 0.0, 0.0]), spacing_mm=4.0, independent_mm=50.0)
    (o,) = bad.overlaps
    # A tile-wise offset is one error for all points: the scatter about the mean is unchanged, the mean is not.
    assert 0.6 < o.chi2_reduced < 1.5
    assert o.mean_p_value < 1e-6
    assert not o.consistent
    assert o.mean_difference_mm == pytest.approx(-0.3, abs=0.03)
    assert o.mean_difference_std_mm == pytest.approx(o.mean_difference_noise_std_mm)


def test_stitch_refuses_empty_tile():
    rng = np.random.default_rng(3)
    a, b = two_tiles(rng)
    empty = TileMap(
        b.thickness_mm, b.uncertainty_mm, b.front_mm, np.zeros_like(b.valid), CAM, b.displacement_mm, name="b"
    )
    with pytest.raises(GlassgaugeError, match="fewer than 3"):
        stitch_tiles([a, empty], np.array([1.0, 0.0, 0.0]))


def test_displacement_sign_of_camera_moves():
    spec = MosaicSpec((MosaicTile("a", (0, 0)), MosaicTile("b", (100, 50))), moves="camera")
    assert np.allclose(spec.displacement_mm(spec.tiles[1]), [-100, -50, 0])


def test_tile_grid_offsets_centred():
    offsets = tile_grid_offsets(2, 3, (600, 400))
    assert len(offsets) == 6
    assert np.allclose(np.mean(offsets, axis=0), 0.0)


def test_mosaic_file_round_trip(tmp_path):
    spec = MosaicSpec(
        (MosaicTile(tmp_path / "t0", (0.0, 0.0)), MosaicTile(tmp_path / "t1", (600.0, 0.0))), grid_mm=3.0
    )
    path = write_mosaic_spec(spec, tmp_path / "mosaic.json")
    back = load_mosaic(path)
    assert [t.capture for t in back.tiles] == [t.capture for t in spec.tiles]
    assert back.grid_mm == 3.0 and back.tiles[1].offset_mm == (600.0, 0.0)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ({"format": "other"}, "format"),
        ({"version": 2}, "version"),
        ({"extra": 1}, "keys"),
        ({"tiles": [{"capture": "a", "offset_mm": [0, 0]}]}, "at least 2"),
        ({"tiles": [{"capture": "../x", "offset_mm": [0, 0]}, {"capture": "b", "offset_mm": [1, 0]}]}, "relative"),
        ({"tiles": [{"capture": "a", "offset_mm": [0, "x"]}, {"capture": "b", "offset_mm": [1, 0]}]}, "offset_mm"),
        ({"grid_mm": 0}, "grid_mm"),
        ({"stage_axes_camera": [[1, 0, 0], [1, 0.01, 0]]}, "30 degrees"),
        ({"moves": "both"}, "moves"),
    ],
)
def test_load_mosaic_rejects(tmp_path, edit, match):
    data = {
        "format": "glassgauge-mosaic",
        "version": 1,
        "tiles": [{"capture": "a", "offset_mm": [0, 0]}, {"capture": "b", "offset_mm": [600, 0]}],
    }
    data.update(edit)
    path = tmp_path / "mosaic.json"
    path.write_text(json.dumps(data))
    with pytest.raises(GlassgaugeError, match=match) as info:
        load_mosaic(path)
    assert str(path) in str(info.value)


def test_cli_mosaic_measure_bad_description_exits_2(tmp_path):
    path = tmp_path / "mosaic.json"
    path.write_text("{not json")
    out = subprocess.run(
        [sys.executable, "-m", "glassgauge", "mosaic", "measure", str(path), "--out", str(tmp_path / "o")],
        capture_output=True, text=True,
    )
    assert out.returncode == 2
    assert "not valid JSON" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "o").exists()


def test_recorded_front_distance_becomes_the_position_cue_only_when_no_cue_was_chosen():
    from types import SimpleNamespace

    from glassgauge.pipeline import recorded_distance_cue
    from glassgauge.reconstruct import SolverParams

    def capture(meta):
        return SimpleNamespace(metadata=meta)

    auto = recorded_distance_cue(capture({"front_distance_mm": 700.0, "front_distance_std_mm": 0.5}), SolverParams())
    assert auto.position_cue == "distance" and auto.distance_mm == 700.0 and auto.distance_std_mm == 0.5
    chosen = SolverParams(position_cue="none")
    assert recorded_distance_cue(capture({"front_distance_mm": 700.0}), chosen) is chosen
    assert recorded_distance_cue(capture({}), SolverParams()).position_cue == "auto"
    for bad in ("700", True, -5.0, float("nan")):
        with pytest.raises(GlassgaugeError, match=r"metadata\.front_distance_mm"):
            recorded_distance_cue(capture({"front_distance_mm": bad}), SolverParams())


def test_simulated_tiles_record_a_measured_front_distance():
    from glassgauge.simulate import simulate_capture
    from glassgauge.simulate.mosaic import _with_front_distance, panel_scene, tile_scene

    scene = panel_scene(400.0, 300.0, 10.0, board_bits=5).with_options(downsample=4, n_frames=1, noise=False)
    capture = simulate_capture(tile_scene(scene, (50.0, 0.0, 0.0), "t"), seed=0)
    exact = _with_front_distance(capture, 0.0, np.random.default_rng(0)).metadata["front_distance_mm"]
    # The panel at z = 650 mm tilted 3 degrees: the median range over the glass near the view's centre.
    assert 650.0 < exact < 680.0
    noisy = _with_front_distance(capture, 0.5, np.random.default_rng(1)).metadata
    assert abs(noisy["front_distance_mm"] - exact) < 3.0 and noisy["front_distance_std_mm"] == 0.5


@pytest.mark.parametrize("as_folder", [True, False])
def test_cli_measure_on_a_mosaic_with_missing_tiles_exits_2(tmp_path, as_folder):
    session = tmp_path / "session"
    session.mkdir()
    data = {
        "format": "glassgauge-mosaic",
        "version": 1,
        "tiles": [{"capture": "a", "offset_mm": [0, 0]}, {"capture": "b", "offset_mm": [600, 0]}],
    }
    (session / "mosaic.json").write_text(json.dumps(data))
    target = session if as_folder else session / "mosaic.json"
    out = subprocess.run(
        [sys.executable, "-m", "glassgauge", "measure", str(target), "--out", str(tmp_path / "o"), "--quiet"],
        capture_output=True, text=True,
    )
    # The mosaic path was taken (the tile capture is named), not the capture reader on the folder.
    assert out.returncode == 2, out.stderr
    assert str(session / "a") in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "o").exists()
