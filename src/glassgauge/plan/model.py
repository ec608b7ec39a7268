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
amplitude noise of one IR frame (the Gray position, ``0.12 w``, where the
fringe is not readable). Derivatives are central differences of the closed
form itself.

What the pipeline keeps: the geometry's usable pixels
(:mod:`glassgauge.plan.geometry`), times the probability that its region
test keeps them (:func:`region_detection`, the thresholds of
:class:`glassgauge.reconstruct.object_region.RegionParams`), times the
fraction of the board seen through the plate that the decoder keeps; whether
the decoder accepts each position's stack at all is the decoder's own answer
on the model's IR stack (:mod:`glassgauge.plan.decodability`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.special import ndtr

from glassgauge.patterns.decode import GRAY_MODEL_RMS_STRIPES, PHASE_MODEL_RMS_STRIPES, DecodeParams
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.plan.decodability import DecodeCheck, decode_check, relative_ir_noise
from glassgauge.plan.geometry import PlateGeometry, footprint_mm, plate_geometry
from glassgauge.plan.specs import CameraModel, ObjectSpec, StationSpec
from glassgauge.reconstruct.closed_form import plate_closed_form_from_offsets
from glassgauge.reconstruct.object_region import RegionParams
from glassgauge.tof import distance_sigma_mm

__all__ = [
    "Prediction",
    "board_decode_checks",
    "board_sigma_mm",
    "board_spec",
    "depth_sigma_mm",
    "glare_on_glass",
    "ir_relative_noise",
    "mtf",
    "predict",
    "region_detection",
    "thickness_jacobian",
]

F64 = NDArray[np.float64]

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
    """Relative noise ``sigma_a / a`` of one IR frame (:func:`glassgauge.plan.decodability.relative_ir_noise`)."""
    return relative_ir_noise(amplitude, camera.tof)


def depth_sigma_mm(camera: CameraModel, station: StationSpec, geo: PlateGeometry) -> F64:
    """One-frame ToF path noise of the white board's return through the plate at position 1, mm."""
    a = _amplitude(camera, station.board_white, geo, 0)
    return distance_sigma_mm(np.maximum(a, 1e-6), None, camera.tof)


def board_sigma_mm(camera: CameraModel, station: StationSpec, geo: PlateGeometry, position: int = 0) -> F64:
    """Fringe-decoded board-point noise per axis, shape (2, H, W) (x, y), mm.

    ``sigma_k = hypot(P_k/(2 pi) sqrt(2/K) sigma_a / M_k, 0.01 w_k)``; the
    fringe's period on the image is ``P_px = P_k / footprint``. Where the
    fringe is not readable (``M_k <= min_snr sigma_a``, the decoder's test)
    the pixel keeps its Gray position, ``sigma_k = w_k hypot(sigma_a / (2 a_half), 0.12)``
    (bit minus inverse: noise ``sqrt(2) sigma_a`` on the modulation ``2 a_half``; the
    ratio ``a_L / (a_L + a_R)`` halves its variance at mid-stripe).
    """
    a_mean = _amplitude(camera, 0.5 * (station.board_white + station.board_black), geo, position)
    a_half = _amplitude(camera, 0.5 * (station.board_white - station.board_black), geo, position)
    noise = ir_relative_noise(a_mean, camera) * a_mean
    min_snr = DecodeParams().min_snr
    out = []
    for w in (station.stripe_x_mm, station.stripe_y_mm):
        period = station.phase_period_stripes * w
        m = a_half * mtf(geo.pixel_mm_at_board[position] / period, camera.lens_blur_sigma_px)
        with np.errstate(divide="ignore", invalid="ignore"):
            s_noise = period / (2.0 * math.pi) * math.sqrt(2.0 / station.phase_steps) * noise / m
            s_gray = w * np.hypot(noise / (2.0 * a_half), GRAY_MODEL_RMS_STRIPES)
        fringe = np.hypot(s_noise, PHASE_MODEL_RMS_STRIPES * w)
        out.append(np.where(m > min_snr * noise, fringe, s_gray))
    return np.stack(out)


