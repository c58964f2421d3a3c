"""Reading LAS/LAZ/COPC points in chunks or by bounds, float64 metres.

The reef cloud (paper, section 2.2: about 1e9 TLS points, 150 points/cm²)
never has to fit in memory: LAS and LAZ files (1.0-1.4, any point format) are
streamed in chunks (lazrs decoding the LAZ chunks on every core), and a COPC
file is read by bounds with :class:`laspy.CopcReader`, so a tile job decodes
only the octree nodes it needs. Every file has passed
:func:`oysterflow.pointcloud.header.check_file` first; the returned
coordinates are mapped into the outlines' CRS by the ``transform`` that
:func:`oysterflow.pointcloud.crs.check_cloud` gives.
"""

from __future__ import annotations

import glob
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from oysterflow.errors import OysterflowError
from oysterflow.pointcloud.header import laz_layout

DEFAULT_CHUNK = 2_000_000


def expand_paths(points) -> list[Path]:
    """Turn a path, a glob or a list of them into a sorted list of files.

    Examples
    --------
    >>> expand_paths(["/nonexistent/*.laz"])
    Traceback (most recent call last):
    ...
    oysterflow.errors.OysterflowError: no point-cloud file matches /nonexistent/*.laz
    """
    items = [points] if isinstance(points, str | Path) else list(points)
    found: list[Path] = []
    for item in items:
        item = str(item)
        if glob.has_magic(item):
            matches = sorted(glob.glob(item))
            if not matches:
                raise OysterflowError(f"no point-cloud file matches {item}")
            found += [Path(m) for m in matches]
        elif Path(item).is_file():
            found.append(Path(item))
        else:
            raise OysterflowError(f"point-cloud file not found: {item}")
    if not found:
        raise OysterflowError("no point-cloud files given")
    return list(dict.fromkeys(found))


def iter_records(path, chunk_size: int = DEFAULT_CHUNK, start: int = 0, stop=None):
    """Yield the raw point records of one LAS/LAZ file in chunks.

    Each item is ``(records, scales, offsets)``: a numpy structured array
    with the integer fields ``X``, ``Y``, ``Z``, and the header's scales and
    offsets. ``start`` and ``stop`` select the points ``start .. stop - 1``
    (a LAZ file seeks through its chunk table). A LAZ file is decoded by
    lazrs in a background thread, one chunk ahead of the caller (see
    :func:`_iter_laz`). Decoding errors (a file damaged inside
    its point data) become an :class:`OysterflowError` naming the file.
    """
    import laspy

    try:
        with laspy.open(path, laz_backend=laspy.LazBackend.LazrsParallel) as f:
            header = f.header
            stop = header.point_count if stop is None else min(stop, header.point_count)
            if header.are_points_compressed:
                yield from _iter_laz(path, header, chunk_size, start, stop)
                return
            if 0 < start < stop:
                f.seek(start)
            while start < stop:
                chunk = f.read_points(min(chunk_size, stop - start))
                if not len(chunk):
                    raise OysterflowError(f"{path}: the point data ends after {start} of "
                                          f"{stop} points")
                start += len(chunk)
                yield chunk.array, header.scales, header.offsets
    except (OysterflowError, KeyboardInterrupt, SystemExit, GeneratorExit):
        raise
    except BaseException as exc:  # laspy/lazrs raise many types; a lazrs panic is a BaseException
        raise OysterflowError(f"{path}: cannot decode points: {exc}") from None


def laz_chunks(path, count: int):
    """The laszip VLR's data, the points and bytes of each chunk, and the byte
    where the first chunk starts, for a LAZ file that passed ``check_file``."""
    vlr, table, first_byte = laz_layout(path, count)
    points, sizes = np.array(table, dtype=np.int64).reshape(-1, 2).T
    # A fixed-size table gives every chunk the nominal size; the last one holds the rest.
    points = np.minimum(points, np.maximum(count - np.r_[0, np.cumsum(points)[:-1]], 0))
    return vlr, points, sizes, first_byte


