"""``oysterflow tile TILE --tiles tiles.parquet --outlines OUTLINES --points P... -o OUT``.

One tile in one process: the 2D central lines of the tile's outlines
(:func:`oysterflow.centerline.centerlines`), then cleaning, clipping and the
3D lift (:func:`oysterflow.lift.lift_shells`). Writes a GeoParquet table with
one row per outline of the tile (failed ones included) and a LineString Z
geometry. The helpers here are shared by ``clip`` and ``lift``.
"""

from __future__ import annotations

import time

import numpy as np

from oysterflow.clean import METHODS, Cleaning
from oysterflow.errors import OysterflowError
from oysterflow.lift import Lifting
from oysterflow.pointcloud import CRS_MODES, progress

AUTO_FIELDS = ("overlap", "convexity")
CENTERLINE_COLUMNS = ("length_2d", "area", "max_width", "hinge_width", "distal_width",
                      "n_branches", "hinge_rule", "distal_rule", "line_corrected")


def add_tile_arguments(parser, points: bool = True):
    parser.add_argument("tile", help="tile id (a value of the index's 'tile' column)")
    parser.add_argument("--tiles", required=True, help="tile index from `oysterflow tiles`")
    parser.add_argument("--outlines", required=True, help="the outline file the index was made of")
    parser.add_argument("--layer", default=None, help="layer of the outline file")
    parser.add_argument("--id-field", default=None, help="id field (default: auto-detected)")
    if points:
        parser.add_argument("--points", nargs="+", required=True,
                            help="the tile's points: the .cells parts of the point store "
                            "(`oysterflow partition`), a .xyz file from `oysterflow tile-points`, "
                            "or LAS/LAZ/COPC files (COPC is read by the tile's halo bounds)")
        parser.add_argument("--crs-mode", choices=CRS_MODES, default="check",
                            help="how the cloud's CRS must relate to the outlines' "
                            "(default: %(default)s; see docs/pointcloud.md)")


def add_cleaning_arguments(parser):
    d = Cleaning()
    parser.add_argument("--cleaning", choices=METHODS, default=d.method,
                        help="point cleaning (default: %(default)s)")
    parser.add_argument("--outlier-k", type=int, default=d.outlier_neighbors,
                        help="neighbours of the outlier statistics (default: %(default)s)")
    parser.add_argument("--outlier-std", type=float, default=d.outlier_std,
                        help="outlier threshold, standard deviations (default: %(default)s)")
    parser.add_argument("--poisson-depth", type=int, default=d.poisson_depth,
                        help="Poisson octree depth (default: %(default)s)")
    parser.add_argument("--poisson-trim", type=float, default=d.poisson_trim,
                        help="share of least-supported Poisson vertices trimmed "
                        "(default: %(default)s)")
    parser.add_argument("--poisson-max-shift", type=float, default=d.poisson_max_shift,
                        help="largest move onto the Poisson surface, m (default: %(default)s)")
    parser.add_argument("--poisson-cell", type=float, default=d.poisson_cell,
                        help="target Poisson cell size, m (default: %(default)s)")
    parser.add_argument("--fit-radius", type=float, default=d.fit_radius,
                        help="radius of the local surface fit, m (default: %(default)s)")
    parser.add_argument("--fit-degree", type=int, choices=(1, 2), default=d.fit_degree,
                        help="1: plane, 2: quadric (default: %(default)s)")


def add_lift_arguments(parser):
    d = Lifting()
    parser.add_argument("--step", type=float, default=d.step,
                        help="node spacing along the central line, m (default: %(default)s)")
    parser.add_argument("--corridor", type=float, default=d.corridor,
                        help="half-width of the strip of points the lift uses, m "
                        "(default: %(default)s)")
    parser.add_argument("--jump", type=float, default=d.jump,
                        help="height jump that drops a node, m (default: %(default)s)")
    parser.add_argument("--min-points", type=int, default=d.min_points,
                        help="fewer clipped points give failed:no_points (default: %(default)s)")
    parser.add_argument("--rim", type=float, default=d.rim,
                        help="nodes this close to the outline are extrapolated, m "
                        "(default: %(default)s)")


def cleaning_from(args) -> Cleaning:
    return Cleaning(args.cleaning, args.outlier_k, args.outlier_std, args.poisson_depth,
                    args.poisson_trim, args.poisson_max_shift,
                    args.poisson_cell, args.fit_radius, args.fit_degree)


def lifting_from(args) -> Lifting:
    if not args.step > 0 or not args.corridor > 0:
        raise OysterflowError("--step and --corridor must be positive")
    return Lifting(step=args.step, corridor=args.corridor, jump=args.jump,
                   min_points=args.min_points, rim=args.rim)


