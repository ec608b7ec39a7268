"""``glassgauge batch CAPTURES... --out DIR``: measure many captures on Dask, resumably."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from glassgauge.batch import BatchParams, run_batch
from glassgauge.cli import Subparsers
from glassgauge.cli._common import add_measure_options, params_from_args
from glassgauge.verdict import ExitCode, decide_verdict


def register(subparsers: Subparsers) -> None:
    """Add the ``batch`` subcommand."""
    parser = subparsers.add_parser(
        "batch",
        description=(
            "Measure every capture directory into --out/<name>/ (the outputs of `glassgauge measure`), "
            "then write results.csv and results.parquet (every summary field per capture) and "
            "batch_report.html. Resumable: a rerun skips the captures already done and those recorded as "
            "failed (see --retry-failed); a failed capture is recorded with its error and the rest go on. "
            "Runs on a local Dask cluster (--workers processes, one thread each) or on the cluster at "
            "--scheduler, whose workers must see the paths. Exit code 2 when a capture could not be "
            "measured (or bad input), else 1 when a part is out of tolerance, else 3 when a thickness is "
            "not determined, else 0."
        ),
    )
    parser.add_argument("captures", nargs="+", type=Path, help="capture directories with manifest.json")
    add_measure_options(parser)
    parser.add_argument("--workers", type=int, default=2, help="local worker processes (default: %(default)s)")
    parser.add_argument(
        "--memory-limit", default="4GiB", help="memory limit per local worker (default: %(default)s)"
    )
    parser.add_argument("--scheduler", metavar="ADDRESS", help="address of an existing Dask scheduler")
    parser.add_argument("--retry-failed", action="store_true", help="measure again the captures that failed before")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``glassgauge batch``."""
    if args.overwrite:
        print("glassgauge batch: --overwrite has no effect: a batch resumes into --out", file=sys.stderr)
    params = BatchParams(
        workers=args.workers, memory_limit=args.memory_limit, scheduler=args.scheduler,
        retry_failed=args.retry_failed,
    )
    log = (lambda line: None) if args.quiet else None
    result = run_batch(args.captures, args.out, params_from_args(args), params, log=log)
    print(
        f"measured {len(result.measured)}, skipped {len(result.skipped)} (done before), "
        f"failed {len(result.failed)} in {result.wall_s:.1f} s"
    )
    print(f"results: {result.paths['csv']}\nreport: {result.paths['report']}")
    if result.failed:
        return int(ExitCode.BAD_INPUT)
    summaries = [r.get("summary") for r in result.records]
    codes = {decide_verdict(s).exit_code for s in summaries if isinstance(s, dict)}
    for code in (ExitCode.OUT_OF_TOLERANCE, ExitCode.NOT_DETERMINED):
        if code in codes:
            return int(code)
    return int(ExitCode.OK)
