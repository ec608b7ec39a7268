"""Continuous-wave time-of-flight sensor model (Kinect v2 class).

A CW-ToF pixel correlates the returned light with the modulation signal at
``K`` phase steps ``theta_k`` for each of ``F`` modulation frequencies ``f``.
For a sum of ``R`` returns (direct path, specular glass return, multipath)
the raw correlation samples are::

    Z_f   = sum_r A_rf exp(i phi_rf),      phi_rf = 4 pi f d_r / c     (phasor sum)
    C_fk  = B_f + Re(Z_f) cos(theta_k) + Im(Z_f) sin(theta_k)
          = B_f + |Z_f| cos(arg Z_f - theta_k)

with ``d_r`` the one-way distance of return ``r`` (half its round-trip path)
and ``c = 299 792 458 m/s``. Two returns of relative amplitude ``r`` and
phase difference ``delta`` give the phase shift
``atan2(r sin delta, 1 + r cos delta)`` of the phasor sum.

Units
-----
- ``amplitude`` (``a``): libfreenect2 amplitude units; a return has the same
  amplitude at every frequency. libfreenect2 computes it from the three samples as
  ``a = g_f * 2/3 * |sum_k C_fk exp(i theta_k)|`` with the per-frequency gains
  ``g = (1.3226, 1.0, 1.6129)`` (``ab_multiplier_per_frq`` and
  ``ab_multiplier`` in ``cpu_depth_packet_processor.cpp``), so the raw
  correlation amplitude is ``A_f = a / g_f``. The IR image is
  ``min(16 * mean_f a_f, 65535)``.
- ``offset`` (``B_f``): raw sample units (the scale of the 16-bit raw values,
  where 32767 means saturated). By default ``B_f = kappa * sum_r A_rf + ambient``
  with ``kappa = ToFProfile.offset_per_amplitude``: the DC level of the
  returned light, which is at least its modulated part.

Noise
-----
Each sample gets shot noise with variance proportional to its value plus
read noise, ``var(C_fk) = max(C_fk, 0) / e + sigma_r^2`` (``e`` =
``electrons_per_unit``, ``sigma_r`` = ``read_noise``). Through the least-squares
demodulation this gives, averaged over the phase ``phi``, the per-frequency
phase noise (exact for every phase when the variance is constant)::

    sigma_phi_f = sqrt((B_f / e + sigma_r^2) * (|P_I|^2 + |P_Q|^2) / 2) / A_f
                = sqrt(2 (B_f / e + sigma_r^2) / K) / A_f      (uniform steps)

with ``P_I``, ``P_Q`` the rows of the demodulation matrix. For 3 uniform steps
the exact variance is ``2 / (3 A_f^2) (B_f / e + sigma_r^2 - A_f cos(3 phi) / (2 e))``:
the shot-noise part varies by ``+-A_f / (2 B_f)`` with the phase. The one-way distance
noise is ``sigma_d_f = c sigma_phi_f / (4 pi f)`` and the fused distance has
``sigma_d = sqrt(sum_f w_f^2 sigma_d_f^2)`` (:func:`distance_sigma_mm`).

The defaults of :data:`KINECT_V2_TOF` (``kappa = 1``, ``e = 108``,
``sigma_r = 1.35``) are a least-squares fit (log scale, ``a`` from 20 to 100)
of this model to the per-frequency phase noise that Lawin et al. (ECCV 2016)
measured on raw Kinect v2 data, ``sigma_f = atan(1/sqrt(q_f^2 - 1))``,
``q_f = g1 a + g2 a^2 + g0``. One-way distance noise per frame and pixel,
80 / 16 / 120 MHz and fused (:func:`distance_sigma_mm`):

======  ========================  ======  ========================  ======
  a     model, mm                 fused   Lawin et al., mm          fused
======  ========================  ======  ========================  ======
   20   22.6 / 86.3 / 18.2        14.6    25.2 / 79.9 / 21.8        16.4
   50   9.5 / 36.8 / 7.6          6.1     9.6 / 33.2 / 7.5          6.0
  100   5.1 / 20.2 / 4.1          3.3     5.7 / 22.3 / 3.9          3.4
  150   3.6 / 14.5 / 2.9          2.3     4.9 / 24.3 / 2.8          3.0
  320   2.0 / 8.3 / 1.6           1.3
 1000   0.96 / 4.1 / 0.72         0.61
======  ========================  ======  ========================  ======

Lawin's quadratic ``q_f`` peaks at ``a`` = 158, 115, 335 and means nothing beyond.
This is raw single-pixel noise: the driver's bilateral filtering of the
phasors lowers it, and the 1.3 mm at 1 m that Fankhauser et al. (2015)
measured on filtered depth is reached here at ``a = 320``. Not modelled: the
quantisation of the 11-bit raw codes, wiggling, drift.

Decoding
--------
Per frequency, ``(B, I, Q)`` follow from the samples by least squares (the
DFT for uniform steps); phase ``arg(I + iQ)`` in ``[0, 2 pi)``, amplitude
``g_f |I + iQ|``. The frequencies are integer multiples ``m_f`` of a base
frequency ``f_0`` (80, 16, 120 MHz = 10, 2, 15 x 8 MHz), so the unwrapped phases
``Phi_f = 2 pi (p_f + n_f)`` of a distance ``d`` lie on the line
``Phi = 2 pi m d / U`` with ``U = c / (2 f_0)`` the joint unambiguous range
(18.737 m for the Kinect v2). :func:`unwrap_phases` picks the wrap counts
``n_f`` whose phase vector is closest to that line (the residual
``|Phi x m / |m||`` of libfreenect2's dealiasing) and fuses the unwrapped
distances with the weights ``w_f`` (``f / sum f`` = 10/27, 2/27, 15/27).

Validity (libfreenect2, ``cpu_depth_packet_processor.cpp``): a pixel is invalid
when any amplitude is below 3 or their sum below 10, when any raw sample
reached the saturation level, when the unwrapping residual exceeds
``clip(12.89 a_max^-0.533, 0.349, 0.611)`` rad, or when its depth is outside
500-4500 mm (libfreenect2 checks z-depth: pass ``ray_norm`` to :func:`decode_raw`).
Non-finite raw samples are flagged too. The reasons are bit flags ``INVALID_*``
in ``ToFFrame.reason``. :func:`decode_ir` is the amplitude-only part of
:func:`decode_raw` (IR images need no phase or unwrapping).

Flying pixels
-------------
A pixel that straddles a depth edge sees two surfaces and reports a phase in
between ("flying pixels"). libfreenect2 removes most of them with two 3 x 3
tests (:func:`filter_flying_pixels`, ``INVALID_FLYING``; switches
``ToFProfile.flying_pixel_filter`` and ``edge_filter``, both on for the Kinect):
the max-edge test of its joint bilateral filter on the phasors, and its
edge-aware filter on depth and IR. The bilateral smoothing of the phasors
itself is not modelled (the noise above is raw single-pixel noise).

Simulation
----------
The forward model above, the samples a simulated sensor records, is the
simulator's: :mod:`glassgauge.simulate.sensor` (``raw_expectation``,
``raw_noise_sigma``, ``add_raw_noise``, ``simulate_raw``). This package holds
what a measurement needs of the sensor: its profile, decoding, filters and
analytic noise.

Modules
-------
- :mod:`~glassgauge.tof.profile`: :class:`ToFProfile`, :data:`KINECT_V2_TOF`,
  emitter wavelengths;
- :mod:`~glassgauge.tof.phase`: phase <-> one-way distance;
- :mod:`~glassgauge.tof.unwrap`: multi-frequency unwrapping and fusion;
- :mod:`~glassgauge.tof.frames`: :class:`ToFFrame`, :class:`IRFrame`, validity flags;
- :mod:`~glassgauge.tof.decode`: raw samples to depth and IR;
- :mod:`~glassgauge.tof.flying`: the flying-pixel and edge filters;
- :mod:`~glassgauge.tof.noise`: phase, distance and axial noise.
"""

