"""``oysterflow centerlines OUTLINES -o OUT.parquet``: 2D central lines."""

from __future__ import annotations

import sys
import time

from oysterflow.cli import options


def add_arguments(parser):
    from oysterflow.centerline import Params

    parser.add_argument("outlines", help="vector file of shell outlines (any format GDAL reads)")
    parser.add_argument("-o", "--output", required=True, help="GeoParquet file to write")
    options.add_outline_options(parser)
    parser.add_argument("--keep", nargs="*", default=[], metavar="FIELD",
                        help="outline fields to carry into the output")
    parser.add_argument("--threads", type=int, default=None,
                        help="batches of shells run side by side on this many threads; the "
                        "results do not depend on it (default: the CPUs this process may use)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    options.add_settings(parser, Params, "central line (config section centerline; the "
                         "paper's defaults, docs/centerline.md)")


def centerline_table(outlines, params, progress=None, threads=1):
    """The 2D central line table of validated outlines, one row per outline."""
    import numpy as np

    from oysterflow.centerline import centerlines

    result = centerlines(np.where(outlines.ok, outlines.polygons, None), params,
                         progress=progress, threads=threads)
    status = np.where(outlines.ok, result.pop("status"), outlines.status)
    geometry = result.pop("geometry")
    flags = np.array([",".join(filter(None, (f, "line_corrected" if c else "")))
                      for f, c in zip(outlines.flags, result["line_corrected"], strict=True)],
                     dtype=object)
    columns = {"shell_id": outlines.ids, "status": status, "flags": flags}
    columns.update(result)
    columns.update(outlines.attributes)
    return columns, geometry


def run(args):
    from oysterflow import geoparquet
    from oysterflow.centerline import Params
    from oysterflow.errors import OysterflowError
    from oysterflow.outlines import read_outlines
    from oysterflow.tiling import available_cpus

    started = time.perf_counter()
    params = options.settings(args, Params)
    if args.threads is not None and args.threads < 1:
        raise OysterflowError("--threads must be at least 1")
    threads = args.threads or available_cpus()
    outlines = read_outlines(args.outlines, layer=args.layer, id_field=args.id_field,
                             keep_fields=args.keep)
    if outlines.crs is None and not args.quiet:
        print(f"centerlines: warning: {args.outlines} has no CRS; coordinates are taken as metres",
              file=sys.stderr)
    progress = None
    if not args.quiet and len(outlines) > 5000:
        def progress(done, total):
            print(f"centerlines: {done}/{total} shells", file=sys.stderr)
    columns, geometry = centerline_table(outlines, params, progress, threads)
    geoparquet.write(args.output, columns, geometry, crs=outlines.crs)
    if not args.quiet:
        n_ok = int((columns["status"] == "ok").sum())
        print(f"centerlines: {n_ok}/{len(outlines)} shells ok, "
              f"{time.perf_counter() - started:.2f} s -> {args.output}", file=sys.stderr)
    return 0
