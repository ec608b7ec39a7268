"""End-to-end tests of the measurement pipeline and the measure command on small simulated captures."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import glassgauge.pipeline as pipeline
import glassgauge.reconstruct as rec
from glassgauge.capture import CaptureSet, write_capture
from glassgauge.cli import EXIT_BAD_INPUT, EXIT_OK, EXIT_OUT_OF_TOLERANCE, main
from glassgauge.cli._common import SOLVER_OPTIONS, add_measure_options, params_from_args
from glassgauge.errors import GlassgaugeError
from glassgauge.metrics import thickness_error_stats
from glassgauge.patching import fill
from glassgauge.pipeline import DEFAULT_PATCHER, MeasureParams, choose_fill, measure
from glassgauge.reconstruct import Reconstruction, SolverParams, fill_sigma, holes_across_regions


def glass(capture: CaptureSet) -> np.ndarray:
    assert capture.ground_truth is not None
    return np.asarray(capture.ground_truth.masks["object"], dtype=bool)


def test_measure_recovers_the_plate_thickness(small_capture):
    capture = small_capture()
    m = measure(capture, MeasureParams())
    truth = capture.ground_truth
    assert truth is not None
    stats = thickness_error_stats(m.thickness_mm, truth.thickness_mm, glass(capture) & m.valid)
    assert stats["n_pixels"] > 0.5 * glass(capture).sum()
    assert stats["rmse_mm"] < 0.5 and abs(stats["bias_mm"]) < 0.15
    assert set(m.timings_s) >= {"depth", "holes", "light_paths", "patching", "reconstruct"}
    assert m.patcher == DEFAULT_PATCHER and m.solver == "default"
    # Nothing is measured off the glass.
    assert not (m.valid & ~glass(capture)).any()


def test_patching_fills_specular_holes_on_the_glass_noise_free(small_capture):
    capture = small_capture(noise=False)
    unpatched = measure(capture, MeasureParams(patcher="none"))
    patched = measure(capture, MeasureParams())
    truth = capture.ground_truth
    assert truth is not None
    on_glass = glass(capture)
    assert (unpatched.holes & on_glass).any()
    gained = patched.valid & ~unpatched.valid & on_glass
    assert gained.sum() > 10
    # Patched in the smooth excess-path and offset domain, the filled pixels stay close to the truth.
    err = np.abs(patched.thickness_mm - truth.thickness_mm)[gained]
    assert np.median(err) < 0.05
    np.testing.assert_array_equal(patched.depth_before_mm, unpatched.depth_before_mm)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"solver": "paper"}, "SolverParams"),
        ({"patcher": "paint"}, "patcher"),
        ({"n": 1.0}, "n"),
        ({"n_group": float("nan")}, "n_group"),
        ({"tolerance_mm": -1.0}, "tolerance_mm"),
        ({"known_thickness_mm": 30.0}, "known_region"),
        ({"known_thickness_mm": 30.0, "known_region": (5, 5, 2, 9)}, "known_region"),
        ({"seed": -1}, "seed"),
        ({"cnn_steps": 0}, "cnn_steps"),
    ],
)
def test_measure_params_reject_bad_values(kwargs, match):
    with pytest.raises(GlassgaugeError, match=match):
        MeasureParams(**kwargs)


def test_measure_refuses_a_non_capture():
    with pytest.raises(GlassgaugeError, match="capture"):
        measure("not a capture")  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory: pytest.TempPathFactory, small_capture) -> Path:
    path = tmp_path_factory.mktemp("cli") / "capture"
    write_capture(small_capture(), path)
    return path


def test_cli_measure_writes_outputs_and_exit_codes(capture_dir: Path, tmp_path: Path, capsys):
    before = sorted(p.name for p in capture_dir.rglob("*"))
    out = tmp_path / "out"
    assert main(["measure", str(capture_dir), "--out", str(out), "--quiet"]) == EXIT_OK
    summary = json.loads((out / "summary.json").read_text())
    assert abs(summary["thickness_mean_mm"] - 30.0) < 0.3
    assert summary["patcher"] == DEFAULT_PATCHER and summary["thickness_rmse_mm"] < 0.5
    for name in ("thickness.tiff", "uncertainty.tiff", "front.ply", "back.ply", "report.html"):
        assert (out / name).is_file()
    # An existing output directory is refused, the input is never touched.
    assert main(["measure", str(capture_dir), "--out", str(out), "--quiet"]) == EXIT_BAD_INPUT
    assert "--overwrite" in capsys.readouterr().err
    assert sorted(p.name for p in capture_dir.rglob("*")) == before
    # A tolerance far below the noise fails some pixels: exit code 1.
    tight = ["--nominal-mm", "30", "--tolerance-mm", "0.001", "--overwrite", "--quiet"]
    assert main(["measure", str(capture_dir), "--out", str(out), *tight]) == EXIT_OUT_OF_TOLERANCE
    wide = ["--nominal-mm", "30", "--tolerance-mm", "5", "--overwrite", "--quiet"]
    assert main(["measure", str(capture_dir), "--out", str(out), *wide]) == EXIT_OK


def test_cli_measure_bad_input_names_the_file(tmp_path: Path, capsys):
    missing = tmp_path / "nothing-here"
    assert main(["measure", str(missing), "--out", str(tmp_path / "o"), "--quiet"]) == EXIT_BAD_INPUT
    assert "nothing-here" in capsys.readouterr().err


def test_mount_is_found_from_depth_alone(small_capture):
    from glassgauge.reconstruct import depth_stack_to_path, detect_mount

    capture = small_capture()
    first = capture.positions[0]
    obj, _, _ = depth_stack_to_path(first.object.depth_mm, capture.sensor)
    ref, _, _ = depth_stack_to_path(first.reference.depth_mm, capture.sensor)
    found = detect_mount(obj, ref)
    assert capture.ground_truth is not None
    truth = np.asarray(capture.ground_truth.masks["mount"], dtype=bool)
    # Eroded, so nearly all found pixels are mount; no glass pixel is ever taken.
    assert found.sum() > 0.5 * truth.sum()
    assert (found & truth).sum() > 0.99 * found.sum()
    assert not (found & glass(capture)).any()
    with pytest.raises(GlassgaugeError, match="min_gap_mm"):
        detect_mount(obj, ref, min_gap_mm=0.0)


def test_measure_fixes_the_plate_position_with_the_detected_mount(small_capture):
    capture = small_capture()
    m = measure(capture, MeasureParams())
    assert m.position_determined and m.position_source == "mount"
    truth = capture.ground_truth
    assert truth is not None
    ok = m.valid & glass(capture)
    err = np.linalg.norm(m.front_mm[ok] - truth.front_mm[ok], axis=-1)
    assert np.median(err) < 1.0


def test_fill_sigma_is_larger_where_the_fill_extrapolates():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:100, 0:100].astype(np.float64)
    measured = np.zeros((100, 100), dtype=bool)
    measured[10:90, 10:90] = True
    # A tilted excess path with a little noise: interpolated well, extrapolated flat at the rim.
    excess = 50.0 + 0.1 * yy + 0.05 * xx + rng.normal(0.0, 0.05, yy.shape)
    sigma = np.full(yy.shape, 0.05)
    inner = (yy - 60.0) ** 2 + (xx - 60.0) ** 2 < 8.0**2
    rim = ((yy - 10.0) ** 2 + (xx - 30.0) ** 2 < 10.0**2) & measured
    target = inner | rim
    measured &= ~target

    def fill_crop(values: np.ndarray, hide: np.ndarray) -> np.ndarray:
        return fill(np.where(hide, np.nan, values), hide, method="fgs")

    out = fill_sigma(np.where(measured, excess, np.nan), sigma, measured, target, fill_crop, 9)
    assert np.isfinite(out[target]).all() and not np.isfinite(out[~target]).any()
    assert np.median(out[rim]) > 1.5 * np.median(out[inner])


def test_holes_across_a_step_are_not_filled():
    h, w = 40, 60
    thickness = np.full((h, w), 20.0)
    thickness[:, 30:] = 25.0  # a 5 mm step at column 30
    valid = np.ones((h, w), bool)
    across = np.zeros((h, w), bool)
    across[15:25, 25:35] = True
    inside = np.zeros((h, w), bool)
    inside[5:12, 5:12] = True
    out = holes_across_regions(across | inside, thickness, valid, jump_mm=0.6)
    np.testing.assert_array_equal(out, across)


def test_wedge_holes_stay_unmeasured_with_a_fill(small_capture):
    capture = small_capture(noise=False, scene_name="wedge")
    unpatched = measure(capture, MeasureParams(patcher="none"))
    patched = measure(capture, MeasureParams(patcher="fgs"))
    if "measured" not in unpatched.message:
        pytest.skip("the small wedge was solved with the parallel model")
    assert "holes left unmeasured" in patched.message
    np.testing.assert_array_equal(patched.valid, unpatched.valid)


def test_light_paths_reuse_given_decodes_and_check_their_count(small_capture):
    from glassgauge.patterns import decode_board
    from glassgauge.reconstruct import light_paths_from_capture

    capture = small_capture()
    decodes = [decode_board(pos.object.ir, capture.board) for pos in capture.positions]
    own = light_paths_from_capture(capture)
    given = light_paths_from_capture(capture, object_decoded=decodes)
    np.testing.assert_array_equal(own.valid, given.valid)
    np.testing.assert_array_equal(own.board_mm, given.board_mm)
    with pytest.raises(GlassgaugeError, match="object_decoded"):
        light_paths_from_capture(capture, object_decoded=decodes[:1])


def _reconstruction(thickness: np.ndarray, valid: np.ndarray, exit_mode: str) -> Reconstruction:
    nan3 = np.full((*thickness.shape, 3), np.nan)
    return Reconstruction(
        front_mm=nan3, back_mm=nan3, front_normal=nan3, back_normal=nan3, thickness_mm=thickness,
        uncertainty_mm=np.full(thickness.shape, 0.1), valid=valid, n=1.5, n_group=1.52, n_std=0.0,
        position_determined=False, position_source="undetermined", position_std_mm=float("nan"),
        converged=True, message="", solver="default", iterations=1, extra={"exit_mode": exit_mode},
    )


def test_the_re_solve_policy_trusts_a_fill_only_on_plane_parallel_regions():
    h, w = 40, 60
    thickness = np.full((h, w), 20.0)
    valid = np.ones((h, w), bool)
    filled = np.zeros((h, w), bool)
    filled[5:12, 5:12] = True
    keep = choose_fill(_reconstruction(thickness, valid, "parallel"), filled, edge_jump_mm=0.6)
    assert keep.action == "keep" and not keep.exclude.any() and keep.note == ""
    # Measured exit direction (wedge, lens): no fill is trusted.
    unfill = choose_fill(_reconstruction(thickness, valid, "measured"), filled, edge_jump_mm=0.6)
    assert unfill.action == "unfill" and (unfill.exclude == filled).all() and "unmeasured" in unfill.note
    # A hole across a 5 mm step: that hole alone stays unmeasured.
    stepped = np.where(np.arange(w)[None, :] < 30, 20.0, 25.0) * np.ones((h, 1))
    across = np.zeros((h, w), bool)
    across[15:25, 25:35] = True
    refill = choose_fill(_reconstruction(stepped, valid, "parallel"), filled | across, edge_jump_mm=0.6)
    assert refill.action == "refill"
    np.testing.assert_array_equal(refill.exclude, across)
    assert choose_fill(_reconstruction(thickness, valid, "measured"), np.zeros((h, w), bool), 0.6).action == "keep"


def test_every_solver_setting_reaches_the_solver(small_capture):
    capture = small_capture()
    m = measure(capture, MeasureParams(solver=SolverParams(solver="paper", paper_iterations=5), patcher="none"))
    assert m.solver == "paper" and m.reconstruction.solver == "paper"
    assert m.patcher == "none" and not (m.valid & m.holes).any()
    with pytest.raises(GlassgaugeError, match="distance_mm"):
        SolverParams(position_cue="distance")


def _measure_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    add_measure_options(parser)
    return parser


def test_every_solver_setting_has_a_measure_option_with_units_and_a_round_trip():
    fields = [f.name for f in dataclasses.fields(SolverParams)]
    assert set(SOLVER_OPTIONS) == set(fields)
    for name in fields:
        option, text = SOLVER_OPTIONS[name]
        # Lengths and widths name their unit in the help.
        if name.endswith("_mm"):
            assert text.rstrip().endswith(("mm", "mm^-2")) or ", mm" in text, name
        if name.endswith("_px"):
            assert "pixels" in text, name
    parser = _measure_parser()
    base = ["--out", "x"]
    assert params_from_args(parser.parse_args(base)).solver == SolverParams()
    changed = SolverParams(
        solver="paper", window=5, edge_jump_mm=0.8, exit_direction="measured", position_cue="distance",
        distance_mm=640.0, distance_std_mm=0.4, position_tol_mm=0.5, thickness_tol_mm=0.7, profile_steps=9,
        marker_floor_mm=0.3, marker_thickness_mm=0.2, rim_px=3, iterations=4, levels=2, tol=1e-8,
        paper_lambda=2e-3, paper_iterations=50,
        index_dispersion=0.02, noise_correlation_px=1.5, outlier_k=5.0, outlier_size_px=7, mount_touch_mm=0.4,
        hole_margin_px=2, edge_margin_px=1, ring_test_k=3.0, clip_sigma=2.5, scatter_inflation=False,
        debias_window=False,
    )
    argv = list(base)
    for name in fields:
        option, _ = SOLVER_OPTIONS[name]
        value = getattr(changed, name)
        assert value != getattr(SolverParams(), name), name
        argv += [f"--no-{option[2:]}"] if value is False else [option, str(value)]
    assert params_from_args(parser.parse_args(argv)).solver == changed
    with pytest.raises(GlassgaugeError, match="window"):
        params_from_args(parser.parse_args([*base, "--window", "4"]))
    assert params_from_args(parser.parse_args(base)).corrections is None
    stated = params_from_args(parser.parse_args([*base, "--stage-std-mm", "0.4"])).corrections
    assert stated is not None and stated.stage_sigma_mm == 0.4 and stated.stage
    with pytest.raises(GlassgaugeError, match="stage_sigma_mm"):
        params_from_args(parser.parse_args([*base, "--stage-std-mm", "-1"]))


def test_moved_stage_functions_stay_importable_from_the_pipeline():
    for name in ("choose_fill", "FillDecision", "choose_indices", "index_term", "IndexChoice",
                 "find_holes", "glare_mask", "white_ir"):
        assert getattr(pipeline, name) is getattr(rec, name), name
