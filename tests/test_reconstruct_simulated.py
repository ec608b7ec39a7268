"""Reconstruction against the project's simulator (an independent exact tracer).

The simulator's exact board points and ToF lengths (noise off) must be
reconstructed to 1e-3 mm: this checks that the reconstruction's geometry and
the simulator's agree (phase index for Snell, group index for the delay,
thickness along the front normal), and that the mount cue fixes the position.
"""

from __future__ import annotations

import numpy as np
import pytest

from glassgauge.camera import pixel_rays
from glassgauge.reconstruct import SolverParams, compute_light_paths, reconstruct
from glassgauge.simulate import builtin_scene, simulate_capture


@pytest.mark.parametrize(
    "name,front_tol_mm",
    # The lens touches the mount plane at its vertex only, which the 8x binned grid samples to ~0.1 mm.
    [("plate30", 1e-6), ("wedge", 1e-6), ("curved", 0.2)],
)
def test_noise_free_simulation_recovers_truth(name, front_tol_mm):
    scene = builtin_scene(name).with_options(downsample=8, n_frames=1, noise=False)
    cap = simulate_capture(scene, seed=0)
    gt = cap.ground_truth
    rays = pixel_rays(cap.sensor.intrinsics)
    obj = gt.masks["object"] & gt.masks["transmitted"] & np.isfinite(gt.thickness_mm)
    lp = compute_light_paths(rays, gt.board_points_mm, gt.path_mm[0], valid=obj, mount=gt.masks["mount"])
    rec = reconstruct(lp, cap.material, SolverParams(window=1, hole_margin_px=0, edge_margin_px=0, iterations=30))
    assert rec.converged, rec.message
    assert rec.position_source == "mount"
    assert rec.valid[obj].all()
    err = (rec.thickness_mm - gt.thickness_mm)[obj]
    assert np.max(np.abs(err)) < 1e-3
    front = np.linalg.norm(rec.front_mm - gt.front_mm, axis=-1)[obj]
    assert np.max(front) < front_tol_mm
