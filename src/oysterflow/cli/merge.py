"""``oysterflow merge TILE_TABLES... -o shells.parquet --summary reef_summary.csv``.

Concatenates the per-tile GeoParquet tables (docs/architecture.md), adds the
per-shell metrics and flags (:mod:`oysterflow.metrics`) and the outline
attributes (overlap level, convexity, complete shell or fragment) and the
outlines' Feret length, sorts by ``shell_id``, checks that every outline
appears exactly once, and writes the reef-wide shells table and a summary CSV
(whose length statistics count complete shells only).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from oysterflow import geoparquet, metrics
from oysterflow.errors import OysterflowError


def add_arguments(parser):
    parser.add_argument("tables", nargs="+", help="per-tile GeoParquet tables")
    parser.add_argument("-o", "--output", required=True, help="merged shells GeoParquet")
    parser.add_argument("--summary", required=True, help="reef summary CSV")
    parser.add_argument("--outlines", default=None,
                        help="the outline file: every id must appear exactly once, and the "
                        "overlap/convexity fields are taken from it")
    parser.add_argument("--layer", default=None, help="layer of --outlines")
    parser.add_argument("--id-field", default=None, help="id field of --outlines")
    parser.add_argument("--overlap-field", default=None,
                        help="outline field with the overlap level (0 = none, 1-3)")
    parser.add_argument("--convexity-field", default=None,
                        help="outline field with the convexity (up/down)")
    parser.add_argument("--complete-field", default=None,
                        help="outline field marking complete shells (complete/fragment, 1/0, "
                        "yes/no); fragments keep their rows but leave the length statistics")
    parser.add_argument("--curved-threshold", type=float, default=metrics.CURVED_THRESHOLD,
                        help="rel_residual above which a shell is flagged "
                        "(default: %(default)s, paper section 3)")
    add_uncertainty_arguments(parser)


def add_uncertainty_arguments(parser):
    """The per-shell intervals (oysterflow.uncertainty), with the central line's
    settings of the tile jobs, since the outlines are redrawn and their lines recomputed."""
    from oysterflow import uncertainty
    from oysterflow.cli.centerlines import add_centerline_arguments

    parser.add_argument("--uncertainty-draws", type=int, default=uncertainty.DRAWS,
                        help="redrawn outlines per shell for the length intervals, with "
                        "--outlines (default: %(default)s; 0: no intervals)")
    parser.add_argument("--digitising-error", type=float, default=uncertainty.DIGITISING_ERROR,
                        help="std of the outlines' digitising error, m (default: %(default)s, "
                        "one pixel of the paper's orthophoto)")
    add_centerline_arguments(parser)


def read_tiles(paths):
    """Concatenate tile tables; return (arrow table, geometry, crs)."""
    tables, geoms, crs = [], [], None
    for path in paths:
        table, geometry, tile_crs = geoparquet.read(path)
        if "shell_id" not in table.column_names or "status" not in table.column_names:
            raise OysterflowError(f"{path} is not a tile table: it needs shell_id and status "
                                  f"columns, it has {table.column_names}")
        if tables and tile_crs != crs:
            raise OysterflowError(f"{path} has CRS {getattr(tile_crs, 'name', None)!r}, but "
                                  f"{paths[0]} has {getattr(crs, 'name', None)!r}")
        crs = tile_crs
        tables.append(table)
        geoms.append(geometry)
    try:
        table = pa.concat_tables(tables, promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        raise OysterflowError(f"the tile tables do not share their columns' types: {exc}"
                              ) from None
    return table, np.concatenate(geoms), crs


def sort_order(ids):
    """Stable order by id: numerically for numbers, as text otherwise."""
    ids = np.asarray(ids)
    keys = ids if ids.dtype.kind in "iuf" else ids.astype(str)
    return np.argsort(keys, kind="stable")


def check_complete(ids, outline_ids=None):
    """Every id once, and (when given) exactly the outline ids; else a clear error."""
    keys = np.asarray(ids).astype(str)
    uniq, counts = np.unique(keys, return_counts=True)
    dup = uniq[counts > 1]
    if len(dup):
        raise OysterflowError(f"{len(dup)} shell id(s) appear in more than one tile row: "
                              f"{_shown(dup)}")
    if outline_ids is None:
        return
    outline_ids = np.asarray(outline_ids)
    expected = outline_ids.astype(str)
    missing = outline_ids[~np.isin(expected, keys)]
    missing = missing[sort_order(missing)]
    extra = np.asarray(ids)[~np.isin(keys, expected)]
    extra = extra[sort_order(extra)]
    if len(missing):
        raise OysterflowError(f"{len(missing)} outline(s) have no row in the tile tables "
                              f"(was a tile left out?): {_shown(missing)}")
    if len(extra):
        raise OysterflowError(f"{len(extra)} shell id(s) of the tile tables are not in the "
                              f"outline file: {_shown(extra)}")


def _shown(values, limit=20):
    return ", ".join(map(str, values[:limit])) + (" ..." if len(values) > limit else "")


def _column(table, name, fill=np.nan):
    if name in table.column_names:
        return table.column(name).to_numpy(zero_copy_only=False)
    return np.full(table.num_rows, fill)


def _attributes(args, ids):
    """Overlap, convexity and completeness per shell from the outline file (when
    asked), and the outlines' Feret length."""
    from oysterflow.evaluate import match
    from oysterflow.outlines import read_outlines

    fields = [f for f in (args.overlap_field, args.convexity_field, args.complete_field) if f]
    outlines = read_outlines(args.outlines, args.layer, args.id_field, keep_fields=fields)
    index = match(ids, outlines.ids)
    polygons = np.where(index >= 0, outlines.polygons[np.maximum(index, 0)], None)
    out = {"feret_length": metrics.feret_length(polygons)}
    if args.overlap_field:
        values = outlines.attributes[args.overlap_field]
        try:
            values = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            raise OysterflowError(f"{args.outlines}: overlap field {args.overlap_field!r} must "
                                  "hold numbers (levels 0-3)") from None
        out["overlap"] = np.where(index >= 0, values[np.maximum(index, 0)], np.nan)
    if args.convexity_field:
        values = np.asarray(outlines.attributes[args.convexity_field], dtype=object)
        out["convexity"] = np.where(index >= 0, values[np.maximum(index, 0)], None)
    if args.complete_field:
        try:
            complete = metrics.complete_mask(outlines.attributes[args.complete_field],
                                             f"{args.outlines}: field {args.complete_field!r}")
        except ValueError as exc:
            raise OysterflowError(str(exc)) from None
        out["complete"] = np.where(index >= 0, complete[np.maximum(index, 0)], True)
    return outlines.ids, out, polygons


