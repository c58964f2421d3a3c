"""The point store: the cloud partitioned once into plan cells, read by cell.

A reef cloud (paper, section 2.2: about 1e9 TLS points) is decoded once,
independently of the outlines, into fixed square *cells* of the plan
(``cell_size`` m, anchored at multiples of it in the cloud's own CRS). Each
partition job handles one LAS/LAZ file or one range of its LAZ chunks and
writes one *part* file; a tile job then reads, from every part, only the
cells that meet its halo bounds (:func:`read_bounds`). New or moved outlines
never rebuild the store; only a changed cloud or cell size does. The model
is lidR's LAScatalog (chunk plus buffer read from the neighbours).

Part file layout (``.cells``)::

    magic "OYSTCEL2" | uint64 n | JSON header (n bytes) | cell table | cell blocks

The header holds the source file and point range, the LAS scales and offsets,
the cell size and the cloud's CRS (WKT); the cell table has one row per
non-empty cell (:data:`CELL_TABLE`). A block holds a cell's raw LAS integers
minus the cell's minimum, uncompressed: the x, then the y, then the z column,
each little-endian uint16 where its range allows (a 0.5 m cell at 0.1 mm steps
does; else uint32), with a CRC-32 in the table. Six bytes a point take about
1.2x the disk of the input LAZ; a reader uses them in place, with no decoding,
and routes the points by tables of the cell's few distinct values
(:meth:`~oysterflow.tiling.TileRouter.kept_offsets`). Coordinates come back
bit-identical to the decoded LAS ones (``X * scale + offset``). Parts are
written under a temporary name and renamed into place, so a killed job leaves
none half-written.

Examples
--------
>>> import tempfile
>>> part = Path(tempfile.mkdtemp()) / "a.cells"
>>> raw = np.array([[10, 20, 30], [4_000, 15_000, 31]], dtype=np.int32).T
>>> write_part(part, raw, scales=(1e-4,) * 3, offsets=(500000.0, 5300000.0, 170.0),
...            cell_size=0.5)
2
>>> read_bounds([part], (500000.0, 5300000.0, 500000.5, 5300000.5)).tolist()
[[500000.001, 5300000.002, 170.003]]
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from oysterflow.atomic import atomic_path
from oysterflow.errors import OysterflowError

MAGIC = b"OYSTCEL2"  # the format's version: 1 held zstd-compressed, byte-shuffled blocks
DEFAULT_CELL_SIZE = 0.5  # m; a 3 m tile's halo reads about 1.3x its own points
DEFAULT_PART_POINTS = 20_000_000  # points per partition job: about 1 GB of peak memory
CELL_TABLE = np.dtype([("cx", "<i8"), ("cy", "<i8"), ("count", "<i8"), ("offset", "<i8"),
                       ("nbytes", "<i8"), ("base", "<i4", 3), ("top", "<u4", 3),
                       ("width", "u1", 3), ("pad", "u1", 1), ("crc", "<u4")])
KEY_BLOCK = 1 << 18  # points whose cells are computed at a time (buffers that stay in the cache)
EPSILON = 1e-6  # m; a tile reads the cells within it of its bounds


def part_names(files, part_points: int = DEFAULT_PART_POINTS) -> dict:
    """Name -> ``(file, part, n_parts)`` of every partition job of a cloud.

    A file of ``n`` points gets ``ceil(n / part_points)`` parts, named
    ``<file stem>-<part>``.

    Examples
    --------
    >>> from types import SimpleNamespace as F
    >>> part_names([F(path=Path("a.laz"), point_count=5), F(path=Path("b.laz"), point_count=0)], 2)
    {'a-0': (PosixPath('a.laz'), 0, 3), 'a-1': (PosixPath('a.laz'), 1, 3), \
'a-2': (PosixPath('a.laz'), 2, 3), 'b-0': (PosixPath('b.laz'), 0, 1)}
    """
    if part_points < 1:
        raise OysterflowError(f"points per partition job must be at least 1, not {part_points}")
    names = {}
    for f in files:
        stem = Path(f.path).name.split(".")[0]
        n = max(1, -(-int(f.point_count) // part_points))
        for k in range(n):
            name = f"{stem}-{k}"
            if name in names:
                raise OysterflowError(f"two cloud files are named {stem}: rename one "
                                      "(each file's partition is named after it)")
            names[name] = (Path(f.path), k, n)
    return names


def part_range(path, part: int, n_parts: int) -> tuple[int, int]:
    """Points ``(start, stop)`` of part ``part`` of ``n_parts`` of a LAS/LAZ file.

    A LAZ file is cut at chunk boundaries (its chunk table), so that no part
    decodes a chunk that another part decodes too.
    """
    from oysterflow import pointcloud
    from oysterflow.pointcloud.read import laz_chunks

    f = pointcloud.check_file(path)
    if not 0 <= part < n_parts:
        raise OysterflowError(f"part {part} of {n_parts} does not exist")
    cuts = np.linspace(0, f.point_count, n_parts + 1).astype(np.int64)
    if f.compressed and n_parts > 1:
        _, points, _, _ = laz_chunks(f.path, f.point_count)
        ends = np.r_[0, np.cumsum(points)]
        cuts = ends[np.searchsorted(ends, cuts)]  # each cut moved to the next chunk start
        cuts[-1] = f.point_count
    return int(cuts[part]), int(cuts[part + 1])


def partition(path, out, part: int = 0, n_parts: int = 1,
              cell_size: float = DEFAULT_CELL_SIZE, chunk_size: int | None = None,
              report=None) -> int:
    """Decode one part of a LAS/LAZ file and write it, by cell, as a part file.

    Parameters
    ----------
    path : str or Path
        A LAS or LAZ file (checked by :func:`oysterflow.pointcloud.check_file`).
    out : str or Path
        The part file to write (``.cells``).
    part, n_parts : int
        Which of the file's parts (:func:`part_range`).
    cell_size : float
        Cell side, m, in the cloud's CRS.
    chunk_size : int, optional
        Points decoded at a time.
    report : callable, optional
        Called with a progress line now and then.

    Returns
    -------
    int
        Points written.
    """
    from oysterflow import pointcloud

    f = pointcloud.check_file(path)
    if f.copc:
        raise OysterflowError(f"{path}: a COPC file is read by bounds; it needs no partition")
    start, stop = part_range(path, part, n_parts)
    raw = np.empty((3, stop - start), dtype=np.int32)
    cells = np.empty((2, stop - start), dtype=np.int32)
    chunk_size = chunk_size or pointcloud.DEFAULT_CHUNK
    buffer = np.empty(KEY_BLOCK)
    done, scales, offsets = 0, (1.0,) * 3, (0.0,) * 3
    for records, scales, offsets in pointcloud.iter_records(f.path, chunk_size, start, stop):
        m = len(records)
        for k, name in enumerate("XYZ"):
            raw[k, done:done + m] = records[name]
        _cells_of(raw[:, done:done + m], scales, offsets, cell_size, cells[:, done:done + m],
                  buffer)
        done += m
        if report is not None:
            report(f"partition {Path(path).name} {part + 1}/{n_parts}: {done:,} / "
                   f"{stop - start:,} points decoded")
    crs = pointcloud.read_crs(f.path)
    source = {"source": str(path), "start": start, "stop": stop,
              "crs": None if crs is None else crs.to_wkt()}
    return write_part(out, raw[:, :done], scales, offsets, cell_size, source,
                      cells[:, :done])


def _cells_of(raw, scales, offsets, cell_size, out=None, buffer=None):
    """Cell column and row ``(2, n)`` (int32) of raw LAS points: ``floor(coordinate /
    cell_size)`` of laspy's coordinates ``X * scale + offset``, up to rounding (a point
    within :data:`EPSILON` of a cell edge may go to either cell). Computed
    block by block in a buffer that stays in the cache."""
    n = raw.shape[1]
    out = np.empty((2, n), dtype=np.int32) if out is None else out
    buffer = np.empty(min(n, KEY_BLOCK)) if buffer is None else buffer
    for lo in range(0, n, KEY_BLOCK):
        hi = min(lo + KEY_BLOCK, n)
        q = buffer[:hi - lo]
        for k in range(2):
            np.multiply(raw[k, lo:hi], scales[k] / cell_size, out=q)
            q += offsets[k] / cell_size
            np.floor(q, out=q)
            out[k, lo:hi] = q
    return out


def write_part(path, raw: np.ndarray, scales, offsets, cell_size: float = DEFAULT_CELL_SIZE,
               header: dict | None = None, cells: np.ndarray | None = None) -> int:
    """Write raw LAS integers ``(3, n)`` (int32) by cell as one part file, atomically.

    ``cells`` are the points' cells (:func:`_cells_of`) when already known.
    Returns the number of points written.
    """
    from concurrent.futures import ThreadPoolExecutor

    if not cell_size > 0:
        raise OysterflowError(f"cell size must be positive, not {cell_size}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = raw.shape[1]
    cx, cy = _cells_of(raw, scales, offsets, cell_size) if cells is None else cells
    x0, y0 = (int(cx.min()), int(cy.min())) if n else (0, 0)
    ny = int(cy.max()) - y0 + 1 if n else 1
    wide = n and (int(cx.max()) - x0 + 1) * ny >= 2**31
    key = (cx.astype(np.int64) if wide else cx) - x0
    key *= ny
    key += cy
    key -= y0
    del cx, cy, cells
    if n and key.max() < 65536:  # few cells (the usual case): radix sort, cells counted
        key = key.astype(np.uint16)
        order = np.argsort(key, kind="stable")
        counts = np.bincount(key)
        cell = np.flatnonzero(counts)
        counts = counts[cell]
    else:
        order = np.argsort(key, kind="stable")
        cell, counts = np.unique(key[order], return_counts=True)
    stops = np.cumsum(counts, dtype=np.int64)
    starts = stops - counts
    table = np.zeros(len(starts), dtype=CELL_TABLE)
    table["cx"] = cell // ny + x0
    table["cy"] = cell % ny + y0
    table["count"] = counts
    del key

    def encode(c):
        return _encode(raw, order[starts[c]:stops[c]])

    head = dict(header or {}, scales=list(map(float, scales)),
                offsets=list(map(float, offsets)), cell_size=float(cell_size), points=int(n))
    head_raw = json.dumps(head).encode()
    with atomic_path(path) as tmp, open(tmp, "wb") as out:
        out.write(MAGIC + struct.pack("<Q", len(head_raw)) + head_raw)
        table_at = out.tell()
        out.write(table.tobytes())
        offset = out.tell()
        with ThreadPoolExecutor(min(4, os.cpu_count() or 1)) as pool:  # numpy frees the GIL
            for c, (base, top, widths, data) in enumerate(pool.map(encode, range(len(table)))):
                table["base"][c], table["top"][c], table["width"][c] = base, top, widths
                table["offset"][c], table["nbytes"][c] = offset, len(data)
                table["crc"][c] = zlib.crc32(data)
                out.write(data)
                offset += len(data)
        out.seek(table_at)
        out.write(table.tobytes())
    return n


def _encode(raw, index):
    """The block of points ``index`` of ``raw`` (3, n): each column's minimum
    (``base``), largest offset from it (``top``) and width (2 or 4 bytes), and the
    offsets, column after column, little-endian."""
    columns = [np.take(raw[k], index).view(np.uint32) for k in range(3)]
    base = [int(col.view(np.int32).min()) for col in columns]
    for col, b in zip(columns, base, strict=True):
        col -= np.uint32(b % 2**32)  # the offsets from the minimum fit in 32 bits
    top = [int(col.max()) for col in columns]
    widths = [2 if t < 65536 else 4 for t in top]
    data = np.empty(len(index) * sum(widths), dtype=np.uint8)
    at = 0
    for col, width in zip(columns, widths, strict=True):
        np.copyto(data[at:at + width * len(index)].view(f"<u{width}"), col, casting="unsafe")
        at += width * len(index)
    return base, top, widths, data


def read_part_table(path):
    """``(header, cell table)`` of a part file, or a clear error."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(16)
            if len(head) >= 16 and head[:7] == MAGIC[:7] and head[:8] != MAGIC:
                raise OysterflowError(f"{path} is a point-store part of another format "
                                      f"({head[7:8].decode(errors='replace')}, this oysterflow "
                                      f"reads {MAGIC[7:].decode()}): delete the store and run "
                                      "its partition again")
            if len(head) < 16 or head[:8] != MAGIC:
                raise OysterflowError(f"{path} is not an oysterflow point-store part")
            (size,) = struct.unpack("<Q", head[8:])
            header = json.loads(f.read(size))
            n_cells = _cell_count(path, 16 + size)
            table = np.frombuffer(f.read(n_cells * CELL_TABLE.itemsize), dtype=CELL_TABLE)
    except FileNotFoundError:
        raise OysterflowError(f"point-store part not found: {path}") from None
    except (ValueError, UnicodeDecodeError):
        raise OysterflowError(f"{path}: damaged point-store part (bad header)") from None
    if len(table) != n_cells or (len(table) and int(table["offset"][-1] + table["nbytes"][-1])
                                 != path.stat().st_size):
        raise OysterflowError(f"{path}: truncated point-store part")
    return header, table


