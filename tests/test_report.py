"""Tests of the Measurement result, summary.json, figures, PLY/TIFF and report.html."""

from __future__ import annotations

import base64
import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import tifffile
from matplotlib.figure import Figure
from plyfile import PlyData

from glassgauge.camera import Intrinsics, pixel_rays
from glassgauge.errors import GlassgaugeError
from glassgauge.measurement import Measurement
from glassgauge.metrics import coverage, thickness_error_stats, tolerance_check
from glassgauge.outdir import MARKER_NAME, read_marker
from glassgauge.reconstruct import Reconstruction
from glassgauge.report import (
    OUTPUT_FILES,
    figures,
    json_safe,
    read_ply,
    render_report,
    summarize,
    summary_to_json,
    write_outputs,
    write_ply,
)

NOMINAL_MM = 30.0
NOISE_MM = 0.1


def make_plate_measurement(
    height: int = 40,
    width: int = 50,
    *,
    tilt_deg: float = 15.0,
    seed: int = 0,
    tolerance_mm: float | None = None,
    with_truth: bool = True,
) -> Measurement:
    """A tilted 30 mm plate 650 mm away, filling the middle of the image.

    The front surface is the plane through (0, 0, 650) with unit normal
    ``N = (sin a, 0, -cos a)`` (towards the camera); the back surface is the
    front one moved by 30 mm along ``-N``. Measured thickness is 30 mm plus
    Gaussian noise of 0.1 mm, stated uncertainty 0.1 mm; 4 % of the plate's
    pixels are depth holes that the reconstruction left unmeasured. The
    surface point maps extend over the whole image.
    """
    rng = np.random.default_rng(seed)
    f = 0.7 * width
    intr = Intrinsics(width, height, f, f, (width - 1) / 2, (height - 1) / 2)
    rays = pixel_rays(intr)
    a = np.deg2rad(tilt_deg)
    normal = np.array([np.sin(a), 0.0, -np.cos(a)])
    s = (np.array([0.0, 0.0, 650.0]) @ normal) / (rays @ normal)
    front = rays * s[..., None]
    back = front - NOMINAL_MM * normal
    plate = np.zeros((height, width), bool)
    plate[height // 8 : height - height // 8, width // 8 : width - width // 8] = True
    holes = plate & (rng.random((height, width)) < 0.04)
    valid = plate & ~holes
    thickness = np.where(
        valid, NOMINAL_MM + NOISE_MM * rng.standard_normal((height, width)), np.nan
    )
    nan3 = np.full((height, width, 3), np.nan)
    depth_after = np.where(plate, front[..., 2], 900.0)
    v, u = np.mgrid[0:height, 0:width].astype(float)
    board_valid = rng.random((height, width)) > 0.02
    rec = Reconstruction(
        front_mm=front,
        back_mm=back,
        front_normal=np.where(valid[..., None], normal, nan3),
        back_normal=np.where(valid[..., None], normal, nan3),
        thickness_mm=thickness,
        uncertainty_mm=np.where(valid, NOISE_MM, np.nan),
        valid=valid,
        n=1.5098,
        n_group=1.5249,
        n_std=0.0,
        position_determined=True,
        position_source="distance",
        position_std_mm=0.2,
        converged=True,
        message="synthetic",
        solver="closed-form",
        iterations=1,
    )
    return Measurement(
        reconstruction=rec,
        depth_before_mm=np.where(holes, np.nan, depth_after),
        depth_after_mm=depth_after,
        holes=holes,
        board_x_mm=np.where(board_valid, 4.0 * u, np.nan),
        board_y_mm=np.where(board_valid, 4.0 * v, np.nan),
        board_valid=board_valid,
        patcher="median",
        timings_s={"decode": 0.5, "reconstruct": 1.25},
        ground_truth_thickness_mm=np.where(plate, NOMINAL_MM, np.nan) if with_truth else None,
        object_mask=plate if with_truth else None,
        nominal_mm=NOMINAL_MM,
        tolerance_mm=tolerance_mm,
        source="synthetic plate",
    )


@pytest.fixture(scope="module")
def plate() -> Measurement:
    return make_plate_measurement(tolerance_mm=0.25)


@pytest.fixture(scope="module")
def written(plate: Measurement, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return write_outputs(plate, tmp_path_factory.mktemp("out") / "result")


# --- Measurement ---------------------------------------------------------------------------


def test_measurement_converts_and_exposes_measured(plate: Measurement) -> None:
    assert plate.thickness_mm.dtype == np.float64
    assert plate.shape == (40, 50)
    np.testing.assert_array_equal(plate.measured, plate.valid & np.isfinite(plate.thickness_mm))
    assert plate.reference_mm == NOMINAL_MM
    assert plate.truth_region is not None and plate.truth_region.sum() == plate.object_mask.sum()


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("reconstruction", None, "reconstruction"),
        ("depth_before_mm", np.zeros(5), "depth_before_mm"),
        ("depth_after_mm", np.zeros((40, 49)), "depth_after_mm"),
        ("holes", np.ones((40, 50), np.uint8), "holes"),
        ("object_mask", np.ones((4, 5), bool), "object_mask"),
        ("patcher", None, "patcher"),
        ("timings_s", {"decode": -1.0}, "timings_s"),
        ("nominal_mm", 0.0, "nominal_mm"),
    ],
)
def test_measurement_rejects_bad_fields(plate: Measurement, field: str, value, match: str) -> None:
    with pytest.raises(GlassgaugeError, match=match):
        replace(plate, **{field: value})


