"""``oysterflow centerlines OUTLINES -o OUT.parquet``: 2D central lines."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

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
                        "processes (one: in this process); the results do not depend on it "
                        "(default: the CPUs this process may use)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    options.add_settings(parser, Params, "central line (config section centerline; the "
                         "paper's defaults, docs/centerline.md)")


def centerline_table(features, params, progress=None, threads=1, batch_size=1000, part=None,
                     meanwhile=None):
    """The 2D central line table of outline features, one row per feature.

    ``features`` come from :func:`oysterflow.outlines.read_outline_features`.
    Each batch of ``batch_size`` features is parsed, validated and measured,
    and its lines encoded as WKB, in one of ``threads`` worker processes
    (:class:`Workers`; in this process on one thread, or for one batch; on
    threads where :data:`FORK` is false), so that of the steps in between
    only GDAL's read runs alone. Call it with
    no other thread running (the workers are forked). ``part(columns,
    geometry, wkb)``, where given, is called with each batch's rows in
    order as they come (to write them while the next batches run);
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
        return columns, shapely.from_wkb(wkb), wkb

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
                done += len(rows[1])
                if progress is not None:
                    progress(done, n)
        except WorkerError as exc:
            rows = batches[exc.index]
            raise OysterflowError(f"the central lines of features {rows.start + 1}-"
                                  f"{min(rows.stop, n)}: {exc}") from None
    columns = {key: np.concatenate([p[0][key] for p in parts]) for key in parts[0][0]}
    return columns, np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts])


class WorkerError(OysterflowError):
    """``fn`` raised in a worker process of :class:`Workers`, or the process
    died, on the item at ``index``."""

    def __init__(self, index, message):
        super().__init__(message)
        self.index = index


class Workers:
    """``fn(item)`` for each of ``items``, computed in ``processes`` worker
    processes forked from this one, iterated in the order of ``items``.

    The workers are forked on entry, from this process as it is: they
    inherit ``fn`` and ``items``, so only the items' indices and ``fn``'s
    results (pickled) pass through their pipes. This process must have no
    other thread then (a lock another thread holds at the fork stays held in
    the child). Each worker is handed the next item as soon as it sends back
    a result, so a worker slowed by other load takes fewer. A worker ignores
    Ctrl-C (which reaches every process of the command), and ends when its
    pipe closes, also when this process dies. On leaving the block, for any
    reason, the workers still computing are ended, and all are reaped.

    Raises
    ------
    WorkerError
        When ``fn`` raises in a worker (the message gives its type, message
        and the line that raised), or a worker dies (its exit status).

    Examples
    --------
    >>> with Workers(abs, [-1, 2, -3], 2) as results:
    ...     list(results)
    [1, 2, 3]
    """

    def __init__(self, fn, items, processes: int):
        self.fn, self.items, self.processes = fn, items, processes
        self.pids, self.tasks, self.results = [], [], []  # per worker
        self.busy = {}  # worker -> index of the item it computes
        self.next = 0

    def __enter__(self):
        import signal

        try:
            for _ in range(self.processes):
                task_out, task_in = os.pipe()
                result_out, result_in = os.pipe()
                # a Ctrl-C before the child ignores it would stop the child, and
                # one before the parent knows the child would orphan it
                signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
                try:
                    pid = os.fork()
                    if pid == 0:
                        self._serve(task_out, result_in, (task_in, result_out))
                    os.close(task_out)
                    os.close(result_in)
                    self.pids.append(pid)
                    self.tasks.append(task_in)
                    self.results.append(open(result_out, "rb"))
                finally:
                    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
            for worker in range(self.processes):
                self._hand(worker)
        except BaseException:
            self.close()
            raise
        return self

    def _serve(self, tasks, results, parent_ends):
        """A worker's life: compute the items whose indices come through
        ``tasks`` (4 bytes each), send ``(True, result)`` or ``(False,
        message)`` through ``results``, and end the process when ``tasks``
        closes."""
        import gc
        import pickle
        import signal
        import traceback

        code = 1
        try:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            # the other workers' pipes, and the parent's ends of this one's
            for fd in (*parent_ends, *self.tasks):
                os.close(fd)
            for pipe in self.results:
                pipe.close()
            # the collector need not walk the objects inherited (each page it
            # touched would be copied)
            gc.freeze()
            with open(results, "wb") as out:
                while len(task := os.read(tasks, 4)) == 4:
                    try:
                        reply = (True, self.fn(self.items[int.from_bytes(task, "little")]))
                    except Exception as exc:
                        where = traceback.extract_tb(exc.__traceback__)[-1]
                        reply = (False, f"{type(exc).__name__}: {exc} ({Path(where.filename).name}"
                                        f", line {where.lineno}, in {where.name})")
                    pickle.dump(reply, out, protocol=pickle.HIGHEST_PROTOCOL)
                    out.flush()
            code = 0
        finally:
            os._exit(code)

    def _hand(self, worker):
        if self.next < len(self.items):
            self.busy[worker], self.next = self.next, self.next + 1
            try:
                os.write(self.tasks[worker], self.busy[worker].to_bytes(4, "little"))
            except BrokenPipeError:
                raise self._died(worker) from None

    def __iter__(self):
        import pickle
        import select

        done = {}
        for index in range(len(self.items)):
            while index not in done:
                ready, _, _ = select.select([self.results[w] for w in self.busy], [], [])
                for pipe in ready:
                    worker = self.results.index(pipe)
                    try:
                        ok, value = pickle.load(pipe)
                    except (EOFError, OSError, pickle.UnpicklingError):
                        raise self._died(worker) from None
                    item = self.busy.pop(worker)
                    if not ok:
                        raise WorkerError(item, f"{value}, in a worker process")
                    self._hand(worker)
                    done[item] = value
            yield done.pop(index)

    def _died(self, worker):
        """The error of a worker found dead, reaped, on the item it had."""
        return WorkerError(self.busy.pop(worker), f"its worker process died (exit status "
                                                  f"{self._reap(worker)})")

    def _reap(self, worker):
        """Wait for a worker's end; returns its exit status (negative: the signal)."""
        pid, self.pids[worker] = self.pids[worker], None
        return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])

    def close(self):
        """End the workers still computing (SIGTERM); the others end as their
        pipes close. Reap them all."""
        import signal

        for fd in self.tasks:
            os.close(fd)
        for pipe in self.results:
            pipe.close()
        for worker, pid in enumerate(self.pids):
            if pid is not None:
                if worker in self.busy:
                    os.kill(pid, signal.SIGTERM)
                self._reap(worker)
        self.pids, self.tasks, self.results = [], [], []
        self.busy.clear()

    def __exit__(self, *exc):
        self.close()


def run(args):
    import contextlib
    import importlib

    from oysterflow import cli
    from oysterflow.centerline import Params
    from oysterflow.outlines import check_crs, read_outline_features

    started = time.perf_counter()
    params = options.settings(args, Params)
    if args.threads is not None and args.threads < 1:
        raise OysterflowError("--threads must be at least 1")
    threads = args.threads
    if threads is None:
        from oysterflow.tiling import available_cpus

        threads = available_cpus()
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
        # first batches run (on one thread, before them; the workers were
        # forked without them); nothing is written before the CRS is checked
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
