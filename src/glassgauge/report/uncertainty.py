"""The mean thickness with its expanded uncertainty (GUM, k = 2).

The per-pixel standard uncertainty ``u_i`` of the reconstruction is the
uncertainty of *one* pixel's thickness. The mean over ``N`` measured pixels
has (GUM, JCGM 100:2008, eq. 16, for the mean as the measurement function)

.. math:: u^2(\\bar t) = \\frac{1}{N^2} \\sum_i \\sum_j r_{ij} u_i u_j

which depends on the correlation ``r_ij`` between pixels. Two parts:

- the noise part is correlated only over the reconstruction's averaging
  window (``w x w`` pixels, each pixel's value is a window mean), so the
  ``N`` pixels carry about ``N_eff = N / w^2`` independent samples and
  ``u_noise^2 = mean(u_i^2) / N_eff``;
- the part common to every pixel does not average: an estimated refractive
  index with standard uncertainty ``u(n_g)`` scales every thickness by the
  same factor, ``|t| u(n_g) / (n_g - 1)`` (``t ~ E / (n_g - 1)`` for the
  excess optical path ``E``); and the sensor systematics of the uncertainty
  budget (drift, stage, amplitude, depth curve, wiggling, multipath, the
  board calibration's in-plane error) shift every pixel alike, so they enter
  ``u_common`` in full, and leave the noise part (they are in each ``u_i``).

``u(t) = sqrt(u_noise^2 + u_common^2)`` and ``U = k u`` with ``k = 2``
(about 95 % for a normal distribution). The statement leaves out what the
per-pixel uncertainty leaves out as well (calibration of the camera and the
board, a ToF range bias): those are common to all pixels and would add to
``u_common``. The bound for fully correlated pixels (``r_ij = 1``), the mean
of the ``u_i``, is given next to it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from glassgauge.errors import GlassgaugeError
from glassgauge.measurement import Measurement
from glassgauge.reconstruct.budget import SYSTEMATIC_TERMS, systematic_total

__all__ = ["COVERAGE_FACTOR", "RECONSTRUCTION_WINDOW_PX", "MeanUncertainty", "mean_uncertainty"]

#: Coverage factor of every expanded uncertainty in the report.
COVERAGE_FACTOR = 2.0

#: The reconstruction's averaging window (``SolverParams().window``; a test keeps them equal,
#: importing the reconstruction here would load torch for a report).
RECONSTRUCTION_WINDOW_PX = 9


@dataclass(frozen=True)
class MeanUncertainty:
    """Mean thickness and the uncertainties of the mean and of one pixel, mm.

    Parameters
    ----------
    mean_mm : float
        Mean thickness of the measured pixels; NaN when none.
    u_noise_mm, u_common_mm, u_mm : float
        Noise part, common part and combined standard uncertainty of the mean.
    expanded_mm : float
        ``U = k u`` of the mean.
    correlated_bound_mm : float
        ``k mean(u_i)``: the expanded uncertainty of the mean if all pixel
        errors were fully correlated (an upper bound of the noise part).
    pixel_expanded_median_mm, pixel_expanded_p95_mm : float
        ``k u_i`` of one pixel: median and 95th percentile over the pixels.
    n_px : int
        Measured pixels.
    n_effective : float
        Independent samples among them, ``N / w^2`` (at least 1).
    window_px : int
        Side ``w`` of the reconstruction's averaging window.
    k : float
        Coverage factor.
    """

    mean_mm: float
    u_noise_mm: float
    u_common_mm: float
    u_mm: float
    expanded_mm: float
    correlated_bound_mm: float
    pixel_expanded_median_mm: float
    pixel_expanded_p95_mm: float
    n_px: int
    n_effective: float
    window_px: int
    k: float = COVERAGE_FACTOR


def _common_systematics(budget: Mapping[str, float] | None) -> tuple[float, float]:
    """The budget's systematic terms held in every pixel's ``u_i`` and all common ones (with ``position``), mm."""
    if not budget:
        return 0.0, 0.0
    return systematic_total(budget), systematic_total(budget, (*SYSTEMATIC_TERMS, "position"))


def mean_uncertainty(m: Measurement, *, window_px: int | None = None, k: float = COVERAGE_FACTOR) -> MeanUncertainty:
    """Mean thickness with its expanded uncertainty (module docstring).

    Parameters
    ----------
    m : Measurement
        The measurement; its ``uncertainty_mm`` at the measured pixels and
        ``n_std`` (index uncertainty, when estimated) are combined.
    window_px : int, optional
        Side of the averaging window; the reconstruction's default when omitted.
    k : float
        Coverage factor (> 0).

    Returns
    -------
    MeanUncertainty
        NaN fields when nothing (or no finite uncertainty) was measured.
    """
    if not (math.isfinite(k) and k > 0):
        raise GlassgaugeError(f"k: expected a positive coverage factor, got {k!r}")
    w = RECONSTRUCTION_WINDOW_PX if window_px is None else int(window_px)
    if w < 1:
        raise GlassgaugeError(f"window_px: expected a positive width, got {window_px!r}")
    measured = m.measured
    t = m.thickness_mm[measured]
    u = m.uncertainty_mm[measured]
    u = u[np.isfinite(u)]
    nan = float("nan")
    n = int(t.size)
    if n == 0 or u.size == 0:
        mean = float(t.mean()) if n else nan
        return MeanUncertainty(mean, nan, nan, nan, nan, nan, nan, nan, n, nan, w, k)
    mean = float(t.mean())
    n_eff = max(1.0, n / float(w * w))
    u_index = abs(mean) * float(m.n_std) / (m.group_index - 1.0) if m.n_std else 0.0
    in_pixels, u_system = _common_systematics(m.uncertainty_budget)
    u_noise = float(np.sqrt(np.mean(np.maximum(u**2 - in_pixels**2, 0.0)) / n_eff))
    u_common = math.hypot(u_index, u_system)
    u_c = math.hypot(u_noise, u_common)
    return MeanUncertainty(
        mean_mm=mean,
        u_noise_mm=u_noise,
        u_common_mm=u_common,
        u_mm=u_c,
        expanded_mm=k * u_c,
        correlated_bound_mm=k * math.hypot(float(u.mean()), u_common),
        pixel_expanded_median_mm=k * float(np.median(u)),
        pixel_expanded_p95_mm=k * float(np.percentile(u, 95.0)),
        n_px=n,
        n_effective=n_eff,
        window_px=w,
        k=k,
    )
