"""Capture sets in memory: the sensor, the material and what was recorded at each board position.

A capture set holds, for every board position, two conditions (the reference
board alone and the board seen through the object), each with a stack of
depth frames and one IR image per board pattern, plus the sensor description,
the material and the board's pattern specification. A simulator adds exact
ground truth. Every record checks itself when it is built and names the
field at fault (:class:`~glassgauge.validation.ParameterError`); the reader
(:mod:`glassgauge.capture.read`) adds the file.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge import validation as check
from glassgauge._types import JSONDict
from glassgauge.camera import Intrinsics
from glassgauge.capture._checks import NAME_RE, check_json, check_nominal
from glassgauge.capture.depth import depth_to_path_mm
from glassgauge.capture.truth import GroundTruth
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns.spec import BoardPatternSpec
from glassgauge.validation import ParameterError

__all__ = [
    "INDEX_RANGE",
    "BoardPosition",
    "CaptureSet",
    "Condition",
    "GroundTruth",
    "Material",
    "SensorInfo",
]

#: Plausible refractive indices (phase and group) of a transparent solid: water ice
#: 1.31 to cubic zirconia 2.2 and diamond 2.4 at 850 nm, with a margin.
INDEX_RANGE = (1.2, 2.5)
#: The two ways a sensor reports depth (:attr:`SensorInfo.depth_convention`).
DEPTH_CONVENTIONS: tuple[Literal["z"], Literal["path"]] = ("z", "path")

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


def _sensor_name(value: object) -> str:
    if not isinstance(value, str) or not value:
        raise ParameterError("sensor.name", f"expected a non-empty string, got {value!r}")
    return value


def _depth_convention(value: object) -> Literal["z", "path"]:
    return check.choice(value, "sensor.depth_convention", DEPTH_CONVENTIONS)


def _depth_scale(value: object) -> float:
    return check.positive_number(value, "sensor.depth_scale_mm")


def _emitter_baseline(value: object) -> float:
    return check.finite_number(value, "sensor.emitter_baseline_mm", expected="a finite number of mm")


def _baseline_corrected(value: object) -> bool:
    return check.boolean(value, "sensor.baseline_corrected", expected="true or false")


def _valid_range(value: object) -> tuple[float, float]:
    expected = "[min, max] with 0 <= min < max (mm)"
    lo, hi = check.float_tuple(value, "sensor.valid_range_mm", length=2, expected=expected)
    if not 0 <= lo < hi:
        raise ParameterError("sensor.valid_range_mm", f"expected {expected}, got {value!r}")
    return (lo, hi)


def _wavelength(value: object) -> float | None:
    if value is None:
        return None
    expected = "an emitter wavelength in 300-2000 nm or null"
    return check.number_in_range(value, "sensor.wavelength_nm", 300.0, 2000.0, expected=expected)


def _ir_saturation(value: object) -> float | None:
    if value is None:
        return None
    return check.positive_number(value, "sensor.ir_saturation", expected="a finite positive IR level or null")


#: The check of every field of :class:`SensorInfo` but the intrinsics, in manifest order.
_SENSOR_CHECKS: dict[str, Callable[[object], object]] = {
    "name": _sensor_name,
    "depth_convention": _depth_convention,
    "depth_scale_mm": _depth_scale,
    "emitter_baseline_mm": _emitter_baseline,
    "baseline_corrected": _baseline_corrected,
    "valid_range_mm": _valid_range,
    "wavelength_nm": _wavelength,
    "ir_saturation": _ir_saturation,
}


@dataclass(frozen=True)
class SensorInfo:
    """The depth camera and how its depth values are to be read.

    Parameters
    ----------
    intrinsics : Intrinsics
        Camera model of the depth/IR images; its ``(height, width)`` is the
        image size of every image in the capture.
    name : str
        Free-form sensor name, e.g. ``"kinect_v2"`` or ``"azure_kinect"``.
    depth_convention : {"z", "path"}
        ``"z"``: depth is the z-coordinate of the seen point (Kinect v2,
        libfreenect2, Azure Kinect). ``"path"``: depth is the one-way range
        along the pixel's ray.
    depth_scale_mm : float
        Millimetres per count of integer depth files (16-bit PNG/TIFF);
        float32 depth files are always in mm. 1.0 for Azure Kinect.
    emitter_baseline_mm : float
        Offset of the IR emitter from the optical centre along +x, mm
        (about 45 on a Kinect v2, 0 for an ideal co-located emitter).
    baseline_corrected : bool
        True when the depth already accounts for the emitter offset
        (libfreenect2 and the SDKs correct it); False when it is the raw ToF
        distance, the mean of the emitter-to-point and point-to-camera legs.
    valid_range_mm : tuple of 2 floats
        Range the sensor reports, ``(min, max)`` mm (500-4500 on a Kinect v2).
        Depth outside it is a hole.
    wavelength_nm : float or None
        Centre wavelength of the emitter, nm, where the object's refractive
        indices apply; None: the documented value for ``name``
        (``glassgauge.tof.EMITTER_WAVELENGTH_NM``), if any.
    ir_saturation : float or None
        IR value at or above which an IR pixel is saturated, in the units of
        the IR images (65535 for Kinect v2 16-bit IR, 1.0 for IR scaled to
        0-1); None: not known.
    """

    intrinsics: Intrinsics
    name: str = "kinect_v2"
    depth_convention: Literal["z", "path"] = "z"
    depth_scale_mm: float = 1.0
    emitter_baseline_mm: float = 45.0
    baseline_corrected: bool = True
    valid_range_mm: tuple[float, float] = (500.0, 4500.0)
    wavelength_nm: float | None = None
    ir_saturation: float | None = None


    def __post_init__(self) -> None:
        if not isinstance(self.intrinsics, Intrinsics):
            raise ParameterError(
                "sensor.intrinsics",
                f"expected a glassgauge.camera.Intrinsics, got {type(self.intrinsics).__name__}",
            )
        for name, checked in _SENSOR_CHECKS.items():
            object.__setattr__(self, name, checked(getattr(self, name)))

    @classmethod
    def from_dict(cls, data: Mapping[str, object], intrinsics: Intrinsics) -> SensorInfo:
        """Build from the manifest's ``sensor`` mapping (:meth:`to_dict`), every value checked.

        Parameters
        ----------
        data : mapping
            The fields of :meth:`to_dict` (``intrinsics`` and ``depth_unit`` are
            not read; ``wavelength_nm`` and ``ir_saturation`` may be left out).
        intrinsics : Intrinsics
            The camera model, parsed by the caller.

        Raises
        ------
        ParameterError
            Naming the field, e.g. ``sensor.depth_scale_mm``.
        """
        return cls(
            intrinsics=intrinsics,
            name=_sensor_name(data.get("name")),
            depth_convention=_depth_convention(data.get("depth_convention")),
            depth_scale_mm=_depth_scale(data.get("depth_scale_mm")),
            emitter_baseline_mm=_emitter_baseline(data.get("emitter_baseline_mm")),
            baseline_corrected=_baseline_corrected(data.get("baseline_corrected")),
            valid_range_mm=_valid_range(data.get("valid_range_mm")),
            wavelength_nm=_wavelength(data.get("wavelength_nm")),
            ir_saturation=_ir_saturation(data.get("ir_saturation")),
        )

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(H, W)``."""
        return self.intrinsics.shape

    def to_dict(self) -> JSONDict:
        """Plain-JSON form as in the manifest's ``sensor`` field."""
        out: JSONDict = {
            "name": self.name,
            "intrinsics": self.intrinsics.to_dict(),
            "depth_convention": self.depth_convention,
            "depth_unit": "mm",
            "depth_scale_mm": self.depth_scale_mm,
            "emitter_baseline_mm": self.emitter_baseline_mm,
            "baseline_corrected": self.baseline_corrected,
            "valid_range_mm": list(self.valid_range_mm),
            "ir_saturation": self.ir_saturation,
        }
        if self.wavelength_nm is not None:
            # Written only when known, so that older readers still accept the manifest.
            out["wavelength_nm"] = self.wavelength_nm
        return out