def _with_rec(plate: Measurement, **changes) -> Measurement:
    return replace(plate, reconstruction=replace(plate.reconstruction, **changes))


def test_measurement_reads_the_reconstruction(plate: Measurement) -> None:
    rec = plate.reconstruction
    np.testing.assert_array_equal(plate.thickness_mm, rec.thickness_mm)
    assert plate.refractive_index == rec.n and plate.group_index == rec.n_group
    # A given index has no uncertainty: None, not 0; the pipeline's notes follow the solver's message.
    assert plate.n_std is None and _with_rec(plate, n_std=0.01).n_std == 0.01
    assert replace(plate, notes=("holes left unmeasured",)).message == "synthetic; holes left unmeasured"


def test_undetermined_position_is_stored_as_none(plate: Measurement) -> None:
    assert _with_rec(plate, position_std_mm=float("nan")).position_std_mm is None
    assert summarize(_with_rec(plate, position_std_mm=0.5))["position_std_mm"] == 0.5


def test_tolerance_needs_a_reference(plate: Measurement) -> None:
    with pytest.raises(GlassgaugeError, match="tolerance_mm"):
        replace(plate, nominal_mm=None, ground_truth_thickness_mm=None, tolerance_mm=0.5)
    # Ground truth alone gives the reference: its median thickness.
    m = replace(plate, nominal_mm=None, tolerance_mm=0.5)
    assert m.reference_mm == pytest.approx(NOMINAL_MM)


# --- summary -------------------------------------------------------------------------------

REQUIRED_KEYS = {
    "thickness_mean_mm",
    "thickness_std_mm",
    "thickness_min_mm",
    "thickness_max_mm",
    "valid_fraction",
    "refractive_index",
    "group_index",
    "solver",
    "patcher",
    "timings_s",
    "versions",
}
TRUTH_KEYS = {"thickness_rmse_mm", "thickness_bias_mm", "relative_error_percent"}


