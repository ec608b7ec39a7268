"""What an acquisition session records: board positions, frames, patterns, gates, metadata.

A :class:`SessionPlan` is plain data with a JSON form (:meth:`SessionPlan.to_dict`,
the ``--session`` file of ``glassgauge acquire``); its fingerprint ties a
saved session state to the plan that recorded it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from glassgauge.acquire import gates as G
from glassgauge.capture import BoardPosition, Condition, Material
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns import BoardPatternSpec

__all__ = ["PositionPlan", "SessionPlan", "WarmupPlan", "step_id"]


@dataclass(frozen=True)
class PositionPlan:
    """One board position: its name (a directory in the capture) and stage reading, mm."""

    name: str
    stage_mm: float

    def __post_init__(self) -> None:
        if not isinstance(self.stage_mm, int | float) or isinstance(self.stage_mm, bool) or not math.isfinite(
            self.stage_mm
        ):
            raise GlassgaugeError(f"positions[{self.name}].stage_mm: expected a finite number, got {self.stage_mm!r}")
        object.__setattr__(self, "stage_mm", float(self.stage_mm))


@dataclass(frozen=True)
class WarmupPlan:
    """Frames grabbed before the first step to measure the sensor's drift (0: no check).

    ``frames`` depth frames, ``interval_s`` apart (a 10-minute window: 11 frames
    60 s apart) judged by :func:`glassgauge.acquire.gates.depth_drift`.
    """

    frames: int = 0
    interval_s: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.frames, bool) or not isinstance(self.frames, int) or self.frames < 0:
            raise GlassgaugeError(f"warmup.frames: expected a non-negative integer, got {self.frames!r}")
        if not (isinstance(self.interval_s, int | float) and math.isfinite(self.interval_s) and self.interval_s >= 0):
            raise GlassgaugeError(f"warmup.interval_s: expected a non-negative number, got {self.interval_s!r}")
        if self.frames and self.frames < 3:
            raise GlassgaugeError(f"warmup.frames: expected 0 or at least 3 frames, got {self.frames}")


def _default_positions() -> tuple[PositionPlan, ...]:
    return (PositionPlan("near", 0.0), PositionPlan("far", 150.0))


@dataclass(frozen=True)
class SessionPlan:
    """What a session records.

    Parameters
    ----------
    positions : tuple of PositionPlan
        At least 2 board positions, in recording order.
    n_frames : int
        Depth frames per condition.
    ir_frames : int
        IR images averaged per pattern.
    board : BoardPatternSpec
        The patterns the board shows.
    material : Material
        Refractive indices, when known.
    depth_pattern : str
        Pattern shown while depth frames are grabbed ("white": dark stripes
        lower the ToF amplitude and raise the depth noise).
    stage_direction : {1, -1}
        +1 when a larger stage reading moves the board away from the camera.
    warmup : WarmupPlan
        Drift check before the first step of each run.
    gates : GateParams
        Thresholds of the quality gates.
    gate_policy : {"stop", "record"}
        Stop at a failed gate, or record it in the metadata and go on.
    metadata : dict
        Free-form (operator, object, notes, ``mount``, ``nominal_thickness_mm``).
    """

    positions: tuple[PositionPlan, ...] = field(default_factory=_default_positions)
    n_frames: int = 30
    ir_frames: int = 1
    board: BoardPatternSpec = field(default_factory=BoardPatternSpec)
    material: Material = field(default_factory=Material)
    depth_pattern: str = "white"
    stage_direction: int = 1
    warmup: WarmupPlan = field(default_factory=WarmupPlan)
    gates: G.GateParams = field(default_factory=G.GateParams)
    gate_policy: Literal["stop", "record"] = "stop"
    metadata: dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        positions = tuple(self.positions)
        if len(positions) < 2 or not all(isinstance(p, PositionPlan) for p in positions):
            raise GlassgaugeError("positions: expected at least 2 board positions (name and stage_mm)")
        names = [p.name.lower() for p in positions]
        if len(set(names)) != len(names):
            raise GlassgaugeError(f"positions: expected unique names, got {[p.name for p in positions]}")
        object.__setattr__(self, "positions", positions)
        for name in ("n_frames", "ir_frames"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise GlassgaugeError(f"{name}: expected a positive integer, got {v!r}")
        if self.depth_pattern not in self.board.pattern_names():
            raise GlassgaugeError(f"depth_pattern: expected one of the board's patterns, got {self.depth_pattern!r}")
        if self.stage_direction not in (1, -1):
            raise GlassgaugeError(
                f"stage_direction: expected 1 (away from the camera) or -1, got {self.stage_direction!r}"
            )
        if self.gate_policy not in ("stop", "record"):
            raise GlassgaugeError(f"gate_policy: expected 'stop' or 'record', got {self.gate_policy!r}")
        try:
            object.__setattr__(self, "metadata", json.loads(json.dumps(dict(self.metadata), allow_nan=False)))
        except (TypeError, ValueError) as exc:
            raise GlassgaugeError(f"metadata: expected a JSON object without NaN ({exc})") from exc
        # Position names become directories of the capture: the capture's own rule decides.
        dummy = Condition(np.zeros((1, 1, 1), np.float32), np.zeros((1, 1, 1), np.float32))
        for p in positions:
            try:
                BoardPosition(p.name, p.stage_mm, dummy, dummy)
            except GlassgaugeError as exc:
                raise GlassgaugeError(f"positions: {exc}") from exc

    @property
    def steps(self) -> list[tuple[str, PositionPlan]]:
        """``(condition, position)`` in recording order: references first, then the object."""
        return [("reference", p) for p in self.positions] + [("object", p) for p in self.positions]

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON form (the session file's content)."""
        return {
            "positions": [{"name": p.name, "stage_mm": p.stage_mm} for p in self.positions],
            "n_frames": self.n_frames,
            "ir_frames": self.ir_frames,
            "board": self.board.to_dict(),
            "material": self.material.to_dict(),
            "depth_pattern": self.depth_pattern,
            "stage_direction": self.stage_direction,
            "warmup": {"frames": self.warmup.frames, "interval_s": self.warmup.interval_s},
            "gates": self.gates.to_dict(),
            "gate_policy": self.gate_policy,
            "metadata": self.metadata,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> SessionPlan:
        """Build from :meth:`to_dict` output; missing fields take defaults, unknown ones are errors."""
        if not isinstance(data, Mapping):
            raise GlassgaugeError(f"session plan: expected a JSON object, got {type(data).__name__}")
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise GlassgaugeError(f"session plan: unknown field(s) {sorted(unknown)}; expected some of {sorted(known)}")
        kw: dict[str, Any] = dict(data)
        try:
            if "positions" in kw:
                kw["positions"] = tuple(PositionPlan(str(p["name"]), p["stage_mm"]) for p in kw["positions"])
            if "board" in kw:
                kw["board"] = BoardPatternSpec.from_dict(dict(kw["board"]))
            if "material" in kw:
                kw["material"] = Material(**dict(kw["material"] or {}))
            if "warmup" in kw:
                kw["warmup"] = WarmupPlan(**dict(kw["warmup"]))
            if "gates" in kw:
                kw["gates"] = G.GateParams(**dict(kw["gates"]))
        except (KeyError, TypeError) as exc:
            raise GlassgaugeError(f"session plan: malformed field ({exc})") from exc
        return cls(**kw)

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> SessionPlan:
        """Read a session file (JSON of :meth:`to_dict`)."""
        p = Path(path)
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise GlassgaugeError(f"session file {p}: expected a readable JSON file ({exc})") from exc
        try:
            return cls.from_dict(data)
        except GlassgaugeError as exc:
            raise GlassgaugeError(f"session file {p}: {exc}") from exc

    def fingerprint(self) -> str:
        """SHA-256 of the plan: a resumed session must have the same."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


def step_id(cond: str, pos: PositionPlan) -> str:
    """The id of a step, ``<condition>-<position>`` (its file name in the state directory)."""
    return f"{cond}-{pos.name}"
