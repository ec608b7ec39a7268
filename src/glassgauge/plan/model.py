"""Error-propagation model of a plate measurement: per-pixel thickness sigma and the RMSE.

The default solver averages the linear quantities ``E = D - B1.V1`` and
``o = B1 - (B1.V1) V1`` over a ``w x w`` window and evaluates the plate
closed form ``T(o, E)`` (:mod:`glassgauge.reconstruct.closed_form`). Its error
is the propagated noise of the window means (docs/planning.md)::

    var_T = J_D^2 sigma_D^2 / (N c) + sum_{k=x,y} J_k^2 sigma_k^2 / c
            + (dT/dn)^2 sigma_n^2 + (dT/dn_g)^2 sigma_ng^2

with ``J_D = dT/dE`` (a depth error moves ``E`` only), ``J_k = dT/dB1`` along
the board axis ``k`` (moving ``B1`` changes both ``o`` and ``p = B1.V1``),
``N`` depth frames, ``c`` measured pixels in the window, ``sigma_D`` the
one-frame ToF noise of the board's return through the glass
(:func:`glassgauge.tof.distance_sigma_mm` at ``a = a_1m rho_w cos_b tau
(1000/r)^2``) and ``sigma_k`` the fringe decoder's position noise::

    sigma_k = sqrt( (P / 2 pi sqrt(2 / K) sigma_a / M)^2 + (0.01 w)^2 )

with ``M = a_1m (rho_w - rho_b)/2 cos_b tau (1000/r)^2 MTF(1/P_px)`` the fringe
modulation after pixel integration and lens blur and ``sigma_a`` the
amplitude noise of one IR frame. Derivatives are central differences of the
closed form itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.special import ndtr

from glassgauge.patterns.decode import PHASE_MODEL_RMS_STRIPES
from glassgauge.plan.geometry import PlateGeometry, plate_geometry
from glassgauge.plan.specs import CameraModel, ObjectSpec, StationSpec
from glassgauge.reconstruct.closed_form import plate_closed_form_from_offsets
from glassgauge.tof import distance_sigma_mm, phase_sigma_rad

__all__ = [
    "Prediction",
    "board_sigma_mm",
    "depth_sigma_mm",
    "gray_bit_snr",
    "ir_relative_noise",
    "mtf",
    "predict",
    "thickness_jacobian",
]

F64 = NDArray[np.float64]

#: The pipeline marks a pixel as seen through glass when its excess path
#: exceeds ``max(MIN_EXCESS_MM, 5 sigma_D)`` (``reconstruct.paths``).
MIN_EXCESS_MM = 1.0
DETECT_SIGMAS = 5.0

#: Least contrast-to-noise of the finest Gray bit (pattern minus inverse) for
#: the board to decode. Not derived: bracketed by the two simulated cases of
#: the planning sweep at binning 2 (far board at 1000 mm: 0.61, decodes; at
#: 1100 mm: 0.14, the decoder rejects the stack); docs/planning.md.
MIN_GRAY_BIT_SNR = 0.5

#: Finite-difference step of the Jacobians, mm (and index units / 1000).
_H = 1e-3


def mtf(freq_cyc_per_px: F64 | float, blur_sigma_px: float) -> F64:
    """Modulation transfer of a square pixel and a Gaussian blur.

    ``MTF(f) = |sinc(f)| exp(-2 pi^2 sigma^2 f^2)`` with ``sinc(f) = sin(pi f)/(pi f)``.
    """
    f = np.asarray(freq_cyc_per_px, dtype=np.float64)
    return np.abs(np.sinc(f)) * np.exp(-2.0 * math.pi**2 * blur_sigma_px**2 * f * f)


def _amplitude(camera: CameraModel, reflectance: float, geo: PlateGeometry, position: int) -> F64:
    """Amplitude of the board's return through the plate: ``a_1m rho cos_b tau (1000/r)^2``."""
    r = geo.board_range_mm[position]
    return camera.amplitude_at_1m * reflectance * geo.cos_board * geo.transmission * (1000.0 / r) ** 2


