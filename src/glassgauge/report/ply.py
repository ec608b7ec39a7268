"""Point clouds with normals as PLY files.

The files are binary little-endian PLY with one ``vertex`` element of float32
properties ``x, y, z, nx, ny, nz`` (the names Open3D, MeshLab and CloudCompare
read as positions and normals), optionally followed by float32 scalar fields
(CloudCompare shows them as scalar fields; the others ignore them). Points are
in the camera frame in mm (x right, y down, z forward); only points whose
position and normal are both finite are written.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from plyfile import PlyData, PlyElement, PlyParseError

from glassgauge.errors import GlassgaugeError

__all__ = ["read_ply", "write_ply"]

_VERTEX_PROPS = ("x", "y", "z", "nx", "ny", "nz")


def write_ply(
    path: str | Path,
    points_mm: ArrayLike,
    normals: ArrayLike,
    *,
    scalars: Mapping[str, ArrayLike] | None = None,
    comments: tuple[str, ...] = (),
) -> int:
    """Write a point cloud with normals, keeping only finite points.

    Parameters
    ----------
    path : str or Path
        Output file (overwritten).
    points_mm : array_like, shape (..., 3)
        Positions, mm, e.g. an ``(H, W, 3)`` point map.
    normals : array_like, shape (..., 3)
        Normals at the points, same shape.
    scalars : mapping of str to array_like, shape (...), optional
        Extra per-point float fields (e.g. ``{"thickness_mm": t}``); names must
        be identifiers and not clash with the vertex properties. A point is
        written whatever its scalars hold (NaN scalars stay NaN).
    comments : tuple of str
        Header comments, one line of ASCII each (the PLY header is ASCII).

    Returns
    -------
    int
        Number of points written.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if pts.ndim < 1 or pts.shape[-1] != 3:
        raise GlassgaugeError(f"points_mm: expected shape (..., 3), got {pts.shape}")
    if nrm.shape != pts.shape:
        raise GlassgaugeError(
            f"normals: expected shape {pts.shape} like points_mm, got {nrm.shape}"
        )
    pts = pts.reshape(-1, 3)
    nrm = nrm.reshape(-1, 3)
    keep = np.all(np.isfinite(pts), axis=1) & np.all(np.isfinite(nrm), axis=1)
    fields: list[tuple[str, NDArray[np.float32]]] = []
    for i, name in enumerate(_VERTEX_PROPS):
        source = pts if i < 3 else nrm
        fields.append((name, source[keep, i % 3].astype(np.float32)))
    for name, value in (scalars or {}).items():
        if not name.isidentifier() or name in _VERTEX_PROPS:
            raise GlassgaugeError(f"scalars: {name!r} is not a usable PLY property name")
        arr = np.asarray(value, dtype=np.float64)
        if arr.size != keep.size:
            raise GlassgaugeError(
                f"scalars[{name!r}]: expected {keep.size} values (one per point), "
                f"got shape {arr.shape}"
            )
        fields.append((name, arr.reshape(-1)[keep].astype(np.float32)))
    for line in comments:
        if "\n" in line or "\r" in line or not line.isascii():
            raise GlassgaugeError(
                f"comments: a PLY header comment must be one line of ASCII, got {line!r}"
            )
    vertex = np.empty(int(keep.sum()), dtype=[(name, "<f4") for name, _ in fields])
    for name, column in fields:
        vertex[name] = column
    element = PlyElement.describe(vertex, "vertex")
    PlyData([element], text=False, byte_order="<", comments=list(comments)).write(str(path))
    return int(keep.sum())


def read_ply(path: str | Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Read the positions and normals of a PLY point cloud.

    Parameters
    ----------
    path : str or Path
        A PLY file with a ``vertex`` element holding ``x, y, z, nx, ny, nz``.

    Returns
    -------
    points_mm, normals : ndarray, shape (N, 3)
        float64 positions and normals.
    """
    try:
        data = PlyData.read(str(path))
    except (OSError, ValueError, PlyParseError) as exc:
        raise GlassgaugeError(f"{path}: not a readable PLY file ({exc})") from exc
    try:
        vertex = data["vertex"]
    except KeyError as exc:
        raise GlassgaugeError(f"{path}: vertex: expected a 'vertex' element") from exc
    names = {p.name for p in vertex.properties}
    missing = [p for p in _VERTEX_PROPS if p not in names]
    if missing:
        raise GlassgaugeError(f"{path}: vertex: missing properties {missing}")
    pts = np.stack([np.asarray(vertex[p], dtype=np.float64) for p in _VERTEX_PROPS[:3]], axis=-1)
    nrm = np.stack([np.asarray(vertex[p], dtype=np.float64) for p in _VERTEX_PROPS[3:]], axis=-1)
    return pts, nrm