def _cell_count(path, table_at):
    """Cells of a part: its table ends where the first block starts."""
    with open(path, "rb") as f:
        f.seek(table_at)
        first = f.read(CELL_TABLE.itemsize)
    if len(first) < CELL_TABLE.itemsize:
        return 0
    offset = int(np.frombuffer(first, dtype=CELL_TABLE)["offset"][0])
    return (offset - table_at) // CELL_TABLE.itemsize


def read_bounds(parts, bounds, outlines_crs=None, points_crs: str = "check",
                router=None) -> np.ndarray:
    """The points of a point store inside plan bounds, as float64 ``(n, 3)``, m.

    Parameters
    ----------
    parts : list of str or Path
        Part files written by :func:`partition`.
    bounds : (xmin, ymin, xmax, ymax)
        In the outlines' CRS, m; a point is inside when ``xmin <= x < xmax``
        and ``ymin <= y < ymax``, as for a LAS file
        (:func:`oysterflow.tiling.load_tile_points`).
    outlines_crs, points_crs
        See :func:`oysterflow.pointcloud.crs_transform`; each part keeps its
        cloud's CRS, and reprojected points are filtered after reprojection.
    router : oysterflow.tiling.TileRouter, optional
        Of one tile whose halo lies within ``bounds``: only the points it routes
        to the tile are kept (its cells near the outlines), tested on the stored
        integers before they become coordinates.

    Returns
    -------
    ndarray, shape (n, 3)
        The transpose of a ``(3, n)`` array: each column is contiguous.
    """
    from oysterflow import pointcloud

    selected = []
    transforms = {}
    for path in parts:
        header, table = read_part_table(path)
        crs = header.get("crs")
        if crs not in transforms:  # the parts of one cloud share their CRS
            transforms[crs] = pointcloud.crs_transform(crs, outlines_crs, points_crs, path)
        transform = transforms[crs]
        box = bounds if transform is None else transform.bounds_in_cloud(bounds)
        size = header["cell_size"]
        lo = np.floor((np.asarray(box[:2]) - EPSILON) / size).astype(np.int64)
        hi = np.floor((np.asarray(box[2:]) + EPSILON) / size).astype(np.int64)
        rows = np.flatnonzero((table["cx"] >= lo[0]) & (table["cx"] <= hi[0])
                              & (table["cy"] >= lo[1]) & (table["cy"] <= hi[1]))
        if len(rows):
            selected.append((path, header, table[rows], transform))
    total = sum(int(t["count"].sum()) for _, _, t, _ in selected)
    out = np.empty((3, total))  # an upper bound: pages past the kept points stay untouched
    done = 0
    for path, header, table, transform in selected:
        scales, offsets = header["scales"], header["offsets"]
        fd = os.open(path, os.O_RDONLY)
        try:
            for cell in table:
                columns = _decode(fd, path, cell)
                base = [float(b) for b in cell["base"]]
                if transform is None and router is not None:
                    # routed on the stored offsets, then only the kept ones made coordinates
                    try:
                        keep = router.kept_offsets(columns[:2], base[:2],
                                                   cell["top"][:2].tolist(), scales[:2],
                                                   offsets[:2])
                    except IndexError:  # an offset beyond the table's largest
                        raise OysterflowError(f"{path}: damaged point-store cell table") from None
                    m = len(columns[0]) if keep is None else len(keep)
                    kept = out[:, done:done + m]
                    for k in range(3):
                        np.add(columns[k] if keep is None else np.take(columns[k], keep),
                               base[k], out=kept[k])
                    done += _coordinates(kept, scales, offsets)
                    continue
                # the raw integers as floats (exact): laspy's X * scale + offset below
                xyz = np.stack([np.add(columns[k], base[k]) for k in range(3)])
                _coordinates(xyz, scales, offsets)
                if transform is not None:
                    xyz = np.ascontiguousarray(transform(xyz.T).T)
                m = _keep_inside(xyz, bounds, out[:, done:])
                if router is not None and m:
                    keep, _ = router.route(out[0, done:done + m], out[1, done:done + m])
                    out[:, done:done + len(keep)] = out[:, done + keep]
                    m = len(keep)
                done += m
        finally:
            os.close(fd)
    return out[:, :done].T