def ir_relative_noise(amplitude: F64, camera: CameraModel) -> F64:
    """Relative noise ``sigma_a / a`` of one IR frame: ``sqrt(sum_f sigma_phi_f^2) / F``.

    The IR value is the mean over the ``F`` frequencies of the phasor
    amplitudes; circular phasor noise gives each amplitude the noise
    ``a sigma_phi_f``.
    """
    sig = phase_sigma_rad(np.maximum(amplitude, 1e-6), None, camera.tof)
    return np.sqrt(np.sum(sig * sig, axis=0)) / sig.shape[0]


def depth_sigma_mm(camera: CameraModel, station: StationSpec, geo: PlateGeometry) -> F64:
    """One-frame ToF path noise of the white board's return through the plate at position 1, mm."""
    a = _amplitude(camera, station.board_white, geo, 0)
    return distance_sigma_mm(np.maximum(a, 1e-6), None, camera.tof)


def board_sigma_mm(camera: CameraModel, station: StationSpec, geo: PlateGeometry, position: int = 0) -> F64:
    """Fringe-decoded board-point noise per axis, shape (2, H, W) (x, y), mm.

    ``sigma_k = hypot(P_k/(2 pi) sqrt(2/K) sigma_a / M_k, 0.01 w_k)``; the
    fringe's period on the image is ``P_px = P_k / footprint``.
    """
    a_mean = _amplitude(camera, 0.5 * (station.board_white + station.board_black), geo, position)
    a_half = _amplitude(camera, 0.5 * (station.board_white - station.board_black), geo, position)
    noise = ir_relative_noise(a_mean, camera) * a_mean
    out = []
    for w in (station.stripe_x_mm, station.stripe_y_mm):
        period = station.phase_period_stripes * w
        m = a_half * mtf(geo.pixel_mm_at_board[position] / period, camera.lens_blur_sigma_px)
        with np.errstate(divide="ignore"):
            s_noise = period / (2.0 * math.pi) * math.sqrt(2.0 / station.phase_steps) * noise / m
        out.append(np.hypot(s_noise, PHASE_MODEL_RMS_STRIPES * w))
    return np.stack(out)


def gray_bit_snr(camera: CameraModel, station: StationSpec, geo: PlateGeometry, position: int) -> F64:
    """Contrast-to-noise of the finest Gray bit at a board position, per pixel.

    Bit minus inverse has the amplitude ``2 a_half MTF(footprint / (2 w))``
    and the noise ``sqrt(2) sigma_a``; the smaller of the two axes.
    """
    a_mean = _amplitude(camera, 0.5 * (station.board_white + station.board_black), geo, position)
    a_half = _amplitude(camera, 0.5 * (station.board_white - station.board_black), geo, position)
    noise = math.sqrt(2.0) * ir_relative_noise(a_mean, camera) * a_mean
    snr = []
    for w in (station.stripe_x_mm, station.stripe_y_mm):
        m = 2.0 * a_half * mtf(geo.pixel_mm_at_board[position] / (2.0 * w), camera.lens_blur_sigma_px)
        snr.append(m / noise)
    return np.minimum(snr[0], snr[1])


def thickness_jacobian(geo: PlateGeometry, obj: ObjectSpec, mask: NDArray[np.bool_] | None = None) -> dict[str, F64]:
    """Central-difference derivatives of the closed-form thickness.

    Returns ``T``, ``dT/dE`` (= ``dT/dD``), ``dT/dBx``, ``dT/dBy`` (board
    point moved along the board axes, changing ``o`` and ``p``), ``dT/dn``
    and ``dT/dn_g``, each (H, W), or (M, 1) for the M pixels of ``mask``.
    """
    v1, o, e = geo.rays, geo.offset_mm, geo.excess_mm
    if mask is not None:
        # Only the pixels asked for, as a (M, 1) image: the closed form is per pixel.
        v1, o, e = v1[mask][:, None], o[mask][:, None], e[mask][:, None]

    def thick(o_: F64, e_: F64, n: float = obj.n, ng: float = obj.n_group) -> F64:
        return plate_closed_form_from_offsets(v1, o_, e_, n, ng).thickness_mm

    out = {"T": thick(o, e)}
    out["dT/dE"] = (thick(o, e + _H) - thick(o, e - _H)) / (2 * _H)
    for name, axis in (("dT/dBx", 0), ("dT/dBy", 1)):
        step = np.zeros(3)
        step[axis] = _H
        along = v1 @ step
        # B1 + h e: p moves by h e.V1, o by h e minus its ray component, E by -h e.V1.
        do = step - along[..., None] * v1
        out[name] = (thick(o + do, e - along) - thick(o - do, e + along)) / (2 * _H)
    hn = 1e-4
    # n_g must stay above n for neither; the closed form only needs both > 1.
    out["dT/dn"] = (thick(o, e, obj.n + hn) - thick(o, e, obj.n - hn)) / (2 * hn)
    out["dT/dn_g"] = (thick(o, e, obj.n, obj.n_group + hn) - thick(o, e, obj.n, obj.n_group - hn)) / (2 * hn)
    return out


