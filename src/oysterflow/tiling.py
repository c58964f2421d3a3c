"""The tile grid: outline -> tile, halos, and one streaming pass writing tile points.

A reef cloud is processed tile by tile so that no job holds more than one
tile's points. The grid is anchored at multiples of the tile size (plus an
optional origin), so tile ids stay the same when outlines are added and an
incremental re-run touches only the tiles whose outlines changed.

* Each outline belongs to exactly one tile: the one holding its
  representative point (:func:`shapely.point_on_surface`, always inside the
  outline). Outlines without a usable polygon (``failed:*``) go to the first
  tile so that they still appear exactly once in the results.
* A tile's points are those inside its *halo bounds*: the tile grown on each
  side far enough to hold every one of its outlines whole, plus ``margin``
  (for the neighbourhoods of cleaning). The growth never exceeds the largest
  outline's extent plus the margin, so a shell crossing a tile border still
  gets all its points, and gets exactly the same points whichever tile it is
  in.
* Each tile carries a content digest of its outlines (ids, geometry, status,
  attributes, halo); the workflow re-runs a tile only when it changes.

Tile points are stored as ``<tile>.xyz``: a 64-byte header (magic
``OYSTXYZ3``, point count) followed by one block per chunk of the pass (a
64-byte header, then the x, y and z columns: raw LAS int32 values with their
scales and offsets, or float64 for a reprojected cloud), bit-identical to the
decoded LAS coordinates whatever the grid. Files are appended chunk by chunk
and renamed into place only when the pass has finished, so a killed pass
leaves no partial tile.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import shapely

from oysterflow.errors import OysterflowError

DEFAULT_TILE_SIZE = 3.0  # m; a whole-halo tile stays under 2 GB at 150 points/cm²
DEFAULT_MARGIN = 0.05
MAGIC = b"OYSTXYZ3"
HEADER = 64
_HALO = ("halo_xmin", "halo_ymin", "halo_xmax", "halo_ymax")
_BLOCK = struct.Struct("<2Q3d3d")  # points, raw int32 columns?, scales, offsets
SNAP = 300  # routing cells per tile side (1 cm at 3 m tiles)
MAX_ROUTING_CELLS = 60_000_000  # ~0.25 GB per table layer; 0.05 km² at 3 m tiles


def tile_id(ix, iy) -> str:
    """Tile name from its grid column and row.

    Examples
    --------
    >>> tile_id(250012, -3)
    '250012_-3'
    """
    return f"{int(ix)}_{int(iy)}"


def index_of_file(path, tile_size: float = DEFAULT_TILE_SIZE, origin=(0.0, 0.0),
                  margin: float = DEFAULT_MARGIN, layer=None, id_field=None):
    """Read an outline file and tile it; every attribute enters the digests,
    so a changed field re-runs its tile. Returns ``(tiles, outlines)``."""
    from oysterflow.outlines import read_outlines

    outlines = read_outlines(path, layer=layer, id_field=id_field, keep_fields="all")
    return tile_index(outlines, tile_size, origin, margin), outlines


def tile_index(outlines, tile_size: float = DEFAULT_TILE_SIZE, origin=(0.0, 0.0),
               margin: float = DEFAULT_MARGIN) -> dict:
    """Assign outlines to tiles and compute each tile's halo and digest.

    Parameters
    ----------
    outlines : oysterflow.outlines.Outlines
    tile_size : float
        Tile side, m.
    origin : (float, float)
        Grid origin, m; tiles are ``[origin + i*size, origin + (i+1)*size)``.
    margin : float
        Extra halo beyond the farthest outline of a tile, m.

    Returns
    -------
    dict of str -> ndarray
        One entry per non-empty tile, sorted by (ix, iy): ``tile``, ``ix``,
        ``iy``, ``xmin``, ``ymin``, ``xmax``, ``ymax``, the four ``halo_*``
        bounds, ``n_outlines``, ``digest``, ``shell_ids`` (list per tile),
        ``tile_size``, ``origin_x``, ``origin_y``; and under the key
        ``"assignment"`` the tile of every outline (input order).

    Examples
    --------
    >>> import numpy as np, shapely
    >>> from oysterflow.outlines import Outlines
    >>> box = shapely.box(1.9, 0.1, 2.3, 0.3)    # crosses the border x = 2
    >>> o = Outlines(np.array([7]), np.array([box]), np.array(["ok"], dtype=object),
    ...              np.array([""], dtype=object))
    >>> t = tile_index(o, tile_size=2.0, margin=0.0)
    >>> t["tile"].tolist(), round(float(t["halo_xmin"][0]), 6), float(t["halo_xmax"][0])
    (['1_0'], 1.893333, 4.0)
    """
    if not tile_size > 0:
        raise OysterflowError(f"tile size must be positive, not {tile_size}")
    polygons = outlines.polygons
    usable = np.array([p is not None for p in polygons], dtype=bool)
    if not usable.any():
        raise OysterflowError("no outline has a usable polygon; nothing to tile")
    ox, oy = map(float, origin)
    rep = shapely.point_on_surface(polygons[usable])
    ix = np.floor((shapely.get_x(rep) - ox) / tile_size).astype(np.int64)
    iy = np.floor((shapely.get_y(rep) - oy) / tile_size).astype(np.int64)
    keys, member = np.unique(np.c_[ix, iy], axis=0, return_inverse=True)
    member = member.ravel()
    n_tiles = len(keys)
    bounds = shapely.bounds(polygons[usable])
    tiles = {
        "tile": np.array([tile_id(a, b) for a, b in keys], dtype=object),
        "ix": keys[:, 0], "iy": keys[:, 1],
        "xmin": ox + keys[:, 0] * tile_size, "ymin": oy + keys[:, 1] * tile_size,
    }
    tiles["xmax"] = tiles["xmin"] + tile_size
    tiles["ymax"] = tiles["ymin"] + tile_size
    lo = np.full((n_tiles, 2), np.inf)
    hi = np.full((n_tiles, 2), -np.inf)
    np.minimum.at(lo, member, bounds[:, :2])
    np.maximum.at(hi, member, bounds[:, 2:])
    # Halos are snapped outwards to the routing cells (tile_size / SNAP), so that
    # each cell lies wholly inside or outside every halo.
    cell = tile_size / SNAP
    tiles["halo_xmin"] = ox + np.floor((np.minimum(tiles["xmin"], lo[:, 0]) - margin - ox)
                                       / cell) * cell
    tiles["halo_ymin"] = oy + np.floor((np.minimum(tiles["ymin"], lo[:, 1]) - margin - oy)
                                       / cell) * cell
    tiles["halo_xmax"] = ox + np.ceil((np.maximum(tiles["xmax"], hi[:, 0]) + margin - ox)
                                      / cell) * cell
    tiles["halo_ymax"] = oy + np.ceil((np.maximum(tiles["ymax"], hi[:, 1]) + margin - oy)
                                      / cell) * cell
    assignment = np.empty(len(polygons), dtype=object)
    assignment[usable] = tiles["tile"][member]
    assignment[~usable] = tiles["tile"][0]
    tile_of = np.zeros(len(polygons), dtype=np.int64)
    tile_of[usable] = member
    shell_ids = np.empty(n_tiles, dtype=object)
    digests = []
    for t in range(n_tiles):
        rows = np.flatnonzero(tile_of == t)
        shell_ids[t] = outlines.ids[rows].tolist()
        digests.append(_digest(outlines, rows, [tiles[k][t] for k in _HALO]))
    tiles["n_outlines"] = np.array([len(s) for s in shell_ids], dtype=np.int64)
    tiles["digest"] = np.array(digests, dtype=object)
    tiles["shell_ids"] = shell_ids
    tiles["tile_size"] = np.full(n_tiles, float(tile_size))
    tiles["origin_x"], tiles["origin_y"] = np.full(n_tiles, ox), np.full(n_tiles, oy)
    tiles["assignment"] = assignment
    return tiles


def _digest(outlines, rows, halo) -> str:
    """sha256 of everything a tile's results depend on from its outlines."""
    h = hashlib.sha256()
    h.update(struct.pack("<4d", *halo))
    order = rows[np.argsort(outlines.ids[rows].astype(str), kind="stable")]
    for i in order:
        h.update(repr((outlines.ids[i], outlines.status[i], outlines.flags[i])).encode())
        poly = outlines.polygons[i]
        h.update(b"" if poly is None else shapely.to_wkb(poly))
        for name in sorted(outlines.attributes):
            h.update(repr((name, outlines.attributes[name][i])).encode())
    return h.hexdigest()[:16]