def _decode(fd, path, cell) -> list:
    """The offsets of one cell block's raw LAS integers from the cell's minimum (its
    ``base``): three unsigned integer columns, views of the block as read."""
    count, widths = int(cell["count"]), cell["width"].tolist()
    data = os.pread(fd, int(cell["nbytes"]), int(cell["offset"]))
    if (len(data) != count * sum(widths) or not set(widths) <= {2, 4}
            or zlib.crc32(data) != int(cell["crc"])):
        raise OysterflowError(f"{path}: damaged point-store block (cell {int(cell['cx'])}, "
                              f"{int(cell['cy'])}); delete the part and run its partition again")
    columns, at = [], 0
    for width in widths:
        columns.append(np.frombuffer(data, dtype=f"<u{width}", count=count, offset=at))
        at += width * count
    return columns


def _coordinates(raw, scales, offsets) -> int:
    """laspy's coordinates ``X * scale + offset`` of raw integers ``(3, m)`` (as
    floats), in place; returns ``m``."""
    for k in range(3):
        raw[k] *= scales[k]  # exact below 2**53
        raw[k] += offsets[k]
    return raw.shape[1]


def _keep_inside(xyz, bounds, out) -> int:
    """Copy the points of ``xyz`` (3, m) inside ``bounds`` to the start of ``out``."""
    xmin, ymin, xmax, ymax = bounds
    x, y = xyz[0], xyz[1]
    if x.min() >= xmin and x.max() < xmax and y.min() >= ymin and y.max() < ymax:
        out[:, :len(x)] = xyz
        return len(x)
    inside = (x >= xmin) & (x < xmax) & (y >= ymin) & (y < ymax)
    m = int(inside.sum())
    for k in range(3):
        np.compress(inside, xyz[k], out=out[k, :m])
    return m
