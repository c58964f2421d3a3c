"""``oysterflow tile-points POINTS... --tiles tiles.parquet --out-dir DIR``.

One streaming pass over LAS/LAZ files writing every tile's points (its halo
bounds; with ``--outlines`` only the parts of it near the tile's outlines) to
``DIR/<tile>.xyz``, empty tiles included. Files appear only when
the pass has finished. COPC input needs no such pass: give the COPC file to
``oysterflow tile --points`` directly.
"""

from __future__ import annotations

import os
import time

from oysterflow.cli import options
from oysterflow.errors import OysterflowError
from oysterflow.pointcloud import DEFAULT_CHUNK, Throttled, progress


def add_arguments(parser):
    parser.add_argument("points", nargs="+", help="LAS/LAZ files or globs")
    parser.add_argument("--tiles", required=True, help="tile index from `oysterflow tiles`")
    parser.add_argument("--out-dir", required=True, help="folder receiving <tile>.xyz files")
    options.add_points_crs(parser)
    parser.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK,
                        help="points decoded at a time (default: %(default)s)")
    parser.add_argument("--outlines", default=None,
                        help="the outline file of the index: write only the points near an "
                        "outline (every point a shell can use) instead of whole halos")
    parser.add_argument("--threads", type=int, default=None,
                        help="CPUs the pass may use: LAZ is decoded and each chunk routed on "
                        "this many threads (default: the CPUs this process may use)")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes sharing the pass, each decoding a share of the points "
                        "with threads / workers threads (default: %(default)s)")
    options.add_outline_options(parser, "--outlines")


def run(args):
    from oysterflow import pointcloud, tiling

    tiles, crs = tiling.read_index(args.tiles)
    files, transforms = pointcloud.check_cloud(args.points, crs, args.points_crs)
    total = sum(f.point_count for f in files)
    progress(f"tile-points: {len(files)} file(s), {total:,} points, {len(tiles['tile'])} tiles")
    t0 = time.perf_counter()
    outlines = None
    if args.outlines:
        from oysterflow.outlines import read_outlines

        outlines = read_outlines(args.outlines, layer=args.layer, id_field=args.id_field)
        indexed = {str(v) for ids in tiles["shell_ids"] for v in ids}
        if indexed != set(outlines.ids.astype(str)):
            raise OysterflowError(f"{args.outlines} does not hold the outlines {args.tiles} was "
                                  "made of; re-run `oysterflow tiles`")
    if args.workers < 1 or (args.threads is not None and args.threads < 1):
        raise OysterflowError("--workers and --threads must be at least 1")
    per_worker = max(1, (args.threads or tiling.available_cpus()) // args.workers)
    # lazrs decodes on a pool sized from this variable when it first decodes
    os.environ.setdefault("RAYON_NUM_THREADS", str(per_worker))
    counts = tiling.write_tile_points(files, transforms, tiles, args.out_dir, args.chunk_size,
                                      Throttled(), outlines, args.workers, per_worker)
    empty = [t for t, c in counts.items() if c == 0]
    dt = time.perf_counter() - t0
    progress(f"tile-points: {sum(counts.values()):,} points written to {len(counts)} tiles in "
             f"{dt:.1f} s ({total / max(dt, 1e-9) / 1e6:.1f} M points/s) -> {args.out_dir}"
             + (f"; {len(empty)} tile(s) got no points: {empty[:10]}" if empty else ""))
