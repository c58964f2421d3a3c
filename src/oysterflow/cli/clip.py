"""``oysterflow clip TILE --tiles --outlines --points ... -o clipped.parquet``.

Cleans and clips one tile's points to its outlines (paper, step 6) and
writes, per shell, the number of points inside the outline (``n_points``)
and the cleaned points as list columns ``x``, ``y``, ``z``. With
``--centerlines`` (the tile's 2D central lines) only the strip the lift uses
is kept and cleaned, exactly as ``oysterflow tile`` does, so ``clip`` then
``lift`` give the same table as ``tile``. Without it, all the points inside
each outline are cleaned and kept.
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np

from oysterflow.clean import Cleaning
from oysterflow.cli import options
from oysterflow.lift import Lifting
from oysterflow.progress import progress


def add_arguments(parser):
    options.add_tile_arguments(parser)
    parser.add_argument("--centerlines", default=None,
                        help="GeoParquet of 2D central lines (from `oysterflow centerlines`) "
                        "holding this tile's shells: keep only the strip the lift uses")
    parser.add_argument("-o", "--output", required=True, help="clipped points Parquet")
    options.add_settings(parser, Cleaning, "cleaning (config section cleaning)")
    options.add_settings(parser, Lifting, "lift (config section lift)")


def run(args):
    import pyarrow as pa

    from oysterflow import geoparquet, tilejob
    from oysterflow.clean import clean
    from oysterflow.clip import CellIndex
    from oysterflow.lift import shell_points

    cleaning, lifting = options.settings(args, Cleaning), options.settings(args, Lifting)
    tiles, row, crs, outlines, rows = tilejob.tile_outlines(args.tiles, args.outlines, args.tile,
                                                            args.layer, args.id_field)
    polygons = outlines.polygons[rows]
    lines = (tilejob.read_lines(args.centerlines, outlines.ids[rows])["geometry"]
             if args.centerlines else np.full(len(rows), None, dtype=object))
    index = CellIndex(tilejob.tile_points(args.points, args.points_crs, args.tile, tiles, row,
                                          crs))
    t0 = time.perf_counter()
    n_points = np.zeros(len(rows), dtype=np.int64)
    kept = []
    for i, (polygon, line) in enumerate(zip(polygons, lines, strict=True)):
        pts = None
        if polygon is not None and line is not None:
            n_points[i], strip = shell_points(index, polygon, line, lifting)
            pts = None if strip is None else clean(strip, cleaning)
        elif polygon is not None and not args.centerlines:
            inside = index.points_within(polygon)
            n_points[i] = len(inside)
            pts = clean(inside, cleaning) if len(inside) >= lifting.min_points else None
        kept.append(np.zeros((0, 3)) if pts is None else pts)
    offsets = np.r_[0, np.cumsum([len(p) for p in kept])].astype(np.int32)
    xyz = np.concatenate(kept) if kept else np.zeros((0, 3))
    table = pa.table({
        "shell_id": geoparquet.arrow_column(outlines.ids[rows]),
        "n_points": geoparquet.arrow_column(n_points),
        **{axis: pa.ListArray.from_arrays(geoparquet.arrow_column(offsets),
                                          geoparquet.arrow_column(xyz[:, k]))
           for k, axis in enumerate("xyz")},
    })
    meta = {"tile": args.tile, "cleaning": cleaning.method,
            "corridor": lifting.corridor if args.centerlines else None,
            "cleaning_settings": dataclasses.asdict(cleaning)}  # lift's surface fit reads them
    table = table.replace_schema_metadata({tilejob.CLIP_META: json.dumps(meta).encode()})
    geoparquet.write_table(args.output, table)
    progress(f"clip {args.tile}: {int(n_points.sum()):,} points in {len(rows)} outlines, "
             f"{len(xyz):,} kept ({cleaning.method}) in {time.perf_counter() - t0:.1f} s "
             f"-> {args.output}")
