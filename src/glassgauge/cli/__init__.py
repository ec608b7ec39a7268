"""The ``glassgauge`` command line.

Each subcommand lives in its own module of this package and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable
taking the parsed namespace and returning the exit code. A module imports
what its command needs at its top, so :func:`main` imports only the module of
the command it runs; ``glassgauge --help`` lists the commands from
:data:`_SUBCOMMANDS` and imports none of them (no torch, no simulator).

Exit codes are the contract of :class:`glassgauge.verdict.ExitCode` (see
:data:`EXIT_CODES_HELP`): a crash is never mistaken for a verdict.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import signal
import sys
import threading
import traceback
from collections.abc import Sequence
from typing import TypeAlias

from glassgauge import __version__
from glassgauge.errors import GlassgaugeError
from glassgauge.outdir import os_error_message
from glassgauge.verdict import ExitCode

#: Subcommands in the order ``--help`` lists them, with the line it shows for each.
#: The module of ``name`` is ``glassgauge.cli.<name with - as _>``.
_SUBCOMMANDS: dict[str, str] = {
    "acquire": "record a capture set: camera, pattern display and stage, with quality gates (resumable)",
    "batch": "measure many captures, each into its own folder, on a local or existing Dask cluster",
    "calibrate-camera": "camera intrinsics from chessboard or ChArUco images (OpenCV), for acquire --intrinsics",
    "calibrate-depth": "fit a per-distance depth-correction curve from a stage sweep of the bare board",
    "demo": "simulate the built-in 30 mm plate (or another scene) and measure it end to end",
    "measure": "measure the thickness map of a capture set (simulated or real)",
    "materials": "list the material library with phase and group index at a wavelength",
    "patterns": "write the reference board's Gray-code and fringe patterns",
    "patch": "fill the holes of a depth image",
    "plan": "plan a station (boards, patterns, frames, tiles) for a required thickness accuracy",
    "simulate": "simulate a Kinect v2 capture set of a scene, with exact ground truth",
    "mosaic": "measure a panel larger than one view from stage-moved tiles",
}

#: Options of the top-level parser that may come before the command.
_GLOBAL_FLAGS = frozenset({"--debug"})

#: What ``register(subparsers)`` of a subcommand module receives.
Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"

# Names kept for code that imported them; ExitCode is the one definition.
EXIT_OK = ExitCode.OK
EXIT_OUT_OF_TOLERANCE = ExitCode.OUT_OF_TOLERANCE
EXIT_BAD_INPUT = ExitCode.BAD_INPUT
EXIT_NOT_DETERMINED = ExitCode.NOT_DETERMINED
EXIT_INTERNAL_ERROR = ExitCode.INTERNAL_ERROR

#: The exit-code table printed by ``glassgauge --help`` (and in the README).
EXIT_CODES_HELP = """\
exit codes:
  0  measured: within tolerance, or no tolerance given (also: a command other than measure/demo succeeded)
  1  out of tolerance: the part fails
  2  bad input or usage: capture, file, option, output location (exists, read-only, full disk, locked)
  3  not determined: ran, but nothing was measured or the data do not fix the thickness
  4  internal error: a bug or the machine (out of memory); rerun with --debug for the traceback
  130  interrupted (Ctrl-C or SIGTERM): nothing is left half-written
"""

# File-system errors the user fixes by choosing another path or freeing space: bad input.
_LOCATION_ERRNOS = frozenset(
    {
        errno.EROFS,
        errno.EACCES,
        errno.EPERM,
        errno.ENOSPC,
        errno.EDQUOT,
        errno.EISDIR,
        errno.ENOTDIR,
        errno.EEXIST,
        errno.ENOENT,
        errno.ENAMETOOLONG,
        errno.ELOOP,
    }
)


class _HelpFormatter(argparse.HelpFormatter):
    """Wraps descriptions as usual but prints the exit-code table as written."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if text.startswith("exit codes:"):
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser: every subcommand listed, ``command``'s own options registered.

    Only the module of ``command`` is imported; the other commands are listed
    with their one-line help (enough for ``glassgauge --help``). With
    ``command=None`` no subcommand module is imported.
    """
    parser = argparse.ArgumentParser(
        prog="glassgauge",
        description=(
            "Measure the thickness of transparent plates over their whole surface with a "
            "CW-ToF camera and a Gray-code reference board. Lengths are in millimetres."
        ),
        epilog=EXIT_CODES_HELP,
        formatter_class=_HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"glassgauge {__version__}")
    parser.add_argument(
        "--debug", action="store_true", help="on an error, also print the Python traceback"
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, summary in _SUBCOMMANDS.items():
        if name == command:
            importlib.import_module(f"glassgauge.cli.{name.replace('-', '_')}").register(subparsers)
        else:
            subparsers.add_parser(name, help=summary)
    for sub in subparsers.choices.values():
        # Also accepted after the command; SUPPRESS keeps a global --debug from being reset.
        sub.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        if sub.epilog is None:
            sub.epilog = EXIT_CODES_HELP
            sub.formatter_class = _HelpFormatter
    return parser


def _command_in(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` runs: its first word when only global flags come before it."""
    for token in argv:
        if token in _SUBCOMMANDS:
            return token
        if token not in _GLOBAL_FLAGS:
            return None
    return None


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (:class:`~glassgauge.verdict.ExitCode`).

    A :class:`GlassgaugeError` (bad input) exits 2 with one line; a file-system
    error about a location the user chose (read-only, permission, full disk,
    not a directory) exits 2 too; running out of memory and any other
    exception exit 4 with one line. The traceback is printed only with
    ``--debug``.
    """
    parser = build_parser(_command_in(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return int(ExitCode.OK)
    prefix = f"glassgauge {args.command}"
    debug = bool(getattr(args, "debug", False))
    if argv is None and threading.current_thread() is threading.main_thread():
        # SIGTERM unwinds like Ctrl-C, so temporaries are removed and locks released.
        signal.signal(signal.SIGTERM, _interrupt)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print(f"{prefix}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        code, line = _classify(exc)
        if debug:
            traceback.print_exception(exc, file=sys.stderr)
        print(f"{prefix}: {line}", file=sys.stderr)
        return int(code)


def _classify(exc: BaseException) -> tuple[ExitCode, str]:
    """The exit code of an exception and the one line that explains it."""
    if isinstance(exc, GlassgaugeError):
        return ExitCode.BAD_INPUT, f"error: {_one_line(str(exc))}"
    if isinstance(exc, MemoryError):
        return (
            ExitCode.INTERNAL_ERROR,
            "internal error: out of memory; lower --max-megapixels or use a machine with more memory",
        )
    if isinstance(exc, OSError):
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        if exc.errno in _LOCATION_ERRNOS:
            return ExitCode.BAD_INPUT, f"error: {os_error_message(exc)}{where}"
        return ExitCode.INTERNAL_ERROR, f"internal error: {type(exc).__name__}: {os_error_message(exc)}{where}"
    return (
        ExitCode.INTERNAL_ERROR,
        f"internal error: {type(exc).__name__}: {_one_line(str(exc))[:500]} "
        "(a bug in glassgauge; rerun with --debug and report the traceback)",
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
