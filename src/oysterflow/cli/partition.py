"""``oysterflow partition FILE --part K --parts N -o PART.cells``: one piece of the point store.

Decodes part ``K`` of ``N`` of one LAS/LAZ file (a range of its LAZ chunks)
and writes its points by plan cell (:func:`oysterflow.tiling.store.partition`),
whatever the outlines. Tile jobs read the parts by their halo bounds with
``oysterflow tile --points PART.cells ...``. COPC input needs no partition.
"""

from __future__ import annotations

import os
import time

from oysterflow.errors import OysterflowError
from oysterflow.pointcloud import DEFAULT_CHUNK, Throttled, progress
from oysterflow.tiling.store import DEFAULT_CELL_SIZE


def add_arguments(parser):
    parser.add_argument("points", help="one LAS/LAZ file")
    parser.add_argument("-o", "--output", required=True, help="the part file (.cells)")
    parser.add_argument("--part", type=int, default=0, help="which part, from 0 (default: 0)")
    parser.add_argument("--parts", type=int, default=1,
                        help="parts the file is cut into at LAZ chunk boundaries "
                        "(default: %(default)s)")
    parser.add_argument("--cell-size", type=float, default=DEFAULT_CELL_SIZE,
                        help="side of the store's plan cells, m (default: %(default)s)")
    parser.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK,
                        help="points decoded at a time (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=None,
                        help="threads decoding LAZ (default: the CPUs this process may use)")


def run(args):
    from oysterflow import tiling
    from oysterflow.tiling import store

    if args.threads is not None and args.threads < 1:
        raise OysterflowError("--threads must be at least 1")
    # lazrs decodes on a pool sized from this variable when it first decodes
    os.environ.setdefault("RAYON_NUM_THREADS", str(args.threads or tiling.available_cpus()))
    t0 = time.perf_counter()
    n = store.partition(args.points, args.output, args.part, args.parts, args.cell_size,
                        args.chunk_size, Throttled())
    dt = time.perf_counter() - t0
    progress(f"partition: {n:,} points of {args.points} (part {args.part + 1} of {args.parts}) "
             f"in {dt:.1f} s -> {args.output}")