from glassgauge.tof.decode import decode_ir, decode_raw
from glassgauge.tof.flying import filter_flying_pixels
from glassgauge.tof.frames import (
    INVALID_FLAGS,
    INVALID_FLYING,
    INVALID_LOW_AMPLITUDE,
    INVALID_NONFINITE,
    INVALID_RANGE,
    INVALID_SATURATED,
    INVALID_UNWRAP,
    IRFrame,
    ToFFrame,
    reason_names,
)
from glassgauge.tof.noise import axial_noise_mm, distance_sigma_mm, phase_sigma_rad
from glassgauge.tof.phase import distance_to_phase, phase_to_distance
from glassgauge.tof.profile import (
    EMITTER_WAVELENGTH_NM,
    KINECT_V2_TOF,
    SPEED_OF_LIGHT_MM_S,
    ToFProfile,
    sensor_wavelength_nm,
)
from glassgauge.tof.unwrap import unwrap_phases

__all__ = [
    "EMITTER_WAVELENGTH_NM",
    "INVALID_FLAGS",
    "INVALID_FLYING",
    "INVALID_LOW_AMPLITUDE",
    "INVALID_NONFINITE",
    "INVALID_RANGE",
    "INVALID_SATURATED",
    "INVALID_UNWRAP",
    "KINECT_V2_TOF",
    "SPEED_OF_LIGHT_MM_S",
    "IRFrame",
    "ToFFrame",
    "ToFProfile",
    "axial_noise_mm",
    "decode_ir",
    "decode_raw",
    "distance_sigma_mm",
    "distance_to_phase",
    "filter_flying_pixels",
    "phase_sigma_rad",
    "phase_to_distance",
    "reason_names",
    "sensor_wavelength_nm",
    "unwrap_phases",
]
