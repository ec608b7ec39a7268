"""The simulator's former blind spots, measured end to end: no mount, a 1 degree wedge, a strong lens (issue 12).

Each scene is seen against the bare board (no mount, no marker, no distance:
no cue fixes the object's position along the rays). What a measuring
instrument owes the user there is an uncertainty that covers the error, or
a plain "not determined" with the reason; a wrong thickness with a tight
uncertainty is the failure these tests look for. Small captures (128 x 106,
a coarser board, 5 frames) keep each test to a few seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cache

import numpy as np
import pytest
from scipy import ndimage

from glassgauge.camera import Intrinsics
from glassgauge.capture import CaptureSet
from glassgauge.errors import GlassgaugeError
from glassgauge.measurement import Measurement
from glassgauge.patterns import decode_board
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.pipeline import MeasureParams, choose_indices, measure
from glassgauge.reconstruct import exit_model, light_paths_from_capture, reconstruct
from glassgauge.reconstruct.front_parts import part_targets
from glassgauge.reconstruct.result import SolverParams
from glassgauge.reconstruct.solver_default import _spread
from glassgauge.simulate import SensorSpec, builtin_scene, simulate_capture

# 4.3 mm per pixel at 650 mm: the 160 mm wedge spans about 37 px, the 110 mm lens about 25 px.
SMALL_CAMERA = Intrinsics(width=128, height=106, fx=150.0, fy=150.0, cx=63.5, cy=52.5)


@dataclass(frozen=True)
class Scored:
    """A measurement scored against the simulator's ground truth."""

    measurement: Measurement
    #: Pixels whose centre ray passes through the glass to both boards.
    n_through: int
    #: Share of those the measurement reports a thickness for.
    measured_share: float
    #: Share of the measured pixels whose error lies within the 95 % interval (1.96 sigma).
    coverage: float
    rmse_mm: float
    #: Camera-frame z of the measured front points, mm.
    front_z_mm: np.ndarray


@cache
def _capture(name: str, seed: int) -> CaptureSet:
    scene = replace(
        builtin_scene(name),
        sensor=SensorSpec(intrinsics=SMALL_CAMERA, supersample=1, lens_blur_sigma_px=0.5),
        board=BoardPatternSpec(bits_x=6, bits_y=6, phase_steps=4),
        n_frames=5,
    )
    return simulate_capture(scene, seed=seed)


@cache
def scored(name: str, seed: int = 3) -> Scored:
    capture = _capture(name, seed)
    truth = capture.ground_truth
    assert truth is not None
    m = truth.masks
    through = np.asarray(m["transmitted"] & m["board_near"] & m["board_far"], dtype=bool)
    result = measure(capture, MeasureParams())
    ok = through & np.asarray(result.valid, dtype=bool)
    err = (result.thickness_mm - truth.thickness_mm)[ok]
    sigma = result.uncertainty_mm[ok]
    return Scored(
        measurement=result,
        n_through=int(through.sum()),
        measured_share=float(ok.sum() / max(1, through.sum())),
        coverage=float(np.mean(np.abs(err) <= 1.96 * sigma)) if err.size else float("nan"),
        rmse_mm=float(np.sqrt(np.mean(err**2))) if err.size else float("nan"),
        front_z_mm=np.asarray(result.reconstruction.front_mm[..., 2])[ok],
    )


def test_scenes_have_no_cue():
    """The scenes measured here hold nothing that fixes the position: no mount, no marker (the plate: test_nomount)."""
    for name in ("wedge1_nomount", "lens150_nomount"):
        capture = _capture(name, seed=3)
        assert capture.metadata["mount"]["kind"] == "none"
        masks = capture.ground_truth.masks
        assert not masks["mount"].any() and "marker" not in masks
        assert masks["transmitted"].sum() > 400


def test_wedge1_without_a_cue_is_covered_or_not_determined():
    """A 1 degree wedge without a cue: the 95 % interval covers the error, or the thickness is reported undetermined.

    The exit direction is measured there, so the position along the rays is
    not fixed by a plate's closed form; the uncertainty must hold that mode.
    """
    s = scored("wedge1_nomount")
    m = s.measurement
    # Measured (seed 3): coverage 1.00 (median sigma 2.2 mm, RMSE 0.29 mm) on 0.42 of the 1303 through
    # pixels, thickness_determined False with the position's +-231 mm named; seeds 4, 5: coverage 1.00.
    assert s.measured_share > 0.2
    assert s.coverage >= 0.90 or not m.thickness_determined
    if not m.thickness_determined:
        # The user is told what would fix it.
        assert any(cue in m.not_determined_reason for cue in ("mount", "distance", "marker"))
    assert (s.front_z_mm > 0).all()


@pytest.mark.xfail(
    strict=True,
    reason=(
        "issue 12: lens150 without a cue, coverage 0.908 / 0.920 / 0.500 at seeds 3 / 4 / 5 (target >= 0.90; "
        "measured on fa2fdcd and s8-lens alike): every part beside the glare ranges over its own position "
        "interval, but a part's shape is off too (its true ranges over the solved ones vary by 2-4 %), which "
        "the scaled fronts do not reach; at full resolution (1.1 mm/px, 30 frames) the same scene covers 1.000"
    ),
)
def test_strong_lens_without_a_cue_uncertainty_covers_its_error():
    # A seed with no measured pixel has coverage NaN, which min() would skip.
    assert all(scored("lens150_nomount", seed).coverage >= 0.90 for seed in (3, 4, 5))