def board_spec(station: StationSpec) -> BoardPatternSpec:
    """The board's patterns at ``station``: the project's board (inverses, white and black frames)."""
    return BoardPatternSpec(
        width_mm=station.board_width_mm,
        height_mm=station.board_height_mm,
        bits_x=station.bits_x,
        bits_y=station.bits_y,
        phase_steps=station.phase_steps,
        phase_period_stripes=station.phase_period_stripes,
    )


def board_decode_checks(
    camera: CameraModel, station: StationSpec, geo: PlateGeometry
) -> tuple[list[DecodeCheck], list[DecodeCheck]]:
    """The decoder on the model's stack at each board position: seen directly, and through the plate.

    Direct view: the median footprint (about ``z_k / f``, :func:`~glassgauge.plan.geometry.footprint_mm`) and return
    ``a_1m rho V1_z (1000/r)^2`` of the pixels whose ray meets the board (the
    reference recording, and most of the object's); through the plate: the
    medians over the pixels whose exit ray meets both boards, with the
    transmission ``tau`` (:mod:`glassgauge.plan.decodability`).
    """
    spec = board_spec(station)
    vz = geo.rays[..., 2]
    direct, through = [], []
    for k, z_k in enumerate((station.near_mm, station.far_mm)):
        with np.errstate(divide="ignore", invalid="ignore"):
            hit = geo.rays * (z_k / vz)[..., None]
        inside = (np.abs(hit[..., 0]) <= station.board_width_mm / 2) & (
            np.abs(hit[..., 1]) <= station.board_height_mm / 2
        )
        if not inside.any():
            direct.append(DecodeCheck(False, 0.0, 0.0, f"the board at {z_k:g} mm is not in view"))
        else:
            r = np.linalg.norm(hit[inside], axis=-1)
            factor = float(np.median(vz[inside] * (1000.0 / r) ** 2)) * camera.amplitude_at_1m
            levels = (factor * station.board_white, factor * station.board_black)
            foot = float(np.median(footprint_mm(hit)[inside]))
            direct.append(decode_check(spec, foot, camera.lens_blur_sigma_px, levels, camera.tof))
        sel = geo.on_board
        if not sel.any():
            through.append(DecodeCheck(False, 0.0, 0.0, "no pixel sees the board through the plate"))
            continue
        rg = geo.board_range_mm[k][sel]
        factor = float(np.median(geo.cos_board[sel] * geo.transmission[sel] * (1000.0 / rg) ** 2))
        factor *= camera.amplitude_at_1m
        levels = (factor * station.board_white, factor * station.board_black)
        foot = float(np.median(geo.pixel_mm_at_board[k][sel]))
        through.append(decode_check(spec, foot, camera.lens_blur_sigma_px, levels, camera.tof))
    return direct, through


def glare_on_glass(camera: CameraModel, geo: PlateGeometry) -> bool:
    """Whether the front face mirrors the camera's own light source into a glass pixel.

    A plane reflects the emitter (next to the lens) back into the camera along
    its normal: the pixel whose ray is nearest the normal ``N`` (largest
    ``V1.N``) sees the specular glare when that ray is within one pixel's
    angle ``1/f`` of ``N`` (the normal's direction is inside the image) and
    meets the glass (physics.md: 100-250 times the board's return, a hole).
    """
    if not np.isfinite(geo.cos_incidence).any():
        return False
    k = int(np.nanargmax(geo.cos_incidence))
    f = 0.5 * (camera.camera.fx + camera.camera.fy)
    return bool(geo.glass.flat[k] and geo.cos_incidence.flat[k] >= math.cos(1.0 / f))


