"""``summary.json`` of a stitched panel: the thickness with its uncertainty, overlaps, offsets, tiles.

The keys :func:`glassgauge.verdict.decide_verdict` reads are those of a
single capture (``thickness_mean_mm``, ``thickness_determined``,
``not_determined_reason``, ``pass``, ``failing_fraction``), so a panel and a
capture get their verdict and exit code from the same rule.

The mean's expanded uncertainty follows :mod:`glassgauge.report.uncertainty`
on the panel grid, each part of the combined uncertainty with its own
correlation (:mod:`glassgauge.mosaic.overlaps`): the pixel part averages over
``N_eff = N (h / l)^2`` independent samples among ``N`` grid samples of
spacing ``h`` (``l`` the footprint of the solver's window),
``u_noise^2 = mean(p_i^2) / N_eff``; the tile parts are common to a tile's
samples and enter by the tile's share of the mean,
``u_tile^2 = sum_k a_k^2`` with ``a_k = mean_i(w~_k,i c_k,i)`` (independent
captures); the station part (and the board floor, absent from the pixels) is
common to all, ``U = k sqrt(u_noise^2 + u_tile^2 + u_station^2)``, ``k = 2``.

Where the data do not determine the tiles' lateral offsets, ``summary.json``
says so (``lateral_determined_from_data``, ``lateral_note``) and the stage's
stated accuracy is carried as the placement uncertainty; its effect on the
thickness, ``|grad T| sigma``, is in the tile parts and is reported
(``lateral_thickness_effect_mm``).
"""

from __future__ import annotations

import math

import numpy as np

from glassgauge.metrics import coverage, thickness_error_stats
from glassgauge.mosaic.measure import MosaicResult
from glassgauge.mosaic.overlaps import OverlapStats
from glassgauge.mosaic.refine import TileCorrection
from glassgauge.mosaic.spec import MosaicSpec, MosaicTile
from glassgauge.mosaic.stitch import PanelMap, lateral_term
from glassgauge.report.coverage import not_measured_reasons
from glassgauge.report.uncertainty import COVERAGE_FACTOR

__all__ = ["SUMMARY_SCHEMA", "summarize_panel"]

SUMMARY_SCHEMA = "glassgauge-mosaic-summary/1"


def _num(value: float) -> float | None:
    """A JSON number, None for NaN and infinity."""
    return float(value) if math.isfinite(value) else None


def _statistics(panel: PanelMap) -> dict[str, object]:
    valid = panel.valid
    t = panel.thickness_mm[valid]
    h = panel.grid.spacing_mm
    if not t.size:
        return {"thickness_mean_mm": None, "measured_area_mm2": 0.0, "overlap_fraction": 0.0}
    return {
        "measured_area_mm2": float(valid.sum() * h * h),
        "thickness_mean_mm": _num(float(t.mean())),
        "thickness_std_mm": _num(float(t.std())),
        "thickness_min_mm": _num(float(t.min())),
        "thickness_max_mm": _num(float(t.max())),
        "uncertainty_median_mm": _num(float(np.median(panel.uncertainty_mm[valid]))),
        "overlap_fraction": float((panel.tile_count[valid] > 1).mean()),
    }


def _mean_uncertainty(result: MosaicResult) -> dict[str, object]:
    """The panel mean's expanded uncertainty (module docstring)."""
    panel = result.panel
    valid = panel.valid
    pixel = panel.uncertainty_mm if panel.pixel_mm is None else panel.pixel_mm
    p = pixel[valid]
    p = p[np.isfinite(p)]
    if p.size == 0 or not math.isfinite(result.independent_mm):
        return {}
    n_eff = max(1.0, p.size * (panel.grid.spacing_mm / result.independent_mm) ** 2)
    u_noise = math.sqrt(float(np.mean(p**2)) / n_eff)
    u_tile = 0.0
    if panel.tile_share is not None and panel.tile_part_mm is not None:
        # Each tile's part is one error for its samples, independent of the other tiles'.
        a = np.array([float(np.mean((w * c)[valid])) for w, c in zip(panel.tile_share, panel.tile_part_mm,
                                                                       strict=True)])
        u_tile = float(np.sqrt(np.sum(a**2)))
    u_station = math.hypot(panel.station_mm, panel.mean_only_mm)
    return {
        "thickness_mean_u_noise_mm": u_noise,
        "thickness_mean_u_tile_mm": u_tile,
        "thickness_mean_u_station_mm": u_station,
        "thickness_mean_u_common_mm": math.hypot(u_tile, u_station),
        "thickness_mean_expanded_uncertainty_mm": COVERAGE_FACTOR * math.hypot(u_noise, u_tile, u_station),
        "coverage_factor": COVERAGE_FACTOR,
        "n_effective": n_eff,
    }


