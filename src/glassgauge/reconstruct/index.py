"""Refractive index from a region of known thickness (the paper's named limitation).

The ToF data of a locally plane-parallel plate fix the excess path
``E = n_g sqrt(w^2 + delta^2) - w``: thickness and group index enter together,
so one of them must be known. Given a region of known thickness ``T_k`` the
group index solves::

    mean_{region} T(n_g; o, E) = T_k          (T: the plate closed form)

with the linear quantities averaged over a window first and the phase index
tied to it by ``n = n_g - dispersion`` (refraction only changes the direction
inside the glass, a second-order effect on ``T``). Its uncertainty is
``sigma_n_g = sigma(mean T) / |d mean T / d n_g|``.

Also here: which indices a measurement uses (:func:`choose_indices`, the
precedence of docs/materials.md) and the thickness uncertainty they carry
(:func:`index_term`, from :func:`index_thickness_sensitivity`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from glassgauge.capture import CaptureSet, Material
from glassgauge.errors import GlassgaugeError
from glassgauge.geometry import fit_plane
from glassgauge.materials import IndexUncertainty, get_material
from glassgauge.reconstruct.closed_form import plate_closed_form_from_offsets
from glassgauge.reconstruct.filters import masked_box_mean
from glassgauge.reconstruct.masking import clean_mask
from glassgauge.reconstruct.paths import LightPaths
from glassgauge.reconstruct.result import Reconstruction, SolverParams
from glassgauge.reconstruct.uncertainty import closed_form_sigma
from glassgauge.tof import sensor_wavelength_nm

__all__ = [
    "IndexChoice",
    "IndexEstimate",
    "IndexRequest",
    "IndexSource",
    "choose_indices",
    "estimate_index",
    "index_term",
    "index_thickness_sensitivity",
]

F64 = NDArray[np.float64]



@dataclass(frozen=True)
class IndexEstimate:
    """Estimated indices.

    Attributes
    ----------
    n_group : float
        Group index ``n_g``.
    n_group_std : float
        Its standard uncertainty.
    n : float
        Phase index, ``n_g - dispersion``.
    pixels : int
        Pixels of the known region used.
    """

    n_group: float
    n_group_std: float
    n: float
    pixels: int


def estimate_index(
    light_paths: LightPaths,
    known_thickness_mm: float,
    known_region: ArrayLike,
    *,
    window: int = 9,
    dispersion: float = 0.0151,
    noise_correlation_px: float = 1.0,
    params: SolverParams | None = None,
) -> IndexEstimate:
    """Group index from a region of known thickness (module docstring).

    Parameters
    ----------
    light_paths : LightPaths
        Per-pixel data.
    known_thickness_mm : float
        Thickness of the region, mm, > 0.
    known_region : array_like of bool, shape (H, W)
        Pixels of known thickness (at least 10 valid).
    window : int
        Odd averaging window for the linear quantities, pixels.
    dispersion : float
        ``n_g - n``, >= 0.
    noise_correlation_px : float
        Correlation length of the board noise, pixels.
    params : SolverParams, optional
        Cleaning of the mask (holes, outliers) as in the solver; default
        ``SolverParams(window=window)``.

    Returns
    -------
    IndexEstimate
    """
    if not np.isfinite(known_thickness_mm) or known_thickness_mm <= 0:
        raise GlassgaugeError(f"known_thickness_mm: expected a positive thickness, got {known_thickness_mm!r}")
    region = np.asarray(known_region, dtype=bool)
    if region.shape != light_paths.shape:
        raise GlassgaugeError(f"known_region: expected shape {light_paths.shape}, got {region.shape}")
    lp = light_paths
    m = region & lp.valid
    if m.sum() < 10:
        raise GlassgaugeError(f"known_region: expected at least 10 valid pixels, got {int(m.sum())}")
    v1 = lp.rays
    p = np.einsum("...i,...i->...", lp.board1_mm, v1)
    o = lp.board1_mm - p[..., None] * v1
    e = lp.path_mm - p
    params = SolverParams(window=window) if params is None else params
    # Outliers are relative: a nominal index is enough to find them.
    nominal = plate_closed_form_from_offsets(v1, o, e, 1.5, 1.5 + dispersion).thickness_mm
    m = clean_mask(m, nominal, e, lp.path_mm, params, measured=lp.valid)
    if m.sum() < 10:
        raise GlassgaugeError(f"known_region: fewer than 10 clean pixels left, got {int(m.sum())}")
    stack = np.concatenate([o, e[..., None]], axis=-1)
    sm, _ = masked_box_mean(stack, m, window)
    o_s, e_s = sm[..., :3], sm[..., 3]

    def mean_thickness(n_g: float) -> float:
        cf = plate_closed_form_from_offsets(v1, o_s, e_s, max(n_g - dispersion, 1.0 + 1e-9), n_g)
        t = cf.thickness_mm[m]
        return float(np.mean(t[np.isfinite(t)])) if np.isfinite(t).any() else np.nan

    def f(n_g: float) -> float:
        return mean_thickness(n_g) - known_thickness_mm

    lo, hi = 1.0 + dispersion + 1e-3, 4.0
    f_lo, f_hi = f(lo), f(hi)
    if not (np.isfinite(f_lo) and np.isfinite(f_hi) and f_lo * f_hi < 0):
        raise GlassgaugeError(
            f"known_thickness_mm={known_thickness_mm}: no group index in ({lo:.3f}, {hi}) gives "
            "this thickness over known_region"
        )
    n_g = float(brentq(f, lo, hi, xtol=1e-10))
    h = 1e-4
    slope = (mean_thickness(n_g + h) - mean_thickness(n_g - h)) / (2 * h)
    normal, _, _ = fit_plane(lp.board1_mm[lp.valid])
    sig = closed_form_sigma(
        v1, o, e, n_g - dispersion, n_g,
        var_path_mm2=lp.sigma_path_mm**2,
        var_board_mm2=lp.sigma_board_mm[0] ** 2,
        board_normal=normal,
    )
    good = m & np.isfinite(sig)
    # Mean of independent pixels; the board floor does not average down.
    var_mean = float(np.mean(sig[good] ** 2)) * noise_correlation_px**2 / int(good.sum())
    floor = closed_form_sigma(
        v1, o, e, n_g - dispersion, n_g,
        var_path_mm2=np.zeros(lp.shape), var_board_mm2=np.zeros(lp.shape),
        board_normal=normal, floor_mm=lp.sigma_board_floor_mm,
    )
    var_mean += float(np.mean(floor[good])) ** 2
    std = float(np.sqrt(var_mean) / abs(slope)) if slope != 0 else float("inf")
    return IndexEstimate(n_group=n_g, n_group_std=std, n=n_g - dispersion, pixels=int(m.sum()))


def index_thickness_sensitivity(
    light_paths: LightPaths,
    thickness_mm: ArrayLike,
    valid: ArrayLike,
    n: float,
    n_group: float,
    dn: float,
    dn_group: float,
    *,
    window: int = 9,
) -> np.ndarray:
    """Thickness change per pixel for an index change ``(dn, dn_group)``.

    The plate closed form (``reconstruct.closed_form``) on the window means of
    the linear quantities ``o`` and ``E`` is evaluated at
    ``(n +- dn, n_g +- dn_group)``; the central difference, relative to the
    closed-form thickness, is applied to ``thickness_mm``::

        dT = T * [T_cf(n + dn, n_g + dn_g) - T_cf(n - dn, n_g - dn_g)] / (2 T_cf(n, n_g))

    For a plate at normal incidence ``T ~ E / (n_g - 1)``, so
    ``dT ~ -T dn_g / (n_g - 1)``; refraction (``dn``) enters only through the
    obliquity. Pass one standard uncertainty of the indices (jointly, as they
    are correlated) to get the thickness's standard uncertainty from them.

    Parameters
    ----------
    light_paths : LightPaths
        Per-pixel data.
    thickness_mm : array_like, shape (H, W)
        Reconstructed thickness, mm.
    valid : array_like of bool, shape (H, W)
        Pixels with a thickness.
    n, n_group : float
        Indices used, > 1.
    dn, dn_group : float
        Index change (e.g. one standard uncertainty), |dn| small against ``n - 1``.
    window : int
        Odd averaging window of the linear quantities, pixels.

    Returns
    -------
    ndarray, shape (H, W)
        ``|dT|``, mm; NaN where ``valid`` is False.
    """
    t = np.asarray(thickness_mm, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    lp = light_paths
    if t.shape != lp.shape or ok.shape != lp.shape:
        raise GlassgaugeError(
            f"thickness_mm, valid: expected shape {lp.shape}, got {t.shape} and {ok.shape}"
        )
    for name, value, base in (("dn", dn, n), ("dn_group", dn_group, n_group)):
        if not np.isfinite(value) or abs(value) >= 0.5 * (base - 1.0):
            raise GlassgaugeError(f"{name}: expected a finite change small against the index - 1, got {value!r}")
    out = np.full(lp.shape, np.nan)
    m = ok & lp.valid & np.isfinite(t)
    if not m.any():
        return out
    if dn == 0 and dn_group == 0:
        out[m] = 0.0
        return out
    v1 = lp.rays
    p = np.einsum("...i,...i->...", lp.board1_mm, v1)
    o = lp.board1_mm - p[..., None] * v1
    e = lp.path_mm - p
    stack = np.concatenate([o, e[..., None]], axis=-1)
    sm, _ = masked_box_mean(np.where(m[..., None], stack, 0.0), m, window)
    o_s, e_s = sm[..., :3], sm[..., 3]

    def thickness(k: float) -> np.ndarray:
        return plate_closed_form_from_offsets(v1, o_s, e_s, n + k * dn, n_group + k * dn_group).thickness_mm

    t0, t_plus, t_minus = thickness(0.0), thickness(1.0), thickness(-1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(t_plus - t_minus) / (2.0 * t0)
    good = m & np.isfinite(rel)
    # Pixels where the closed form has no root take the median relative sensitivity.
    fallback = float(np.median(rel[good])) if good.any() else abs(dn_group) / (n_group - 1.0)
    out[m] = np.where(good, rel, fallback)[m] * np.abs(t[m])
    return out


#: Where the indices of a measurement come from (:class:`IndexChoice`).
IndexSource = Literal["given", "capture", "catalogue", "estimated"]


class IndexRequest(Protocol):
    """What a measurement asks of the indices (``glassgauge.pipeline.MeasureParams`` is one)."""

    @property
    def n(self) -> float | None: ...
    @property
    def n_group(self) -> float | None: ...
    @property
    def material(self) -> str | None: ...
    @property
    def wavelength_nm(self) -> float | None: ...
    @property
    def known_thickness_mm(self) -> float | None: ...


@dataclass(frozen=True)
class IndexChoice:
    """Where the indices of a measurement come from (docs/materials.md, "Which index is used")."""

    material: Material | None
    source: IndexSource
    name: str | None = None
    wavelength_nm: float | None = None
    uncertainty: IndexUncertainty | None = None


def _wavelength_nm(capture: CaptureSet, params: IndexRequest) -> float | None:
    if params.wavelength_nm is not None:
        return params.wavelength_nm
    if capture.sensor.wavelength_nm is not None:
        return capture.sensor.wavelength_nm
    return sensor_wavelength_nm(capture.sensor.name)


def choose_indices(capture: CaptureSet, params: IndexRequest) -> IndexChoice:
    """Indices by precedence: numbers given, a named material, the capture's numbers, its name, estimation."""
    wavelength = _wavelength_nm(capture, params)
    cap = capture.material
    name = params.material if params.material is not None else cap.name if cap is not None else None
    if params.n is not None or params.n_group is not None:
        n, n_g = params.n, params.n_group
        given = Material(n=n if n is not None else n_g, n_group=n_g if n_g is not None else n, name=name)
        return IndexChoice(given, "given", name, wavelength)
    numbers = cap is not None and (cap.n is not None or cap.n_group is not None)
    if params.known_thickness_mm is not None:
        # A region of known thickness measures the index: it replaces any nominal one.
        return IndexChoice(None, "estimated", name, wavelength)
    if params.material is None and numbers and cap is not None:
        return IndexChoice(
            Material(n=cap.phase_index, n_group=cap.group_index, name=cap.name), "capture", cap.name, wavelength
        )
    if name is None:
        return IndexChoice(None, "estimated", None, wavelength)
    spec = get_material(name)
    if wavelength is None:
        raise GlassgaugeError(
            f"wavelength_nm: the indices of {spec.name} depend on the wavelength, and sensor "
            f"{capture.sensor.name!r} has no documented one; give --wavelength-nm or sensor.wavelength_nm"
        )
    n, n_g = spec.indices(wavelength)
    return IndexChoice(
        Material(n=n, n_group=n_g, name=spec.name), "catalogue", spec.name, wavelength,
        spec.index_uncertainty(wavelength),
    )