def write_index(path, tiles: dict, crs=None) -> None:
    """Write the tile index as GeoParquet (one row per tile, tile squares as geometry)."""
    from oysterflow import geoparquet

    columns = {k: v for k, v in tiles.items() if k != "assignment"}
    boxes = shapely.box(tiles["xmin"], tiles["ymin"], tiles["xmax"], tiles["ymax"])
    geoparquet.write(path, columns, boxes, crs)


def read_index(path) -> tuple[dict, object]:
    """Read a tile index written by :func:`write_index`; returns (tiles, crs)."""
    from oysterflow import geoparquet

    table, _, crs = geoparquet.read(path)
    missing = {"tile", "shell_ids", *_HALO} - set(table.column_names)
    if missing:
        raise OysterflowError(f"{path} is not a tile index (no columns {sorted(missing)})")
    tiles = {name: table.column(name).to_numpy(zero_copy_only=False)
             for name in table.column_names}
    return tiles, crs


def tile_row(tiles: dict, name: str) -> int:
    """Row of tile ``name`` in an index, or a clear error."""
    rows = np.flatnonzero(tiles["tile"] == name)
    if not len(rows):
        raise OysterflowError(f"tile {name!r} is not in the tile index "
                              f"(it has {len(tiles['tile'])} tiles)")
    return int(rows[0])


