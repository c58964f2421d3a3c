"""``oysterflow evaluate LINES.parquet --reference REF --out-dir DIR``.

Compares extracted central lines (a tile's table or the merged
``shells.parquet``) with reference central lines matched by id, and writes
the paper's Table 2, the buffer-wise centring (Fig. 9) and the per-shell
figures as CSV and Parquet under ``--out-dir``. Fragments (``complete`` false
in LINES, from ``oysterflow merge --complete-field``) stay out of the
comparison and are listed as unmatched with reason ``fragment``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oysterflow import evaluate, geoparquet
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
    parser.add_argument("--layer", default=None, help="layer of --outlines")
    parser.add_argument("--id-field", default=None, help="id field of --outlines")
    parser.add_argument("--ring-width", type=float, default=evaluate.RING_WIDTH,
                        help="buffer ring width, m (default: %(default)s, the paper's 0.5 cm)")
    parser.add_argument("--rings", type=int, default=evaluate.N_RINGS,
                        help="number of rings (default: %(default)s)")
    parser.add_argument("--partial", action="store_true",
                        help="LINES hold part of the reef (one tile): do not list references "
                        "of other shells as unmatched")
    parser.add_argument("--out-dir", required=True, help="folder for the evaluation tables")


def _matched(ids, source_ids, values):
    index = evaluate.match(ids, source_ids)
    values = np.asarray(values, dtype=object)
    return np.where(index >= 0, values[np.maximum(index, 0)], "")


def _convexity(args, columns, ids, reference, name):
    """Convexity per shell from LINES, the reference file or the outlines."""
    if name in columns.column_names:
        return columns.column(name).to_numpy(zero_copy_only=False).astype(object)
    if name in reference["attributes"]:
        return _matched(ids, reference["ids"], reference["attributes"][name])
    if args.outlines:
        from oysterflow.outlines import read_outlines

        outlines = read_outlines(args.outlines, args.layer, args.id_field, keep_fields="all")
        if name in outlines.attributes:
            return _matched(ids, outlines.ids, outlines.attributes[name])
    if args.convexity_field is not None:
        raise OysterflowError(
            f"convexity field {name!r} is neither a column of {args.lines}, a field of "
            f"{args.reference}" + (f" nor a field of {args.outlines}" if args.outlines else ""))
    return np.full(len(ids), "", dtype=object)


def run(args):
    if args.ring_width <= 0 or args.rings < 1:
        raise OysterflowError("--ring-width must be > 0 and --rings >= 1")
    columns, geometry, crs = geoparquet.read(args.lines)
    if "shell_id" not in columns.column_names:
        raise OysterflowError(f"{args.lines} has no shell_id column")
    ids = columns.column("shell_id").to_numpy(zero_copy_only=False)
    name = args.convexity_field or "convexity"
    if not Path(args.reference).exists():
        raise OysterflowError(f"reference file not found: {args.reference}")
    reference = evaluate.read_reference(args.reference, args.ref_layer, args.ref_id_field,
                                        keep_fields="all")
    if crs is not None and reference["crs"] is not None and not crs.equals(
            reference["crs"], ignore_axis_order=True):
        raise OysterflowError(
            f"the reference lines ({args.reference}) are in {reference['crs'].name}, the central "
            f"lines ({args.lines}) in {crs.name}; reproject the references first")
    convexity = _convexity(args, columns, ids, reference, name)
    complete = (columns.column("complete").to_numpy(zero_copy_only=False).astype(bool)
                if "complete" in columns.column_names else None)
    tables = evaluate.evaluate_lines(ids, geometry, reference, convexity, partial=args.partial,
                                     ring_width=args.ring_width, n_rings=args.rings,
                                     complete=complete)
    out = Path(args.out_dir)
    for table_name, table in tables.items():
        evaluate.write_tables(out / table_name, table)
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