@dataclass(frozen=True)
class Prediction:
    """Predicted accuracy of one plate thickness at one station.

    Attributes
    ----------
    thickness_mm : float
        Nominal thickness.
    rmse_mm : float
        ``sqrt(mean var_T)`` over the measured pixels (noise and index terms).
    rmse_noise_mm : float
        The same without the index term (what a simulation with known indices shows).
    depth_term_mm, board_term_mm, index_term_mm : float
        RMS of each term of ``sigma_T``.
    depth_term_1frame_mm : float
        The depth term for one frame (``depth_term_mm sqrt(n_frames)``).
    sigma_depth_frame_mm : float
        Median one-frame ToF noise through the glass, position 1.
    sigma_board_mm : float
        Median decoded board-point noise (RMS of x and y), position 1.
    j_depth, j_board : float
        Median ``|dT/dE|`` and RMS of ``|dT/dB|`` over the axes.
    coverage : float
        Fraction of the glass pixels (eroded by ``erode_px``) where light
        reaches both boards' patterned areas and the solver's edge margin
        allows a measurement.
    lost_exit, lost_board, lost_margin : float
        Fractions of those glass pixels lost because the refracted ray leaves
        through a side face, misses a board, or lies in the edge margin.
    detect_fraction : float
        Mean probability that the pipeline's rule ``E > max(1 mm, 5 sigma_D)``
        marks a usable pixel as glass (thin plates fall below it).
    selection_bias_mm : float
        Thickness bias of the pixels that rule keeps: ``dT/dE sigma phi(z) / Phi(z)``
        (a property of the current code, not of the physics).
    gray_snr_min : float
        Least finest-Gray-bit contrast-to-noise over both boards (decodes above
        :data:`MIN_GRAY_BIT_SNR`).
    decodes : bool
        ``gray_snr_min >= MIN_GRAY_BIT_SNR``.
    pixels : int
        Measured pixels.
    """

    thickness_mm: float
    rmse_mm: float
    rmse_noise_mm: float
    depth_term_mm: float
    board_term_mm: float
    index_term_mm: float
    depth_term_1frame_mm: float
    sigma_depth_frame_mm: float
    sigma_board_mm: float
    j_depth: float
    j_board: float
    coverage: float
    lost_exit: float
    lost_board: float
    lost_margin: float
    detect_fraction: float
    selection_bias_mm: float
    gray_snr_min: float
    decodes: bool
    pixels: int

    def to_dict(self) -> dict[str, float | int | bool]:
        """Plain-JSON form."""
        return dict(self.__dict__)


def _rms(x: F64) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _median(x: F64) -> float:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else float("nan")


