"""``oysterflow tiles OUTLINES --tile-size M -o tiles.parquet``: the tile index.

One row per tile holding at least one outline: its id, bounds, halo bounds,
number of outlines, the member shell ids and a content digest of its
outlines (the workflow re-runs a tile only when its digest changes).
"""

from __future__ import annotations

from oysterflow.cli import options
from oysterflow.pointcloud import progress
from oysterflow.tiling import DEFAULT_MARGIN, DEFAULT_TILE_SIZE


def add_arguments(parser):
    parser.add_argument("outlines", help="outline file (any vector format pyogrio reads)")
    parser.add_argument("-o", "--output", required=True, help="tile index GeoParquet")
    parser.add_argument("--tile-size", type=float, default=DEFAULT_TILE_SIZE,
                        help="tile side, m (default: %(default)s)")
    parser.add_argument("--origin", type=float, nargs=2, default=(0.0, 0.0),
                        metavar=("X", "Y"), help="grid origin, m (default: 0 0)")
    parser.add_argument("--margin", type=float, default=DEFAULT_MARGIN,
                        help="halo beyond the farthest outline of a tile, m "
                        "(default: %(default)s)")
    options.add_outline_options(parser)


def run(args):
    from oysterflow import tiling

    tiles, outlines = tiling.index_of_file(args.outlines, args.tile_size, tuple(args.origin),
                                           args.margin, args.layer, args.id_field)
    tiling.write_index(args.output, tiles, outlines.crs)
    progress(f"tiles: {len(outlines)} outlines in {len(tiles['tile'])} tiles of "
             f"{args.tile_size} m -> {args.output}")