@pytest.mark.xfail(
    strict=True,
    reason=(
        "issue 12: lens150 without a cue is measured on 0.225 of its 484 through pixels (target >= 0.65): "
        "34 % of the through pixels are holes, 28 % glare (seed 3), and the fill is not trusted on a measured "
        "exit (kept, it measures 0.71 but covers about 0.86; at full resolution 0.74 at 0.81, s6-lens)"
    ),
)
def test_strong_lens_without_a_cue_is_measured_on_most_of_its_pixels():
    s = scored("lens150_nomount")
    assert s.measured_share >= 0.65


def test_bounded_spread_holds_every_position_inside_the_interval():
    """Bounded only: the 95 % interval holds the thickness at every position profiled inside the interval.

    T(m) need not be monotonic and an end can have no physical path (NaN):
    the ends alone then understate the spread.
    """
    t_0 = np.array([20.0, 20.0])
    t_lo = np.array([np.nan, 19.0])  # the near end has no path at the first pixel
    t_hi = np.array([20.5, 21.0])
    inside = [np.array([17.0, 20.2]), np.array([18.5, np.nan])]
    sigma = _spread(t_lo, t_0, t_hi, True, inside)
    deviations = np.abs(np.stack([t_lo, t_hi, *inside]) - t_0)
    np.testing.assert_allclose(1.96 * sigma, np.nanmax(deviations, axis=0))
    # The ends alone would have claimed 0.5 mm at the first pixel against a 3 mm spread.
    assert 1.96 * _spread(t_lo, t_0, t_hi, True)[0] == pytest.approx(0.5)
    # A determined position keeps the secant between its ends.
    np.testing.assert_allclose(_spread(t_lo, t_0, t_hi, False, inside), [0.5, 1.0])


def test_exit_model_is_the_solvers_choice_before_solving():
    """exit_model gives the exit model the solve then uses (the pipeline skips the solve the policy would drop)."""
    for name, expected in (("lens150_nomount", "measured"), ("plate30", "parallel")):
        capture = _capture(name, seed=3)
        decoded = [decode_board(pos.object.ir, capture.board) for pos in capture.positions]
        paths = light_paths_from_capture(capture, object_decoded=decoded)
        material = choose_indices(capture, MeasureParams()).material
        check = exit_model(paths, material)
        assert check is not None and check[0] == expected
        rec = reconstruct(paths, material)
        assert rec.extra["exit_mode"] == expected
        if expected == "parallel":
            # Its window means stand in for the solve's own: the same result.
            again = reconstruct(paths, material, smoothed=check[1])
            np.testing.assert_array_equal(again.thickness_mm, rec.thickness_mm)
        # Without an index the solve estimates it: the model cannot be told beforehand.
        assert exit_model(paths, None) is None
    notes = scored("lens150_nomount").measurement.notes
    assert any("filling is not trusted" in note for note in notes)


def _with_true_distance(name: str, seed: int) -> tuple[CaptureSet, Measurement]:
    """The small capture measured with the true mean front range over the object as the cue (+-1 mm)."""
    capture = _capture(name, seed)
    truth = capture.ground_truth
    assert truth is not None
    rng = np.linalg.norm(truth.front_mm, axis=-1)
    obj = np.asarray(truth.masks["object"], dtype=bool) & np.isfinite(rng)
    solver = SolverParams(position_cue="distance", distance_mm=float(np.mean(rng[obj])), distance_std_mm=1.0)
    return capture, measure(capture, MeasureParams(solver=solver))


def test_wedge_with_a_distance_cue_places_every_part_and_covers_its_error():
    """A wedge without a mount, a measured distance: every part of the measured surface sits at its range.

    Holes and glare cut the measured pixels into parts that no neighbour pair
    links, each with its own position mode; one mean over all of them once
    let a small part run off by 230 mm and pulled the rest 17 mm the other
    way (seed 3: coverage 0.89, RMSE 1.5 mm). Each part now keeps its mean
    from the joint start (measured: coverage 0.95, RMSE 0.32 mm, the front
    within 6.6 mm of the truth everywhere).
    """
    capture, result = _with_true_distance("wedge_nomount", seed=3)
    truth = capture.ground_truth
    assert truth is not None
    ok = np.asarray(result.valid, dtype=bool) & np.asarray(truth.masks["object"], dtype=bool)
    assert ok.sum() > 300
    front_range = np.linalg.norm(result.reconstruction.front_mm, axis=-1)
    assert np.max(np.abs(front_range - np.linalg.norm(truth.front_mm, axis=-1))[ok]) < 20.0
    err = (result.thickness_mm - truth.thickness_mm)[ok]
    covered = float(np.mean(np.abs(err) <= 1.96 * result.uncertainty_mm[ok]))
    assert covered >= 0.9 or not result.thickness_determined


def test_part_targets_keep_the_cues_mean_and_the_starts_placement():
    """Each part's target is its start mean scaled so that the pixel-weighted mean is the cue's range."""
    mask = np.zeros((4, 7), dtype=bool)
    mask[:, :3] = True
    mask[1:3, 5:] = True
    labels, n_parts = ndimage.label(mask)
    assert n_parts == 2
    start = np.where(labels == 1, 600.0, 630.0)
    targets = part_targets(start, mask, labels, 650.0)
    sizes = np.array([12.0, 4.0])
    assert float(np.dot(sizes, targets) / sizes.sum()) == pytest.approx(650.0)
    assert targets[1] / targets[0] == pytest.approx(630.0 / 600.0)


def test_a_lens_the_margins_leave_no_pixel_of_is_refused_with_the_margins_named():
    """When every pixel through the object is within the cleaning's margins, the error says so, not "no path"."""
    capture = _capture("lens150_nomount", seed=3)
    with pytest.raises(GlassgaugeError, match=r"the cleaning left none of the \d+ pixel\(s\).*hole_margin_px=12"):
        measure(capture, MeasureParams(solver=SolverParams(hole_margin_px=12)))