def test_summary_values_follow_the_metrics(plate: Measurement) -> None:
    s = summarize(plate)
    assert REQUIRED_KEYS | TRUTH_KEYS | {"pass", "failing_area_mm2"} <= s.keys()
    values = plate.thickness_mm[plate.measured]
    assert s["thickness_mean_mm"] == pytest.approx(values.mean())
    assert s["thickness_std_mm"] == pytest.approx(values.std())
    assert s["thickness_min_mm"] == values.min() and s["thickness_max_mm"] == values.max()
    assert s["valid_fraction"] == pytest.approx(plate.measured.sum() / plate.object_mask.sum())
    assert s["valid_fraction_basis"] == "object_mask"
    stats = thickness_error_stats(
        plate.thickness_mm, plate.ground_truth_thickness_mm, plate.measured
    )
    assert s["thickness_rmse_mm"] == pytest.approx(stats["rmse_mm"])
    assert s["thickness_bias_mm"] == pytest.approx(stats["bias_mm"])
    assert s["relative_error_percent"] == pytest.approx(100 * stats["rmse_mm"] / NOMINAL_MM)
    # The noise is 0.1 mm, so the RMSE must be close to it (about 1200 pixels).
    assert s["thickness_rmse_mm"] == pytest.approx(NOISE_MM, rel=0.1)
    check = tolerance_check(plate.thickness_mm, NOMINAL_MM, 0.25, mask=plate.measured)
    assert s["pass"] is check.passed is False  # 0.25 mm = 2.5 sigma: some pixels fail
    assert s["failing_px"] == check.failing.sum() > 0
    assert s["failing_fraction"] == pytest.approx(check.failing_fraction)
    # The stated 0.1 mm sigma is the true noise, so 95 % intervals cover about 95 %.
    assert s["uncertainty_coverage_95"] == pytest.approx(0.95, abs=0.03)
    assert s["uncertainty_coverage_95"] == pytest.approx(
        coverage(plate.thickness_mm, plate.ground_truth_thickness_mm, plate.uncertainty_mm)
    )
    assert s["timings_s"]["total"] == pytest.approx(1.75)
    assert s["versions"]["numpy"] == np.__version__
    assert s["refractive_index"] == 1.5098 and s["group_index"] == 1.5249


def test_summary_areas_match_the_plate_geometry(plate: Measurement) -> None:
    s = summarize(plate)
    # Pixel solid angle cos^3(theta) / f^2 (theta off axis) times r^2 / cos(g) on the plane.
    pts = plate.front_mm[plate.measured]
    r = np.linalg.norm(pts, axis=1)
    cos_g = np.abs(pts @ plate.front_normal[plate.measured][0]) / r
    f = 0.7 * 50
    expected = np.sum((r / f) ** 2 * (pts[:, 2] / r) ** 3 / cos_g)
    assert s["measured_area_mm2"] == pytest.approx(expected, rel=0.03)
    frac = s["failing_px"] / s["n_measured_px"]
    assert s["failing_area_mm2"] == pytest.approx(frac * s["measured_area_mm2"], rel=0.1)
    # At an undetermined distance the area is unknown; the pixel counts remain.
    loose = summarize(_with_rec(plate, position_determined=False))
    assert loose["measured_area_mm2"] is None and loose["failing_area_mm2"] is None
    assert loose["failing_px"] == s["failing_px"]


def test_summary_without_truth_or_tolerance_omits_their_keys() -> None:
    m = make_plate_measurement(with_truth=False)
    s = summarize(m)
    assert REQUIRED_KEYS <= s.keys()
    assert not (TRUTH_KEYS | {"pass"}) & s.keys()
    assert s["valid_fraction_basis"] == "image"
    assert s["valid_fraction"] == pytest.approx(m.measured.mean())
    assert len(s["sample_points"]) == 10 and "truth_mm" not in s["sample_points"][0]


def test_summary_passes_a_wide_tolerance_and_is_strict_json() -> None:
    m = make_plate_measurement(tolerance_mm=1.0)
    s = summarize(m)
    assert s["pass"] is True and s["failing_px"] == 0 and s["failing_area_mm2"] == 0.0
    json.loads(summary_to_json(s))


def test_summary_nan_becomes_null() -> None:
    m = make_plate_measurement()
    empty = _with_rec(m, valid=np.zeros(m.shape, bool))
    s = summarize(empty)
    assert s["thickness_mean_mm"] is None and s["thickness_rmse_mm"] is None
    assert s["valid_fraction"] == 0.0
    # Points still sit on the glass region, but nothing was measured there.
    assert [p["thickness_mm"] for p in s["sample_points"]] == [None] * 10
    no_truth = summarize(replace(empty, ground_truth_thickness_mm=None, object_mask=None))
    assert no_truth["sample_points"] == []
    text = summary_to_json(s)
    assert "NaN" not in text and json.loads(text)["thickness_std_mm"] is None


def test_json_safe_types() -> None:
    value = {"a": np.float32(np.nan), 3: (np.int64(2), np.bool_(True)), "b": np.arange(2.0)}
    assert json_safe(value) == {"a": None, "3": [2, True], "b": [0.0, 1.0]}
    assert json_safe(float("-inf")) is None
    with pytest.raises(GlassgaugeError, match="set"):
        json_safe({1, 2})