def predict(
    camera: CameraModel, obj: ObjectSpec, station: StationSpec, *, erode_px: int = 2
) -> Prediction:
    """Predicted thickness RMSE and coverage of ``obj`` at ``station`` (module docstring).

    Parameters
    ----------
    camera, obj, station
        The plan's parts.
    erode_px : int
        The glass region the coverage refers to is eroded by this many pixels
        (the outline's own mixed pixels).

    Returns
    -------
    Prediction
    """
    geo = plate_geometry(camera, obj, station)
    region = geo.glass
    if erode_px > 0 and region.any():
        region = ndimage.binary_erosion(region, iterations=erode_px)
    n_region = int(region.sum())
    sel = geo.usable & region & np.isfinite(geo.excess_mm)
    w = station.window_px
    count = ndimage.uniform_filter(geo.usable.astype(np.float64), w, mode="constant") * w * w
    count = np.maximum(count[sel], 1.0)
    jac = {k: v[:, 0] for k, v in thickness_jacobian(geo, obj, sel).items()}
    sig_d = depth_sigma_mm(camera, station, geo)[sel]
    sig_b = board_sigma_mm(camera, station, geo, 0)[:, sel]
    var_depth = jac["dT/dE"] ** 2 * sig_d**2 / (station.n_frames * count)
    var_board = (jac["dT/dBx"] ** 2 * sig_b[0] ** 2 + jac["dT/dBy"] ** 2 * sig_b[1] ** 2) / count
    var_index = (jac["dT/dn"] * obj.n_std) ** 2 + (jac["dT/dn_g"] * obj.n_group_std) ** 2
    snr = np.minimum(gray_bit_snr(camera, station, geo, 0), gray_bit_snr(camera, station, geo, 1))
    snr_min = float(np.min(snr[geo.on_board])) if geo.on_board.any() else float("nan")
    # The pipeline's glass test on the frame-averaged excess path, and the bias it selects.
    sig_mean = sig_d / math.sqrt(station.n_frames)
    z = (geo.excess_mm[sel] - np.maximum(MIN_EXCESS_MM, DETECT_SIGMAS * sig_mean)) / sig_mean
    detect = ndtr(z)
    with np.errstate(divide="ignore", invalid="ignore"):
        # E[noise | kept] = sigma phi(z) / Phi(z): the kept pixels read a larger E.
        lift = np.where(detect > 1e-12, sig_mean * np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi) / detect, 0.0)
    bias = jac["dT/dE"] * lift

    def frac(mask: NDArray[np.bool_]) -> float:
        return float((mask & region).sum() / n_region) if n_region else float("nan")

    def rms_on(v: F64) -> float:
        return float(np.sqrt(np.mean(v))) if v.size else float("nan")

    def med(v: F64) -> float:
        return _median(v) if v.size else float("nan")

    return Prediction(
        thickness_mm=obj.thickness_mm,
        rmse_mm=rms_on(var_depth + var_board + var_index),
        rmse_noise_mm=rms_on(var_depth + var_board),
        depth_term_mm=rms_on(var_depth),
        board_term_mm=rms_on(var_board),
        index_term_mm=rms_on(var_index),
        depth_term_1frame_mm=rms_on(var_depth * station.n_frames),
        sigma_depth_frame_mm=med(sig_d),
        sigma_board_mm=med(np.sqrt(0.5 * (sig_b[0] ** 2 + sig_b[1] ** 2))),
        j_depth=med(np.abs(jac["dT/dE"])),
        j_board=med(np.sqrt(0.5 * (jac["dT/dBx"] ** 2 + jac["dT/dBy"] ** 2))),
        coverage=frac(geo.usable),
        lost_exit=frac(geo.glass & ~geo.through),
        lost_board=frac(geo.through & ~geo.on_board),
        lost_margin=frac(geo.on_board & ~geo.usable),
        detect_fraction=float(np.mean(detect)) if sel.any() else float("nan"),
        selection_bias_mm=float(np.sum(detect * bias) / np.sum(detect)) if np.sum(detect) > 0 else float("nan"),
        gray_snr_min=snr_min,
        decodes=bool(snr_min >= MIN_GRAY_BIT_SNR),
        pixels=int(sel.sum()),
    )


def predict_thicknesses(
    camera: CameraModel, obj: ObjectSpec, station: StationSpec, thicknesses_mm: list[float] | tuple[float, ...]
) -> list[Prediction]:
    """:func:`predict` for each thickness of a range, the rest of ``obj`` unchanged."""
    return [predict(camera, replace(obj, thickness_mm=float(t)), station) for t in thicknesses_mm]