@dataclass(frozen=True)
class Material:
    """Refractive indices of the object, when known.

    Parameters
    ----------
    n : float or None
        Phase index (Snell's law), > 1; N-BK7 at 850 nm: 1.5098.
    n_group : float or None
        Group index (ToF delay in glass, ``c / n_group``), > 1; N-BK7: 1.5249.
    name : str or None
        Name of the material (a ``glassgauge materials`` entry such as
        ``"n-bk7"``); the measurement takes its indices at the sensor's
        wavelength from the library when ``n`` and ``n_group`` are null.

    Notes
    -----
    When only one index is given it stands for both (docs/physics.md section 2):
    :attr:`phase_index` and :attr:`group_index` resolve it.
    """

    n: float | None = None
    n_group: float | None = None
    name: str | None = None


    def __post_init__(self) -> None:
        object.__setattr__(self, "n", _index(self.n, "material.n"))
        object.__setattr__(self, "n_group", _index(self.n_group, "material.n_group"))
        if self.name is not None and (not isinstance(self.name, str) or not self.name.strip()):
            raise ParameterError("material.name", f"expected a non-empty string or null, got {self.name!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> Material:
        """Build from the manifest's ``material`` mapping (:meth:`to_dict`); missing keys are null.

        Raises
        ------
        ParameterError
            Naming the field, e.g. ``material.n``.
        """
        name = data.get("name")
        if name is not None and not isinstance(name, str):
            raise ParameterError("material.name", f"expected a non-empty string or null, got {name!r}")
        n, n_group = _index(data.get("n"), "material.n"), _index(data.get("n_group"), "material.n_group")
        return cls(n=n, n_group=n_group, name=name if isinstance(name, str) else None)

    @property
    def phase_index(self) -> float | None:
        """Phase index ``n``, falling back to ``n_group``; None if neither is known."""
        return self.n if self.n is not None else self.n_group

    @property
    def group_index(self) -> float | None:
        """Group index ``n_g``, falling back to ``n``; None if neither is known."""
        return self.n_group if self.n_group is not None else self.n

    def to_dict(self) -> JSONDict:
        """Plain-JSON form as in the manifest's ``material`` field."""
        out: JSONDict = {"n": self.n, "n_group": self.n_group}
        if self.name is not None:
            out["name"] = self.name
        return out



def _index(value: object, name: str) -> float | None:
    """A refractive index in :data:`INDEX_RANGE`, or None."""
    if value is None:
        return None
    index = check.finite_number(value, name, expected="a finite refractive index > 1 or null")
    if not index > 1:
        raise ParameterError(name, f"expected a finite refractive index > 1 or null, got {value!r}")
    lo, hi = INDEX_RANGE
    if not lo <= index <= hi:
        raise ParameterError(
            name,
            f"expected a refractive index > 1 in the plausible range {lo}-{hi} of glass and plastics "
            f"(or null), got {value!r}",
        )
    return index


@dataclass(frozen=True, eq=False)
class Condition:
    """What the camera recorded in one condition (reference or object) at one position.

    Parameters
    ----------
    depth_mm : array_like, shape (N, H, W)
        N depth frames as the sensor wrote them, mm (``SensorInfo.depth_convention``);
        0, negative or non-finite means invalid. Stored as float32.
    ir : array_like, shape (P, H, W)
        One IR image per board pattern, in ``BoardPatternSpec.pattern_names()``
        order, sensor units (libfreenect2: 0-65535); finite. Stored as float32.
    amplitude : array_like, shape (P, H, W), optional
        Per-pattern ToF amplitude, finite, when the sensor gives it. float32.
    depth_dark_mm : array_like, shape (M, H, W), optional
        Depth frames recorded while the board shows its black pattern (format
        version 2): the same board points at a lower amplitude, from which the
        amplitude-related distance offset follows. float32.
    """

    depth_mm: F32
    ir: F32
    amplitude: F32 | None = None
    depth_dark_mm: F32 | None = None

    def __post_init__(self) -> None:
        depth = check.array(self.depth_mm, "depth_mm", dtype=np.float32, ndim=3, nonempty=True)
        ir = check.array(self.ir, "ir", dtype=np.float32, ndim=3, nonempty=True)
        if depth.shape[1:] != ir.shape[1:]:
            raise ParameterError("ir", f"expected the depth image size {depth.shape[1:]}, got {ir.shape[1:]}")
        amp = None
        if self.amplitude is not None:
            amp = check.array(self.amplitude, "amplitude", dtype=np.float32, ndim=3, nonempty=True)
            if amp.shape != ir.shape:
                raise ParameterError("amplitude", f"expected the IR stack's shape {ir.shape}, got {amp.shape}")
        object.__setattr__(self, "depth_mm", depth)
        object.__setattr__(self, "ir", ir)
        object.__setattr__(self, "amplitude", amp)
        if self.depth_dark_mm is not None:
            dark = check.array(self.depth_dark_mm, "depth_dark_mm", dtype=np.float32, ndim=3, nonempty=True)
            if dark.shape[1:] != depth.shape[1:]:
                raise ParameterError(
                    "depth_dark_mm", f"expected the depth image size {depth.shape[1:]}, got {dark.shape[1:]}"
                )
            object.__setattr__(self, "depth_dark_mm", dark)
        self.validate()

    def validate(self) -> None:
        """Check values (the arrays are mutable): IR and amplitude finite.

        Raises
        ------
        GlassgaugeError
            Naming the offending array.
        """
        if not np.isfinite(self.ir).all():
            raise ParameterError("ir", "expected finite IR values (no NaN or inf)")
        if self.amplitude is not None and not np.isfinite(self.amplitude).all():
            raise ParameterError("amplitude", "expected finite amplitude values (no NaN or inf)")

    @property
    def n_frames(self) -> int:
        """Number of depth frames ``N``."""
        return int(self.depth_mm.shape[0])

    @property
    def n_patterns(self) -> int:
        """Number of IR images ``P``."""
        return int(self.ir.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(H, W)``."""
        h, w = self.depth_mm.shape[1:]
        return (int(h), int(w))

    def valid_depth(self) -> NDArray[np.bool_]:
        """Per-frame validity, ``depth > 0`` and finite, shape ``(N, H, W)``."""
        return np.isfinite(self.depth_mm) & (self.depth_mm > 0)

    def depth_nan(self) -> F32:
        """Depth with NaN where invalid, shape ``(N, H, W)`` float32 (a copy)."""
        return np.where(self.valid_depth(), self.depth_mm, np.float32(np.nan)).astype(np.float32)

    def ir_image(self, spec: BoardPatternSpec, name: str) -> F32:
        """The IR image of pattern ``name`` of ``spec``, shape ``(H, W)``."""
        names = spec.pattern_names()
        if name not in names:
            raise GlassgaugeError(f"pattern name: expected one of {list(names)}, got {name!r}")
        if len(names) != self.n_patterns:
            raise GlassgaugeError(f"ir: the board has {len(names)} patterns but the IR stack holds {self.n_patterns}")
        return self.ir[names.index(name)]


@dataclass(frozen=True, eq=False)
class BoardPosition:
    """One position of the reference board, with and without the object.

    Parameters
    ----------
    name : str
        Unique name, also the directory name on disk (letters, digits, ``_.-``,
        not starting with ``.`` or ``-``; at most 64 characters).
    stage_mm : float or None
        Translation-stage reading for this position, mm, if known.
    reference : Condition
        The board alone.
    object : Condition
        The board seen through the object.
    """

    name: str
    stage_mm: float | None
    reference: Condition
    object: Condition

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not NAME_RE.match(self.name) or self.name == "ground_truth":
            raise ParameterError(
                "positions.name",
                "expected 1-64 letters, digits or '_.-' not starting with '.' or '-' "
                f"(and not 'ground_truth'), got {self.name!r}",
            )
        if self.stage_mm is not None:
            stage = check.finite_number(
                self.stage_mm, f"positions[{self.name}].stage_mm", expected="a finite number or null"
            )
            object.__setattr__(self, "stage_mm", stage)
        for cond in ("reference", "object"):
            if not isinstance(getattr(self, cond), Condition):
                raise ParameterError(f"positions[{self.name}].{cond}", "expected a Condition")
        if self.reference.shape != self.object.shape:
            raise ParameterError(
                f"positions[{self.name}].object",
                f"expected the reference size {self.reference.shape}, got {self.object.shape}",
            )

    @property
    def conditions(self) -> dict[str, Condition]:
        """``{"reference": ..., "object": ...}``."""
        return {"reference": self.reference, "object": self.object}


@dataclass(frozen=True, eq=False)
class CaptureSet:
    """A complete capture set (format v1).

    Parameters
    ----------
    sensor : SensorInfo
        Depth camera; its intrinsics fix the image size ``(H, W)``.
    material : Material
        Refractive indices, when known.
    board : BoardPatternSpec
        What the reference board shows; the IR stacks follow its
        ``pattern_names()`` order.
    positions : sequence of BoardPosition
        At least 2 board positions, in the order the board was moved.
    ground_truth : GroundTruth, optional
        Exact truth from a simulator.
    metadata : dict
        JSON-serialisable free-form information (operator, date, scene, ...).

    Raises
    ------
    GlassgaugeError
        When anything is inconsistent (see :meth:`validate`).
    """

    sensor: SensorInfo
    material: Material
    board: BoardPatternSpec
    positions: list[BoardPosition]
    ground_truth: GroundTruth | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.positions, str | bytes) or not isinstance(self.positions, Sequence):
            raise ParameterError("positions", "expected a list of BoardPosition")
        object.__setattr__(self, "positions", list(self.positions))
        object.__setattr__(self, "metadata", check_json(self.metadata, "metadata"))
        self.validate()

    def validate(self) -> None:
        """Check that every part agrees with the others.

        Checks: types; at least 2 positions with unique names; every image is
        ``(H, W)`` of the intrinsics; every IR and amplitude stack has one image
        per board pattern; IR and amplitude values finite; ground truth of the
        same size with one entry per position; metadata JSON-serialisable. Used
        by the constructor, :func:`write_capture` and :func:`read_capture`.

        Raises
        ------
        GlassgaugeError
            Naming the field and what was expected.
        """
        for name, cls in (
            ("sensor", SensorInfo),
            ("material", Material),
            ("board", BoardPatternSpec),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ParameterError(name, f"expected a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        if len(self.positions) < 2:
            raise ParameterError("positions", f"expected at least 2 board positions, got {len(self.positions)}")
        hw = self.sensor.shape
        n_patterns = self.board.n_patterns
        seen: set[str] = set()
        for i, pos in enumerate(self.positions):
            if not isinstance(pos, BoardPosition):
                raise ParameterError(f"positions[{i}]", f"expected a BoardPosition, got {type(pos).__name__}")
            # Names become directories: keep them distinct on case-insensitive file systems too.
            if pos.name.lower() in seen:
                raise ParameterError(
                    f"positions[{i}].name",
                    f"expected unique names (ignoring case), {pos.name!r} repeats",
                )
            seen.add(pos.name.lower())
            for cname, cond in pos.conditions.items():
                where = f"positions[{i}].{cname}"
                if cond.shape != hw:
                    raise ParameterError(
                        f"{where}.depth_mm",
                        f"expected images of the sensor size (H, W) = {hw}, got {cond.shape}",
                    )
                if cond.n_patterns != n_patterns:
                    raise ParameterError(
                        f"{where}.ir",
                        f"expected {n_patterns} IR images (one per pattern), got {cond.n_patterns}",
                    )
                try:
                    cond.validate()
                except ParameterError as exc:
                    raise ParameterError(f"{where}.{exc.field}", exc.expected) from exc
        check_json(self.metadata, "metadata")
        check_nominal(self.metadata)
        gt = self.ground_truth
        if gt is not None:
            if not isinstance(gt, GroundTruth):
                raise ParameterError("ground_truth", f"expected a GroundTruth or None, got {type(gt).__name__}")
            check_json(gt.extra, "ground_truth.extra")
            if gt.shape != hw:
                raise ParameterError("ground_truth.thickness_mm", f"expected the sensor size {hw}, got {gt.shape}")
            if gt.n_positions != len(self.positions):
                raise ParameterError(
                    "ground_truth.board_points_mm",
                    f"expected one per position ({len(self.positions)}), got {gt.n_positions}",
                )

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(H, W)``."""
        return self.sensor.shape

    @property
    def n_positions(self) -> int:
        """Number of board positions."""
        return len(self.positions)

    @property
    def pattern_names(self) -> tuple[str, ...]:
        """Board pattern names, the order of every IR stack."""
        return self.board.pattern_names()

    @property
    def stage_mm(self) -> tuple[float | None, ...]:
        """Stage reading of every position, mm (None where unknown)."""
        return tuple(p.stage_mm for p in self.positions)

    def position(self, name: str) -> BoardPosition:
        """The board position called ``name``."""
        for pos in self.positions:
            if pos.name == name:
                return pos
        raise GlassgaugeError(f"position: expected one of {[p.name for p in self.positions]}, got {name!r}")

    def depth_path_mm(self, depth_mm: ArrayLike) -> F64:
        """:func:`depth_to_path_mm` with this capture's sensor."""
        return depth_to_path_mm(depth_mm, self.sensor)
