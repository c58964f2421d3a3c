"""``oysterflow lift TILE --tiles --outlines --clipped clipped.parquet --centerlines CL -o OUT``.

Lifts a tile's 2D central lines onto the points written by ``oysterflow
clip`` (paper, step 7) and writes the same per-tile GeoParquet table as
``oysterflow tile`` (LineString Z geometry, one row per outline of the tile).
"""

from __future__ import annotations

import json
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from oysterflow.cli.clip import META, read_lines
from oysterflow.cli.tile import add_lift_arguments, add_tile_arguments, lifting_from, tile_outlines
from oysterflow.errors import OysterflowError
from oysterflow.pointcloud import progress


def add_arguments(parser):
    add_tile_arguments(parser, points=False)
    parser.add_argument("--clipped", required=True, help="output of `oysterflow clip`")
    parser.add_argument("--centerlines", required=True,
                        help="GeoParquet of 2D central lines holding this tile's shells")
    add_lift_arguments(parser)
    parser.add_argument("-o", "--output", required=True, help="tile GeoParquet table")


def read_clipped(path, ids):
    try:
        table = pq.ParquetFile(path).read()
    except (OSError, pa.ArrowInvalid) as exc:
        raise OysterflowError(f"cannot read clipped points {path}: {exc}") from None
    meta = json.loads((table.schema.metadata or {}).get(META, b"null"))
    if meta is None:
        raise OysterflowError(f"{path} was not written by `oysterflow clip`")
    have = np.asarray(table.column("shell_id").to_pylist()).astype(str)
    if sorted(have) != sorted(np.asarray(ids).astype(str)):
        raise OysterflowError(f"{path} holds other shells than the tile {meta['tile']!r}")
    where = {v: i for i, v in enumerate(have)}
    columns = {a: table.column(a).combine_chunks() for a in "xyz"}
    points = []
    for v in np.asarray(ids).astype(str):
        i = where[v]
        points.append(np.column_stack([columns[a][i].values.to_numpy() for a in "xyz"]))
    return meta, table.column("n_points").to_numpy()[[where[v] for v in
                                                     np.asarray(ids).astype(str)]], points


def run(args):
    from oysterflow import geoparquet
    from oysterflow.clean import Cleaning, OutlierTest
    from oysterflow.cli.tile import tile_table
    from oysterflow.clip import CellIndex
    from oysterflow.lift import corridor_points, lift_line

    lifting = lifting_from(args)
    _, _, crs, outlines, rows = tile_outlines(args)
    ids = outlines.ids[rows]
    meta, n_points, points = read_clipped(args.clipped, ids)
    cleaning = Cleaning(**meta.get("cleaning_settings", {"method": meta["cleaning"]}))
    lines2d = read_lines(args.centerlines, ids)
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
    columns, geometry = tile_table(args.tile, outlines, rows, lines2d, lifted)
    geoparquet.write(args.output, columns, geometry, crs)
    progress(f"lift {args.tile}: {int((columns['status'] == 'ok').sum())} / {n} shells lifted "
             f"in {time.perf_counter() - t0:.1f} s -> {args.output}")
