"""Thresholds and model errors of board decoding (:mod:`glassgauge.patterns.decode`)."""

from __future__ import annotations

from dataclasses import dataclass

from glassgauge.errors import GlassgaugeError

__all__ = ["GRAY_MODEL_RMS_STRIPES", "MIN_CONTRAST_REL", "PHASE_MODEL_RMS_STRIPES", "DecodeParams"]

#: Model error of the refined Gray position, in stripes: the RMS error of
#: ``a_L / (a_L + a_R)`` measured on Kinect v2 views of the default board: 0.07
#: to 0.09 w with ``synth.view_board`` (blur 0.7 px) and 0.11 to 0.125 w in the
#: ``plate30`` simulation (blur 0.6 px), ``bench/bench_decode.py``.
GRAY_MODEL_RMS_STRIPES = 0.12

#: Model error of the fringe position, in stripes, added in quadrature to its
#: noise: with the default ``P = 4 w`` the ``plate30`` simulation gives RMS errors
#: of 0.007 to 0.012 w on the board alone and 0.011 to 0.020 w through the
#: 30 mm plate (``bench/bench_decode.py --source simulator``), where the noise
#: alone predicts about half of that.
PHASE_MODEL_RMS_STRIPES = 0.01

#: Least white-black modulation of a decodable pixel as a fraction of the
#: stack's typical (median) white level where it is lit: with noise-free IR
#: the noise estimate is 0, and pixels that see nothing (exactly 0 in every
#: frame) or only rounding must still fail the contrast tests.
MIN_CONTRAST_REL = 1e-3


@dataclass(frozen=True)
class DecodeParams:
    """Thresholds of :func:`decode_board`.

    Parameters
    ----------
    min_contrast : float
        Least ``(white - black) / white`` of a decodable pixel, in (0, 1).
    min_snr : float
        Least ``(white - black) / sigma_I`` and, with fringes, ``M / sigma_I``.
    min_confidence : float
        Least confidence of a valid pixel, in [0, 1).
    saturation_level : float or None
        IR value at or above which a pixel is saturated (None: no check).
    refine_gray : bool
        Sub-stripe Gray position (module docstring, step 2); False gives the
        stripe centre ``(k + 1/2) w``.
    use_phase : bool
        Use the fringes when the spec has them.
    min_modulation_ratio : float
        Least ratio of a pixel's white-black modulation to the largest in its
        5 x 5 neighbourhood, in [0, 1): masks pixels that see the edge of the
        patterned area (or of a hole) only in part.
    max_jump_stripes : float
        Neighbours farther apart than this many stripes disagree.
    noise_window_px : int
        Side of the window that smooths the noise estimate, odd, >= 1.
    noise_rel_fallback : float
        ``sigma_I`` as a fraction of the mean level when the stack cannot
        estimate it (no inverses and fewer than 4 fringe steps).
    max_jump_fraction : float
        More valid neighbour pairs than this fraction that disagree (after
        masking isolated errors) is an error: Gray frames out of order.
    min_valid_fraction : float
        Fewer valid pixels than this fraction of the pixels with contrast is an
        error (a stack in the wrong order or a spec that does not match).
    """

    min_contrast: float = 0.05
    min_snr: float = 5.0
    min_confidence: float = 0.5
    saturation_level: float | None = 65535.0
    refine_gray: bool = True
    use_phase: bool = True
    max_jump_stripes: float = 1.5
    min_modulation_ratio: float = 0.7
    noise_window_px: int = 5
    noise_rel_fallback: float = 0.02
    min_valid_fraction: float = 0.25
    max_jump_fraction: float = 0.1

    def __post_init__(self) -> None:
        if not 0 < self.min_contrast < 1:
            raise GlassgaugeError(f"DecodeParams.min_contrast: expected a value in (0, 1), got {self.min_contrast!r}")
        if not self.min_snr > 0:
            raise GlassgaugeError(f"DecodeParams.min_snr: expected > 0, got {self.min_snr!r}")
        if not 0 <= self.min_confidence < 1:
            raise GlassgaugeError(
                f"DecodeParams.min_confidence: expected a value in [0, 1), got {self.min_confidence!r}"
            )
        if self.saturation_level is not None and not self.saturation_level > 0:
            raise GlassgaugeError(
                f"DecodeParams.saturation_level: expected a positive level or None, got {self.saturation_level!r}"
            )
        if not 0 <= self.min_modulation_ratio < 1:
            raise GlassgaugeError(
                f"DecodeParams.min_modulation_ratio: expected a value in [0, 1), got {self.min_modulation_ratio!r}"
            )
        if not self.max_jump_stripes > 0:
            raise GlassgaugeError(f"DecodeParams.max_jump_stripes: expected > 0, got {self.max_jump_stripes!r}")
        nw = self.noise_window_px
        if isinstance(nw, bool) or not isinstance(nw, int) or nw < 1 or nw % 2 == 0:
            raise GlassgaugeError(f"DecodeParams.noise_window_px: expected an odd positive integer, got {nw!r}")
        if not self.noise_rel_fallback > 0:
            raise GlassgaugeError(f"DecodeParams.noise_rel_fallback: expected > 0, got {self.noise_rel_fallback!r}")
        if not 0 < self.max_jump_fraction <= 1:
            raise GlassgaugeError(
                f"DecodeParams.max_jump_fraction: expected a value in (0, 1], got {self.max_jump_fraction!r}"
            )
        if not 0 <= self.min_valid_fraction < 1:
            raise GlassgaugeError(
                f"DecodeParams.min_valid_fraction: expected a value in [0, 1), got {self.min_valid_fraction!r}"
            )
