"""``oysterflow lift TILE --tiles --outlines --clipped clipped.parquet --centerlines CL -o OUT``.

Lifts a tile's 2D central lines onto the points written by ``oysterflow
clip`` (paper, step 7) and writes the same per-tile GeoParquet table as
``oysterflow tile`` (LineString Z geometry, one row per outline of the tile,
the ``length_spread`` of the ok shells). The redrawn outlines' central lines
take the options of :class:`~oysterflow.centerline.Params`: give the ones the
2D central lines were made with (``oysterflow centerlines``).
"""

from __future__ import annotations

import time

from oysterflow.centerline import Params
from oysterflow.cli import options
from oysterflow.lift import Lifting
from oysterflow.progress import progress
from oysterflow.uncertainty import Redrawing


def add_arguments(parser):
    options.add_tile_arguments(parser, points=False)
    parser.add_argument("--clipped", required=True, help="output of `oysterflow clip`")
    parser.add_argument("--centerlines", required=True,
                        help="GeoParquet of 2D central lines holding this tile's shells")
    parser.add_argument("-o", "--output", required=True, help="tile GeoParquet table")
    options.add_settings(parser, Lifting, "lift (config section lift)")
    options.add_settings(parser, Redrawing, "length intervals (config section metrics)")
    # the redrawn outlines' central lines: as the tile's own
    options.add_settings(parser, Params, "central line of the redrawn outlines (config "
                         "section centerline)")


def run(args):
    from oysterflow import geoparquet, tilejob
    from oysterflow.clean import Cleaning
    from oysterflow.lift import lift_clipped

    lifting = options.settings(args, Lifting)
    _, _, crs, outlines, rows = tilejob.tile_outlines(args.tiles, args.outlines, args.tile,
                                                      args.layer, args.id_field)
    ids = outlines.ids[rows]
    meta, n_points, points = tilejob.read_clipped(args.clipped, ids)
    cleaning = Cleaning(**meta.get("cleaning_settings", {"method": meta["cleaning"]}))
    lines2d = tilejob.read_lines(args.centerlines, ids)
    t0 = time.perf_counter()
    lifted = lift_clipped(points, n_points, outlines.polygons[rows], lines2d["geometry"],
                          cleaning, lifting, whole_outlines=meta["corridor"] is None)
    columns, geometry = tilejob.tile_table(args.tile, outlines, rows, lines2d, lifted)
    columns.update(tilejob.length_spread(outlines.polygons[rows], columns["status"],
                                         options.settings(args, Params),
                                         options.settings(args, Redrawing)))
    geoparquet.write(args.output, columns, geometry, crs)
    progress(f"lift {args.tile}: {int((columns['status'] == 'ok').sum())} / {len(rows)} shells "
             f"lifted in {time.perf_counter() - t0:.1f} s -> {args.output}")