def _overlap(o: OverlapStats) -> dict[str, object]:
    noise, total = o.mean_difference_noise_std_mm, o.mean_difference_std_mm
    return {
        "tiles": [o.tile_a, o.tile_b],
        "n_overlap_px": o.n_overlap_px,
        "n_points": o.n_points,
        "chi2_reduced": _num(o.chi2_reduced),
        "p_value": _num(o.p_value),
        "mean_difference_mm": _num(o.mean_difference_mm),
        "mean_difference_std_mm": _num(total),
        "mean_difference_noise_std_mm": _num(noise),
        # The mean in standard errors of the noise alone (the overlap's resolution of a tile-wise offset) and
        # in its full standard uncertainty, the tiles' common parts included (the test).
        "mean_difference_se": _num(o.mean_difference_mm / noise) if noise > 0 else None,
        "mean_difference_z": _num(o.mean_difference_mm / total) if total > 0 else None,
        "mean_p_value": _num(o.mean_p_value),
        "consistent": o.consistent,
    }


def _tile_offsets(panel: PanelMap) -> dict[str, object]:
    net = panel.tile_offsets
    if net is None:
        return {}
    stated = [float(np.sqrt(np.mean(c[m] ** 2))) if m.any() else 0.0
              for c, m in zip(panel.tile_part_mm, panel.tile_valid, strict=True)] \
        if panel.tile_part_mm is not None and panel.tile_valid is not None else [0.0] * len(net.names)
    # Next to the stated tile part: an offset far below it says the budget's tile part is generous.
    entries = [
        {"capture": name, "offset_mm": float(b), "std_mm": float(sd), "stated_tile_part_mm": c}
        for name, b, sd, c in zip(net.names, net.offset_mm, net.std_mm, stated, strict=True)
    ]
    return {
        "tile_offsets": {
            "applied": False,
            "note": "relative thickness offsets of the tiles in their overlaps (linked offsets sum to 0); "
            "reported, not removed: the overlaps lie at the edges of the views, where a tile's error is not "
            "its error elsewhere",
            "loop_chi2": _num(net.chi2), "loop_dof": net.dof, "loop_p_value": _num(net.p_value),
            "tiles": entries,
        }
    }


def _refined_reading(spec: MosaicSpec, tile: MosaicTile, shift_mm: np.ndarray) -> list[float]:
    """The stage reading that places the tile where the refinement put it (least squares on the stage axes)."""
    axes = spec.stage_axes_camera.T
    displacement = spec.displacement_mm(tile) - shift_mm
    sign = 1.0 if spec.moves == "object" else -1.0
    reading = np.linalg.lstsq(axes, sign * displacement, rcond=None)[0]
    return [float(reading[0]), float(reading[1])]


def _offset_note(c: TileCorrection, status: str) -> str:
    if status not in ("applied", "not determined"):
        return f"lateral offset {status}: kept at the stage reading"
    lost = [axis for axis, det in zip("ab", c.lateral_determined, strict=True) if not det]
    if not lost:
        return "lateral offset refined along a and b (outline seen in an overlap)"
    which = " and ".join(lost)
    return (
        f"lateral offset along {which} not determined (no panel edge or other lateral structure in its overlaps): "
        "kept at the stage reading"
    )


def _offsets(result: MosaicResult) -> dict[str, object]:
    ref = result.refinement
    if ref is None:
        return {"offsets_refined": False, "offsets": []}
    entries = []
    for tile, c in zip(result.spec.tiles, ref.corrections, strict=True):
        entries.append(
            {
                "capture": c.name,
                "stage_reading_mm": list(tile.offset_mm),
                "refined_reading_mm": _refined_reading(result.spec, tile, c.translation_mm(ref.frame)),
                "lateral_mm": list(c.lateral_mm),
                "lateral_std_mm": [_num(v) for v in c.lateral_std_mm],
                "lateral_applied": list(c.lateral_determined),
                "normal_mm": c.normal_mm,
                "normal_std_mm": _num(c.normal_std_mm),
                "tilt_mrad": list(c.tilt_mrad),
                "tilt_std_mrad": [_num(v) for v in c.tilt_std_mrad],
                "height_applied": c.height_determined,
                "footprint_mm": c.footprint_mm,
                "note": _offset_note(c, ref.lateral_status),
            }
        )
    return {
        "offsets_refined": True,
        "offset_iterations": ref.iterations,
        "offset_converged": ref.converged,
        "lateral_refinement": ref.lateral_status,
        "edge_overlaps": [{"tiles": [a, b], "edge_samples": n} for a, b, n in ref.edge_overlaps],
        "offsets": entries,
    }


