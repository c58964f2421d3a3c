"""``oysterflow centerlines OUTLINES -o OUT.parquet``: 2D central lines."""

from __future__ import annotations

import os
import sys
import time

from oysterflow.cli import options
from oysterflow.errors import OysterflowError

# the output is renamed into place and every thread joined when run returns
QUICK_EXIT = True

# Batches run in forked worker processes; where fork is missing, or unsafe
# without exec (macOS: system frameworks), on threads.
FORK = hasattr(os, "fork") and sys.platform != "darwin"


def add_arguments(parser):
    from oysterflow.centerline import Params

    parser.add_argument("outlines", help="vector file of shell outlines (any format GDAL reads)")
    parser.add_argument("-o", "--output", required=True, help="GeoParquet file to write")
    options.add_outline_options(parser)
    parser.add_argument("--keep", nargs="*", default=[], metavar="FIELD",
                        help="outline fields to carry into the output")
    parser.add_argument("--threads", type=int, default=None,
                        help="batches of shells run side by side in this many worker "
                        "processes, and the file is written by one more (one: all in this "
                        "process); the results do not depend on it (default: the CPUs this "
                        "process may use)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    options.add_settings(parser, Params, "central line (config section centerline; the "
                         "paper's defaults, docs/centerline.md)")


def centerline_table(features, params, progress=None, threads=1, batch_size=1000, part=None,
                     meanwhile=None, lines=True):
    """The 2D central line table of outline features, one row per feature.

    ``features`` come from :func:`oysterflow.outlines.read_outline_features`.
    Each batch of ``batch_size`` features is parsed, validated and measured,
    and its lines encoded as WKB, in one of ``threads`` worker processes
    (:class:`~oysterflow.cli.processes.Workers`; in this process on one
    thread, or for one batch; on threads where :data:`FORK` is false), so
    that of the steps in between only GDAL's read runs alone. Call it with
    no other thread running (the workers are forked). ``part(columns,
    geometry, wkb)``, where given, is called with each batch's rows in
    order as they come (to write them while the next batches run);
    ``lines=False`` leaves the lines of the worker processes' batches as WKB
    (``geometry`` None), where this process has no use for them;
    ``meanwhile()``, where given, is called once the batches are under way
    (before the first batch, on one thread), and when it raises, the batches
    not yet done are dropped. The batches are cut the same way for any
    thread count, and each feature's row depends on that feature only.

    Returns
    -------
    columns : dict of str -> ndarray
    geometry : ndarray of LineString or None
    wkb : ndarray of bytes or None
        ``geometry`` as ISO WKB, for :func:`oysterflow.geoparquet.write`.

    Raises
    ------
    OysterflowError
        Where a batch raised in its worker process, or the process died.
    """
    import contextlib

    import numpy as np
    import shapely

    from oysterflow.centerline import centerlines
    from oysterflow.cli.processes import WorkerError, Workers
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

    def sent(rows):
        # a worker sends arrays and WKB back, not geometry objects
        columns, _, wkb = measure(rows)
        return columns, wkb

    def received(rows):
        columns, wkb = rows
        return columns, shapely.from_wkb(wkb) if lines else None, wkb

    parts, done = [], 0
    with contextlib.ExitStack() as stack:
        try:
            if threads > 1 and len(batches) > 1 and FORK:
                workers = stack.enter_context(Workers(sent, batches, min(threads, len(batches))))
                results = map(received, workers)
            elif threads > 1 and len(batches) > 1:
                from concurrent.futures import ThreadPoolExecutor

                pool = stack.enter_context(ThreadPoolExecutor(threads))
                stack.callback(pool.shutdown, cancel_futures=True)  # when meanwhile() raises
                results = pool.map(measure, batches)
            else:
                results = map(measure, batches or [slice(0, 0)])
            if meanwhile is not None:
                meanwhile()
            for rows in results:
                parts.append(rows)
                if part is not None:
                    part(*rows)
                done += len(rows[2])
                if progress is not None:
                    progress(done, n)
        except WorkerError as exc:
            rows = batches[exc.index]
            raise OysterflowError(f"the central lines of features {rows.start + 1}-"
                                  f"{min(rows.stop, n)}: {exc}") from None
    columns = {key: np.concatenate([p[0][key] for p in parts]) for key in parts[0][0]}
    geometry = None if any(p[1] is None for p in parts) else np.concatenate([p[1] for p in parts])
    return columns, geometry, np.concatenate([p[2] for p in parts])


def run(args):
    import contextlib

    from oysterflow import cli
    from oysterflow.centerline import Params
    from oysterflow.outlines import read_outline_features

    started = time.perf_counter()
    params = options.settings(args, Params)
    if args.threads is not None and args.threads < 1:
        raise OysterflowError("--threads must be at least 1")
    threads = args.threads
    if threads is None:
        from oysterflow.tiling import available_cpus

        threads = available_cpus()
    forked = threads > 1 and FORK
    with contextlib.ExitStack() as stack:
        if forked:
            # forked before the read: it imports pyarrow and pyproj meanwhile
            from oysterflow.cli.processes import WriterProcess

            out = stack.enter_context(WriterProcess(args.output))
        if cli.own_process() and "pyogrio" not in sys.modules:
            # pyogrio reads and writes without pyarrow and pyproj (only its Arrow
            # and geopandas functions need them)
            with cli.imported_without("pyarrow", "pyproj"):
                import pyogrio  # noqa: F401
        features = read_outline_features(args.outlines, layer=args.layer,
                                         id_field=args.id_field, keep_fields=args.keep,
                                         crs_checked=False)
        n = len(features["ids"])
        if features["crs"] is None and not args.quiet:
            print(f"centerlines: warning: {args.outlines} has no CRS; coordinates are taken as "
                  "metres", file=sys.stderr)
        progress = None
        if not args.quiet and n > 5000:
            def progress(done, total):
                print(f"centerlines: {done}/{total} shells", file=sys.stderr)
        if forked:
            columns = centerline_table(
                features, params, progress, threads, lines=False,
                part=lambda columns, _, wkb: out.write(columns, wkb),
                meanwhile=lambda: out.check_crs(features["crs"]))[0]
            out.close()
        else:
            columns = _written_here(features, params, progress, threads, args.output, stack)
    if not args.quiet:
        n_ok = int((columns["status"] == "ok").sum())
        print(f"centerlines: {n_ok}/{n} shells ok, "
              f"{time.perf_counter() - started:.2f} s -> {args.output}", file=sys.stderr)
    return 0


def _written_here(features, params, progress, threads, output, stack):
    """The table of :func:`centerline_table` on one thread (or on threads,
    where :data:`FORK` is false), written by this process; its file is
    renamed into place when ``stack`` closes."""
    import importlib

    from oysterflow.outlines import check_crs

    crs, writer = [], []  # the writer made when the first batch is done

    def meanwhile():
        # nothing is written before the CRS is checked
        crs.append(check_crs(features["crs"]))
        importlib.import_module("oysterflow.geoparquet")

    def write(columns, geometry, wkb):
        if not writer:
            from oysterflow import geoparquet

            writer.append(stack.enter_context(geoparquet.Writer(output, crs=crs[0])))
        writer[0].write(columns, geometry, wkb)

    return centerline_table(features, params, progress, threads, part=write,
                            meanwhile=meanwhile)[0]
