"""One streaming pass over LAS/LAZ files writing each tile's points (``tile-points``).

The pass depends on the outlines (their tiles and halos); the workflow uses
the point store (:mod:`oysterflow.tiling.store`) instead. Tile files are
appended chunk by chunk and renamed into place only when the pass has
finished, so a killed pass leaves no partial tile.
"""

from __future__ import annotations

import os
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from oysterflow.atomic import atomic_path
from oysterflow.tiling.routing import TileRouter
from oysterflow.tiling.xyz import _join_parts, _write_block, _write_header


def write_tile_points(files, transforms, tiles: dict, out_dir, chunk_size: int = 2_000_000,
                      report=None, outlines=None, workers: int = 1,
                      threads: int | None = None) -> dict:
    """One streaming pass over LAS/LAZ files writing each tile's points.

    Parameters
    ----------
    files : list of oysterflow.pointcloud.CloudFile
    transforms : list of callable or None
        From :func:`oysterflow.pointcloud.check_cloud`.
    tiles : dict
        A tile index.
    out_dir : str or Path
        Receives ``<tile>.xyz`` for every tile of the index (empty tiles
        included), renamed into place at the end.
    report : callable, optional
        Called with a progress line now and then.
    outlines : oysterflow.outlines.Outlines, optional
        The outlines the index was made of: each tile then gets only the
        points of routing cells touching one of its outlines (all the points
        its shells can use) instead of its whole halo.
    workers : int
        Processes sharing the pass, each decoding and routing a contiguous
        share of the points. The files hold the same points whatever the
        number of workers and threads (in another order, on which no result
        depends).
    threads : int, optional
        Threads routing each decoded chunk of a worker, a part each (numpy
        releases the GIL, so they run side by side between two decodes).
        Default: the CPUs this process may use, shared among the workers.

    Returns
    -------
    dict of tile -> number of points written
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in out_dir.glob(".*.tmp.xyz"):  # left by a killed pass
        stale.unlink(missing_ok=True)
    router = TileRouter(tiles, outlines)
    names = tiles["tile"]
    shares = _shares(files, workers, chunk_size)
    if threads is None:
        threads = max(1, available_cpus() // len(shares))
    finals = [out_dir / f"{name}.xyz" for name in names]
    with ExitStack() as outputs:  # every tile's file renamed into place once all are joined
        tmp = [[outputs.enter_context(atomic_path(path)) for path in finals]]
        tmp += [[path.with_name(f".{path.stem}.{os.getpid()}.{w}.tmp.xyz") for path in finals]
                for w in range(1, len(shares))]
        try:
            if len(shares) == 1:
                counts = [_pass_share(router, files, transforms, chunk_size, threads, report,
                                      shares[0], tmp[0], "")]
            else:
                counts = _parallel_pass(router, files, transforms, chunk_size, threads, report,
                                        shares, tmp)
            total = np.sum(counts, axis=0)
            for t in range(len(names)):
                _join_parts([paths[t] for paths in tmp], total[t])
        finally:
            for path in (p for paths in tmp[1:] for p in paths):
                path.unlink(missing_ok=True)
    return dict(zip(names.tolist(), total.tolist(), strict=True))



def available_cpus() -> int:
    """CPUs this process may use: its affinity (set by SLURM, taskset), where the
    OS keeps one, else all of them."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1



