"""The camera interface every acquisition device implements, and its import guard.

A :class:`Camera` is opened, tells its :class:`~glassgauge.capture.SensorInfo`
(intrinsics and how its depth is to be read), grabs depth frames and IR images
of whatever it sees now, and is closed. Adapters wrap one SDK each
(:mod:`.k4a`, :mod:`.kinect2`) or the simulator (:mod:`.sim`); the session
(:mod:`.session`) only talks to this interface.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import ModuleType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from glassgauge.capture import GroundTruth, SensorInfo
from glassgauge.errors import GlassgaugeError

__all__ = ["Camera", "DepthFrame", "import_sdk"]

F32 = NDArray[np.float32]


def import_sdk(module: str, extra: str, what: str) -> ModuleType:
    """Import an optional SDK module or say which extra installs it.

    Parameters
    ----------
    module : str
        Python module, e.g. ``"pyk4a"``.
    extra : str
        The glassgauge extra that installs it, e.g. ``"k4a"``.
    what : str
        The device it drives, for the message.

    Raises
    ------
    GlassgaugeError
        When the module (or the native library it loads) is missing.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise GlassgaugeError(
            f"{what} needs the Python package {module!r}, which could not be imported ({exc}): "
            f"install it with `pip install 'glassgauge[{extra}]'` (and the vendor's native SDK, "
            "see docs/hardware.md)"
        ) from exc


@dataclass(frozen=True, eq=False)
class DepthFrame:
    """One depth frame as the sensor wrote it.

    Parameters
    ----------
    depth_mm : ndarray of float32, shape (H, W)
        Depth in mm in the sensor's convention (``SensorInfo.depth_convention``),
        0 where invalid.
    timestamp_s : float
        Device (or host) time of the frame, seconds; only differences matter.
    """

    depth_mm: F32
    timestamp_s: float


class Camera(ABC):
    """A depth camera with an IR image, as the session uses it.

    Subclasses implement :meth:`open`, :meth:`close`, :meth:`sensor_info`,
    :meth:`grab_depth` and :meth:`grab_ir`; :attr:`ir_saturation` and
    :meth:`device_metadata` have defaults. Usable as a context manager.
    """

    #: Device name recorded in the capture's ``sensor.name``.
    name: str = "camera"
    #: IR value at or above which a pixel is saturated (sensor units).
    ir_saturation: float = 65535.0

    @abstractmethod
    def open(self) -> None:
        """Connect to the device and start streaming."""

    @abstractmethod
    def close(self) -> None:
        """Stop streaming and release the device (safe to call twice)."""

    @abstractmethod
    def sensor_info(self) -> SensorInfo:
        """Intrinsics and depth conventions of the depth/IR images (call after :meth:`open`)."""

    @abstractmethod
    def grab_depth(self) -> DepthFrame:
        """The next depth frame."""

    @abstractmethod
    def grab_ir(self) -> F32:
        """The next IR image, shape ``(H, W)`` float32, sensor units."""

    def device_metadata(self) -> dict[str, object]:
        """Serial number, firmware, temperature, ... where the SDK gives them (JSON-serialisable)."""
        return {}

    def status(self) -> dict[str, object]:
        """What changes during a session (temperature, ...), recorded with every step."""
        return {}

    def ground_truth(self, positions: list[str]) -> GroundTruth | None:
        """Exact ground truth of the recorded positions (only simulated devices have it)."""
        return None

    def __enter__(self) -> Camera:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def check_frame(arr: ArrayLike | None, shape: tuple[int, int], what: str) -> F32:
    """A frame from an SDK as float32 ``(H, W)``, refusing one of the wrong size."""
    if arr is None:
        raise GlassgaugeError(f"{what}: the device returned no image (is that stream enabled in this mode?)")
    img = np.asarray(arr)
    if img.ndim == 3 and img.shape[-1] == 1:
        img = img[..., 0]
    if img.shape != shape:
        raise GlassgaugeError(f"{what}: expected an image of (H, W) = {shape}, got {img.shape}")
    # Always a copy: SDKs reuse their frame buffers once released.
    return np.array(img, dtype=np.float32, copy=True, order="C")