def test_sample_points_carry_the_truth(plate: Measurement) -> None:
    points = summarize(plate)["sample_points"]
    assert len(points) == 10
    for p in points:
        assert plate.object_mask[p["row"], p["col"]]
        assert p["truth_mm"] == NOMINAL_MM
        # A 5 x 5 mean of 0.1 mm noise has sigma 0.02 mm.
        assert abs(p["thickness_mm"] - NOMINAL_MM) < 0.1


# --- figures -------------------------------------------------------------------------------


def test_figures_are_figures_with_labelled_colour_bars(plate: Measurement) -> None:
    fig = figures.thickness_map_figure(plate.thickness_mm)
    assert isinstance(fig, Figure)
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert "thickness (mm)" in labels
    err = figures.error_map_figure(
        plate.thickness_mm, plate.ground_truth_thickness_mm, limit_mm=0.3
    )
    image = err.axes[0].images[0]
    assert image.get_clim() == (-0.3, 0.3)
    surf = figures.surfaces_3d_figure(plate.front_mm, plate.back_mm, max_points=100)
    offsets = [len(c.get_offsets()) for c in surf.axes[0].collections]
    assert len(offsets) == 2 and all(25 <= n <= 100 for n in offsets)
    # The stride follows the finite points: a 20 x 20 patch of a 200 x 200 map gets 100 points.
    small = np.full((200, 200, 3), np.nan)
    small[90:110, 90:110] = [0.0, 0.0, 600.0]
    surf = figures.surfaces_3d_figure(small, small + np.array([0.0, 0.0, 30.0]), max_points=100)
    assert [len(c.get_offsets()) for c in surf.axes[0].collections] == [100, 100]
    with pytest.raises(GlassgaugeError, match="truth_mm"):
        figures.error_map_figure(plate.thickness_mm, np.zeros((3, 3)))


def test_pass_fail_figure_classes(plate: Measurement) -> None:
    check = tolerance_check(plate.thickness_mm, NOMINAL_MM, 0.25)
    fig = figures.pass_fail_figure(
        plate.thickness_mm, check.failing, nominal_mm=NOMINAL_MM, tolerance_mm=0.25
    )
    classes = np.asarray(fig.axes[0].images[0].get_array())
    np.testing.assert_array_equal(classes == 2, check.failing)
    np.testing.assert_array_equal(classes == 0, ~np.isfinite(plate.thickness_mm))


# --- PLY -----------------------------------------------------------------------------------


def test_ply_round_trip_and_standard_header(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(6, 7, 3)) * 100
    nrm = rng.normal(size=(6, 7, 3))
    pts[0, 0, 1] = np.nan
    nrm[2, 3, 0] = np.inf
    path = tmp_path / "cloud.ply"
    n = write_ply(path, pts, nrm, scalars={"thickness_mm": np.arange(42.0).reshape(6, 7)})
    assert n == 40
    header = path.read_bytes().split(b"end_header\n")[0].decode("ascii")
    assert header.startswith("ply\nformat binary_little_endian 1.0\n")
    assert "element vertex 40" in header
    for prop in ("x", "y", "z", "nx", "ny", "nz", "thickness_mm"):
        assert f"property float {prop}\n" in header
    keep = np.all(np.isfinite(pts), -1) & np.all(np.isfinite(nrm), -1)
    vertex = PlyData.read(str(path))["vertex"]
    np.testing.assert_array_equal(vertex["thickness_mm"], np.arange(42.0).reshape(6, 7)[keep])
    got_pts, got_nrm = read_ply(path)
    np.testing.assert_allclose(got_pts, pts[keep], rtol=1e-6)
    np.testing.assert_allclose(got_nrm, nrm[keep], rtol=1e-6)