def _shares(files, workers: int, chunk_size: int) -> list:
    """Split the points of ``files`` into at most ``workers`` contiguous shares of
    ``(file_index, start, stop)`` pieces, each at least one chunk long."""
    sizes = np.array([f.point_count for f in files], dtype=np.int64)
    ends = np.cumsum(sizes)
    total = int(ends[-1]) if len(ends) else 0
    workers = max(1, min(int(workers), -(-total // max(chunk_size, 1))))
    cuts = np.linspace(0, total, workers + 1).astype(np.int64)
    shares = []
    for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
        pieces = []
        for i, (end, size) in enumerate(zip(ends, sizes, strict=True)):
            start, stop = max(lo, end - size), min(hi, end)
            if start < stop:
                pieces.append((i, int(start - end + size), int(stop - end + size)))
        shares.append(pieces)
    return shares



def _pass_share(router, files, transforms, chunk_size, threads, report, share, paths, label):
    """Route one share of the points into the tile files ``paths``; returns the counts."""
    from concurrent.futures import ThreadPoolExecutor
    from functools import partial

    from oysterflow.pointcloud import iter_records

    counts = np.zeros(len(paths), dtype=np.int64)
    for path in paths:
        _write_header(path, 0)
    todo = sum(stop - start for _, start, stop in share)
    done = 0
    with ThreadPoolExecutor(threads) as pool:
        for i, start, stop in share:
            for records, scales, offsets in iter_records(files[i].path, chunk_size, start, stop):
                # The parts are written in turn: a tile gets the same points whatever the
                # number of threads. A CRS transform (pyproj) is not shared between threads.
                parts = np.array_split(records, 2 * threads if transforms[i] is None else 1)
                route = partial(_routed, router, scales=scales, offsets=offsets,
                                transform=transforms[i])
                for columns, rows, scale, offset in pool.map(route, parts):
                    for t, block in _by_tile(columns, rows, len(paths)):
                        with open(paths[t], "ab") as out:
                            _write_block(out, block, scale, offset)
                        counts[t] += block.shape[1]
                done += len(records)
                if report is not None:
                    report(f"tile-points: {done:,} / {todo:,} points{label} read "
                           f"({100 * done / max(todo, 1):.0f}%)")
    return counts



_WORKER = {}  # what each worker process gets once: the routing table is large



def _start_worker(*state):
    _WORKER["state"] = state



def _worker_share(job):
    return _pass_share(*_WORKER["state"], *job)



def _parallel_pass(router, files, transforms, chunk_size, threads, report, shares, tmp):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # Not fork: a forked child inherits lazrs' thread pool without its threads.
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
    with ProcessPoolExecutor(len(shares), mp_context=context, initializer=_start_worker,
                             initargs=(router, files, transforms, chunk_size, threads,
                                       report)) as pool:
        labels = [f" of share {w + 1}/{len(shares)}" for w in range(len(shares))]
        return list(pool.map(_worker_share, zip(shares, tmp, labels, strict=True)))



def _routed(router, records, scales, offsets, transform):
    """The routed points of a chunk of raw records as ``(3, m)`` columns, with
    their tile rows, sorted by tile, and the scales and offsets that make the
    columns coordinates. Without a CRS transform the raw integers are routed
    and stored as they are; reprojected points are stored as float64 (scale 1,
    offset 0)."""
    from oysterflow.pointcloud import coordinates

    if transform is None:
        idx, rows = router.route(records["X"], records["Y"], scales, offsets)
        order = _tile_order(rows, router.n_tiles)
        idx = idx[order]
        columns = np.empty((3, len(idx)), dtype=np.int32)
        for k, name in enumerate("XYZ"):
            np.take(records[name], idx, out=columns[k])
        return columns, rows[order], scales, offsets
    xyz = transform(coordinates(records, scales, offsets))
    idx, rows = router.route(xyz[:, 0], xyz[:, 1])
    order = _tile_order(rows, router.n_tiles)
    return np.ascontiguousarray(xyz[idx[order]].T), rows[order], (1.0,) * 3, (0.0,) * 3



def _tile_order(rows, n_tiles):
    # 16-bit keys sort by radix; beyond 65535 tiles numpy falls back to mergesort.
    return np.argsort(rows.astype(np.uint16) if n_tiles <= 65535 else rows, kind="stable")



def _by_tile(columns, rows, n_tiles):
    """``(tile_row, columns)`` for each tile present in ``rows`` (sorted)."""
    cuts = np.searchsorted(rows, np.arange(n_tiles + 1))
    for t in np.flatnonzero(np.diff(cuts)):
        yield int(t), columns[:, cuts[t]:cuts[t + 1]]