def _intervals(args, columns, polygons):
    """The length intervals and qa_score of every row (NaN where a length is)."""
    from oysterflow import uncertainty
    from oysterflow.cli.centerlines import centerline_params

    ok = np.asarray(columns["status"]).astype(str) == "ok"
    spread = np.full(len(ok), np.nan)
    spread[ok] = uncertainty.length_spread(polygons[ok], centerline_params(args),
                                           args.uncertainty_draws,
                                           args.digitising_error)["spread"]
    l2 = np.where(ok, np.asarray(columns["length_2d"], dtype=float), np.nan)
    return uncertainty.intervals(l2, np.asarray(columns["length_3d"], dtype=float), spread)


def merge(table, geometry, attributes, threshold):
    """Sort, add attributes and metrics; return (columns dict, geometry)."""
    ids = table.column("shell_id").to_numpy(zero_copy_only=False)
    order = sort_order(ids)
    table = table.take(pa.array(order))
    geometry = geometry[order]
    attributes = {k: v[order] for k, v in attributes.items()}
    columns = {name: table.column(name) for name in table.column_names
               if name not in attributes}
    if "length_3d" not in columns:
        columns["length_3d"] = pa.array(np.full(table.num_rows, np.nan))
    columns.update(attributes)
    values = metrics.shell_metrics(
        _column(table, "length_2d"), np.asarray(columns["length_3d"], dtype=float),
        _column(table, "max_width"), geometry, attributes.get("overlap"), threshold)
    for name, column in values.items():
        columns[name] = column
    return columns, geometry