def _lateral(result: MosaicResult) -> dict[str, object]:
    """Whether the data determined the lateral offsets; what the placement uncertainty does to the thickness."""
    ref = result.refinement
    determined = ref is not None and ref.lateral_status == "applied" and any(
        any(c.lateral_determined) for c in ref.corrections
    )
    std = np.array(result.placement_std_mm, dtype=np.float64).reshape(-1, 2)
    panel = result.panel
    worst = (float(std.max()), float(std.max())) if std.size else (0.0, 0.0)
    effect = lateral_term(panel.thickness_mm, panel.grid.spacing_mm, result.independent_mm, worst)
    effect = effect[np.isfinite(effect)]
    if determined:
        note = "lateral offsets refined from the panel's outline where two tiles see the same edge"
    else:
        why = "no refinement asked" if ref is None else ref.lateral_status
        note = (
            f"the data do not determine the tiles' lateral offsets ({why}): the stage readings are kept with the "
            f"stage's stated accuracy, {worst[0]:g} mm per axis, which enters each tile's thickness as "
            "|grad T| x that accuracy"
        )
    return {
        "lateral_determined_from_data": determined,
        "lateral_note": note,
        "placement_std_mm": std.tolist(),
        "lateral_thickness_effect_mm": {
            "median": _num(float(np.median(effect))) if effect.size else None,
            "max": _num(float(effect.max())) if effect.size else None,
        },
    }


def _tiles(result: MosaicResult) -> list[dict[str, object]]:
    out = []
    for tile, m, cov in zip(result.spec.tiles, result.tiles, result.panel.tile_coverage, strict=True):
        mean = float(np.mean(m.thickness_mm[m.valid])) if m.valid.any() else float("nan")
        out.append(
            {
                "capture": tile.capture.name,
                "offset_mm": list(tile.offset_mm),
                "panel_coverage": float(cov),
                "thickness_mean_mm": _num(mean),
                "thickness_determined": m.thickness_determined,
                "pixels_by_outcome": not_measured_reasons(m).counts(),
            }
        )
    return out


def _determined(result: MosaicResult) -> dict[str, object]:
    lost = [(t.capture.name, m.not_determined_reason) for t, m in zip(result.spec.tiles, result.tiles, strict=True)
            if not m.thickness_determined]
    if not lost:
        return {"thickness_determined": True, "not_determined_reason": ""}
    return {
        "thickness_determined": False,
        "not_determined_reason": "; ".join(f"tile {name}: {why}" for name, why in lost),
    }


def _tolerance(result: MosaicResult) -> dict[str, object]:
    panel = result.panel
    t = panel.thickness_mm[panel.valid]
    tol, nominal = result.params.tolerance_mm, result.params.nominal_mm
    if tol is None or nominal is None or not t.size:
        return {}
    h = panel.grid.spacing_mm
    failing = np.abs(t - nominal) > tol
    return {
        "nominal_mm": nominal,
        "tolerance_mm": tol,
        "pass": not bool(failing.any()),
        "failing_fraction": float(failing.mean()),
        "failing_area_mm2": float(failing.sum() * h * h),
    }


def _truth(panel: PanelMap) -> dict[str, object]:
    if panel.truth_mm is None:
        return {}
    region = panel.valid & np.isfinite(panel.truth_mm)
    if not region.any():
        return {}
    err = thickness_error_stats(panel.thickness_mm, panel.truth_mm, region)
    out: dict[str, object] = {
        "thickness_rmse_mm": _num(err["rmse_mm"]),
        "thickness_bias_mm": _num(err["bias_mm"]),
        "thickness_max_abs_error_mm": _num(err["max_abs_mm"]),
        "uncertainty_coverage_95": _num(
            coverage(panel.thickness_mm, panel.truth_mm, panel.uncertainty_mm, 0.95, mask=region)
        ),
        "measured_fraction_of_glass": float(region.sum() / max(int(np.isfinite(panel.truth_mm).sum()), 1)),
    }
    for label, where in (("overlap", (panel.tile_count > 1) & region), ("single", (panel.tile_count == 1) & region)):
        if where.any():
            e = (panel.thickness_mm - panel.truth_mm)[where]
            out[f"rmse_{label}_mm"] = float(np.sqrt(np.mean(e**2)))
    return out


def summarize_panel(result: MosaicResult) -> dict[str, object]:
    """Summary of a stitched panel (module docstring): JSON types only, no NaN."""
    panel = result.panel
    h = panel.grid.spacing_mm
    out: dict[str, object] = {
        "schema": SUMMARY_SCHEMA,
        "name": result.spec.name,
        "n_tiles": len(result.tiles),
        "grid_mm": h,
        "panel_extent_mm": [panel.grid.cols * h, panel.grid.rows * h],
        "pixel_footprint_mm": _num(result.footprint_mm),
    }
    out.update(_statistics(panel))
    out.update(_mean_uncertainty(result))
    out.update(_determined(result))
    out["overlaps"] = [_overlap(o) for o in panel.overlaps]
    out["overlaps_consistent"] = all(o.consistent for o in panel.overlaps)
    out.update(_tile_offsets(panel))
    out.update(_offsets(result))
    out.update(_lateral(result))
    out["tiles"] = _tiles(result)
    out["frame"] = {
        "origin_mm": panel.frame.origin_mm.tolist(),
        "e1": panel.frame.e1.tolist(),
        "e2": panel.frame.e2.tolist(),
        "normal": panel.frame.normal.tolist(),
        "a0_mm": panel.grid.a0_mm,
        "b0_mm": panel.grid.b0_mm,
    }
    out.update(_tolerance(result))
    out.update(_truth(panel))
    return out
