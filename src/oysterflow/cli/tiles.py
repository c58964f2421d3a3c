"""``oysterflow tiles OUTLINES [--tile-size M|auto] [--points P...] -o OUT``: the tile index.

One row per tile holding at least one outline: its id, bounds, halo bounds,
number of outlines, the member shell ids and a content digest of its
outlines (the workflow re-runs a tile only when its digest changes). With
``--tile-size auto`` (the default) the side is chosen from the cloud files'
headers and the largest outline (:func:`oysterflow.tiling.auto_tile_size`);
the log says how, and the index keeps the density it was chosen from.
"""

from __future__ import annotations

import argparse

from oysterflow.cli import options
from oysterflow.pointcloud import progress
from oysterflow.tiling import DEFAULT_MARGIN, DEFAULT_TILE_SIZE

# its files are renamed into place when run returns, and no thread is left
QUICK_EXIT = True


def tile_size(text: str):
    """``auto`` or a positive side, m."""
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a size in m or 'auto': {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, not {text}")
    return value


def add_arguments(parser):
    parser.add_argument("outlines", help="outline file (any vector format pyogrio reads)")
    parser.add_argument("-o", "--output", required=True, help="tile index GeoParquet")
    parser.add_argument("--tile-size", type=tile_size, default=DEFAULT_TILE_SIZE,
                        help="tile side, m, or 'auto': the largest whose halo fits a tile "
                        "job's memory at the cloud's density (default: %(default)s)")
    parser.add_argument("--points", nargs="+", default=[],
                        help="the cloud files (LAS/LAZ/COPC), whose headers give the density "
                        "for --tile-size auto")
    parser.add_argument("--origin", type=float, nargs=2, default=(0.0, 0.0),
                        metavar=("X", "Y"), help="grid origin, m (default: 0 0)")
    parser.add_argument("--margin", type=float, default=DEFAULT_MARGIN,
                        help="halo beyond the farthest outline of a tile, m "
                        "(default: %(default)s)")
    options.add_outline_options(parser)


def run(args):
    from oysterflow import tiling
    from oysterflow.errors import OysterflowError

    if args.tile_size == "auto" and not args.points:
        raise OysterflowError("--tile-size auto needs --points: the cloud files whose "
                              "density it is chosen from (or give --tile-size in m)")
    tiles, outlines = tiling.index_of_file(args.outlines, args.tile_size, tuple(args.origin),
                                           args.margin, args.layer, args.id_field,
                                           points=args.points)
    if tiles["auto"] is not None:
        progress(tiles["auto"]["message"])
    tiling.write_index(args.output, tiles, outlines.crs)
    size = float(tiles["tile_size"][0])
    progress(f"tiles: {len(outlines)} outlines in {len(tiles['tile'])} tiles of "
             f"{size:g} m -> {args.output}")
