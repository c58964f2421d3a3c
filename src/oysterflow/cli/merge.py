"""``oysterflow merge TILE_TABLES... -o shells.parquet --summary reef_summary.csv``.

Merges the per-tile tables into the reef-wide shells table and writes it with
the reef summary CSV (:mod:`oysterflow.reef`). The options are the fields of
:class:`oysterflow.reef.Settings`, the ``metrics:`` keys of the workflow config
but the tile job's (``bed_ring_width``, ``digitising_error``,
``uncertainty_draws``). The length intervals combine the tile tables'
``length_spread``: the merge redraws no outline.
"""

from __future__ import annotations

from oysterflow import reef
from oysterflow.cli import options
from oysterflow.errors import OysterflowError

# its files are renamed into place when run returns, and no thread is left
QUICK_EXIT = True


def add_arguments(parser):
    parser.add_argument("tables", nargs="+", help="per-tile GeoParquet tables")
    parser.add_argument("-o", "--output", required=True, help="merged shells GeoParquet")
    parser.add_argument("--summary", required=True, help="reef summary CSV")
    parser.add_argument("--outlines", default=None,
                        help="the outline file: every id must appear exactly once, and the "
                        "overlap/convexity fields are taken from it")
    options.add_outline_options(parser, "--outlines")
    options.add_settings(parser, reef.Settings, "reef (config section metrics)")


def run(args):
    from oysterflow import geoparquet
    from oysterflow.evaluate import write_csv

    settings = options.settings(args, reef.Settings)
    if settings.fields and not args.outlines:
        raise OysterflowError("--overlap-field, --convexity-field and --complete-field need "
                              "--outlines")
    table, geometry, crs = reef.read_tiles(args.tables)
    outline_ids = fields = None
    if args.outlines:
        from oysterflow.outlines import read_features

        # the ids and fields only: each tile table gave its outlines' status
        features = read_features(args.outlines, args.layer, args.id_field,
                                 keep_fields=settings.fields, geometry=False)
        outline_ids, fields = features["ids"], features["attributes"]
    columns, geometry = reef.shells_table(table, geometry, settings, outline_ids, fields,
                                          source=args.outlines)
    geoparquet.write(args.output, columns, geometry, crs)
    rows = reef.summary(columns)
    write_csv(args.summary, rows)
    shown = dict(zip(rows["quantity"], rows["value"], strict=True))
    print(f"{int(shown['n_outlines'])} shells from {len(args.tables)} tables "
          f"({int(shown['n_ok'])} ok, {int(shown['n_failed'])} failed; "
          f"{int(shown['n_complete'])} complete, {int(shown['n_fragments'])} fragments); "
          f"{int(shown['n_flag_curved'])} flagged curved, "
          f"{int(shown['n_flag_encrusted'])} encrusted, "
          f"{int(shown['n_flag_residual'])} with rel_residual > {settings.curved_threshold:g}")
    print(f"written {args.output} and {args.summary}")
    return 0
