"""``oysterflow centerlines OUTLINES -o OUT.parquet``: 2D central lines."""

from __future__ import annotations

import sys
import time

from oysterflow.cli import options

# the output is renamed into place and every thread joined when run returns
QUICK_EXIT = True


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


def centerline_table(features, params, progress=None, threads=1, batch_size=1000, part=None,
                     meanwhile=None):
    """The 2D central line table of outline features, one row per feature.

    ``features`` come from :func:`oysterflow.outlines.read_outline_features`.
    Each batch of ``batch_size`` features is parsed, validated and measured,
    and its lines encoded as WKB, on one of ``threads`` threads, so that of
    the steps in between only GDAL's read runs alone; ``part(columns,
    geometry, wkb)``, where given, is called with each batch's rows in
    order as they come (to write them while the next batches run);
    ``meanwhile()``, where given, is called once the batches are under way
    on their threads (before the first batch, on one thread), and when it
    raises, the batches not yet started are dropped. The batches are cut the
    same way for any thread count, and each feature's row depends on that
    feature only.

    Returns
    -------
    columns : dict of str -> ndarray
    geometry : ndarray of LineString or None
    wkb : ndarray of bytes or None
        ``geometry`` as ISO WKB, for :func:`oysterflow.geoparquet.write`.
    """
    from concurrent.futures import ThreadPoolExecutor

    import numpy as np
    import shapely

    from oysterflow.centerline import centerlines
    from oysterflow.outlines import validated

    n = len(features["ids"])
    batches = [slice(start, start + batch_size) for start in range(0, n, batch_size)]

    def measure(rows):
        outlines = validated(features, rows)
        result = centerlines(np.where(outlines.ok, outlines.polygons, None), params,
                             batch_size=batch_size)
        status = np.where(outlines.ok, result.pop("status"), outlines.status)
        geometry = result.pop("geometry")
        flags = np.array([",".join(filter(None, (f, "line_corrected" if c else "")))
                          for f, c in zip(outlines.flags, result["line_corrected"], strict=True)],
                         dtype=object)
        columns = {"shell_id": outlines.ids, "status": status, "flags": flags}
        columns.update(result)
        columns.update(outlines.attributes)
        return columns, geometry, shapely.to_wkb(geometry, flavor="iso")

    parts, done = [], 0
    with ThreadPoolExecutor(max(1, min(threads, len(batches)))) as pool:
        results = (pool.map if threads > 1 else map)(measure, batches or [slice(0, 0)])
        if meanwhile is not None:
            try:
                meanwhile()
            except BaseException:
                pool.shutdown(cancel_futures=True)
                raise
        for rows in results:
            parts.append(rows)
            if part is not None:
                part(*rows)
            done += len(rows[1])
            if progress is not None:
                progress(done, n)
    columns = {key: np.concatenate([p[0][key] for p in parts]) for key in parts[0][0]}
    return columns, np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts])


def run(args):
    import contextlib
    import importlib

    from oysterflow import cli
    from oysterflow.centerline import Params
    from oysterflow.errors import OysterflowError
    from oysterflow.outlines import check_crs, read_outline_features
    from oysterflow.tiling import available_cpus

    started = time.perf_counter()
    params = options.settings(args, Params)
    if args.threads is not None and args.threads < 1:
        raise OysterflowError("--threads must be at least 1")
    threads = args.threads or available_cpus()
    if cli.own_process() and "pyogrio" not in sys.modules:
        # pyogrio reads and writes without pyarrow and pyproj (only its Arrow
        # and geopandas functions need them); they load below, while the
        # batches run
        with cli.imported_without("pyarrow", "pyproj"):
            import pyogrio  # noqa: F401
    features = read_outline_features(args.outlines, layer=args.layer, id_field=args.id_field,
                                     keep_fields=args.keep, crs_checked=False)
    n = len(features["ids"])
    if features["crs"] is None and not args.quiet:
        print(f"centerlines: warning: {args.outlines} has no CRS; coordinates are taken as metres",
              file=sys.stderr)
    progress = None
    if not args.quiet and n > 5000:
        def progress(done, total):
            print(f"centerlines: {done}/{total} shells", file=sys.stderr)
    crs = []

    def meanwhile():
        # pyproj and pyarrow load, and a non-metric CRS is refused, while the
        # first batches run (on one thread, before them); nothing is written
        # before the CRS is checked
        crs.append(check_crs(features["crs"]))
        importlib.import_module("oysterflow.geoparquet")

    writer = []  # made when the first batch is done

    def write(columns, geometry, wkb):
        if not writer:
            from oysterflow import geoparquet

            writer.append(stack.enter_context(geoparquet.Writer(args.output, crs=crs[0])))
        writer[0].write(columns, geometry, wkb)

    with contextlib.ExitStack() as stack:
        columns = centerline_table(features, params, progress, threads, part=write,
                                   meanwhile=meanwhile)[0]
    if not args.quiet:
        n_ok = int((columns["status"] == "ok").sum())
        print(f"centerlines: {n_ok}/{n} shells ok, "
              f"{time.perf_counter() - started:.2f} s -> {args.output}", file=sys.stderr)
    return 0
