"""``glassgauge acquire --device NAME --out DIR``: record a capture set with a camera, a board and a stage."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from glassgauge.acquire import (
    Camera,
    ConsoleOperator,
    Display,
    GcodeStage,
    MonitorDisplay,
    Operator,
    PositionPlan,
    PrintedSheets,
    Rig,
    ScriptedOperator,
    SessionPlan,
    Stage,
    TypedStage,
    WarmupPlan,
    run_session,
)
from glassgauge.acquire.calibrate import read_intrinsics
from glassgauge.acquire.gates import GateParams
from glassgauge.acquire.k4a import K4ACamera
from glassgauge.acquire.kinect2 import Kinect2Camera
from glassgauge.acquire.sim import SimCamera, SimDisplay, SimOperator, SimStage, SimWorld
from glassgauge.capture import Material
from glassgauge.cli import Subparsers
from glassgauge.errors import GlassgaugeError
from glassgauge.patterns import BoardPatternSpec
from glassgauge.simulate import Scene, load_scene

DEVICES = ("sim", "k4a", "kinect2")


def register(subparsers: Subparsers) -> None:
    """Add the ``acquire`` subcommand."""
    parser = subparsers.add_parser(
        "acquire",
        description=(
            "Walk through a capture session: for every board position the reference (board alone) and then "
            "the object condition, N depth frames and one IR image per board pattern each; check every step "
            "(quality gates) and write capture-set v1 into --out. An interrupted session resumes when the "
            "same command is run again. --device sim uses the simulator (no hardware, no prompts). "
            "See docs/hardware.md. Lengths in mm."
        ),
    )
    parser.add_argument("--device", choices=DEVICES, required=True, help="camera: sim, k4a (Azure Kinect, Orbbec "
                        "Femto via pyk4a) or kinect2 (Kinect v2 via pylibfreenect2)")
    parser.add_argument("--out", required=True, type=Path, help="capture directory to create")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing capture directory at the end")
    parser.add_argument("--session", type=Path, help="session file (JSON of the plan: positions, frames, board, "
                        "material, gates, metadata); flags below override nothing in it")
    parser.add_argument("--positions", help="board positions NAME:STAGE_MM,... (default: sim: the scene's; "
                        "otherwise near:0,far:150)")
    parser.add_argument("--frames", type=int, help="depth frames per condition (default 30; sim: the scene's)")
    parser.add_argument("--ir-frames", type=int, default=1, help="IR images averaged per pattern (default 1)")
    parser.add_argument("--board", type=Path, help="board pattern spec JSON (default: BoardPatternSpec(); sim: "
                        "the scene's)")
    parser.add_argument("--n", type=float, help="phase refractive index of the object, if known")
    parser.add_argument("--n-group", type=float, help="group index of the object, if known")
    parser.add_argument("--stage-direction", choices=("away", "toward"), default="away",
                        help="a larger stage reading moves the board away from (default) or toward the camera")
    parser.add_argument("--warmup-frames", type=int, default=0, help="depth frames of the warm-up drift check "
                        "before the first step (0: none; 11 with --warmup-interval-s 60 is a 10-minute check)")
    parser.add_argument("--warmup-interval-s", type=float, default=60.0, help="seconds between warm-up frames")
    parser.add_argument("--gates", choices=("stop", "record"), default="stop",
                        help="stop at a failed quality gate (default) or record it and go on")
    parser.add_argument("--operator", help="operator's name (metadata)")
    parser.add_argument("--object", dest="object_desc", help="what is measured (metadata)")
    parser.add_argument("--notes", help="free-text notes (metadata)")
    parser.add_argument("--nominal-mm", type=float, help="nominal thickness, mm (metadata, used by measure)")
    parser.add_argument("--front-distance-mm", type=float, metavar="MM",
                        help="measured range of the object's front surface from the camera, mm (metadata; fixes the "
                        "object's distance where no mount or markers do: a rough one will do)")
    parser.add_argument("--front-distance-std-mm", type=float, metavar="MM",
                        help="standard uncertainty of --front-distance-mm, mm (e.g. 20 for a tape measure)")
    parser.add_argument("--stage-std-mm", type=float, metavar="MM",
                        help="standard uncertainty of the stage readings, mm (metadata; default at measure: 0.02 mm)")
    parser.add_argument("--mount", choices=("none", "frame", "plinth"), help="opaque holder in view "
                        "(metadata.mount.kind; 'frame': its front face is in the plane of the plate's front)")
    parser.add_argument("--intrinsics", type=Path, help="calibrated intrinsics JSON (glassgauge calibrate-camera) "
                        "that replace the camera's factory ones")
    parser.add_argument("--yes", action="store_true", help="no prompts: the rig (stage, fixture) does everything")
    sim = parser.add_argument_group("sim device")
    sim.add_argument("--scene", default="plate30", help="built-in scene or scene JSON (default: %(default)s)")
    sim.add_argument("--seed", type=int, help="noise seed (default: the scene's)")
    sim.add_argument("--downsample", type=int, help="bin the simulated sensor by this factor")
    disp = parser.add_argument_group("pattern display (real devices)")
    disp.add_argument("--display", choices=("monitor", "sheets"), default="monitor",
                      help="full-screen monitor (pyglet, extra 'display') or printed sheets (prompts)")
    disp.add_argument("--monitor", type=int, default=0, help="monitor index (screeninfo order)")
    disp.add_argument("--pixel-pitch-mm", help="monitor pixel pitch PX[,PY] mm (default: from screeninfo)")
    disp.add_argument("--settle-s", type=float, default=0.5, help="wait after each pattern, s")
    disp.add_argument("--display-gamma", type=float, default=1.0,
                      help="monitor response I = value^gamma in the IR (default 1: no correction)")
    stg = parser.add_argument_group("stage (real devices)")
    stg.add_argument("--stage", choices=("typed", "gcode"), default="typed",
                     help="type the readings, or drive a serial G-code stage (pyserial, extra 'stage')")
    stg.add_argument("--port", help="serial port of the G-code stage, e.g. /dev/ttyUSB0")
    stg.add_argument("--axis", default="X", choices=("X", "Y", "Z"), help="stage axis (default X)")
    stg.add_argument("--feed", type=float, default=600.0, help="feed rate, mm/min")
    cam = parser.add_argument_group("camera (real devices)")
    cam.add_argument("--depth-mode", default="NFOV_UNBINNED", help="k4a depth mode (default %(default)s)")
    cam.add_argument("--ir-mode", choices=("active", "passive"), default="active", help="k4a IR mode")
    cam.add_argument("--device-id", type=int, default=0, help="k4a device index")
    cam.add_argument("--sensor-name", help="sensor.name in the capture (k4a: e.g. orbbec_femto_bolt)")
    cam.add_argument("--serial", help="kinect2 serial number (default: the first device)")
    cam.add_argument("--pipeline", default="cpu", choices=("cpu", "opengl", "opencl", "cuda"),
                     help="libfreenect2 pipeline (kinect2)")
    parser.add_argument("--quiet", action="store_true", help="no progress messages")
    parser.set_defaults(func=run)


def _positions(text: str) -> tuple[PositionPlan, ...]:
    out = []
    for item in text.split(","):
        name, sep, value = item.strip().partition(":")
        try:
            if not sep:
                raise ValueError
            out.append(PositionPlan(name, float(value)))
        except ValueError as exc:
            raise GlassgaugeError(f"--positions: expected NAME:STAGE_MM,..., got {item!r}") from exc
    return tuple(out)


def _scene_positions(scene: Scene) -> tuple[PositionPlan, ...]:
    out = []
    for p in scene.positions:
        if p.stage_mm is None:
            raise GlassgaugeError(f"--scene: board position {p.name!r} has no stage_mm; the sim stage needs one")
        out.append(PositionPlan(p.name, float(p.stage_mm)))
    return tuple(out)


def _metadata(args: argparse.Namespace) -> dict[str, object]:
    meta: dict[str, object] = {}
    for key, value in (("operator", args.operator), ("object", args.object_desc), ("notes", args.notes),
                       ("nominal_thickness_mm", args.nominal_mm)):
        if value is not None:
            meta[key] = value
    for key, value, hi in (("front_distance_mm", args.front_distance_mm, 20000.0),
                           ("front_distance_std_mm", args.front_distance_std_mm, 1000.0),
                           ("stage_std_mm", args.stage_std_mm, 50.0)):
        if value is None:
            continue
        if not (math.isfinite(value) and 0 < value <= hi):
            option = "--" + key.replace("_", "-")
            raise GlassgaugeError(f"{option}: expected a positive number of mm up to {hi:g}, got {value!r}")
        meta[key] = float(value)
    if args.front_distance_std_mm is not None and args.front_distance_mm is None:
        raise GlassgaugeError("--front-distance-std-mm: give --front-distance-mm too")
    if args.mount is not None:
        meta["mount"] = {"kind": args.mount, "front_face_coplanar_with_object_front": args.mount == "frame"}
    return meta


def _plan(args: argparse.Namespace, scene: Scene | None) -> SessionPlan:
    if args.session is not None:
        return SessionPlan.from_file(args.session)
    for name in ("frames", "ir_frames", "warmup_frames"):
        v = getattr(args, name)
        if v is not None and v < (0 if name == "warmup_frames" else 1):
            raise GlassgaugeError(f"--{name.replace('_', '-')}: expected a positive integer, got {v}")
    if scene is not None:
        positions = _scene_positions(scene)
        board = scene.board
        material = Material(scene.material.n, scene.material.n_group)
        frames = scene.n_frames
    else:
        positions = (PositionPlan("near", 0.0), PositionPlan("far", 150.0))
        board = BoardPatternSpec()
        material = Material()
        frames = 30
    if args.positions:
        positions = _positions(args.positions)
    if args.board is not None:
        try:
            board = BoardPatternSpec.from_dict(json.loads(args.board.read_text(encoding="utf-8")))
        except (OSError, json.JSONDecodeError) as exc:
            raise GlassgaugeError(f"--board {args.board}: expected a readable JSON file ({exc})") from exc
    if args.n is not None or args.n_group is not None:
        material = Material(args.n, args.n_group)
    return SessionPlan(
        positions=positions,
        n_frames=args.frames if args.frames is not None else frames,
        ir_frames=args.ir_frames,
        board=board,
        material=material,
        stage_direction=1 if args.stage_direction == "away" else -1,
        warmup=WarmupPlan(args.warmup_frames, args.warmup_interval_s),
        gates=GateParams(),
        gate_policy=args.gates,
        metadata=_metadata(args),
    )


def _operator(args: argparse.Namespace) -> Operator:
    if args.yes:
        op = ScriptedOperator()
        if not args.quiet:
            op.notify = lambda message: print(message)  # type: ignore[method-assign]
        return op
    return ConsoleOperator()


def _rig(args: argparse.Namespace, plan: SessionPlan, scene: Scene | None) -> Rig:
    if scene is not None:
        world = SimWorld(scene, seed=args.seed)
        op = SimOperator(world)
        if not args.quiet:
            op.notify = lambda message: print(message)  # type: ignore[method-assign]
        return Rig(SimCamera(world), SimDisplay(world), SimStage(world), op)
    operator = _operator(args)
    camera: Camera
    if args.device == "k4a":
        camera = K4ACamera(depth_mode=args.depth_mode, ir_mode=args.ir_mode, device_id=args.device_id,
                           name=args.sensor_name or "azure_kinect")
    else:
        camera = Kinect2Camera(serial=args.serial, pipeline=args.pipeline)
        if args.sensor_name:
            camera.name = args.sensor_name
    if args.stage == "gcode":
        if not args.port:
            raise GlassgaugeError("--stage gcode needs --port (e.g. /dev/ttyUSB0)")
        stage: Stage = GcodeStage(args.port, axis=args.axis, feed_mm_min=args.feed)
    else:
        if args.yes:
            raise GlassgaugeError("--yes needs a stage that moves by itself: --stage gcode --port ...")
        stage = TypedStage(operator)
    if args.display == "sheets":
        if args.yes:
            raise GlassgaugeError("--yes cannot change printed sheets: use --display monitor")
        display: Display = PrintedSheets(plan.board, operator)
    else:
        pitch = None
        if args.pixel_pitch_mm:
            try:
                vals = [float(v) for v in args.pixel_pitch_mm.split(",")]
            except ValueError as exc:
                raise GlassgaugeError(f"--pixel-pitch-mm: expected PX[,PY] in mm, got {args.pixel_pitch_mm!r}") from exc
            pitch = (vals[0], vals[-1])
        display = MonitorDisplay(plan.board, monitor=args.monitor, pitch_mm=pitch, settle_s=args.settle_s,
                                 gamma=args.display_gamma)
    return Rig(camera, display, stage, operator)


def run(args: argparse.Namespace) -> int:
    """Execute ``glassgauge acquire``."""
    scene = None
    if args.device == "sim":
        if args.downsample is not None and args.downsample < 1:
            raise GlassgaugeError(f"--downsample: expected a positive integer, got {args.downsample}")
        scene = load_scene(args.scene).with_options(downsample=args.downsample, n_frames=args.frames)
    plan = _plan(args, scene)
    intr = read_intrinsics(args.intrinsics) if args.intrinsics is not None else None
    rig = _rig(args, plan, scene)
    try:
        run_session(plan, rig, args.out, intrinsics=intr, overwrite=args.overwrite)
    finally:
        rig.display.close()
        rig.stage.close()
    return 0
