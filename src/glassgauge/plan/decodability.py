"""Whether a board decodes at a station: the project's decoder applied to the model's expected IR stack.

The decoder (:func:`glassgauge.patterns.decode_board`) keeps a pixel when the
Gray bits that do not bound its stripe are read with confidence
``Phi(z_min) >= min_confidence`` on both axes (times ``Phi`` of the fringe
unwrapping margin), when its position agrees with its neighbours, and refuses
the stack when fewer than ``min_valid_fraction`` of the lit pixels are kept or
the fringes disagree with the Gray code. All of these depend only on the
pattern seen through the pixel (footprint ``f = r / (f_px V1_z)`` on the board,
lens blur ``sigma_b f``) and on the IR noise, so the model renders that stack
for a fronto-parallel board on the camera's pixel grid at the station's
footprint::

    I_p(x, y) = a_b + (a_w - a_b) (h * R_p)(x, y) + n,   n ~ N(0, sigma_a(I)^2)

with ``R_p`` the board's pattern ``p`` (:func:`glassgauge.patterns.render.board_reflectance`),
``h`` the box of one pixel convolved with the Gaussian blur (separable: every
pattern varies along one axis), ``a_w, a_b`` the white and black board's
returns (:func:`relative_ir_noise` gives ``sigma_a``),
and runs the decoder itself on it. The outcome is the decoder's, with its own
thresholds: nothing here is fitted to a simulation. The noise is drawn from a
fixed seed, so the answer is deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.decode import DecodeParams, decode_board
from glassgauge.patterns.render import board_reflectance, parse_pattern_name
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.tof import ToFProfile, phase_sigma_rad

__all__ = ["DecodeCheck", "decode_check", "relative_ir_noise", "render_stack"]

F64 = NDArray[np.float64]
F32Stack = NDArray[np.float32]

#: Samples per pixel footprint of the 1-D pattern profiles (the box integral).
_SAMPLES_PER_PX = 16

#: Pixels per axis of the rendered view (the central part of a board that fills more).
MAX_PIXELS = 128


@dataclass(frozen=True)
class DecodeCheck:
    """Outcome of the decoder on the model's IR stack of one board position.

    Attributes
    ----------
    decodes : bool
        The decoder accepted the stack.
    valid_fraction : float
        Fraction of the rendered pixels it kept (0 when refused).
    fringe_fraction : float
        Fraction of the kept pixels whose position comes from the fringes
        (elsewhere the Gray position, ``0.12 w`` model error).
    reason : str
        The decoder's message when it refused the stack, else empty.
    """

    decodes: bool
    valid_fraction: float
    fringe_fraction: float
    reason: str = ""


def _profile(spec: BoardPatternSpec, name: str, axis: str, centres_mm: F64, footprint_mm: float, blur_mm: float) -> F64:
    """Pattern ``name`` along ``axis`` at the pixel centres, averaged over the pixel and blurred."""
    size = spec.width_mm if axis == "x" else spec.height_mm
    step = footprint_mm / _SAMPLES_PER_PX
    fine = (np.arange(math.ceil(size / step)) + 0.5) * step
    other = np.full_like(fine, 0.5 * (spec.height_mm if axis == "x" else spec.width_mm))
    r = board_reflectance(spec, name, fine, other) if axis == "x" else board_reflectance(spec, name, other, fine)
    # The pixel's area (a box of one footprint), then the lens blur, both on the fine grid.
    r = ndimage.uniform_filter1d(r, _SAMPLES_PER_PX, mode="nearest")
    if blur_mm > 0:
        r = ndimage.gaussian_filter1d(r, blur_mm / step, mode="nearest")
    return np.asarray(np.interp(centres_mm, fine, r), dtype=np.float64)


def _centres(size_mm: float, footprint_mm: float) -> F64:
    """Pixel centres along one board axis, at most :data:`MAX_PIXELS` about the board's centre."""
    n = max(int(size_mm / footprint_mm) - 1, 3)
    centres = (np.arange(n, dtype=np.float64) + 1.0) * float(footprint_mm)
    if n > MAX_PIXELS:
        start = (n - MAX_PIXELS) // 2
        centres = centres[start : start + MAX_PIXELS]
    return centres


