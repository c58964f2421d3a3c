"""``oysterflow tile TILE --tiles tiles.parquet --outlines OUTLINES --points P... -o OUT``.

One tile in one process: the 2D central lines of the tile's outlines
(:func:`oysterflow.centerline.centerlines`), then cleaning, clipping and the
3D lift (:func:`oysterflow.lift.lift_shells`), the orientation to the bed and
the redrawn outlines' length spread of the ok shells, for the length intervals
(:func:`oysterflow.tilejob.length_spread`). Writes a GeoParquet table with one
row per outline of the tile (failed ones included) and a LineString Z
geometry (:mod:`oysterflow.tilejob`). The settings are the fields of
:class:`~oysterflow.centerline.Params`, :class:`~oysterflow.clean.Cleaning`,
:class:`~oysterflow.lift.Lifting` and :class:`~oysterflow.uncertainty.Redrawing`,
the keys of the config's ``centerline:``, ``cleaning:``, ``lift:`` and
``metrics: digitising_error, uncertainty_draws``.
"""

from __future__ import annotations

import time

from oysterflow.centerline import Params
from oysterflow.clean import Cleaning
from oysterflow.cli import options
from oysterflow.lift import Lifting
from oysterflow.orientation import RING_WIDTH
from oysterflow.progress import progress
from oysterflow.uncertainty import Redrawing


def add_arguments(parser):
    options.add_tile_arguments(parser)
    parser.add_argument("--bed-ring-width", type=float, default=RING_WIDTH,
                        help="ring around each outline whose points give the local bed for "
                        "the orientation to the bed, m (config metrics: bed_ring_width; "
                        "default: %(default)s)")
    parser.add_argument("-o", "--output", required=True, help="tile GeoParquet table")
    options.add_settings(parser, Params, "central line (config section centerline)")
    options.add_settings(parser, Cleaning, "cleaning (config section cleaning)")
    options.add_settings(parser, Lifting, "lift (config section lift)")
    options.add_settings(parser, Redrawing, "length intervals (config section metrics)")


def run(args):
    from oysterflow import geoparquet, tilejob, tiling
    from oysterflow.centerline import centerlines
    from oysterflow.lift import lift_shells
    from oysterflow.orientation import bed_columns

    params = options.settings(args, Params)
    cleaning = options.settings(args, Cleaning)
    lifting = options.settings(args, Lifting)
    redrawing = options.settings(args, Redrawing)
    tiles, row, crs, outlines, rows = tilejob.tile_outlines(args.tiles, args.outlines, args.tile,
                                                            args.layer, args.id_field)
    # bad clouds are refused before any work; the bed ring's points are kept too
    xyz = tilejob.tile_points(args.points, args.points_crs, args.tile, tiles, row, crs, outlines,
                              args.bed_ring_width)
    t0 = time.perf_counter()
    lines2d = centerlines(outlines.polygons[rows], params)
    progress(f"tile {args.tile}: {len(rows)} central lines in {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    lifted = lift_shells(xyz, outlines.polygons[rows], lines2d["geometry"], cleaning, lifting,
                         report=progress)
    columns, geometry = tilejob.tile_table(args.tile, outlines, rows, lines2d, lifted)
    # attitude to the local bed (oysterflow.orientation): the bed_* and *_to_bed columns
    # thinned at the whole cloud's density: a shell's bed is the same in any tile
    density = tiling.cloud_density(args.points, crs, args.points_crs)
    columns.update(bed_columns(xyz, outlines.polygons[rows], geometry, args.bed_ring_width,
                               others=outlines.polygons, cloud_density=density))
    ok = int((columns["status"] == "ok").sum())
    progress(f"tile {args.tile}: {ok} / {len(rows)} shells lifted ({cleaning.method}) in "
             f"{time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    # the length intervals' share of the work, done here so that a rebuild redraws only
    # the tiles that run again
    columns.update(tilejob.length_spread(outlines.polygons[rows], columns["status"], params,
                                         redrawing))
    geoparquet.write(args.output, columns, geometry, crs)
    progress(f"tile {args.tile}: {redrawing.uncertainty_draws} redrawn outlines per ok shell "
             f"in {time.perf_counter() - t0:.1f} s -> {args.output}")
