"""A simulated two-tile session end to end: offsets refined, `glassgauge measure` on a mosaic, the panel report.

One session (1000 x 500 x 10 mm panel, 1 x 2 tiles 500 mm apart, 2x binning)
is simulated once per module. The panel's top and bottom edges lie inside the
overlap of the two tiles, its left and right edges are each seen by one tile
only, so across the overlap (along ``b``) the outline fixes the relative
offset and along it (``a``) nothing does.
"""

import json
import re
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from glassgauge.errors import GlassgaugeError
from glassgauge.mosaic import MosaicTile, find_mosaic, load_mosaic, measure_mosaic, summarize_panel
from glassgauge.mosaic.measure import stitch_mosaic
from glassgauge.mosaic.outputs import write_mosaic_outputs
from glassgauge.simulate.mosaic import panel_scene, simulate_mosaic
from glassgauge.verdict import ExitCode

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("mosaic") / "session"
    scene = panel_scene(1000.0, 500.0, 10.0, board_bits=6).with_options(downsample=2, n_frames=6)
    simulate_mosaic(scene, root, rows=1, cols=2, step_mm=(500.0, 0.0), seed=3)
    return root


@pytest.fixture(scope="module")
def measured(session):
    return measure_mosaic(session)


def glassgauge(*args):
    return subprocess.run([sys.executable, "-m", "glassgauge", *map(str, args)], capture_output=True, text=True)


def with_reading_error(result, tile, error_mm):
    spec = result.spec
    tiles = list(spec.tiles)
    tiles[tile] = MosaicTile(tiles[tile].capture, tuple(np.add(tiles[tile].offset_mm, error_mm)))
    return replace(spec, tiles=tuple(tiles))


def applied_corrections_are_right(ref, truth_b_mm):
    """Every lateral correction that was applied agrees with the truth within 3 of its standard deviations.

    The refinement may find that the data do not determine a component (it
    then keeps the stage reading and says so); it must never apply a wrong one
    with a tight uncertainty.
    """
    for k, corr in enumerate(ref.corrections):
        if k == 0:
            continue
        value, std = ref.relative(k, 0, 1)
        if corr.lateral_determined[1]:
            assert abs(value - truth_b_mm[k]) < 3.0 * std + 0.05
        else:
            assert corr.lateral_mm[1] == 0.0 and np.isinf(corr.lateral_std_mm[1])


def test_exact_readings_need_no_correction_and_stitch_without_seams(measured):
    ref = measured.refinement
    assert ref is not None
    applied_corrections_are_right(ref, [0.0, 0.0])
    summary = summarize_panel(measured)
    # No seams: where tiles overlap the error is smaller, not larger; the stated uncertainty covers the error.
    assert summary["overlaps_consistent"] and summary["rmse_overlap_mm"] < summary["rmse_single_mm"]
    assert summary["uncertainty_coverage_95"] > 0.9
    # The panel's mean with an expanded uncertainty that covers the truth (10 mm).
    assert abs(summary["thickness_mean_mm"] - 10.0) < max(summary["thickness_mean_expanded_uncertainty_mm"], 0.02)


def test_reading_error_is_recovered_or_left_at_the_reading_never_wrong(measured):
    # 3 mm along the stage's y (across the panel's top and bottom edges) and 3 mm along x (along them).
    spec = with_reading_error(measured, 1, (3.0, 3.0))
    result = stitch_mosaic(spec, measured.tiles, measured.intrinsics, measured.params)
    ref = result.refinement
    right = ref.corrections[1]
    # The reading put tile 1's panel 3 mm too far along +y: the correction that undoes it moves its points
    # by +3 mm in b (y tilted by the panel's 3 degrees) relative to tile 0.
    applied_corrections_are_right(ref, [0.0, 3.0 * np.cos(np.radians(3.0))])
    assert not right.lateral_determined[0] and right.lateral_mm[0] == 0.0
    summary = summarize_panel(result)
    entry = summary["offsets"][1]
    assert entry["lateral_applied"][0] is False
    assert "kept at the stage reading" in entry["note"]
    # Along x the refined reading is the given one.
    assert entry["refined_reading_mm"][0] == pytest.approx(spec.tiles[1].offset_mm[0], abs=0.3)


def test_measure_on_a_mosaic_exit_codes_and_report(session, measured, tmp_path):
    out = tmp_path / "panel"
    run = glassgauge("measure", session, "--out", out, "--nominal-mm", 10, "--tolerance-mm", 5, "--quiet")
    assert run.returncode == ExitCode.OK, run.stderr
    assert "verdict: PASS" in run.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["pass"] is True and summary["offsets_refined"] is True
    # The same numbers as the Python entry point.
    assert summary["thickness_mean_mm"] == pytest.approx(summarize_panel(measured)["thickness_mean_mm"], abs=1e-9)
    page = (out / "report.html").read_text()
    assert page.index("PASS") < page.index("Maps of the panel")
    for heading in ("tile overlaps", "stage offsets", "what was not measured", "chi²/N"):
        assert heading in page
    # Self-contained: every src/href is a data: URL or a file in the folder.
    for link in re.findall(r'(?:src|href)="([^"]+)"', page):
        assert link.startswith("data:") or "/" not in link, link
    assert "http://" not in page and "https://" not in page

    strict = glassgauge("measure", session / "mosaic.json", "--out", tmp_path / "strict", "--nominal-mm", 10,
                        "--tolerance-mm", 0.001, "--quiet")
    assert strict.returncode == ExitCode.OUT_OF_TOLERANCE, strict.stderr
    again = glassgauge("mosaic", "measure", session, "--out", out, "--quiet")
    assert again.returncode == ExitCode.BAD_INPUT and "exists" in again.stderr


def test_find_mosaic_tells_a_session_from_a_capture(session):
    assert find_mosaic(session) == session / "mosaic.json"
    assert find_mosaic(session / "mosaic.json") == session / "mosaic.json"
    assert find_mosaic(session / "tile_r0_c0") is None
    spec = load_mosaic(find_mosaic(session))
    assert len(spec.tiles) == 2


def test_outputs_refuse_an_existing_directory(measured, tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(GlassgaugeError, match="exists"):
        write_mosaic_outputs(measured, tmp_path / "taken")