def tile_outlines(args):
    """The tile's row in the index and its outlines (with overlap/convexity when present)."""
    from oysterflow import tiling
    from oysterflow.outlines import read_outlines

    tiles, crs = tiling.read_index(args.tiles)
    row = tiling.tile_row(tiles, args.tile)
    # only the tile's neighbourhood is read: every outline of the tile meets its halo
    outlines = read_outlines(args.outlines, layer=args.layer, id_field=args.id_field,
                             keep_fields="all", bbox=tiling.halo_bounds(tiles, row))
    outlines.attributes = {k: v for k, v in outlines.attributes.items() if k in AUTO_FIELDS}
    wanted = np.asarray(tiles["shell_ids"][row], dtype=object).astype(str)
    have = outlines.ids.astype(str)
    missing = np.setdiff1d(wanted, have)
    if len(missing):
        raise OysterflowError(f"{args.outlines} lacks {len(missing)} id(s) of tile {args.tile} "
                              f"(e.g. {missing[:5].tolist()}); was the index made of another "
                              "outline file? Re-run `oysterflow tiles`.")
    order = {v: i for i, v in enumerate(have)}
    rows = np.array([order[v] for v in wanted], dtype=np.int64)
    return tiles, row, crs, outlines, rows


def tile_points(args, tiles, row, crs, outlines=None, margin: float = 0.0):
    """The tile's halo points; with the tile's ``outlines``, only those within
    ``margin`` (m) of them."""
    from oysterflow import tiling

    t0 = time.perf_counter()
    router = None if outlines is None else tiling.router_of(tiles, row, outlines, margin)
    xyz = tiling.load_tile_points(args.points, tiling.halo_bounds(tiles, row), crs,
                                  args.crs_mode, router=router)
    near = "" if router is None else " near its outlines"
    progress(f"tile {args.tile}: {len(xyz):,} points{near} read in "
             f"{time.perf_counter() - t0:.1f} s")
    return xyz


def combine_status(outline_status, line_status, lift_status):
    """The first failure wins: outline, then 2D central line, then lift."""
    status = np.where(outline_status != "ok", outline_status, line_status).astype(object)
    late = (status == "ok") & (lift_status != "")
    status[late] = lift_status[late]
    return status


def tile_table(tile, outlines, rows, lines2d, lifted):
    """Columns of a tile's output table (docs/architecture.md)."""
    n = len(rows)
    status = combine_status(outlines.status[rows], lines2d["status"], lifted["status"])
    failed = status != "ok"
    columns = {"shell_id": outlines.ids[rows], "tile": np.full(n, tile, dtype=object),
               "status": status, "flags": outlines.flags[rows]}
    for name in CENTERLINE_COLUMNS:
        columns[name] = lines2d[name]
    for name in ("n_points", "n_nodes", "n_jumps"):
        columns[name] = lifted[name]
    columns["length_3d"] = np.where(failed, np.nan, lifted["length_3d"])
    for name, values in outlines.attributes.items():
        columns[name] = values[rows]
    geometry = np.where(failed, None, lifted["geometry"])
    return columns, geometry


def add_arguments(parser):
    from oysterflow.cli.centerlines import add_centerline_arguments

    add_tile_arguments(parser)
    add_centerline_arguments(parser)
    add_cleaning_arguments(parser)
    add_lift_arguments(parser)
    from oysterflow.orientation import RING_WIDTH

    parser.add_argument("--bed-ring-width", type=float, default=RING_WIDTH,
                        help="ring around each outline whose points give the local bed for "
                        "the orientation to the bed, m (default: %(default)s)")
    parser.add_argument("-o", "--output", required=True, help="tile GeoParquet table")


def run(args):
    from oysterflow import geoparquet
    from oysterflow.centerline import centerlines
    from oysterflow.cli.centerlines import centerline_params
    from oysterflow.lift import lift_shells

    cleaning, lifting, params = cleaning_from(args), lifting_from(args), centerline_params(args)
    tiles, row, crs, outlines, rows = tile_outlines(args)
    # bad clouds are refused before any work; the bed ring's points are kept too
    xyz = tile_points(args, tiles, row, crs, outlines, args.bed_ring_width)
    t0 = time.perf_counter()
    lines2d = centerlines(outlines.polygons[rows], params)
    progress(f"tile {args.tile}: {len(rows)} central lines in {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    lifted = lift_shells(xyz, outlines.polygons[rows], lines2d["geometry"], cleaning, lifting,
                         report=progress)
    columns, geometry = tile_table(args.tile, outlines, rows, lines2d, lifted)
    # attitude to the local bed (oysterflow.orientation): the bed_* and *_to_bed columns
    from oysterflow.orientation import bed_columns
    columns.update(bed_columns(xyz, outlines.polygons[rows], geometry, args.bed_ring_width,
                               others=outlines.polygons))
    geoparquet.write(args.output, columns, geometry, crs)
    ok = int((columns["status"] == "ok").sum())
    progress(f"tile {args.tile}: {ok} / {len(rows)} shells lifted ({cleaning.method}) in "
             f"{time.perf_counter() - t0:.1f} s -> {args.output}")
