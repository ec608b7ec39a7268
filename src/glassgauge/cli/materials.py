"""``glassgauge materials [--wavelength-nm X]``: the material library with n and n_g."""

from __future__ import annotations

import argparse
import json
from typing import TypedDict

from glassgauge.cli import Subparsers
from glassgauge.errors import GlassgaugeError
from glassgauge.materials import CATALOGUE
from glassgauge.tof import KINECT_V2_TOF
from glassgauge.verdict import ExitCode


def register(subparsers: Subparsers) -> None:
    """Add the ``materials`` subcommand."""
    parser = subparsers.add_parser(
        "materials",
        description=(
            "List the library materials that `glassgauge measure --material NAME` accepts, with the "
            "phase index n (refraction), the group index n_g = n - lambda dn/dlambda (time of flight) "
            "and their standard uncertainties from each entry's stated tolerance, computed from the "
            "cited dispersion formula at --wavelength-nm."
        ),
    )
    parser.add_argument(
        "--wavelength-nm", type=float, default=KINECT_V2_TOF.wavelength_nm,
        help="wavelength, nm (default: %(default)s, the Kinect v2 emitter)",
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.set_defaults(func=run)


class MaterialRow(TypedDict):
    """One library entry at a wavelength; the indices are None outside the formula's range."""

    name: str
    title: str
    aliases: list[str]
    wavelength_nm: float
    n: float | None
    n_group: float | None
    n_std: float | None
    n_group_std: float | None
    tolerance: float
    valid_range_nm: list[float]
    formula: str
    source: str
    tolerance_source: str


def rows(wavelength_nm: float) -> list[MaterialRow]:
    """One dict per library entry: name, aliases, n, n_g, their uncertainties, range, source."""
    out: list[MaterialRow] = []
    for spec in CATALOGUE.values():
        lo, hi = spec.valid_range_nm
        inside = lo <= wavelength_nm <= hi
        n, n_g = spec.indices(wavelength_nm) if inside else (None, None)
        unc = spec.index_uncertainty(wavelength_nm) if inside else None
        out.append({
            "name": spec.name,
            "title": spec.title,
            "aliases": list(spec.aliases),
            "wavelength_nm": wavelength_nm,
            "n": n,
            "n_group": n_g,
            "n_std": None if unc is None else unc.n_std,
            "n_group_std": None if unc is None else unc.n_group_std,
            "tolerance": spec.tolerance,
            "valid_range_nm": list(spec.valid_range_nm),
            "formula": spec.formula.describe(),
            "source": spec.source,
            "tolerance_source": spec.tolerance_source,
        })
    return out


def run(args: argparse.Namespace) -> int:
    """Execute ``glassgauge materials``."""
    wavelength = args.wavelength_nm
    if not (wavelength == wavelength and 0 < wavelength < float("inf")):
        raise GlassgaugeError(f"--wavelength-nm: expected a positive wavelength in nm, got {wavelength!r}")
    table = rows(wavelength)
    if args.json:
        print(json.dumps(table, indent=2))
        return int(ExitCode.OK)
    print(f"Indices at {args.wavelength_nm:g} nm (relative to air; sigma = tolerance / sqrt(3)):")
    print(f"{'name':<14} {'n':>9} {'n_g':>9} {'sigma_n':>9} {'sigma_ng':>9}  aliases")
    for r in table:
        if r["n"] is None:
            lo, hi = r["valid_range_nm"]
            values = f"{'outside the formula range ' + f'{lo:g}-{hi:g} nm':>39}"
        else:
            values = f"{r['n']:9.5f} {r['n_group']:9.5f} {r['n_std']:9.2e} {r['n_group_std']:9.2e}"
        print(f"{r['name']:<14} {values}  " + ", ".join(r["aliases"]))
    return int(ExitCode.OK)