def region_detection(
    excess_mm: F64, sigma_mm: F64, transmission: F64, params: RegionParams | None = None
) -> tuple[F64, bool]:
    """Probability that the pipeline's region test (``reconstruct.object_region``) keeps each plate pixel.

    With ``s`` the per-pixel standard uncertainty of ``E`` (frames averaged)
    and ``s_M = sqrt(pi/2 s^2 / w^2)`` that of a ``w x w`` window median::

        P = P_strong + (1 - P_strong) P_seed P_grow
        P_strong = Phi((E - max(strong, k s)) / s)
        P_grow   = Phi((E - max(grow, k s_M)) / s_M)
        P_seed   = 1 - prod_windows (1 - Phi((E - max(seed, k s_M)) / s_M))

    (the product over the ``n / w^2`` independent windows of the plate).
    The region is confirmed when its median direct excess ``X ~ E`` is above
    ``k`` sigma of that median (``sigma_X = sqrt(2) s``) and the board is
    dimmed as glass dims it, median ``tau <= max_ir_ratio``; the second
    returned value says whether both hold. Every pixel of a grown region is
    kept whatever its own noise (a two-sided cut): no selection bias.

    Parameters
    ----------
    excess_mm, sigma_mm, transmission : ndarray, shape (M,)
        ``E``, its frame-averaged sigma and the two-way transmission of the plate's pixels.
    params : RegionParams, optional
        The pipeline's thresholds (defaults).

    Returns
    -------
    probability : ndarray, shape (M,)
    confirmed : bool
    """
    params = RegionParams() if params is None else params
    if excess_mm.size == 0:
        return np.zeros(0), False
    k, w2 = params.n_sigma, float(params.window_px**2)
    s = sigma_mm
    s_m = np.sqrt(0.5 * math.pi * s * s / w2)
    p_strong = ndtr((excess_mm - np.maximum(params.strong_mm, k * s)) / s)
    p_grow = ndtr((excess_mm - np.maximum(params.grow_mm, k * s_m)) / s_m)
    p_window = ndtr((excess_mm - np.maximum(params.seed_mm, k * s_m)) / s_m)
    n_windows = max(1.0, excess_mm.size / w2)
    p_seed = 1.0 - math.exp(n_windows * float(np.mean(np.log1p(-np.minimum(p_window, 1.0 - 1e-16)))))
    prob = p_strong + (1.0 - p_strong) * p_seed * p_grow
    sigma_x_median = math.sqrt(0.5 * math.pi * 2.0 * float(np.mean(s * s)) / excess_mm.size)
    farther = float(np.median(excess_mm)) > k * sigma_x_median
    dims = float(np.median(transmission)) <= params.max_ir_ratio
    return prob, bool(farther and dims)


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
        Mean probability that the pipeline's region test keeps a usable pixel
        (:func:`region_detection`; 0 when the region is not confirmed).
    decoded_fraction : float
        Least fraction, over both positions, of the board seen through the
        plate that the decoder keeps (:func:`board_decode_checks`).
    measured_fraction : float
        ``coverage * detect_fraction * decoded_fraction``: the predicted
        measured fraction of the eroded glass (0 where a position's stack is
        refused).
    decode_valid_fraction : float
        Least fraction, over both positions, of the directly seen board that
        the decoder keeps (0 where it refuses the stack).
    decodes : bool
        The decoder accepts both positions' stacks seen directly.
    decode_reason : str
        The decoder's message for the first refused position, else empty.
    glare_on_glass : bool
        The front face mirrors the emitter into a glass pixel
        (:func:`glare_on_glass`): a hole the patcher fills, whose error is
        not in ``rmse_mm``.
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
    decoded_fraction: float
    measured_fraction: float
    decode_valid_fraction: float
    decodes: bool
    decode_reason: str
    glare_on_glass: bool
    pixels: int

    def to_dict(self) -> dict[str, float | int | bool | str]:
        """Plain-JSON form."""
        return dict(self.__dict__)


def _rms(x: F64) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _median(x: F64) -> float:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else float("nan")


