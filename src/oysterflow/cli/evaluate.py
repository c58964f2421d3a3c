"""``oysterflow evaluate LINES.parquet --reference REF --out-dir DIR``.

Compares extracted central lines (a tile's table or the merged
``shells.parquet``) with reference central lines matched by id
(:mod:`oysterflow.evaluate`), and writes the paper's Table 2, the buffer-wise
centring (Fig. 9) and the per-shell figures as CSV and Parquet under
``--out-dir``. Fragments (``complete`` false in LINES, from ``oysterflow merge
--complete-field``) stay out of the comparison and are listed as unmatched with
reason ``fragment``. ``--ring-width`` and ``--rings`` are the fields of
:class:`oysterflow.evaluate.Settings`, the keys of the config's ``evaluation:``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oysterflow import evaluate
from oysterflow.cli import options
from oysterflow.errors import OysterflowError


def add_arguments(parser):
    parser.add_argument("lines", help="GeoParquet of extracted central lines (shell_id, geometry)")
    parser.add_argument("--reference", required=True,
                        help="vector file of reference central lines, matched by id")
    parser.add_argument("--ref-layer", default=None, help="layer of the reference file")
    parser.add_argument("--ref-id-field", default=None,
                        help="id field of the reference file (default: shell_id, id or fid)")
    parser.add_argument("--convexity-field", default=None,
                        help="field with the convexity (up/down), looked up in LINES, then the "
                        "reference file, then --outlines (default: 'convexity' where present)")
    parser.add_argument("--outlines", default=None,
                        help="outline file to take the convexity field from")
    options.add_outline_options(parser, "--outlines")
    parser.add_argument("--partial", action="store_true",
                        help="LINES hold part of the reef (one tile): do not list references "
                        "of other shells as unmatched")
    parser.add_argument("--out-dir", required=True, help="folder for the evaluation tables")
    options.add_settings(parser, evaluate.Settings, "buffer rings (config section evaluation)")


def run(args):
    from oysterflow import geoparquet

    settings = options.settings(args, evaluate.Settings)
    table, geometry, crs = geoparquet.read(args.lines)
    if "shell_id" not in table.column_names:
        raise OysterflowError(f"{args.lines} has no shell_id column")
    columns = {name: table.column(name).to_numpy(zero_copy_only=False)
               for name in table.column_names if name in ("shell_id", "complete",
                                                          args.convexity_field or "convexity")}
    if not Path(args.reference).exists():
        raise OysterflowError(f"reference file not found: {args.reference}")
    reference = evaluate.read_reference(args.reference, args.ref_layer, args.ref_id_field,
                                        keep_fields="all")
    evaluate.check_crs(crs, reference["crs"], args.lines, args.reference)
    outlines = None
    if args.outlines:
        from oysterflow.outlines import read_outlines

        def outlines():
            return read_outlines(args.outlines, args.layer, args.id_field, keep_fields="all")
    ids = columns["shell_id"]
    what = f"the columns of {args.lines}, the fields of {args.reference}" + (
        f" or of {args.outlines}" if args.outlines else "")
    convexity = evaluate.convexity_of(ids, args.convexity_field or "convexity", columns,
                                      reference, outlines,
                                      required=args.convexity_field is not None, what=what)
    complete = columns["complete"].astype(bool) if "complete" in columns else None
    tables = evaluate.evaluate_lines(ids, geometry, reference, convexity, partial=args.partial,
                                     ring_width=settings.ring_width, rings=settings.rings,
                                     complete=complete)
    out = Path(args.out_dir)
    for table_name, values in tables.items():
        evaluate.write_tables(out / table_name, values)
    _report(tables, out)
    return 0


def _report(tables, out):
    t2, buffers = tables["table2"], tables["buffers"]
    for group in dict.fromkeys(t2["group"]):
        rows = t2["group"] == group
        n = int(t2["n"][rows][0])
        ratio = float(t2["ratio_of_sums"][rows][0])
        b = buffers["group"] == group
        cum = buffers["cumulative"][b][:-1]
        shown = " ".join(f"{c:.0%}" for c in cum)
        print(f"{group}: {n} shells, sum extracted / sum reference = {ratio:.2%}; "
              f"cumulative share within rings: {shown}")
    reasons, counts = np.unique(tables["unmatched"]["reason"].astype(str), return_counts=True)
    for reason, count in zip(reasons, counts, strict=True):
        print(f"{count} shells left out: {reason}")
    print(f"evaluation tables written to {out}/")