def test_ply_rejects_bad_input(tmp_path: Path) -> None:
    with pytest.raises(GlassgaugeError, match="normals"):
        write_ply(tmp_path / "a.ply", np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(GlassgaugeError, match="ASCII"):
        write_ply(tmp_path / "a.ply", np.zeros((4, 3)), np.zeros((4, 3)), comments=("Müller",))
    with pytest.raises(GlassgaugeError, match="scalars"):
        write_ply(
            tmp_path / "a.ply", np.zeros((4, 3)), np.zeros((4, 3)), scalars={"x": np.zeros(4)}
        )
    (tmp_path / "bad.ply").write_text("not a ply")
    with pytest.raises(GlassgaugeError, match=r"bad\.ply"):
        read_ply(tmp_path / "bad.ply")


# --- write_outputs -------------------------------------------------------------------------


def test_outputs_files_and_contents(plate: Measurement, written: dict[str, Path]) -> None:
    assert set(written) == set(OUTPUT_FILES)
    out = written["summary"].parent
    assert sorted(p.name for p in out.iterdir()) == sorted([*OUTPUT_FILES.values(), MARKER_NAME])
    assert read_marker(out, "measurement") == sorted(OUTPUT_FILES.values())  # the marker lists them all
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp or lock left
    thickness = tifffile.imread(written["thickness"])
    assert thickness.dtype == np.float32 and thickness.shape == plate.shape
    np.testing.assert_array_equal(np.isnan(thickness), ~plate.measured)
    np.testing.assert_array_equal(
        thickness[plate.measured], plate.thickness_mm[plate.measured].astype(np.float32)
    )
    uncertainty = tifffile.imread(written["uncertainty"])
    assert uncertainty.dtype == np.float32
    np.testing.assert_array_equal(np.isnan(uncertainty), ~plate.measured)
    for key, pts in (("front", plate.front_mm), ("back", plate.back_mm)):
        got, normals = read_ply(written[key])
        np.testing.assert_allclose(got, pts[plate.measured], rtol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=1e-6)
    summary = json.loads(written["summary"].read_text())
    assert summary == json.loads(summary_to_json(summarize(plate)))


def test_report_html_is_self_contained(plate: Measurement, written: dict[str, Path]) -> None:
    text = written["report"].read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    # Every image is embedded; the only link target in the head is the empty icon.
    for src in re.findall(r'<img[^>]* src="([^"]*)"', text):
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1]).startswith(b"\x89PNG\r\n\x1a\n")
    assert not re.search(r'<script[^>]+src=', text) and not re.search(r'<link[^>]+href="(?!data:)', text)
    markup = re.sub(r"<script.*?</script>", "", text, flags=re.S)
    assert not re.search(r"(https?:|url\(|@import)", markup)
    # Verdict first, then the maps, the 3D view, diagnostics; the raw JSON folded away.
    order = [
        'id="verdict"', "FAIL", 'id="mean"', 'id="headline-map"', "<h2>Maps of the object</h2>",
        "<h2>Surfaces in 3D</h2>", "<h2>Validation against ground truth</h2>", "<h2>Exports</h2>",
        "<h2>Diagnostics (for the expert)</h2>", "Depth before and after patching", "Decoded correspondences",
        "<details><summary>Raw summary.json</summary>",
    ]
    positions = [text.find(marker) for marker in order]
    assert -1 not in positions and positions == sorted(positions), list(zip(order, positions, strict=True))
    assert "Plotly.newPlot" in text and 'id="surfaces-3d"' in text
    assert "&quot;thickness_rmse_mm&quot;" in text  # in the raw JSON only
    assert "holes_fraction" not in markup.split("<details><summary>Raw summary.json")[0]
    # Decimated surfaces: the page stays a few MB, most of it plotly.js.
    assert len(text) < 6_000_000


def test_report_headline_states_mean_with_expanded_uncertainty(plate: Measurement) -> None:
    from glassgauge.report.uncertainty import mean_uncertainty

    text = render_report(plate, interactive_3d=False)
    mu = mean_uncertainty(plate)
    # Two significant digits of U, the mean to the same decimal (GUM 7.2.6).
    d = max(0, 1 - int(np.floor(np.log10(mu.expanded_mm))))
    assert f"mean thickness {mu.mean_mm:.{d}f} &plusmn; {mu.expanded_mm:.{d}f} mm" in text
    assert "Plotly" not in text and "Static image of the surfaces" in text


