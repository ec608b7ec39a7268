"""The reference boards' own evidence of wiggling (reconstruct.wiggle)."""

from __future__ import annotations

import numpy as np

from glassgauge.camera import KINECT_V2, pixel_rays
from glassgauge.patterns.board import fit_plane_robust
from glassgauge.reconstruct.wiggle import _position_slope


def _slope(measured: np.ndarray, board: np.ndarray, rays: np.ndarray) -> float:
    """The departure of the measured ranges from their fitted plane along the rays, and its slope."""
    ok = board & np.isfinite(measured)
    normal, d_mm, _ = fit_plane_robust(measured[ok, None] * rays[ok])
    with np.errstate(invalid="ignore", divide="ignore"):
        departure = measured - d_mm / (rays @ normal)
    return _position_slope(measured, departure, board)


def _board(wiggle_mm: float, period_mm: float = 625.0, noise_mm: float = 0.3, seed: int = 0):
    """A board tilted 20 degrees at about 1 m seen by the Kinect v2, ranges with a wiggle and noise."""
    rays = pixel_rays(KINECT_V2)
    normal = np.array([0.0, np.sin(np.radians(20.0)), -np.cos(np.radians(20.0))])
    d_mm = -1000.0
    with np.errstate(invalid="ignore", divide="ignore"):
        true = d_mm / (rays @ normal)
    rng = np.random.default_rng(seed)
    measured = true + wiggle_mm * np.sin(2.0 * np.pi * true / period_mm) + rng.normal(0.0, noise_mm, true.shape)
    board = np.isfinite(true) & (true > 0)
    board[:40] = board[-40:] = False
    return measured, board, rays, true


def test_a_wiggle_shows_as_the_departure_slope():
    measured, board, rays, true = _board(2.0)
    slope = _slope(measured, board, rays)
    k = 2.0 * np.pi / 625.0
    local = 2.0 * k * np.cos(k * true[board])
    # The departure loses its linear part (absorbed by the plane fit): a lower bound of the true RMS slope.
    assert 0.2 * np.sqrt(np.mean(local**2)) < slope <= 1.05 * np.sqrt(np.mean(local**2))


def test_noise_alone_is_no_wiggle():
    measured, board, rays, _ = _board(0.0, noise_mm=0.6)
    assert _slope(measured, board, rays) == 0.0


def test_too_few_board_pixels_is_nan():
    measured, board, _, _ = _board(2.0)
    few = np.zeros_like(board)
    few[200, 200:300] = True
    assert np.isnan(_position_slope(measured, measured - measured.mean(), few))
