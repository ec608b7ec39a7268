"""The panel report page: verdict first, self-contained, escaped; built from synthetic stitched tiles."""

import re

import numpy as np
import pytest

from glassgauge.errors import GlassgaugeError
from glassgauge.mosaic import stitch_tiles
from glassgauge.report.panel import PanelView, panel_map_axes, render_panel_report, unmeasured_inside
from test_mosaic import two_tiles


@pytest.fixture(scope="module")
def view():
    panel = stitch_tiles(two_tiles(np.random.default_rng(5)), np.array([1.0, 0.0, 0.0]), spacing_mm=8.0,
                         independent_mm=16.0)
    return PanelView(
        thickness_mm=panel.thickness_mm, uncertainty_mm=panel.uncertainty_mm, tile_count=panel.tile_count,
        tile_valid=panel.tile_valid, tile_names=panel.tile_names, a0_mm=panel.grid.a0_mm, b0_mm=panel.grid.b0_mm,
        spacing_mm=panel.grid.spacing_mm, truth_mm=panel.truth_mm,
        tile_maps=(np.full((72, 96), 10.0), np.full((72, 96), 10.0)),
    )


def summary(**extra):
    base = {
        "name": "<panel & co>", "n_tiles": 2, "panel_extent_mm": [900.0, 500.0], "measured_area_mm2": 4.0e5,
        "thickness_mean_mm": 10.01, "thickness_mean_expanded_uncertainty_mm": 0.004, "thickness_min_mm": 9.8,
        "thickness_max_mm": 10.3, "overlaps_consistent": False, "offsets_refined": True,
        "overlaps": [{"tiles": ["a", "b"], "n_points": 40, "chi2_reduced": 12.0, "p_value": 1e-9,
                      "mean_difference_mm": -0.3, "mean_difference_std_mm": 0.01, "consistent": False}],
        "offsets": [{"capture": "b", "stage_reading_mm": [400.0, 0.0], "refined_reading_mm": [400.0, 2.9],
                     "lateral_mm": [0.0, 1.5], "lateral_std_mm": [None, 0.4], "normal_mm": 0.1, "normal_std_mm": 0.01,
                     "tilt_mrad": [0.0, 0.1], "note": "lateral offset along a not determined"}],
        "tiles": [{"capture": "a", "thickness_mean_mm": 10.0, "panel_coverage": 0.6, "thickness_determined": True,
                   "pixels_by_outcome": {"measured": 5000, "depth hole": 20}}],
    }
    base.update(extra)
    return base


def test_verdict_first_and_every_part_present(view):
    page = render_panel_report(summary(nominal_mm=10.0, tolerance_mm=0.2, **{"pass": False},
                                       failing_fraction=0.01, failing_area_mm2=4000.0), view)
    assert page.index("FAIL") < page.index("Deviation from nominal") < page.index("Maps of the panel")
    assert "10.0100 mm ± 0.0040 mm" in page
    assert "INCONSISTENT" in page and "-0.3000 ± 0.0100" in page
    assert "(not determined)" in page and "depth hole" in page
    assert "&lt;panel &amp; co&gt;" in page and "<panel & co>" not in page
    for link in re.findall(r'(?:src|href)="([^"]+)"', page):
        assert link.startswith("data:") or "/" not in link, link
    # Five maps with ground truth and a tolerance: deviation, thickness, uncertainty, tiles, error; two tiles.
    assert page.count("data:image/png;base64,") == 5 + 2


def test_overlap_parts_tile_offsets_and_undetermined_lateral_are_stated(view):
    page = render_panel_report(summary(
        overlaps=[{"tiles": ["a", "b"], "n_points": 40, "chi2_reduced": 1.02, "p_value": 0.4,
                   "mean_difference_mm": -0.02, "mean_difference_std_mm": 0.11, "mean_difference_noise_std_mm": 0.004,
                   "mean_difference_se": -5.0, "mean_p_value": 0.86, "consistent": True}],
        tile_offsets={"note": "relative offsets in the overlaps", "loop_chi2": None, "loop_dof": 0,
                      "loop_p_value": None, "tiles": [{"capture": "a", "offset_mm": -0.01, "std_mm": 0.002},
                                                      {"capture": "b", "offset_mm": 0.01, "std_mm": 0.002}]},
        lateral_refinement="not converged after 6 steps", lateral_determined_from_data=False,
        lateral_note="the data do not determine the tiles' lateral offsets", placement_std_mm=[[1.0, 1.0]] * 2,
        lateral_thickness_effect_mm={"median": 0.0007, "max": 0.0032},
    ), view)
    assert "-0.0200 ± 0.1100" in page and "noise se (mm)" in page and "5.0 standard errors of the noise" in page
    assert "+0.0100 ± 0.0020" in page or "0.0100 ± 0.0020" in page
    assert "not determined from the data (not converged after 6 steps): stage readings kept ± 1 mm" in page
    assert "at most 0.0032 mm" in page


def test_no_tolerance_measured_verdict_and_thickness_headline(view):
    page = render_panel_report(summary(), view)
    assert "MEASURED" in page and "Deviation from nominal" not in page


def test_axes_in_panel_mm_and_holes_counted(view):
    axes = panel_map_axes(view)
    assert axes.unit == "mm"
    assert axes.centres_x[0, 0] == view.a0_mm and axes.centres_y[1, 0] == pytest.approx(view.b0_mm + view.spacing_mm)
    n, area = unmeasured_inside(view)
    assert n >= 0 and area == pytest.approx(n * view.spacing_mm**2)


def test_view_checks_shapes(view):
    with pytest.raises(GlassgaugeError, match="tile_valid"):
        PanelView(view.thickness_mm, view.uncertainty_mm, view.tile_count, view.tile_valid[:1], view.tile_names,
                  0.0, 0.0, 2.0)
