"""``oysterflow merge TILE_TABLES... -o shells.parquet --summary reef_summary.csv``.

Merges the per-tile tables into the reef-wide shells table and writes it with
the reef summary CSV (:mod:`oysterflow.reef`). The options are the fields of
:class:`oysterflow.reef.Settings`, the ``metrics:`` keys of the workflow config.
"""

from __future__ import annotations

from oysterflow import reef
from oysterflow.errors import OysterflowError

D = reef.Settings()


def add_arguments(parser):
    from oysterflow.cli.centerlines import add_centerline_arguments

    parser.add_argument("tables", nargs="+", help="per-tile GeoParquet tables")
    parser.add_argument("-o", "--output", required=True, help="merged shells GeoParquet")
    parser.add_argument("--summary", required=True, help="reef summary CSV")
    parser.add_argument("--outlines", default=None,
                        help="the outline file: every id must appear exactly once, and the "
                        "overlap/convexity fields are taken from it")
    parser.add_argument("--layer", default=None, help="layer of --outlines")
    parser.add_argument("--id-field", default=None, help="id field of --outlines")
    parser.add_argument("--overlap-field", default=D.overlap_field,
                        help="outline field with the overlap level (0 = none, 1-3)")
    parser.add_argument("--convexity-field", default=D.convexity_field,
                        help="outline field with the convexity (up/down)")
    parser.add_argument("--complete-field", default=D.complete_field,
                        help="outline field marking complete shells (complete/fragment, 1/0, "
                        "yes/no); fragments keep their rows but leave the length statistics")
    parser.add_argument("--curved-threshold", type=float, default=D.curved_threshold,
                        help="rel_residual above which a shell is flagged "
                        "(default: %(default)s, paper section 3)")
    parser.add_argument("--uncertainty-draws", type=int, default=D.uncertainty_draws,
                        help="redrawn outlines per shell for the length intervals, with "
                        "--outlines (default: %(default)s; 0: no intervals)")
    parser.add_argument("--digitising-error", type=float, default=D.digitising_error,
                        help="std of the outlines' digitising error, m (default: %(default)s, "
                        "one pixel of the paper's orthophoto)")
    # the intervals redraw the outlines with the tile jobs' central line settings
    add_centerline_arguments(parser)


def run(args):
    from oysterflow import geoparquet
    from oysterflow.cli.centerlines import centerline_params
    from oysterflow.evaluate import write_csv

    if (args.overlap_field or args.convexity_field or args.complete_field) and not args.outlines:
        raise OysterflowError("--overlap-field, --convexity-field and --complete-field need "
                              "--outlines")
    settings = reef.Settings(
        overlap_field=args.overlap_field, convexity_field=args.convexity_field,
        complete_field=args.complete_field, curved_threshold=args.curved_threshold,
        digitising_error=args.digitising_error, uncertainty_draws=args.uncertainty_draws)
    table, geometry, crs = reef.read_tiles(args.tables)
    outlines = None
    if args.outlines:
        from oysterflow.outlines import read_outlines

        outlines = read_outlines(args.outlines, args.layer, args.id_field,
                                 keep_fields=settings.fields)
    columns, geometry = reef.shells_table(table, geometry, settings, outlines,
                                          centerline_params(args), source=args.outlines)
    geoparquet.write(args.output, columns, geometry, crs)
    rows = reef.summary(columns)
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