def index_term(
    paths: LightPaths, rec: Reconstruction, choice: IndexChoice, window: int
) -> tuple[F64, float | None, float | None]:
    """Per-pixel thickness uncertainty from the indices, and the indices' standard uncertainties.

    A library material contributes its stated tolerance as a common scaling of
    ``n - 1`` and ``n_g - 1`` (``glassgauge.materials.catalogue``); an index
    estimated from a known region contributes its ``n_std`` (``n`` and ``n_g``
    move together there, ``n = n_g - dispersion``). Numbers given by the user
    or the capture carry no stated uncertainty: the term is 0.
    """
    thickness = np.asarray(rec.thickness_mm, dtype=np.float64)
    valid = np.asarray(rec.valid, dtype=bool) & np.isfinite(thickness)
    if choice.uncertainty is not None:
        dn, dn_g = choice.uncertainty.n_std, choice.uncertainty.n_group_std
    elif choice.source == "estimated" and rec.n_std:
        dn = dn_g = float(rec.n_std)
    else:
        return np.where(valid, 0.0, np.nan), None, None
    term = index_thickness_sensitivity(
        paths, thickness, valid, float(rec.n), float(rec.n_group), dn, dn_g, window=window
    )
    return np.where(valid, term, np.nan), dn, dn_g
