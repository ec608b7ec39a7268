"""Merge each pixel's sub-ray returns by kind and blur them: the light that reaches each pixel.

Steps 3-4 of :mod:`glassgauge.simulate.session`: the sub-rays of a pixel are
merged by kind of return (board through glass, board direct, mount,
background, specular front, specular back, multipath): amplitudes add, the
distance is the amplitude-weighted mean. Sub-rays of one kind differ by much
less than a wavelength (1.25 m at 120 MHz), where this equals the phasor sum to
second order; different kinds stay separate returns, so pixels across an edge
mix phases (flying pixels). A Gaussian lens blur of ``lens_blur_sigma_px``
acts on each kind's amplitude and amplitude-weighted distance (a blur of the
returned light). :meth:`Returns.expectation` gives the noise-free raw samples
(:func:`glassgauge.simulate.sensor.raw_expectation`) under any pattern the board shows.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from glassgauge import tof
from glassgauge.patterns import board_reflectance
from glassgauge.simulate.scene import Scene
from glassgauge.simulate.sensor import raw_expectation
from glassgauge.simulate.subrays import (
    KIND_BACKGROUND,
    KIND_BOARD_DIRECT,
    KIND_BOARD_GLASS,
    KIND_MOUNT,
    KIND_NAMES,
    SubRays,
)

__all__ = ["Returns", "blur_reach", "lens_blur"]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


class Returns:
    """Per-pixel merged returns of one condition, ready for ``sensor.raw_expectation``.

    The returns that do not depend on the board's pattern (mount, background,
    specular) are merged and blurred once, and so are their raw samples
    (:meth:`expectation`); the board's returns are merged per pattern from the
    board sub-rays only (``np.bincount`` over their pixels).
    """

    def __init__(self, sub: SubRays, scene: Scene, hw: tuple[int, int]) -> None:
        self.sub = sub
        self.scene = scene
        self.hw = hw
        self.n_sub = sub.kind.shape[1]
        flat_kind = sub.kind.reshape(-1)
        pix = np.repeat(np.arange(sub.kind.shape[0]), self.n_sub)
        self.board: list[tuple[NDArray[np.intp], F64, F64, F64, F64]] = []
        self.labels: list[str] = []
        self.multipath: tuple[NDArray[np.intp], F64, F64, F64, F64] | None = None
        for k in (KIND_BOARD_GLASS, KIND_BOARD_DIRECT):
            idx = np.flatnonzero(flat_kind == k)
            if idx.size:
                entry = (
                    pix[idx],
                    sub.diffuse_amp.reshape(-1)[idx],
                    sub.diffuse_dist.reshape(-1)[idx],
                    sub.board_x.reshape(-1)[idx],
                    sub.board_y.reshape(-1)[idx],
                )
                self.board.append(entry)
                self.labels.append(KIND_NAMES[k - 1])
                if k == KIND_BOARD_GLASS and np.any(sub.multipath_amp):
                    self.multipath = (
                        entry[0],
                        sub.multipath_amp.reshape(-1)[idx],
                        sub.multipath_dist.reshape(-1)[idx],
                        entry[3],
                        entry[4],
                    )
        if self.multipath is not None:
            self.labels.append("multipath")
        self.static: list[tuple[F64, F64]] = []
        for k in (KIND_MOUNT, KIND_BACKGROUND):
            sel = sub.kind == k
            if sel.any():
                self.labels.append(KIND_NAMES[k - 1])
                self.static.append(
                    self._merge_dense(np.where(sel, sub.diffuse_dist, 0.0), np.where(sel, sub.diffuse_amp, 0.0))
                )
        for label, d, a in (
            ("specular_front", sub.spec_front_dist, sub.spec_front_amp),
            ("specular_back", sub.spec_back_dist, sub.spec_back_amp),
        ):
            if a.any():
                self.labels.append(label)
                self.static.append(self._merge_dense(d, a))
        self._static_raw: dict[tof.ToFProfile, F32] = {}

    def _finish(self, ad_pix: F64, a_pix: F64) -> tuple[F64, F64]:
        """Lens blur of a merged return and its amplitude-weighted distance."""
        sigma = self.scene.sensor.lens_blur_sigma_px
        a_pix = a_pix.reshape(self.hw)
        ad_pix = ad_pix.reshape(self.hw)
        if sigma > 0:
            a_pix, ad_pix = lens_blur(a_pix, ad_pix, sigma)
        with np.errstate(divide="ignore", invalid="ignore"):
            d_pix = np.where(a_pix > 0, ad_pix / a_pix, 0.0)
        wiggle = self.scene.noise.wiggle_amplitude_mm
        if wiggle:
            d_pix = d_pix + wiggle * np.sin(2.0 * np.pi * d_pix / self.scene.noise.wiggle_period_mm)
        return d_pix, a_pix

    def _merge_dense(self, d: F64, a: F64) -> tuple[F64, F64]:
        return self._finish((a * d).mean(axis=1), a.mean(axis=1))

    def _merge_sparse(self, entry: tuple[NDArray[np.intp], F64, F64, F64, F64], pattern: str) -> tuple[F64, F64]:
        pix, amp, dist, bx, by = entry
        rad = self.scene.radiometry
        value = board_reflectance(self.scene.board, pattern, bx, by)
        a = amp * (rad.board_black + (rad.board_white - rad.board_black) * value)
        m = self.sub.kind.shape[0]
        a_pix = np.bincount(pix, weights=a, minlength=m) / self.n_sub
        ad_pix = np.bincount(pix, weights=a * dist, minlength=m) / self.n_sub
        return self._finish(ad_pix, a_pix)

    def _board_pairs(self, pattern: str) -> list[tuple[F64, F64]]:
        pairs = [self._merge_sparse(entry, pattern) for entry in self.board]
        if self.multipath is not None:
            pairs.append(self._merge_sparse(self.multipath, pattern))
        return pairs

    def stacks(self, pattern: str) -> tuple[F64, F64]:
        """Distances and amplitudes ``(R, H, W)`` of the returns under ``pattern``.

        The returns are those of :attr:`labels` (names of ``KIND_NAMES``), in order.
        """
        pairs = self._board_pairs(pattern) + self.static
        if not pairs:
            return np.zeros((1, *self.hw)), np.zeros((1, *self.hw))
        return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])

    def expectation(self, pattern: str, profile: tof.ToFProfile) -> F32:
        """Noise-free raw samples ``(F, K, H, W)`` under ``pattern`` (``sensor.raw_expectation``).

        The samples are linear in the returns: those of the pattern-independent
        returns (with the ambient offset) are computed once and the board's added.
        """
        if profile not in self._static_raw:
            pairs = self.static or [(np.zeros(self.hw), np.zeros(self.hw))]
            dist = np.stack([p[0] for p in pairs])
            amp = np.stack([p[1] for p in pairs])
            self._static_raw[profile] = raw_expectation(dist, amp, profile)
        static = self._static_raw[profile]
        pairs = self._board_pairs(pattern)
        if not pairs:
            return static.copy()
        dist = np.stack([p[0] for p in pairs])
        amp = np.stack([p[1] for p in pairs])
        board = raw_expectation(dist, amp, profile, ambient=False)
        board += static
        return board


def lens_blur(a: F64, ad: F64, sigma: float) -> tuple[F64, F64]:
    """Gaussian blur (``mode="nearest"``, 4 sigma) of two maps that vanish outside ``a > 0``.

    Filters only the bounding box of ``a > 0`` grown by the kernel's reach: the
    result is the same as filtering the whole image (outside the grown box both
    are exactly 0), at a fraction of the cost for a return that covers part of
    the view.
    """
    rows = np.flatnonzero(a.any(axis=1))
    if rows.size == 0:
        return a, ad
    cols = np.flatnonzero(a.any(axis=0))
    reach = blur_reach(sigma)
    r0, r1 = max(rows[0] - reach, 0), min(rows[-1] + reach + 1, a.shape[0])
    c0, c1 = max(cols[0] - reach, 0), min(cols[-1] + reach + 1, a.shape[1])
    out = []
    for img in (a, ad):
        full = np.zeros_like(img)
        full[r0:r1, c0:c1] = ndimage.gaussian_filter(img[r0:r1, c0:c1], sigma, mode="nearest", truncate=4.0)
        out.append(full)
    return out[0], out[1]


def blur_reach(sigma_px: float) -> int:
    """Radius of the lens-blur kernel, pixels (scipy's ``int(4 sigma + 0.5)``)."""
    return int(4.0 * sigma_px + 0.5) if sigma_px > 0 else 0
