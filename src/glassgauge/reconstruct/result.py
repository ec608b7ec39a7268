"""Parameters and result of a reconstruction."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np
from numpy.typing import NDArray

from glassgauge.errors import GlassgaugeError

__all__ = ["CueName", "ExitName", "PositionSource", "Reconstruction", "SolverName", "SolverParams"]

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]

#: The reconstruction solvers.
SolverName = Literal["default", "paper"]
#: What may fix the position mode (``SolverParams.position_cue``).
CueName = Literal["auto", "mount", "markers", "distance", "data", "none"]
#: Exit-direction models (``SolverParams.exit_direction``).
ExitName = Literal["auto", "parallel", "measured"]
#: What fixed the position (``Reconstruction.position_source``).
PositionSource = Literal["mount", "markers", "distance", "data", "undetermined"]

_SOLVERS: tuple[str, ...] = get_args(SolverName)
_CUES: tuple[str, ...] = get_args(CueName)
_EXIT: tuple[str, ...] = get_args(ExitName)


@dataclass(frozen=True)
class SolverParams:
    """How to reconstruct (docs/solver.md explains every weight).

    Parameters
    ----------
    solver : {"default", "paper"}
        ``default``: the project's solver (regularised linear quantities,
        closed-form start, front-normal integration, explicit position mode).
        ``paper``: the paper's back-surface normal consistency, eq. 4 + 9,
        with L-BFGS.
    window : int
        Odd width (pixels) of the window over which the linear quantities
        (offset vector, excess path, exit direction) are averaged; 1 = none.
    edge_jump_mm : float
        A thickness step larger than this between pixels two apart separates
        regions that the window does not mix; ``inf`` disables.
    exit_direction : {"auto", "parallel", "measured"}
        ``parallel`` assumes a locally plane-parallel object (exit ray parallel
        to ``V1``, ``V2`` unused); ``measured`` uses the fitted ``V2``;
        ``auto`` uses ``V2`` only where its deviation from ``V1`` is
        significant against its noise.
    position_cue : {"auto", "mount", "markers", "distance", "data", "none"}
        What fixes the global position mode (and only it). ``mount``: plane
        fit to the depth of the opaque mount pixels (``LightPaths.mount``), a
        plane that contains or touches the front surface; ``markers``: the
        depth of small matte stickers on the front surface
        (``LightPaths.markers``) fixes the mean front range next to them;
        ``distance``: the mean front-surface range over the object is
        ``distance_mm`` +- ``distance_std_mm``; ``data``: the normal
        consistency alone (wedges, lenses: the profile of the energy along
        the mode gives the position and its standard deviation; weak, and
        biased by the noise on noisy data, so only on request); ``none``: no cue, the
        position may lie anywhere in the physically possible interval (front
        ahead of the camera, back before the board), and the thickness
        uncertainty holds every such position. ``auto``: mount, distance,
        markers, in this order, if available, else ``none``.
    distance_mm : float or None
        Mean range of the front surface along the rays, mm (for
        ``position_cue="distance"``).
    distance_std_mm : float
        Standard uncertainty of ``distance_mm``, mm.
    position_tol_mm : float
        The data determine the position when its standard uncertainty is
        below this, mm.
    thickness_tol_mm : float
        When the position's uncertainty moves the median thickness by more
        than this (1 sigma), the thickness is reported not determined, mm.
    profile_steps : int
        Positions on the energy profile along the mode (``data`` / ``none``
        with a measured exit direction).
    marker_floor_mm : float
        Systematic uncertainty of a marker's depth as the front range beside
        it (sticker thickness, mixed returns at its edge), mm.
    marker_thickness_mm : float
        Thickness of a front-surface marker, mm: its face is this much nearer
        than the glass under it (0.1 mm: a paper label or matte tape); half
        of it enters the cue's uncertainty.
    rim_px : int
        Width (pixels) of the rim of object pixels next to the mount used by
        the mount cue.
    iterations : int
        Outer iterations of the default solver (per level).
    levels : int
        Coarse-to-fine levels of the default solver (stride ``2**k``).
    tol : float
        Relative change of the front range that ends the iterations.
    paper_lambda : float
        Weight of the paper's neighbour term (eq. 9) in mm^-2.
    paper_iterations : int
        L-BFGS iterations of the paper solver.
    index_dispersion : float
        ``n_g - n`` assumed when only one index is estimated (N-BK7 at
        850 nm: 0.0151).
    noise_correlation_px : float
        Correlation length of the board-point noise in pixels; the window's
        effective number of independent samples is divided by its square.
    outlier_k : float
        Pixels whose per-pixel closed-form thickness differs from the 5 x 5
        median by more than ``outlier_k`` robust sigmas are dropped before
        averaging (mixed returns at edges, flying pixels); only when
        ``window > 1``.
    mount_touch_mm : float
        With the mount cue and a non-plane-parallel object, the front pixels
        within this distance of the plane's closest approach are pinned to the
        mount plane (the plane touches a lens at its vertex), mm.
    outlier_size_px : int
        Width of the median window of the outlier test, pixels (odd).
    hole_margin_px : int
        Pixels this close to a depth hole (NaN ``D``) are not measured: their
        phase mixes with the hole's saturated specular return, and the
        solver's windows cut by the hole err on a curved lens. 0 disables.
    edge_margin_px : int
        Pixels this close to a pixel that reads another surface (finite depth
        outside ``LightPaths.valid``: mount, board beside the object) or to a
        boundary between edge-separated regions (a step's wall) are not
        measured: the lens blur mixes the other return into them. 0 disables.
        With ``ring_test_k > 0`` the rings beyond it are tested too.
    clip_sigma : float
        Pixels whose excess path ``E`` lies more than ``clip_sigma`` standard
        deviations (their own depth and board noise) from the plane fitted to
        the window around them are dropped before averaging (contaminated
        returns that the 5 x 5 outlier test misses); 0 disables. Only when
        ``window > 1``.
    ring_test_k : float
        Rings of pixels beyond ``edge_margin_px`` of another surface or a
        step's wall (1 px bins of the distance) whose excess path or
        per-pixel thickness departs from the plane of the pixels beyond the
        next ring by more than ``ring_test_k`` standard errors of the ring's
        median are dropped, outwards until the first consistent ring
        (:func:`~glassgauge.reconstruct.masking.contaminated_rings`: mixed
        returns that reach farther than the margin). 0 (the default)
        disables: where the data's curvature over two pixels exceeds a ring's
        noise (a strong lens at 5 mm/px) the plane's extrapolation fails clean
        rings (k = 4 kept 0.23 of such a lens). Only when ``window > 1``.
    scatter_inflation : bool
        Scale the depth term of the uncertainty by the reduced chi-square of
        ``E`` about its local plane when it exceeds 1 (Birge ratio: errors the
        stated depth noise does not describe). Only when ``window > 1``.
    debias_window : bool
        In the measured-exit model, remove the bias of the window mean from
        the data's gradient (windows cut by the mask) and curvature, with
        derivatives from a quadratic fit over a window 3 times as wide.
    """

    solver: SolverName = "default"
    window: int = 9
    edge_jump_mm: float = 0.6
    exit_direction: ExitName = "auto"
    position_cue: CueName = "auto"
    distance_mm: float | None = None
    distance_std_mm: float = 1.0
    position_tol_mm: float = 1.0
    thickness_tol_mm: float = 1.0
    profile_steps: int = 15
    marker_floor_mm: float = 0.2
    marker_thickness_mm: float = 0.1
    rim_px: int = 4
    iterations: int = 8
    levels: int = 3
    tol: float = 1e-10
    paper_lambda: float = 1e-3
    paper_iterations: int = 300
    index_dispersion: float = 0.0151
    noise_correlation_px: float = 1.0
    outlier_k: float = 6.0
    outlier_size_px: int = 9
    mount_touch_mm: float = 0.3
    hole_margin_px: int = 3
    edge_margin_px: int = 2
    clip_sigma: float = 3.0
    ring_test_k: float = 0.0
    scatter_inflation: bool = True
    debias_window: bool = True

    def __post_init__(self) -> None:
        choices = (("solver", _SOLVERS), ("position_cue", _CUES), ("exit_direction", _EXIT))
        for name, allowed in choices:
            if getattr(self, name) not in allowed:
                raise GlassgaugeError(
                    f"SolverParams.{name}: expected one of {allowed}, got {getattr(self, name)!r}"
                )
        ints = ("window", "rim_px", "iterations", "levels", "paper_iterations", "outlier_size_px", "profile_steps")
        for name in ints:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise GlassgaugeError(f"SolverParams.{name}: expected a positive integer, got {value!r}")
        for name in ("hole_margin_px", "edge_margin_px"):
            hm = getattr(self, name)
            if isinstance(hm, bool) or not isinstance(hm, int) or hm < 0:
                raise GlassgaugeError(f"SolverParams.{name}: expected an integer >= 0, got {hm!r}")
        if self.window % 2 == 0:
            raise GlassgaugeError(f"SolverParams.window: expected an odd width, got {self.window}")
        positive = (
            "edge_jump_mm", "position_tol_mm", "tol", "noise_correlation_px", "outlier_k", "mount_touch_mm",
            "thickness_tol_mm",
        )
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise GlassgaugeError(f"SolverParams.{name}: expected a positive number, got {value!r}")
        nonneg: tuple[str, ...] = ("paper_lambda", "index_dispersion", "clip_sigma", "distance_std_mm", "ring_test_k")
        nonneg += ("marker_floor_mm", "marker_thickness_mm")
        for name in nonneg:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not np.isfinite(value) or value < 0:
                raise GlassgaugeError(f"SolverParams.{name}: expected a number >= 0, got {value!r}")
        if self.distance_mm is not None and not (np.isfinite(self.distance_mm) and self.distance_mm > 0):
            raise GlassgaugeError(
                f"SolverParams.distance_mm: expected a positive distance in mm, got {self.distance_mm!r}"
            )
        if self.position_cue == "distance" and self.distance_mm is None:
            raise GlassgaugeError("SolverParams.distance_mm: required when position_cue='distance'")


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """Surfaces, normals and thickness of a transparent object.

    Attributes
    ----------
    front_mm, back_mm : ndarray, shape (H, W, 3)
        Front (``A1``) and back (``A2``) surface points per pixel, mm; NaN
        where not measured. Undetermined position: see ``position_determined``.
    front_normal, back_normal : ndarray, shape (H, W, 3)
        Unit surface normals (towards the camera).
    thickness_mm : ndarray, shape (H, W)
        Distance from the front surface along its normal to the back surface,
        mm (docs/physics.md section 6); NaN where not measured.
    uncertainty_mm : ndarray, shape (H, W)
        Standard uncertainty of ``thickness_mm`` from depth and board-point
        noise, mm.
    valid : ndarray of bool, shape (H, W)
        Where ``thickness_mm`` is a measurement; every map is NaN elsewhere
        (set on construction, so solvers may pass unmasked maps).
    n, n_group : float
        Phase and group index used (estimated when ``n_std > 0``).
    n_std : float
        Standard uncertainty of the estimated index (0 when given).
    position_determined : bool
        Whether the distance of the object along the rays is measured.
    position_source : {"mount", "markers", "distance", "data", "undetermined"}
        What fixed the position.
    position_std_mm : float
        Standard uncertainty of the median front range (NaN if undetermined).
    thickness_determined : bool
        False when what the data leave open (the position of a wedge or a
        lens along the rays) makes the thickness uncertainty meaningless.
    not_determined_reason : str
        Why not, and what would fix it ("" when determined).
    converged : bool
        Whether the solver met its tolerance.
    message : str
        What happened, in words.
    solver : str
        ``"default"`` or ``"paper"``.
    iterations : int
        Iterations used.
    extra : dict
        Diagnostics (exit mode, timings, energies).
    """

    front_mm: F64
    back_mm: F64
    front_normal: F64
    back_normal: F64
    thickness_mm: F64
    uncertainty_mm: F64
    valid: Mask
    n: float
    n_group: float
    n_std: float
    position_determined: bool
    position_source: str
    position_std_mm: float
    converged: bool
    message: str
    solver: str
    iterations: int
    extra: dict[str, Any] = field(default_factory=dict)
    thickness_determined: bool = True
    not_determined_reason: str = ""

    def __post_init__(self) -> None:
        valid = np.asarray(self.valid, dtype=bool)
        object.__setattr__(self, "valid", valid)
        for name in ("front_mm", "back_mm", "front_normal", "back_normal"):
            object.__setattr__(self, name, np.where(valid[..., None], getattr(self, name), np.nan))
        for name in ("thickness_mm", "uncertainty_mm"):
            object.__setattr__(self, name, np.where(valid, getattr(self, name), np.nan))