def _noise_terms(
    camera: CameraModel, obj: ObjectSpec, station: StationSpec, geo: PlateGeometry, sel: NDArray[np.bool_]
) -> dict[str, F64]:
    """Per-pixel variances of the window-averaged thickness on ``sel`` (module docstring), and their inputs."""
    w = station.window_px
    count = ndimage.uniform_filter(geo.usable.astype(np.float64), w, mode="constant") * w * w
    count = np.maximum(count[sel], 1.0)
    jac = {k: v[:, 0] for k, v in thickness_jacobian(geo, obj, sel).items()}
    sig_d = depth_sigma_mm(camera, station, geo)[sel]
    sig_b = board_sigma_mm(camera, station, geo, 0)[:, sel]
    return {
        "depth": jac["dT/dE"] ** 2 * sig_d**2 / (station.n_frames * count),
        "board": (jac["dT/dBx"] ** 2 * sig_b[0] ** 2 + jac["dT/dBy"] ** 2 * sig_b[1] ** 2) / count,
        "index": (jac["dT/dn"] * obj.n_std) ** 2 + (jac["dT/dn_g"] * obj.n_group_std) ** 2,
        "sigma_d": sig_d,
        "sigma_b": np.sqrt(0.5 * (sig_b[0] ** 2 + sig_b[1] ** 2)),
        "j_depth": np.abs(jac["dT/dE"]),
        "j_board": np.sqrt(0.5 * (jac["dT/dBx"] ** 2 + jac["dT/dBy"] ** 2)),
    }


def predict(
    camera: CameraModel, obj: ObjectSpec, station: StationSpec, *, erode_px: int = 2
) -> Prediction:
    """Predicted thickness RMSE, coverage and measured fraction of ``obj`` at ``station`` (module docstring).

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
    v = _noise_terms(camera, obj, station, geo, sel)
    # The region test sees the frame-averaged excess path of every usable pixel.
    usable = geo.usable & np.isfinite(geo.excess_mm)
    prob, confirmed = region_detection(
        geo.excess_mm[usable],
        depth_sigma_mm(camera, station, geo)[usable] / math.sqrt(station.n_frames),
        geo.transmission[usable],
    )
    detect = float(np.mean(prob)) if confirmed and prob.size else 0.0
    direct, through = board_decode_checks(camera, station, geo)
    refused = [c.reason for c in direct if not c.decodes]
    decoded = min(c.valid_fraction for c in through)

    def frac(mask: NDArray[np.bool_]) -> float:
        return float((mask & region).sum() / n_region) if n_region else float("nan")

    def rms_on(x: F64) -> float:
        return float(np.sqrt(np.mean(x))) if x.size else float("nan")

    def med(x: F64) -> float:
        return _median(x) if x.size else float("nan")

    coverage = frac(geo.usable)
    return Prediction(
        thickness_mm=obj.thickness_mm,
        rmse_mm=rms_on(v["depth"] + v["board"] + v["index"]),
        rmse_noise_mm=rms_on(v["depth"] + v["board"]),
        depth_term_mm=rms_on(v["depth"]),
        board_term_mm=rms_on(v["board"]),
        index_term_mm=rms_on(v["index"]),
        depth_term_1frame_mm=rms_on(v["depth"] * station.n_frames),
        sigma_depth_frame_mm=med(v["sigma_d"]),
        sigma_board_mm=med(v["sigma_b"]),
        j_depth=med(v["j_depth"]),
        j_board=med(v["j_board"]),
        coverage=coverage,
        lost_exit=frac(geo.glass & ~geo.through),
        lost_board=frac(geo.through & ~geo.on_board),
        lost_margin=frac(geo.on_board & ~geo.usable),
        detect_fraction=detect,
        decoded_fraction=decoded,
        # A refused stack refuses the capture: nothing is measured.
        measured_fraction=(coverage * detect * decoded if not refused else 0.0) if n_region else float("nan"),
        decode_valid_fraction=min(c.valid_fraction for c in direct),
        decodes=not refused,
        decode_reason=refused[0] if refused else "",
        glare_on_glass=glare_on_glass(camera, geo),
        pixels=int(sel.sum()),
    )


def predict_thicknesses(
    camera: CameraModel, obj: ObjectSpec, station: StationSpec, thicknesses_mm: list[float] | tuple[float, ...]
) -> list[Prediction]:
    """:func:`predict` for each thickness of a range, the rest of ``obj`` unchanged."""
    return [predict(camera, replace(obj, thickness_mm=float(t)), station) for t in thicknesses_mm]