def summary(columns) -> dict:
    """Reef-wide counts and means as (quantity, value, unit) rows.

    The length and residual statistics count complete shells only (all
    objects when there is no ``complete`` column); fragments are counted and
    their outline area summed apart.
    """
    status = np.asarray(columns["status"]).astype(str)
    ok = status == "ok"
    complete = (np.asarray(columns["complete"], dtype=bool) if "complete" in columns
                else np.ones(len(status), dtype=bool))

    def of_complete(name):
        values = (np.asarray(columns[name], dtype=float) if name in columns
                  else np.full(len(status), np.nan))
        return np.where(complete, values, np.nan)

    l2, l3, rel = of_complete("length_2d"), of_complete("length_3d"), of_complete("rel_residual")
    rows = [("n_outlines", len(status), "shells"), ("n_ok", ok.sum(), "shells"),
            ("n_failed", (~ok).sum(), "shells"), ("n_complete", complete.sum(), "shells"),
            ("n_fragments", (~complete).sum(), "shells")]
    names, counts = np.unique(status[~ok], return_counts=True)
    rows += [(f"n_{name}", count, "shells") for name, count in zip(names, counts, strict=True)]
    if "tile" in columns:
        rows.append(("n_tiles", len(np.unique(np.asarray(columns["tile"]).astype(str))),
                     "tiles"))
    for name, values in (("length_2d", l2), ("length_3d", l3),
                         ("feret_length", of_complete("feret_length"))):
        good = values[np.isfinite(values)]
        rows += [(f"n_{name}", len(good), "shells"),
                 (f"sum_{name}", good.sum(), "m"),
                 (f"mean_{name}", good.mean() if len(good) else np.nan, "m"),
                 (f"median_{name}", np.median(good) if len(good) else np.nan, "m")]
    good = rel[np.isfinite(rel)]
    rows += [("mean_rel_residual", good.mean() if len(good) else np.nan, "ratio"),
             ("median_rel_residual", np.median(good) if len(good) else np.nan, "ratio"),
             ("max_rel_residual", good.max() if len(good) else np.nan, "ratio")]
    for flag in ("flag_residual", "flag_curved", "flag_encrusted"):
        rows.append((f"n_{flag}", np.asarray(columns[flag]).sum(), "shells"))
    for end in ("hinge_rule", "distal_rule"):
        if end in columns:
            rule = np.asarray(columns[end]).astype(str)
            rows.append((f"n_{end}_fit", (rule == "fit").sum(), "shells"))
    if "area" in columns:
        area = np.asarray(columns["area"], dtype=float)
        rows.append(("sum_area", np.nansum(area), "m2"))
        rows.append(("sum_area_fragments", np.nansum(area[~complete]), "m2"))
    for axial, label in ((False, "azimuth"), (True, "axis")):
        mean, r, p = metrics.rayleigh(np.asarray(columns["azimuth"], dtype=float), axial)
        rows += [(f"{label}_mean", mean, "deg"), (f"{label}_resultant_length", r, "ratio"),
                 (f"{label}_rayleigh_p", p, "probability")]
    plunge = np.asarray(columns["plunge"], dtype=float)
    rows.append(("mean_plunge", np.nanmean(plunge) if np.isfinite(plunge).any() else np.nan,
                 "deg"))
    return {"quantity": np.array([r[0] for r in rows], dtype=object),
            "value": np.array([float(r[1]) for r in rows]),
            "unit": np.array([r[2] for r in rows], dtype=object)}


def run(args):
    from oysterflow.evaluate import write_csv

    if (args.overlap_field or args.convexity_field or args.complete_field) and not args.outlines:
        raise OysterflowError("--overlap-field, --convexity-field and --complete-field need "
                              "--outlines")
    if args.uncertainty_draws == 1 or args.uncertainty_draws < 0 or not (
            args.digitising_error >= 0):
        raise OysterflowError("--uncertainty-draws must be 0 (no intervals) or at least 2, "
                              "--digitising-error >= 0")
    table, geometry, crs = read_tiles(args.tables)
    ids = table.column("shell_id").to_numpy(zero_copy_only=False)
    outline_ids, attributes, polygons = (_attributes(args, ids) if args.outlines
                                         else (None, {}, None))
    check_complete(ids, outline_ids)
    polygons = None if polygons is None else polygons[sort_order(ids)]
    columns, geometry = merge(table, geometry, attributes, args.curved_threshold)
    if polygons is not None and args.uncertainty_draws >= 2:
        columns.update(_intervals(args, columns, polygons))
    geoparquet.write(args.output, columns, geometry, crs)
    rows = summary(columns)
    write_csv(args.summary, rows)
    shown = dict(zip(rows["quantity"], rows["value"], strict=True))
    print(f"{int(shown['n_outlines'])} shells from {len(args.tables)} tables "
          f"({int(shown['n_ok'])} ok, {int(shown['n_failed'])} failed; "
          f"{int(shown['n_complete'])} complete, {int(shown['n_fragments'])} fragments); "
          f"{int(shown['n_flag_curved'])} flagged curved, "
          f"{int(shown['n_flag_encrusted'])} encrusted, "
          f"{int(shown['n_flag_residual'])} with rel_residual > {args.curved_threshold:g}")
    print(f"written {args.output} and {args.summary}")
    return 0