def relative_ir_noise(amplitude: F64, tof: ToFProfile) -> F64:
    """Relative noise ``sigma_a / a`` of one IR frame: ``sqrt(sum_f sigma_phi_f^2) / F``.

    The IR value is the mean over the ``F`` frequencies of the phasor
    amplitudes; circular phasor noise gives each amplitude the noise
    ``a sigma_phi_f``.
    """
    sig = phase_sigma_rad(np.maximum(amplitude, 1e-6), None, tof)
    return np.asarray(np.sqrt(np.sum(sig * sig, axis=0)) / sig.shape[0], dtype=np.float64)


def render_stack(
    spec: BoardPatternSpec,
    footprint_mm: float,
    blur_sigma_px: float,
    levels: tuple[float, float],
    tof: ToFProfile,
    seed: int = 0,
) -> F32Stack:
    """The model's noisy IR stack of a fronto-parallel board (module docstring).

    Parameters
    ----------
    spec : BoardPatternSpec
        The board's patterns.
    footprint_mm : float
        Pixel footprint on the board (the pixel pitch of the rendered view), mm.
    blur_sigma_px : float
        Lens blur, pixels.
    levels : (float, float)
        IR amplitudes ``(a_w, a_b)`` of the white and the black board.
    tof : ToFProfile
        Sensor noise model of the IR noise.
    seed : int
        Seed of the noise.

    Returns
    -------
    ndarray of float32, shape (P, ny, nx)
        In ``spec.pattern_names()`` order; at most :data:`MAX_PIXELS` per axis.
    """
    a_w, a_b = levels
    # Pixel centres one footprint inside the board (the image sees only the patterned area), at most
    # MAX_PIXELS per axis about the centre: every test of the decoder is local or a fraction.
    xs, ys = _centres(spec.width_mm, footprint_mm), _centres(spec.height_mm, footprint_mm)
    nx, ny = xs.size, ys.size
    blur_mm = blur_sigma_px * footprint_mm
    rng = np.random.default_rng(seed)
    frames = []
    for name in spec.pattern_names():
        pat = parse_pattern_name(spec, name)
        if pat.kind in ("white", "black"):
            value = np.full((1, 1), 1.0 if pat.kind == "white" else 0.0)
        elif pat.axis == "x":
            value = _profile(spec, name, "x", xs, footprint_mm, blur_mm)[None, :]
        else:
            value = _profile(spec, name, "y", ys, footprint_mm, blur_mm)[:, None]
        # Every pattern varies along one axis: its level and noise are computed on that profile.
        ir = a_b + (a_w - a_b) * value
        sigma = relative_ir_noise(ir, tof) * ir
        frames.append(ir + rng.standard_normal((ny, nx)) * sigma)
    return np.asarray(np.stack(frames), dtype=np.float32)


@lru_cache(maxsize=256)
def _check(
    spec: BoardPatternSpec, footprint_mm: float, blur_sigma_px: float, levels: tuple[float, float], tof: ToFProfile
) -> DecodeCheck:
    stack = render_stack(spec, footprint_mm, blur_sigma_px, levels, tof)
    try:
        dec = decode_board(stack, spec, DecodeParams())
    except GlassgaugeError as exc:
        return DecodeCheck(False, 0.0, 0.0, str(exc))
    kept = int(dec.valid.sum())
    fringe = float(dec.from_fringes.sum() / kept) if kept else 0.0
    return DecodeCheck(True, kept / dec.valid.size, fringe)


def decode_check(
    spec: BoardPatternSpec,
    footprint_mm: float,
    blur_sigma_px: float,
    levels: tuple[float, float],
    tof: ToFProfile,
) -> DecodeCheck:
    """Run the decoder on the model's stack of ``spec`` seen at ``footprint_mm`` per pixel.

    Parameters
    ----------
    spec : BoardPatternSpec
        The board's patterns.
    footprint_mm : float
        Pixel footprint on the board, mm.
    blur_sigma_px : float
        Lens blur, pixels.
    levels : (float, float)
        IR amplitude of the white and the black board at that distance.
    tof : ToFProfile
        Sensor noise model.

    Returns
    -------
    DecodeCheck
        Cached on the rounded inputs (4 significant digits): the search asks
        the same question for every thickness.
    """
    if not (math.isfinite(footprint_mm) and footprint_mm > 0):
        raise GlassgaugeError(f"footprint_mm: expected a positive footprint, got {footprint_mm!r}")

    def r4(v: float) -> float:
        return float(f"{v:.4g}")

    return _check(spec, r4(footprint_mm), r4(blur_sigma_px), (r4(levels[0]), r4(levels[1])), tof)
