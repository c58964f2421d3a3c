"""``oysterflow lift TILE --tiles --outlines --clipped clipped.parquet --centerlines CL -o OUT``.

Lifts a tile's 2D central lines onto the points written by ``oysterflow
clip`` (paper, step 7) and writes the same per-tile GeoParquet table as
``oysterflow tile`` (LineString Z geometry, one row per outline of the tile).
"""

from __future__ import annotations

import time

import numpy as np

from oysterflow.cli import options
from oysterflow.lift import Lifting
from oysterflow.progress import progress


def add_arguments(parser):
    options.add_tile_arguments(parser, points=False)
    parser.add_argument("--clipped", required=True, help="output of `oysterflow clip`")
    parser.add_argument("--centerlines", required=True,
                        help="GeoParquet of 2D central lines holding this tile's shells")
    parser.add_argument("-o", "--output", required=True, help="tile GeoParquet table")
    options.add_settings(parser, Lifting, "lift (config section lift)")


def run(args):
    from oysterflow import geoparquet, tilejob
    from oysterflow.clean import Cleaning, OutlierTest
    from oysterflow.clip import CellIndex
    from oysterflow.lift import corridor_points, lift_line

    lifting = options.settings(args, Lifting)
    _, _, crs, outlines, rows = tilejob.tile_outlines(args.tiles, args.outlines, args.tile,
                                                      args.layer, args.id_field)
    ids = outlines.ids[rows]
    meta, n_points, points = tilejob.read_clipped(args.clipped, ids)
    cleaning = Cleaning(**meta.get("cleaning_settings", {"method": meta["cleaning"]}))
    lines2d = tilejob.read_lines(args.centerlines, ids)
    t0 = time.perf_counter()
    n = len(rows)
    lifted = {"status": np.full(n, "", dtype=object), "n_points": n_points,
              "n_nodes": np.zeros(n, dtype=np.int64), "n_jumps": np.zeros(n, dtype=np.int64),
              "length_3d": np.full(n, np.nan), "geometry": np.full(n, None, dtype=object)}
    for i, (polygon, line, pts) in enumerate(zip(outlines.polygons[rows], lines2d["geometry"],
                                                 points, strict=True)):
        if polygon is None or line is None:
            continue
        if n_points[i] < lifting.min_points:
            lifted["status"][i] = "failed:no_points"
            continue
        if meta["corridor"] is None:  # clip kept whole outlines: take the lift's strip
            pts = corridor_points(CellIndex(pts), polygon, line, lifting.corridor)
        # surface: clip kept the strip as it is; the lift tests and fits it as `tile` does
        outliers = (OutlierTest(pts, cleaning.outlier_neighbors, cleaning.outlier_std)
                    if cleaning.method == "surface" else None)
        fit = cleaning if cleaning.method == "surface" else None
        geometry, lifted["n_nodes"][i], lifted["n_jumps"][i], lifted["length_3d"][i] = (
            lift_line(line, pts, lifting, outliers, fit, polygon))
        lifted["geometry"][i] = geometry
        lifted["status"][i] = "ok" if geometry is not None else "failed:too_few_nodes"
    columns, geometry = tilejob.tile_table(args.tile, outlines, rows, lines2d, lifted)
    geoparquet.write(args.output, columns, geometry, crs)
    progress(f"lift {args.tile}: {int((columns['status'] == 'ok').sum())} / {n} shells lifted "
             f"in {time.perf_counter() - t0:.1f} s -> {args.output}")