@pytest.mark.parametrize("case", ["nothing measured", "no truth, no tolerance", "position unknown"])
def test_report_works_with_missing_pieces(case: str) -> None:
    m = make_plate_measurement(with_truth=case != "no truth, no tolerance", tolerance_mm=0.25)
    if case == "nothing measured":
        m = replace(m, reconstruction=replace(m.reconstruction, valid=np.zeros(m.shape, dtype=bool)))
        expected = "NOT DETERMINED"
    elif case == "no truth, no tolerance":
        m = replace(m, tolerance_mm=None, nominal_mm=None)
        expected = "MEASURED"
    else:
        m = replace(m, reconstruction=replace(m.reconstruction, position_determined=False))
        expected = "FAIL" if summarize(m)["pass"] is False else "PASS"
    text = render_report(m, interactive_3d=False)
    assert 'class="verdict v-' in text and f">{expected}</span>" in text
    if case == "position unknown":
        assert "in pixels (no mm scale: position not determined)" in text


def test_render_html_with_an_empty_summary() -> None:
    from glassgauge.report import render_html

    text = render_html({}, [])
    assert ">NOT DETERMINED</span>" in text and "no thickness measured" in text


def test_non_ascii_source_is_written(plate: Measurement, tmp_path: Path, fast_report: None) -> None:
    paths = write_outputs(replace(plate, source="Prüfling\nzwei"), tmp_path / "out")
    header = paths["front"].read_bytes().split(b"end_header")[0].decode("ascii")
    assert "comment source Pr\\xfcfling zwei" in header
    assert json.loads(paths["summary"].read_text())["source"] == "Prüfling\nzwei"


def test_report_html_escapes_text(plate: Measurement) -> None:
    text = render_report(replace(plate, source="<b>x&y</b>", tolerance_mm=None), interactive_3d=False)
    assert "&lt;b&gt;x&amp;y&lt;/b&gt;" in text and "<b>x" not in text
    assert "Out of tolerance" not in text


@pytest.fixture
def fast_report(monkeypatch: pytest.MonkeyPatch) -> None:
    """Skip the figures where a test is about the directory, not the report's content."""
    import glassgauge.report.outputs as outputs

    monkeypatch.setattr(outputs, "render_report", lambda m, s, dpi: f"<p>{m.source}</p>")


def test_existing_directory_is_refused_and_left_alone(
    plate: Measurement, tmp_path: Path, fast_report: None
) -> None:
    out = tmp_path / "result"
    paths = write_outputs(plate, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(GlassgaugeError, match="exists"):
        write_outputs(replace(plate, source="second"), out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    write_outputs(replace(plate, source="second"), out, overwrite=True)
    assert json.loads(paths["summary"].read_text())["source"] == "second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result"]


def test_overwrite_refuses_foreign_directories(plate: Measurement, tmp_path: Path) -> None:
    out = tmp_path / "capture"
    out.mkdir()
    (out / "manifest.json").write_text("{}")
    with pytest.raises(GlassgaugeError, match=r"manifest\.json"):
        write_outputs(plate, out, overwrite=True)
    assert (out / "manifest.json").read_text() == "{}"
    target = tmp_path / "file"
    target.write_text("data")
    with pytest.raises(GlassgaugeError, match="not a directory"):
        write_outputs(plate, target, overwrite=True)


def test_failure_leaves_nothing_behind(
    plate: Measurement, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fast_report: None
) -> None:
    import glassgauge.report.outputs as outputs

    def broken(*args, **kwargs):
        raise OSError("disk full")

    out = tmp_path / "result"
    write_outputs(plate, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    monkeypatch.setattr(outputs, "render_report", broken)
    with pytest.raises(GlassgaugeError, match="disk full"):
        write_outputs(plate, tmp_path / "new")
    with pytest.raises(GlassgaugeError, match="disk full"):
        write_outputs(plate, out, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result"]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_render_html_rejects_malformed_sample_points() -> None:
    from glassgauge.report import render_html

    with pytest.raises(GlassgaugeError, match=r"sample_points\[0\]"):
        render_html({"sample_points": [{"row": "3", "col": 4}]}, [])
    with pytest.raises(GlassgaugeError, match="sample_points"):
        render_html({"sample_points": {"row": 3}}, [])


def test_sample_points_round_trip_through_summary_json(plate: Measurement) -> None:
    from glassgauge.report.summary import sample_points_of

    summary = summarize(plate)
    points = sample_points_of(json.loads(summary_to_json(summary)))
    assert points == summary["sample_points"] and len(points) > 0
    assert all(isinstance(p["row"], int) and isinstance(p["col"], int) for p in points)
