"""Kinect v2 through libfreenect2 (``pylibfreenect2``, extra ``kinect2``).

libfreenect2's ``Depth`` frame is 512 x 424 float32 z-depth in mm (0
invalid), its ``Ir`` frame float32 in 0-65535 of the same pixels. The depth
already refers to the optical centre (libfreenect2 corrects the emitter's
~45 mm offset): ``emitter_baseline_mm = 45``, ``baseline_corrected = true``.
Intrinsics are the factory IR camera parameters of the device
(``getIrCameraParams()``: ``fx, fy, cx, cy, k1, k2, k3, p1, p2``); they are
approximate, and a chessboard calibration on the IR images
(``glassgauge calibrate-camera``) is better. The images are mirrored
left-right as libfreenect2 delivers them and stored so, with the intrinsics
that belong to them (docs/capture-format.md, section 7.1). Frame timestamps
count 0.125 ms (266 per frame at 30 Hz); serial numbers and firmware versions
come as bytes.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

from glassgauge.acquire.device import F32, Camera, DepthFrame, check_frame, import_sdk
from glassgauge.camera import Intrinsics
from glassgauge.capture import SensorInfo
from glassgauge.errors import GlassgaugeError

__all__ = ["PIPELINES", "Kinect2Camera"]

#: ``pipeline`` option -> pylibfreenect2 packet pipeline class.
PIPELINES = {
    "cpu": "CpuPacketPipeline",
    "opengl": "OpenGLPacketPipeline",
    "opencl": "OpenCLPacketPipeline",
    "cuda": "CudaPacketPipeline",
}
#: Seconds per libfreenect2 timestamp tick.
TICK_S = 1.25e-4
_SHAPE = (424, 512)


def _text(value: Any) -> str:
    return value.decode("ascii", errors="replace") if isinstance(value, bytes) else str(value)


class Kinect2Camera(Camera):
    """A Kinect v2 (Xbox One Kinect with the PC adapter).

    Parameters
    ----------
    serial : str, optional
        Which device (default: the first).
    pipeline : {"cpu", "opengl", "opencl", "cuda"}
        libfreenect2's depth decoding pipeline.
    sdk : module, optional
        The ``pylibfreenect2`` module (tests pass a fake); imported on :meth:`open` otherwise.
    """

    name = "kinect_v2"

    def __init__(
        self,
        serial: str | None = None,
        pipeline: str = "cpu",
        timeout_ms: int = 3000,
        sdk: ModuleType | object | None = None,
    ) -> None:
        if pipeline not in PIPELINES:
            raise GlassgaugeError(f"pipeline: expected one of {sorted(PIPELINES)}, got {pipeline!r}")
        self.serial = serial
        self.pipeline = pipeline
        self.timeout_ms = int(timeout_ms)
        self._sdk: Any = sdk
        self._device: Any = None
        self._listener: Any = None
        self._sensor: SensorInfo | None = None
        self._firmware: str | None = None
        self.ir_saturation = 65535.0

    def open(self) -> None:
        if self._sdk is None:
            self._sdk = import_sdk("pylibfreenect2", "kinect2", "the Kinect v2 camera")
        fn2 = self._sdk
        try:
            pipeline = getattr(fn2, PIPELINES[self.pipeline])()
        except AttributeError as exc:
            raise GlassgaugeError(
                f"pipeline {self.pipeline!r}: this libfreenect2 build has no {PIPELINES[self.pipeline]}; use 'cpu'"
            ) from exc
        self._fn = fn2.Freenect2()
        if self._fn.enumerateDevices() == 0:
            raise GlassgaugeError(
                "Kinect v2: no device found (USB 3 port? power adapter? try libfreenect2's Protonect)"
            )
        serial = self.serial.encode("ascii") if self.serial is not None else self._fn.getDeviceSerialNumber(0)
        self._device = self._fn.openDevice(serial, pipeline=pipeline)
        self._listener = fn2.SyncMultiFrameListener(fn2.FrameType.Ir | fn2.FrameType.Depth)
        self._device.setIrAndDepthFrameListener(self._listener)
        self._device.startStreams(rgb=False, depth=True)
        p = self._device.getIrCameraParams()
        intr = Intrinsics(width=_SHAPE[1], height=_SHAPE[0], fx=float(p.fx), fy=float(p.fy), cx=float(p.cx),
                          cy=float(p.cy), dist=(float(p.k1), float(p.k2), float(p.p1), float(p.p2), float(p.k3)))
        self._sensor = SensorInfo(intr, name=self.name, depth_convention="z", depth_scale_mm=1.0,
                                  emitter_baseline_mm=45.0, baseline_corrected=True, valid_range_mm=(500.0, 4500.0))
        self.serial = _text(self._device.getSerialNumber())
        self._firmware = _text(self._device.getFirmwareVersion())

    def close(self) -> None:
        if self._device is not None:
            self._device.stop()
            self._device.close()
            self._device = None

    def sensor_info(self) -> SensorInfo:
        if self._sensor is None:
            raise GlassgaugeError("Kinect v2: open() it first")
        return self._sensor

    def _frames(self) -> tuple[Any, Any, float]:
        if self._device is None:
            raise GlassgaugeError("Kinect v2: open() it before grabbing")
        frames = self._listener.waitForNewFrame(milliseconds=self.timeout_ms)
        if frames is None:
            raise GlassgaugeError(f"Kinect v2: no frame within {self.timeout_ms} ms (USB bandwidth? another program?)")
        try:
            ir = check_frame(frames["ir"].asarray(), _SHAPE, "Kinect v2 IR")
            depth_frame = frames["depth"]
            depth = check_frame(depth_frame.asarray(), _SHAPE, "Kinect v2 depth")
            stamp = float(depth_frame.timestamp) * TICK_S
        finally:
            # The listener reuses its buffers: the arrays above are copies (check_frame).
            self._listener.release(frames)
        return depth, ir, stamp

    def grab_depth(self) -> DepthFrame:
        depth, _, stamp = self._frames()
        return DepthFrame(depth, stamp)

    def grab_ir(self) -> F32:
        _, ir, _ = self._frames()
        return ir

    def device_metadata(self) -> dict[str, object]:
        return {"sdk": "pylibfreenect2", "pipeline": self.pipeline, "serial": self.serial,
                "firmware": self._firmware, "temperature_c": None,
                "intrinsics": "factory IR camera parameters (getIrCameraParams)",
                "images": "mirrored left-right as libfreenect2 delivers them"}