def _iter_laz(path, header, chunk_size: int, start: int, stop: int):
    """Records of points ``start .. stop - 1`` of a LAZ file, decoded one chunk ahead.

    The compressed bytes of a run of chunks are read with ``os.pread`` and
    decoded by ``lazrs.decompress_points_with_chunk_table`` (on all cores),
    which skips laspy's per-chunk overhead. lazrs holds the GIL while it
    decodes, so the caller's work overlaps the decoding of the next run only
    while it is inside numpy calls. Point formats 6-10 decode only X, Y and Z.
    """
    import os
    from concurrent.futures import ThreadPoolExecutor

    import lazrs

    vlr, points, sizes, first_byte = laz_chunks(path, header.point_count)
    dtype = header.point_format.dtype()
    selection = None
    if header.point_format.id >= 6:
        selection = lazrs.DecompressionSelection(lazrs.SELECTIVE_DECOMPRESS_XY_RETURNS_CHANNEL
                                                 | lazrs.SELECTIVE_DECOMPRESS_Z)
    ends = np.cumsum(points)
    at = first_byte + np.r_[0, np.cumsum(sizes)]
    groups = _chunk_groups(ends, chunk_size, start, stop)
    fd = os.open(path, os.O_RDONLY)

    def decode(group):
        lo, hi = group
        table = list(zip(points[lo:hi].tolist(), sizes[lo:hi].tolist(), strict=True))
        data = os.pread(fd, int(at[hi] - at[lo]), int(at[lo]))
        out = np.zeros(int(points[lo:hi].sum()), dtype)
        lazrs.decompress_points_with_chunk_table(data, vlr, out.view(np.uint8), table,
                                                 selection)
        first = int(ends[lo] - points[lo])
        return out[max(start - first, 0):stop - first]

    try:
        with ThreadPoolExecutor(1) as pool:
            pending = pool.submit(decode, groups[0]) if groups else None
            for group in groups[1:]:
                records = pending.result()
                pending = pool.submit(decode, group)
                yield records, header.scales, header.offsets
            if pending is not None:
                yield pending.result(), header.scales, header.offsets
    finally:
        os.close(fd)


def _chunk_groups(ends: np.ndarray, chunk_size: int, start: int, stop: int) -> list:
    """Runs ``(lo, hi)`` of LAZ chunks, about ``chunk_size`` points each, that cover
    the points ``start .. stop - 1``; ``ends`` are the chunks' cumulative point counts.

    Examples
    --------
    >>> _chunk_groups(np.array([10, 20, 30, 40]), 15, 5, 35)
    [(0, 2), (2, 4)]
    """
    lo = int(np.searchsorted(ends, start, side="right"))
    hi = int(np.searchsorted(ends, stop, side="left")) + 1 if stop > start else lo
    groups = []
    while lo < min(hi, len(ends)):
        base = ends[lo - 1] if lo else 0
        end = max(int(np.searchsorted(ends, base + chunk_size, side="left")) + 1, lo + 1)
        groups.append((lo, min(end, hi)))
        lo = min(end, hi)
    return groups


def coordinates(records, scales, offsets, index=None) -> np.ndarray:
    """Scaled coordinates ``(n, 3)`` of raw records (of ``records[index]``), m.

    The result is the transpose of a C-ordered ``(3, n)`` array, so each of
    x, y and z is contiguous; the values are laspy's ``X * scale + offset``.
    """
    n = len(records) if index is None else len(index)
    out = np.empty((3, n))
    for k, name in enumerate("XYZ"):  # in place: no temporaries per axis
        raw = records[name] if index is None else records[name][index]
        np.multiply(raw, scales[k], out=out[k])
        out[k] += offsets[k]
    return out.T


def iter_chunks(path, chunk_size: int = DEFAULT_CHUNK, transform=None) -> Iterator[np.ndarray]:
    """Yield the points of one LAS/LAZ file as float64 ``(n, 3)`` chunks, metres."""
    for records, scales, offsets in iter_records(path, chunk_size):
        xyz = coordinates(records, scales, offsets)
        yield transform(xyz) if transform is not None else xyz


def read_copc_bounds(path, bounds, transform=None) -> np.ndarray:
    """Points of a COPC file inside 2D ``bounds`` (xmin, ymin, xmax, ymax), metres.

    Only the octree nodes touching the bounds are decoded. ``bounds`` and
    the result are in the outlines' CRS; ``transform`` (from
    :func:`crs_transform`) maps the cloud's coordinates to it.
    """
    import laspy

    query_bounds = transform.bounds_in_cloud(bounds) if transform is not None else bounds
    qxmin, qymin, qxmax, qymax = query_bounds
    try:
        with laspy.CopcReader.open(str(path)) as reader:
            z0, z1 = reader.header.mins[2], reader.header.maxs[2]
            query = laspy.copc.Bounds(mins=np.array([qxmin, qymin, z0]),
                                      maxs=np.array([qxmax, qymax, z1]))
            points = reader.query(query)
            xyz = np.column_stack([np.asarray(points.x), np.asarray(points.y),
                                   np.asarray(points.z)]).astype(np.float64)
    except Exception as exc:  # laspy raises many types on damaged files
        raise OysterflowError(f"{path}: cannot read COPC by bounds: {exc}") from None
    if transform is not None:
        xyz = transform(xyz)
    xmin, ymin, xmax, ymax = bounds
    inside = ((xyz[:, 0] >= xmin) & (xyz[:, 0] < xmax)
              & (xyz[:, 1] >= ymin) & (xyz[:, 1] < ymax))
    return xyz[inside]