def halo_bounds(tiles: dict, row: int) -> tuple:
    return tuple(float(tiles[k][row]) for k in _HALO)


class TileRouter:
    """Route points to every tile whose halo bounds hold them, chunk by chunk.

    Halo bounds are snapped to a grid of routing cells (``tile_size / SNAP``),
    so a lookup table over those cells lists, for each cell, the tiles whose
    halo holds it. Routing a point is then two float-to-int conversions and a
    table lookup per overlapping halo, however many tiles there are.

    Given the outlines, a tile keeps only the cells of its halo that touch
    one of its outlines: every point inside an outline still reaches the
    outline's tile, and the points no shell can use are never written.
    """

    def __init__(self, tiles: dict, outlines=None):
        size = float(tiles["tile_size"][0])
        self.ox, self.oy = float(tiles["origin_x"][0]), float(tiles["origin_y"][0])
        self.cell = size / SNAP
        q = {k: np.round((tiles[k].astype(float) - (self.ox if "x" in k[5:] else self.oy))
                         / self.cell).astype(np.int64) for k in _HALO}
        # A ring of empty cells catches the points beyond every halo.
        self.qx0, self.qy0 = int(q["halo_xmin"].min()) - 1, int(q["halo_ymin"].min()) - 1
        self.nx = int(q["halo_xmax"].max()) - self.qx0 + 1
        self.ny = int(q["halo_ymax"].max()) - self.qy0 + 1
        if self.nx * self.ny > MAX_ROUTING_CELLS:
            raise OysterflowError(
                f"the tiles span {self.nx * self.cell:.0f} m x {self.ny * self.cell:.0f} m: "
                f"too large for one routing table at {self.cell:.3f} m cells; use a larger tile "
                "size or split the outlines into areas")
        count = np.zeros((self.nx, self.ny), dtype=np.int32)
        layers = []
        for t in range(len(tiles["tile"])):
            x0, x1 = q["halo_xmin"][t], q["halo_xmax"][t]
            y0, y1 = q["halo_ymin"][t], q["halo_ymax"][t]
            xs, ys = slice(x0 - self.qx0, x1 - self.qx0), slice(y0 - self.qy0, y1 - self.qy0)
            used = (np.ones((x1 - x0, y1 - y0), dtype=bool) if outlines is None
                    else self._touched(outlines, tiles["shell_ids"][t], x0, y0, x1, y1))
            depth = count[xs, ys]
            for m in np.unique(depth[used]):
                if m == len(layers):
                    layers.append(np.full((self.nx, self.ny), -1, dtype=np.int32))
                layers[m][xs, ys][(depth == m) & used] = t
            depth += used
        self.n_tiles = len(tiles["tile"])
        self.layers = [layer.ravel() for layer in layers]
        if self.layers:  # a cell held by several halos says so in its first layer
            self.layers[0][count.ravel() > 1] += self.n_tiles

    def _touched(self, outlines, ids, x0, y0, x1, y1):
        """Cells of a halo (cell range x0..x1, y0..y1) touching the tile's outlines."""
        used = np.zeros((x1 - x0, y1 - y0), dtype=bool)
        where = {v: i for i, v in enumerate(outlines.ids.astype(str))}
        # A cell touching the outline has its centre within half a diagonal of it; the
        # buffer's chords (quad_segs=2) cut arcs by up to 1 - cos(22.5°): allow for both.
        reach = self.cell * np.sqrt(0.5) / np.cos(np.pi / 8) * 1.001
        for shell_id in np.asarray(ids, dtype=object).astype(str):
            polygon = outlines.polygons[where[shell_id]]
            if polygon is None:
                continue
            bx0, by0, bx1, by1 = polygon.bounds
            cx0 = max(int(np.floor((bx0 - self.ox) / self.cell)) - 1, x0)
            cy0 = max(int(np.floor((by0 - self.oy) / self.cell)) - 1, y0)
            cx1 = min(int(np.floor((bx1 - self.ox) / self.cell)) + 2, x1)
            cy1 = min(int(np.floor((by1 - self.oy) / self.cell)) + 2, y1)
            gx, gy = np.meshgrid(np.arange(cx0, cx1), np.arange(cy0, cy1), indexing="ij")
            centres_x = self.ox + (gx + 0.5) * self.cell
            centres_y = self.oy + (gy + 0.5) * self.cell
            # A cell touching the outline lies inside it or near its boundary. The boundary
            # is simplified first (freehand outlines have hundreds of vertices) and grown by
            # the tolerance too: every vertex lies within it of the simplified line. As a
            # line it may cross itself, so topology need not be preserved (8x faster).
            near = shapely.buffer(shapely.simplify(polygon.boundary, reach / 2,
                                                   preserve_topology=False),
                                  reach * 1.5, quad_segs=2)
            shapely.prepare(near)
            shapely.prepare(polygon)
            used[cx0 - x0:cx1 - x0, cy0 - y0:cy1 - y0] |= (
                shapely.contains_xy(near, centres_x, centres_y)
                | shapely.contains_xy(polygon, centres_x, centres_y))
        return used

    def route(self, x, y, scales=(1.0, 1.0), offsets=(0.0, 0.0)):
        """Return ``(point_indices, tile_rows)`` of every (point, tile) pair.

        The points are at ``x * scale + offset``, ``y * scale + offset``: raw
        LAS integers (with the header's scales and offsets) are routed without
        first being turned into coordinates.
        """
        return self._route_cells(self._cells(x, y, scales, offsets))

    def _cells(self, x, y, scales, offsets) -> np.ndarray:
        """Routing cell of each point; cells beyond every halo map to the empty ring."""
        cell = None
        axes = ((x, scales[0], offsets[0], self.ox, self.qx0, self.nx),
                (y, scales[1], offsets[1], self.oy, self.qy0, self.ny))
        for raw, scale, offset, o, q0, n in axes:
            q = np.multiply(raw, scale / self.cell)
            q += (offset - o) / self.cell - q0
            np.clip(q, 0, n - 1, out=q)  # clamped to the empty ring, then truncation is floor
            q = q.astype(np.int32)  # nx * ny <= MAX_ROUTING_CELLS < 2**31
            if cell is None:
                cell = q
                cell *= self.ny
            else:
                cell += q
        return cell

    def _route_cells(self, cell: np.ndarray):
        if not self.layers:
            empty = np.empty(0, dtype=np.int64)
            return empty, empty
        own = self.layers[0][cell]
        points = np.flatnonzero(own >= 0)
        rows = own[points]
        many = rows >= self.n_tiles
        rows[many] -= self.n_tiles
        points, rows = [points], [rows]
        shared = points[0][many]
        for layer in self.layers[1:]:
            t = layer[cell[shared]]
            points.append(shared[t >= 0])
            rows.append(t[t >= 0])
        return np.concatenate(points), np.concatenate(rows)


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
    for stale in out_dir.glob(".*.xyz.*.tmp"):  # left by a killed pass
        stale.unlink(missing_ok=True)
    router = TileRouter(tiles, outlines)
    names = tiles["tile"]
    shares = _shares(files, workers, chunk_size)
    if threads is None:
        threads = max(1, available_cpus() // len(shares))
    tmp = [[out_dir / f".{name}.xyz.{os.getpid()}.{w}.tmp" for name in names]
           for w in range(len(shares))]
    try:
        if len(shares) == 1:
            counts = [_pass_share(router, files, transforms, chunk_size, threads, report,
                                  shares[0], tmp[0], "")]
        else:
            counts = _parallel_pass(router, files, transforms, chunk_size, threads, report,
                                    shares, tmp)
        total = np.sum(counts, axis=0)
        for t, name in enumerate(names):
            _join_parts([paths[t] for paths in tmp], total[t])
            os.replace(tmp[0][t], out_dir / f"{name}.xyz")
    finally:
        for path in (p for paths in tmp for p in paths):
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


def _join_parts(parts, count):
    """Append the blocks of ``parts[1:]`` to ``parts[0]`` and set its point count."""
    with open(parts[0], "ab") as out:
        for part in parts[1:]:
            with open(part, "rb") as f:
                f.seek(HEADER)
                shutil.copyfileobj(f, out, 16 << 20)
            part.unlink()
    _write_header(parts[0], count, update=True)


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


def _write_header(path, count, update=False):
    raw = MAGIC + struct.pack("<Q", int(count))
    raw += b"\0" * (HEADER - len(raw))
    with open(path, "r+b" if update else "wb") as f:
        f.write(raw)


def _write_block(f, columns, scales=(1.0,) * 3, offsets=(0.0,) * 3):
    """Append one block: a 64-byte header (count, column type, scales, offsets),
    then the x, y and z columns, raw LAS int32 or float64; coordinates are
    ``column * scale + offset``."""
    raw = columns.dtype == np.int32
    f.write(_BLOCK.pack(columns.shape[1], raw, *scales, *offsets))
    for column in columns:
        f.write(np.ascontiguousarray(column, dtype=np.int32 if raw else np.float64))


def write_points(path, xyz: np.ndarray) -> None:
    """Write points as one tile-points file (atomically)."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    _write_header(tmp, len(xyz))
    with open(tmp, "ab") as f:
        _write_block(f, xyz.T)
    os.replace(tmp, path)


def count_points(path) -> int:
    """Number of points in a ``.xyz`` tile-points file (from its header)."""
    with open(path, "rb") as f:
        return _read_count(f, path)


def _read_count(f, path) -> int:
    """The point count of the header at the start of ``f``, or a clear error."""
    head = f.read(HEADER)
    if len(head) < HEADER or head[:8] != MAGIC:
        raise OysterflowError(f"{path} is not an oysterflow tile-points file")
    return struct.unpack_from("<Q", head, 8)[0]


def read_points(path) -> np.ndarray:
    """Read a ``.xyz`` tile-points file as float64 ``(n, 3)`` coordinates, m.

    The columns come back contiguous (the array is the transpose of a
    ``(3, n)`` one), which is what the column-wise work of clipping wants.

    Examples
    --------
    >>> import tempfile
    >>> path = Path(tempfile.mkdtemp()) / "t.xyz"
    >>> write_points(path, np.array([[500000.0001, 5300000.0002, 180.0003]]))
    >>> read_points(path).tolist()
    [[500000.0001, 5300000.0002, 180.0003]]
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            count = _read_count(f, path)
            if 12 * count > path.stat().st_size:  # int32 columns: 12 bytes a point
                raise OysterflowError(f"{path}: truncated tile-points file (it declares "
                                      f"{count} points)")
            return _read_blocks(f, path, count).T
    except FileNotFoundError:
        raise OysterflowError(f"tile-points file not found: {path}") from None


def _read_blocks(f, path, count) -> np.ndarray:
    """The blocks of a tile-points file, read straight into one ``(3, count)`` array."""
    out = np.empty((3, count))
    done = 0
    while len(head := f.read(_BLOCK.size)) == _BLOCK.size:
        n, raw, *scale_offset = _BLOCK.unpack(head)
        if done + n > count or not _read_columns(f, out[:, done:done + n], raw, scale_offset):
            break
        done += n
    if done != count or head:
        raise OysterflowError(f"{path}: truncated or damaged tile-points file ({done} of "
                              f"{count} points readable)")
    return out


def _read_columns(f, out, raw, scale_offset) -> bool:
    """Fill ``out`` (3, n) from the columns of one block; False when the file ends early."""
    buffer = np.empty(out.shape[1], dtype=np.int32) if raw else None
    for k in range(3):
        target = buffer if raw else out[k]
        if f.readinto(target) != target.nbytes:
            return False
        if raw:  # laspy's coordinates: X * scale + offset
            np.multiply(buffer, scale_offset[k], out=out[k])
            out[k] += scale_offset[3 + k]
    return True


def router_of(tiles: dict, row: int, outlines) -> TileRouter:
    """The :class:`TileRouter` of tile ``row`` alone, keeping the routing cells
    (tile size / :data:`SNAP`) of its halo that touch one of its outlines: every
    point its shells can use. ``outlines`` must hold the tile's outlines."""
    return TileRouter({k: v[row:row + 1] for k, v in tiles.items() if k != "assignment"},
                      outlines)


def load_tile_points(points, bounds, outlines_crs=None, crs_mode: str = "check",
                     chunk_size: int = 2_000_000, router=None) -> np.ndarray:
    """A tile's points, from a ``.xyz`` tile-points file or from the cloud itself.

    Parameters
    ----------
    points : str or list of str
        One ``.xyz`` file written by :func:`write_tile_points`, the ``.cells``
        parts of a point store (:mod:`oysterflow.store`), or LAS/LAZ/COPC
        files (paths or globs). COPC files are read by ``bounds`` only; LAS
        and LAZ files whose header extent misses the bounds are skipped, the
        others streamed and filtered.
    bounds : (xmin, ymin, xmax, ymax)
        The tile's halo bounds in the outlines' CRS, m.
    outlines_crs, crs_mode
        See :func:`oysterflow.pointcloud.crs_transform`.
    router : TileRouter, optional
        A tile's router (:func:`router_of`): only the points of its cells near
        the outlines are kept (from a point store, tested before the stored
        integers become coordinates).

    Returns
    -------
    ndarray, shape (n, 3)
    """
    from oysterflow import pointcloud

    items = [points] if isinstance(points, str | Path) else list(points)
    if len(items) == 1 and str(items[0]).endswith(".xyz"):
        xyz = read_points(items[0])
        return xyz if router is None else xyz[router.route(xyz[:, 0], xyz[:, 1])[0]]
    if items and all(str(p).endswith(".cells") for p in items):
        from oysterflow import store

        return store.read_bounds(items, bounds, outlines_crs, crs_mode, router)
    files, transforms = pointcloud.check_cloud(items, outlines_crs, crs_mode)
    xmin, ymin, xmax, ymax = bounds
    parts = []
    for f, transform in zip(files, transforms, strict=True):
        if transform is None and (f.maxs[0] < xmin or f.mins[0] > xmax
                                  or f.maxs[1] < ymin or f.mins[1] > ymax):
            continue
        if f.copc:
            parts.append(pointcloud.read_copc_bounds(f.path, bounds, transform))
            continue
        for xyz in pointcloud.iter_chunks(f.path, chunk_size, transform):
            inside = ((xyz[:, 0] >= xmin) & (xyz[:, 0] < xmax)
                      & (xyz[:, 1] >= ymin) & (xyz[:, 1] < ymax))
            parts.append(xyz[inside])
    xyz = np.concatenate(parts) if parts else np.zeros((0, 3))
    if router is not None:
        keep, _ = router.route(xyz[:, 0], xyz[:, 1])
        xyz = xyz[keep]
    return xyz
