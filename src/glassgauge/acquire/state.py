"""The saved state of a resumable acquisition session (``.<out>.acquire/`` beside the output).

``state.json`` holds the plan, the camera and one record per finished step;
every step's images are one ``.npz`` file with a CRC-32 checksum in its
record. Every file is written to a temporary name, flushed and renamed, so a
crash leaves either the old or the new state.
"""

from __future__ import annotations

import datetime as _dt
import io
import json
import os
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from glassgauge.acquire.plan import SessionPlan
from glassgauge.capture import SensorInfo
from glassgauge.errors import GlassgaugeError

__all__ = ["STATE_FORMAT", "STATE_VERSION", "SessionState", "Step", "utc"]

STATE_FORMAT = "glassgauge-acquire-state"
STATE_VERSION = 1
_STATE_FILE = "state.json"


def utc(t: float) -> str:
    """ISO 8601 UTC time of a POSIX timestamp, microseconds, ``Z`` suffix."""
    return _dt.datetime.fromtimestamp(t, tz=_dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _write_atomic(path: Path, payload: bytes) -> None:
    """Write ``payload`` to a temporary sibling, flush it, rename it over ``path``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _crc(payload: bytes) -> str:
    return f"crc32:{zlib.crc32(payload) & 0xFFFFFFFF:08x}"


@dataclass
class Step:
    """One recorded step: depth frames ``(N, H, W)`` mm, their times s, the IR stack ``(P, H, W)``, the stage."""

    depth_mm: NDArray[np.float32]
    times_s: NDArray[np.float64]
    ir: NDArray[np.float32]
    stage_reading_mm: float


class SessionState:
    """The state directory: ``state.json`` and one ``.npz`` per finished step."""

    def __init__(self, root: Path, plan: SessionPlan) -> None:
        self.root = root
        self.plan = plan
        self.data: dict[str, Any] = {}

    def load_or_create(self, sensor: SensorInfo, device: dict[str, object], now: float) -> bool:
        """Load an existing state (True) or create a new one (False)."""
        path = self.root / _STATE_FILE
        if path.is_file():
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise GlassgaugeError(f"{path}: the saved session state is unreadable ({exc}); move it away") from exc
            if data.get("format") != STATE_FORMAT or data.get("version") != STATE_VERSION:
                raise GlassgaugeError(f"{path}: not a glassgauge acquisition state of version {STATE_VERSION}")
            if data.get("plan_sha256") != self.plan.fingerprint():
                raise GlassgaugeError(
                    f"{path}: the saved session was recorded with a different plan (positions, frames, board, "
                    "gates or metadata differ); rerun it with the same options, or remove that directory to start "
                    "over"
                )
            if data.get("sensor") != sensor.to_dict():
                raise GlassgaugeError(
                    f"{path}: the saved session was recorded with another camera or camera setting "
                    f"({data.get('sensor', {}).get('name')!r}, intrinsics differ); reconnect that camera, or "
                    "remove that directory to start over"
                )
            self.data = data
            return True
        self.root.mkdir(parents=True, exist_ok=True)
        self.data = {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            "plan_sha256": self.plan.fingerprint(),
            "plan": self.plan.to_dict(),
            "sensor": sensor.to_dict(),
            "device": device,
            "started_utc": utc(now),
            "runs": [],
            "steps": {},
        }
        self.save()
        return False

    def save(self) -> None:
        """Write ``state.json`` atomically."""
        _write_atomic(self.root / _STATE_FILE, (json.dumps(self.data, indent=2, allow_nan=False) + "\n").encode())

    def done(self, step_id: str) -> bool:
        """Whether the step was saved."""
        return step_id in self.data["steps"]

    def put(self, step_id: str, step: Step, record: dict[str, object]) -> None:
        """Save a step's images (checksummed ``.npz``), then its record in ``state.json``."""
        buf = io.BytesIO()
        np.savez(buf, depth_mm=step.depth_mm, times_s=step.times_s, ir=step.ir,
                 stage_reading_mm=np.float64(step.stage_reading_mm))
        payload = buf.getvalue()
        name = f"{step_id}.npz"
        _write_atomic(self.root / name, payload)
        self.data["steps"][step_id] = {**record, "file": name, "checksum": _crc(payload)}
        self.save()

    def get(self, step_id: str) -> Step:
        """A saved step, refused when its file is missing or its checksum changed."""
        rec = self.data["steps"][step_id]
        path = self.root / rec["file"]
        try:
            payload = path.read_bytes()
        except OSError as exc:
            raise GlassgaugeError(f"{path}: a saved step is missing ({exc}); remove the state directory") from exc
        if _crc(payload) != rec["checksum"]:
            raise GlassgaugeError(f"{path}: the saved step changed after it was written; remove it and its entry")
        with np.load(io.BytesIO(payload)) as z:
            return Step(z["depth_mm"], z["times_s"], z["ir"], float(z["stage_reading_mm"]))
