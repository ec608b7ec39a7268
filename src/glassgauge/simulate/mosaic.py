"""Simulated mosaic sessions: a panel larger than one view, measured in stage-moved tiles.

The stage carries the panel (or the camera) along two axes; each tile is a
complete capture set of the same scene with the panel displaced by
``d = s_1 a_1 + s_2 a_2`` (stage readings ``s``, stage axes ``a`` in the camera
frame). :func:`simulate_mosaic` writes every tile and the mosaic description
(:mod:`glassgauge.mosaic.spec`) that ``glassgauge mosaic measure`` reads.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from glassgauge.capture import CaptureSet, write_capture
from glassgauge.errors import GlassgaugeError
from glassgauge.materials import get_material
from glassgauge.mosaic.spec import MosaicSpec, MosaicTile, tile_grid_offsets, write_mosaic_spec
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.simulate.objects import MountSpec, PlateObject, Pose
from glassgauge.simulate.scene import BoardPlacement, MaterialSpec, Scene
from glassgauge.simulate.session import simulate_capture

__all__ = ["panel_scene", "simulate_mosaic", "tile_scene"]

#: Wavelength the simulated panel's indices are taken at (the simulator's N-BK7 default is also at 850 nm).
_PANEL_WAVELENGTH_NM = 850.0


def panel_scene(
    width_mm: float = 1200.0,
    height_mm: float = 800.0,
    thickness_mm: float = 10.0,
    *,
    material: str = "soda-lime",
    distance_mm: float = 650.0,
    tilt_deg: float = 3.0,
    board_bits: int = 7,
) -> Scene:
    """A float-glass panel larger than the view, against a large board, without a mount.

    The board (1280 x 960 mm, a 55-60 inch display or a printed sheet)
    stands at 850 and 1000 mm. The far board bounds what is measured: it
    subtends +-32.6 x +-25.6 degrees, so at 650 mm the light that reaches both
    boards crosses about 830 x 620 mm of the panel (a board at 1150 mm would
    leave 520 x 340 mm), and 1200 x 800 mm needs a 2 x 2 raster with 600 x
    400 mm steps and about 230 mm of overlap. ``board_bits`` Gray bits per
    axis give finest stripes of ``1280 / 2**bits`` x ``960 / 2**bits`` mm: 7
    bits (10 x 7.5 mm) keep them above 2.5 pixels at 1000 mm at full
    resolution; use 6 with 2x binning.
    """
    n, n_group = get_material(material).indices(_PANEL_WAVELENGTH_NM)
    return Scene(
        name=f"panel{thickness_mm:g}",
        description=(
            f"{thickness_mm:g} mm {material} panel, {width_mm:g} x {height_mm:g} mm, at {distance_mm:g} mm, "
            f"tilted {tilt_deg:g} deg about x, no mount, 1280 x 960 mm board, {board_bits} bits"
        ),
        object=PlateObject(width_mm, height_mm, thickness_mm, pose=Pose((0.0, 0.0, distance_mm), (tilt_deg, 0.0, 0.0))),
        material=MaterialSpec(name=material, n=float(n), n_group=float(n_group)),
        mount=MountSpec(kind="none"),
        board=BoardPatternSpec(width_mm=1280.0, height_mm=960.0, bits_x=board_bits, bits_y=board_bits),
        positions=(BoardPlacement("near", 850.0, stage_mm=0.0), BoardPlacement("far", 1000.0, stage_mm=150.0)),
    )


def tile_scene(scene: Scene, displacement_mm: Sequence[float], name: str) -> Scene:
    """The scene with its object displaced by ``displacement_mm`` (camera frame)."""
    if scene.object is None:
        raise GlassgaugeError("mosaic: the scene has no object to move")
    pose = scene.object.pose
    moved = Pose(tuple(np.add(pose.position_mm, displacement_mm).tolist()), pose.rotation_deg)
    return replace(scene, name=f"{scene.name}_{name}", object=replace(scene.object, pose=moved))


def _with_front_distance(capture: CaptureSet, std_mm: float, rng: np.random.Generator) -> CaptureSet:
    """The capture with a measured front distance in its metadata: the true median range plus noise."""
    truth = capture.ground_truth
    if truth is None:
        return capture
    masks = truth.masks
    # The median over the glass that light crosses to both boards: the pixels a measurement can measure.
    through = np.ones(capture.shape, dtype=bool)
    for name in ("transmitted", "board_near", "board_far"):
        if name in masks:
            through &= np.asarray(masks[name], dtype=bool)
    ranges = np.linalg.norm(np.asarray(truth.front_mm, dtype=np.float64), axis=-1)
    ranges = ranges[np.isfinite(ranges) & through]
    if ranges.size == 0:
        return capture
    measured = float(np.median(ranges)) + (float(rng.normal(0.0, std_mm)) if std_mm > 0 else 0.0)
    meta = {**capture.metadata, "front_distance_mm": measured, "front_distance_std_mm": max(std_mm, 0.01)}
    return replace(capture, metadata=meta)


def _reading_errors(errors: Mapping[int, Sequence[float]] | None, n_tiles: int) -> NDArray[np.float64]:
    out = np.zeros((n_tiles, 2))
    for k, value in (errors or {}).items():
        vec = np.asarray(value, dtype=np.float64)
        if not (isinstance(k, int) and 0 <= k < n_tiles) or vec.shape != (2,) or not np.all(np.isfinite(vec)):
            raise GlassgaugeError(
                f"reading_errors_mm: expected tile numbers 0..{n_tiles - 1} mapped to 2 finite mm, got {k!r}: {value!r}"
            )
        out[k] = vec
    return out


def simulate_mosaic(
    scene: Scene,
    out: str | os.PathLike[str],
    *,
    rows: int = 2,
    cols: int = 2,
    step_mm: Sequence[float] = (600.0, 400.0),
    stage_axes_camera: Sequence[Sequence[float]] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    stage_error_mm: float = 0.0,
    reading_errors_mm: Mapping[int, Sequence[float]] | None = None,
    front_distance_std_mm: float = 0.5,
    seed: int = 0,
    progress: bool = False,
) -> Path:
    """Simulate and write a mosaic session: one capture per tile and ``mosaic.json``.

    Parameters
    ----------
    scene : Scene
        The panel scene (:func:`panel_scene`); its pose is the stage origin.
    out : path
        New directory for the session; must not exist.
    rows, cols : int
        Tile raster.
    step_mm : 2 floats
        Stage step between neighbouring tiles along each axis, mm.
    stage_axes_camera : (2, 3)
        Stage axes in the camera frame (the stage carries the panel).
    stage_error_mm : float
        Standard deviation of the stage's reading error: the panel moves by
        the true displacement, the description records the reading plus an
        error drawn from ``rng`` (0: exact readings).
    reading_errors_mm : mapping of int to 2 floats, optional
        A known error added to the recorded reading of tile ``k`` (0-based,
        row by row), mm along the two stage axes: a session whose refinement
        of the offsets can be checked against the truth.
    front_distance_std_mm : float
        Each tile records a measured front distance (``metadata.front_distance_mm``,
        e.g. from a laser distance meter), the true median front range plus
        an error of this standard deviation. A plate's data do not fix its
        distance along the rays, and without it a tile could not be placed on
        the panel (docs/mosaic.md).
    seed : int
        Seed of the noise; tile ``k`` uses ``seed + k``.
    progress : bool
        Show the simulator's progress bars.

    Returns
    -------
    Path
        The written ``mosaic.json``.
    """
    root = Path(out)
    if root.exists():
        raise GlassgaugeError(f"--out {root}: exists; choose a new directory for the mosaic session")
    if not (np.isfinite(stage_error_mm) and 0 <= stage_error_mm <= 100):
        raise GlassgaugeError(f"stage_error_mm: expected a standard deviation in [0, 100] mm, got {stage_error_mm!r}")
    axes = np.asarray(stage_axes_camera, dtype=np.float64)
    offsets = tile_grid_offsets(rows, cols, step_mm)
    known = _reading_errors(reading_errors_mm, len(offsets))
    rng = np.random.default_rng(seed)
    tiles = []
    tmp = root.with_name(f".{root.name}.tmp-mosaic")
    tmp.mkdir(parents=True)
    for k, (sx, sy) in enumerate(offsets):
        name = f"tile_r{k // cols}_c{k % cols}"
        displacement = sx * axes[0] / np.linalg.norm(axes[0]) + sy * axes[1] / np.linalg.norm(axes[1])
        capture = simulate_capture(tile_scene(scene, displacement, name), seed=seed + k, progress=progress)
        capture = _with_front_distance(capture, front_distance_std_mm, rng)
        write_capture(capture, tmp / name)
        reading = np.add((sx, sy), known[k])
        if stage_error_mm > 0:
            reading = reading + rng.normal(0.0, stage_error_mm, 2)
        tiles.append(MosaicTile(tmp / name, (float(reading[0]), float(reading[1]))))
    spec = MosaicSpec(tuple(tiles), moves="object", stage_axes_camera=axes, name=scene.name)
    write_mosaic_spec(spec, tmp / "mosaic.json")
    tmp.rename(root)
    return root / "mosaic.json"
