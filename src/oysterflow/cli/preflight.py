"""``oysterflow preflight OUTLINES --points P...``: the workflow's checks before any job.

Reads only the outlines and the cloud headers (no point is decoded) and
refuses, naming the file, what a run would fail on: corrupt or unreadable
files, duplicate ids, the CRS policy, a cloud file whose bounds hold no
outline (:mod:`oysterflow.preflight`). ``snakemake -n`` runs the same checks.
"""

from __future__ import annotations

from oysterflow.cli import options
from oysterflow.progress import progress


def add_arguments(parser):
    parser.add_argument("outlines", help="outline file")
    parser.add_argument("--points", nargs="+", required=True, help="LAS/LAZ/COPC files or globs")
    options.add_points_crs(parser)
    options.add_outline_options(parser)


def run(args):
    from oysterflow import preflight

    report = preflight.check(args.outlines, args.points, layer=args.layer,
                             id_field=args.id_field, points_crs=args.points_crs)
    for note in report.notes:
        progress(f"preflight: {note}")
    print(preflight.summary(report))
