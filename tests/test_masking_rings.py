"""The cleaning's ring test: rings of mixed returns around a glare or another surface are found from the data."""

from __future__ import annotations

import numpy as np

from glassgauge.reconstruct.masking import MIN_RING_PX, contaminated_rings, wall_rings
from glassgauge.reconstruct.result import SolverParams

SIGMA_MM = 0.2


def _field(rng: np.random.Generator, ring_bias_mm: tuple[float, ...], curvature: float = 0.0):
    """An excess path over 80 x 90 px with a 20 x 20 px source, mixed into its first rings.

    A mixed pixel reads ``E + s (E_source - E)``: ring ``d`` is pulled by ``ring_bias_mm[d - 1]``.
    """
    vv, uu = np.mgrid[0:80, 0:90].astype(np.float64)
    e = 11.0 + 0.01 * uu - 0.02 * vv - curvature * ((uu - 45.0) ** 2 + (vv - 40.0) ** 2)
    source = np.zeros(e.shape, bool)
    source[30:50, 35:55] = True
    dist = np.maximum(np.maximum(30 - vv, vv - 49), np.maximum(35 - uu, uu - 54))
    for d, b in enumerate(ring_bias_mm, start=1):
        e[dist == d] -= b
    e = e + rng.normal(0.0, SIGMA_MM, e.shape)
    return e, source, ~source


def test_the_mixed_rings_are_dropped_and_the_test_stops_at_the_first_clean_ring():
    rng = np.random.default_rng(0)
    # A 5 % and a 3 % share of a source 11 mm shorter: 0.55 and 0.33 mm, below one pixel's 4 sigma; the
    # second ring carries most of the first's bias, so ring d is tested against the pixels beyond ring d + 1.
    e, source, keep = _field(rng, (0.55, 0.33))
    drop, rings = contaminated_rings(e, keep, source, 9, 4.0, max_rings=9)
    assert [d for d, *_ in rings] == [1, 2, 3]
    assert rings[0][2] < -0.4 and abs(rings[2][2]) < 4 * rings[2][3]
    near = np.zeros_like(source)
    near[28:52, 33:57] = True
    assert np.array_equal(drop, near & ~source)


def test_clean_data_on_a_curved_lens_keep_every_ring():
    # A lens's E falls by 0.003 mm/px^2 (2.4 mm over its 40 px radius): the plane fit beyond each ring
    # extrapolates one pixel, far below the ring's noise, so no ring fails.
    for seed in range(5):
        e, source, keep = _field(np.random.default_rng(seed), (), curvature=0.0015)
        drop, rings = contaminated_rings(e, keep, source, 9, 4.0, max_rings=9)
        assert not drop.any() and len(rings) == 1


def test_rings_too_small_to_test_fall_back_to_the_margin():
    rng = np.random.default_rng(1)
    e, _, _ = _field(rng, ())
    source = np.zeros(e.shape, bool)
    source[40, 45] = True  # a one-pixel hole: its first ring has 8 pixels
    assert 8 < MIN_RING_PX
    drop, rings = contaminated_rings(e, ~source, source, 9, 4.0, max_rings=9, fallback_rings=2)
    assert rings == [] and int(drop.sum()) == 24
    assert not contaminated_rings(e, ~source, source, 9, 4.0, max_rings=9)[0].any()


def test_a_step_wall_is_tested_from_each_side_with_its_own_pixels():
    rng = np.random.default_rng(2)
    vv, uu = np.mgrid[0:60, 0:80].astype(np.float64)
    labels = np.where(uu < 40, 1, 2).astype(np.int64)
    # A 3 mm step: each side's E is a plane of its own, the first column beside the wall is mixed.
    e = np.where(labels == 1, 10.0, 13.0) + 0.01 * vv + rng.normal(0.0, SIGMA_MM, uu.shape)
    e[:, 39] += 0.5
    e[:, 40] -= 0.5
    keep = np.ones(e.shape, bool)
    # Without a margin the test alone finds the mixed columns.
    drop = wall_rings(e, keep, labels, SolverParams(edge_margin_px=0, ring_test_k=4.0))
    assert drop[:, 39:41].all() and not drop[:, :39].any() and not drop[:, 41:].any()
    fixed = wall_rings(e, keep, labels, SolverParams(ring_test_k=0.0, edge_margin_px=2))
    assert fixed[:, 38:42].all() and not fixed[:, :38].any()
