"""Analytic noise of a CW-ToF measurement: phase and distance noise of the model, measured axial noise.

:func:`phase_sigma_rad` and :func:`distance_sigma_mm` follow the sensor model
of :mod:`glassgauge.tof` (shot and read noise through the least-squares
demodulation); :func:`axial_noise_mm` is the Kinect v2 depth noise measured by
Fankhauser et al. (2015).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.errors import GlassgaugeError
from glassgauge.tof.profile import KINECT_V2_TOF, ToFProfile

__all__ = ["axial_noise_mm", "distance_sigma_mm", "phase_sigma_rad"]

F64 = NDArray[np.float64]


def phase_sigma_rad(
    amplitude: ArrayLike, offset: ArrayLike | None = None, profile: ToFProfile = KINECT_V2_TOF
) -> F64:
    """Per-frequency phase noise of one frame, averaged over the phase.

    ``sigma_phi_f = sqrt((B_f / e + sigma_r^2) (|P_I|^2 + |P_Q|^2) / 2) / A_f``
    with ``A_f = a / g_f`` (module docstring); for K uniform steps
    ``sqrt(2 (B_f / e + sigma_r^2) / K) / A_f``.

    Parameters
    ----------
    amplitude : array_like, shape (...)
        Amplitude ``a`` of a single return, libfreenect2 units, positive.
    offset : array_like, optional
        Offset ``B_f`` in raw units, broadcastable to ``(F, ...)``; default
        ``offset_per_amplitude * a / g_f + ambient_offset``.
    profile : ToFProfile
        Sensor parameters.

    Returns
    -------
    ndarray, shape (F, ...)
        Phase standard deviation per frequency, rad.
    """
    a = np.asarray(amplitude, dtype=np.float64)
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise GlassgaugeError("amplitude: expected finite positive amplitudes")
    gains = np.asarray(profile.gains).reshape((-1,) + (1,) * a.ndim)
    amp_raw = a[None] / gains
    if offset is None:
        base = profile.offset_per_amplitude * amp_raw + profile.ambient_offset
    else:
        base = np.asarray(offset, dtype=np.float64)
        try:
            base = np.broadcast_to(base, amp_raw.shape)
        except ValueError as exc:
            raise GlassgaugeError(
                f"offset: expected an array broadcastable to (F, ...) = {amp_raw.shape}, "
                f"got {base.shape}"
            ) from exc
        if not np.all(np.isfinite(base)) or np.any(base < 0):
            raise GlassgaugeError("offset: expected finite non-negative raw levels")
    demod = profile.demodulation_matrix
    gain_iq = 0.5 * float(np.sum(demod[1] ** 2) + np.sum(demod[2] ** 2))
    var_sample = base / profile.electrons_per_unit + profile.read_noise**2
    return np.sqrt(var_sample * gain_iq) / amp_raw


def distance_sigma_mm(
    amplitude: ArrayLike, offset: ArrayLike | None = None, profile: ToFProfile = KINECT_V2_TOF
) -> F64:
    """Noise of the fused one-way distance of one frame (correct unwrapping).

    ``sigma_d = sqrt(sum_f (w_f c sigma_phi_f / (4 pi f))^2)`` with
    ``sigma_phi_f`` from :func:`phase_sigma_rad`. Kinect v2 defaults: 14.6,
    6.1, 3.3, 1.3, 0.61 mm at ``a`` = 20, 50, 100, 320, 1000.

    Parameters
    ----------
    amplitude : array_like, shape (...)
        Amplitude ``a`` of a single return, libfreenect2 units, positive.
    offset : array_like, optional
        Offset ``B_f`` in raw units, broadcastable to ``(F, ...)``.
    profile : ToFProfile
        Sensor parameters.

    Returns
    -------
    ndarray, shape (...)
        Standard deviation of ``ToFFrame.distance_mm``, mm.
    """
    sig_phi = phase_sigma_rad(amplitude, offset, profile)
    extra = (1,) * (sig_phi.ndim - 1)
    mm_per_rad = (profile.unambiguous_mm / (2.0 * np.pi) * profile.weights).reshape((-1, *extra))
    return np.sqrt(np.sum((mm_per_rad * sig_phi) ** 2, axis=0))


def axial_noise_mm(depth_z_mm: ArrayLike, incidence_rad: ArrayLike = 0.0) -> NDArray[np.float64]:
    """Measured Kinect v2 axial depth noise (Fankhauser et al. 2015).

    ``sigma_z = 1.5 - 0.5 z + 0.3 z^2 + 0.1 z^1.5 theta^2 / (pi/2 - theta)^2``
    mm with ``z`` in metres and ``theta`` the incidence angle
    (docs/physics.md section 2; 1.3 mm at 1 m). Used where a pixel has too few
    valid frames for a sample standard deviation.

    Parameters
    ----------
    depth_z_mm : array_like
        z-depth, mm.
    incidence_rad : array_like
        Incidence angle on the surface, radians, below pi/2.

    Returns
    -------
    ndarray
        One-frame standard deviation of the z-depth, mm (NaN where the depth is not positive).
    """
    z = np.asarray(depth_z_mm, dtype=np.float64) / 1000.0
    theta = np.asarray(incidence_rad, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma = 1.5 - 0.5 * z + 0.3 * z**2 + 0.1 * z**1.5 * theta**2 / (np.pi / 2 - theta) ** 2
    return np.where(z > 0, sigma, np.nan)
