"""Reading LAS/LAZ/COPC point clouds in chunks or by bounds, with CRS checks.

The reef cloud (paper, section 2.2: about 1e9 TLS points, 150 points/cm²)
never has to fit in memory: LAS and LAZ files (1.0-1.4, any point format) are
streamed in chunks with laspy (``LazBackend.LazrsParallel`` for LAZ), and a
COPC file is read by bounds with :class:`laspy.CopcReader`, so a tile job
decodes only the octree nodes it needs.

Every file is checked *before* laspy touches it (:func:`check_file`): a
header whose VLR or point counts cannot fit in the file, a truncated point
block, a missing LAZ chunk table or an empty file is refused at once with a
message naming the file. laspy alone would try to read gigabytes or loop over
billions of VLRs.

Coordinates are returned as float64 ``(n, 3)`` arrays in metres, in the CRS
of the outlines (:func:`crs_transform`): a CRS mismatch, a geographic CRS or
feet are refused unless the user asks for ``crs_mode="transform"`` (reproject
and convert feet to metres explicitly) or ``"ignore"`` (trust that the
cloud's coordinates are in the outlines' CRS).
"""

from __future__ import annotations

import glob
import math
import struct
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from oysterflow.errors import OysterflowError

CRS_MODES = ("check", "ignore", "transform")
DEFAULT_CHUNK = 2_000_000
_VLR_HEADER, _EVLR_HEADER = 54, 60


@dataclass(frozen=True)
class CloudFile:
    """What the header check learnt about one point-cloud file."""

    path: Path
    version: str
    point_format: int
    point_count: int
    compressed: bool
    copc: bool
    mins: tuple
    maxs: tuple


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


def check_file(path) -> CloudFile:
    """Validate a LAS/LAZ/COPC header against the file's size, without laspy.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    CloudFile

    Raises
    ------
    OysterflowError
        Naming the file: empty, not LAS, unsupported version, VLRs or points
        that do not fit in the file (truncated, or garbage counts), a LAZ
        chunk table that disagrees with the point count.
    """
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        raise OysterflowError(f"{path}: empty file (0 bytes)")
    with open(path, "rb") as f:
        head = f.read(375)
        if len(head) < 227 or head[:4] != b"LASF":
            raise OysterflowError(f"{path}: not a LAS/LAZ file (no LASF signature or "
                                  f"shorter than a LAS header, {size} bytes)")
        major, minor = head[24], head[25]
        if major != 1 or minor > 4:
            raise OysterflowError(f"{path}: unsupported LAS version {major}.{minor}")
        header_size, offset, n_vlrs = struct.unpack_from("<HII", head, 94)
        fmt_byte, rec_len, legacy_count = struct.unpack_from("<BHI", head, 104)
        count = legacy_count
        n_evlrs, evlr_start = 0, 0
        if minor >= 4:
            if len(head) < 375 or header_size < 375:
                raise OysterflowError(f"{path}: LAS 1.4 header is truncated")
            evlr_start, n_evlrs, count = struct.unpack_from("<QIQ", head, 235)
            count = count or legacy_count
        if header_size < 227 or not header_size <= offset <= size:
            raise OysterflowError(
                f"{path}: corrupt header: header size {header_size}, point data offset "
                f"{offset}, file size {size}")
        if n_vlrs * _VLR_HEADER > offset - header_size:
            raise OysterflowError(
                f"{path}: corrupt header: it declares {n_vlrs} VLRs, but only "
                f"{offset - header_size} bytes lie before the point data")
        vlrs = _walk_vlrs(f, path, header_size, offset, n_vlrs)
        compressed = bool(fmt_byte & 0xC0) or ("laszip encoded", 22204) in vlrs
        point_format = fmt_byte & 0x3F
        end_of_points = evlr_start if n_evlrs and evlr_start else size
        if n_evlrs:
            _check_evlrs(f, path, evlr_start, n_evlrs, size)
        if compressed:
            _check_laz_points(f, path, vlrs, offset, count, end_of_points, rec_len)
        elif offset + count * rec_len > end_of_points:
            raise OysterflowError(
                f"{path}: truncated or garbage point count: the header declares {count} points "
                f"of {rec_len} bytes ({count * rec_len} bytes), but only "
                f"{end_of_points - offset} bytes follow the header")
    raw = struct.unpack_from("<6d", head, 179)
    mins = (raw[1], raw[3], raw[5])
    maxs = (raw[0], raw[2], raw[4])
    return CloudFile(path, f"{major}.{minor}", point_format, int(count), compressed,
                     ("copc", 1) in vlrs, mins, maxs)


def _walk_vlrs(f, path, header_size, offset, n_vlrs) -> dict:
    """Read the VLR headers; each must end before the point data starts."""
    vlrs, pos = {}, header_size
    for i in range(n_vlrs):
        f.seek(pos)
        raw = f.read(_VLR_HEADER)
        if len(raw) < _VLR_HEADER or pos + _VLR_HEADER > offset:
            raise OysterflowError(f"{path}: corrupt header: VLR {i + 1} of {n_vlrs} "
                                  "runs into the point data")
        user_id = raw[2:18].split(b"\0")[0].decode("ascii", "replace")
        record_id, length = struct.unpack_from("<HH", raw, 18)
        if pos + _VLR_HEADER + length > offset:
            raise OysterflowError(f"{path}: corrupt header: VLR {i + 1} ({user_id}) "
                                  "runs into the point data")
        vlrs[(user_id, record_id)] = (pos + _VLR_HEADER, length)
        pos += _VLR_HEADER + length
    return vlrs


def _check_evlrs(f, path, start, n_evlrs, size):
    if start > size or n_evlrs * _EVLR_HEADER > size - start:
        raise OysterflowError(f"{path}: corrupt header: {n_evlrs} extended VLRs at byte "
                              f"{start} do not fit in the file ({size} bytes)")
    pos = start
    for i in range(n_evlrs):
        f.seek(pos)
        raw = f.read(_EVLR_HEADER)
        if len(raw) < _EVLR_HEADER:
            raise OysterflowError(f"{path}: truncated: extended VLR {i + 1} is cut off")
        (length,) = struct.unpack_from("<Q", raw, 20)
        pos += _EVLR_HEADER + length
        if pos > size:
            raise OysterflowError(f"{path}: truncated: extended VLR {i + 1} is cut off")


def _check_laz_points(f, path, vlrs, offset, count, end, rec_len):
    """Compare the LAZ chunk table with the declared point count."""
    if ("laszip encoded", 22204) not in vlrs:
        raise OysterflowError(f"{path}: compressed point format but no laszip VLR")
    if count == 0:
        return
    vlr_pos, vlr_len = vlrs[("laszip encoded", 22204)]
    f.seek(vlr_pos)
    vlr = f.read(vlr_len)
    if len(vlr) < 34:
        raise OysterflowError(f"{path}: corrupt laszip VLR")
    (chunk_size,) = struct.unpack_from("<I", vlr, 12)
    f.seek(offset)
    raw = f.read(8)
    if len(raw) < 8:
        raise OysterflowError(f"{path}: truncated: no compressed point data")
    (table_at,) = struct.unpack("<q", raw)
    if table_at == -1:
        raise OysterflowError(f"{path}: LAZ file without a chunk table (its writer did not "
                              "finish); cannot verify it")
    if not offset + 8 <= table_at <= end - 8:
        raise OysterflowError(
            f"{path}: truncated or corrupt LAZ: the chunk table should be at byte {table_at}, "
            f"but the point data ends at byte {end}")
    f.seek(table_at)
    version, n_chunks = struct.unpack("<II", f.read(8))
    # Every chunk starts with one point stored whole: more chunks than that cannot fit
    # (and lazrs would allocate the table before finding out).
    if version != 0 or n_chunks > (table_at - offset - 8) // max(rec_len, 1):
        raise OysterflowError(f"{path}: corrupt LAZ chunk table ({n_chunks} chunks)")
    if chunk_size != 0xFFFFFFFF:
        if n_chunks != math.ceil(count / chunk_size):
            raise OysterflowError(
                f"{path}: truncated or garbage point count: the header declares {count} "
                f"points, but the chunk table holds {n_chunks} chunks of {chunk_size}")
        return
    import lazrs

    f.seek(offset)
    try:
        table = lazrs.read_chunk_table(f, lazrs.LazVlr(vlr))
    except Exception as exc:  # lazrs raises its own error types
        raise OysterflowError(f"{path}: corrupt LAZ chunk table: {exc}") from None
    declared = sum(int(c[0]) for c in table)
    if declared != count:
        raise OysterflowError(f"{path}: garbage point count: the header declares {count} "
                              f"points, the chunk table {declared}")


def read_crs(path):
    """The CRS a LAS/LAZ/COPC header declares (pyproj.CRS), or None."""
    import laspy

    try:
        with laspy.open(path) as f:
            return f.header.parse_crs()
    except Exception as exc:  # laspy and pyproj raise many types on bad VLRs
        raise OysterflowError(f"{path}: cannot parse the CRS in the header: {exc}") from None


def _units(crs):
    horizontal = {a.unit_name for a in crs.axis_info if a.direction in ("east", "north")}
    vertical = {a.unit_name for a in crs.axis_info if a.direction == "up"}
    return horizontal, vertical


def crs_transform(cloud_crs, outlines_crs, mode: str = "check", path=""):
    """Decide how the cloud's coordinates map into the outlines' CRS.

    Parameters
    ----------
    cloud_crs, outlines_crs : pyproj.CRS or None
    mode : {"check", "ignore", "transform"}
        ``check`` (default) refuses any difference, a geographic cloud CRS
        and any axis not in metres; ``ignore`` trusts that the cloud is in
        the outlines' CRS whatever its header says; ``transform`` reprojects
        with pyproj and converts feet to metres.
    path : str
        Named in messages.

    Returns
    -------
    CoordinateMap or None
        ``f(xyz) -> xyz`` to apply to each chunk, or None when nothing is to
        be done.

    Examples
    --------
    >>> crs_transform("EPSG:25833", "EPSG:25833") is None
    True
    """
    from pyproj import CRS, Transformer

    if mode not in CRS_MODES:
        raise OysterflowError(f"crs mode must be one of {CRS_MODES}, not {mode!r}")
    if mode == "ignore":
        return None
    cloud = CRS.from_user_input(cloud_crs) if cloud_crs is not None else None
    target = CRS.from_user_input(outlines_crs) if outlines_crs is not None else None
    hint = "(use crs mode 'ignore' to trust the coordinates as they are)"
    if cloud is None or target is None:
        if cloud is None and target is None:
            return None
        missing = "the point cloud" if cloud is None else "the outlines"
        raise OysterflowError(
            f"{path}: {missing} declare(s) no CRS while the other is "
            f"{(cloud or target).name}; cannot check they match {hint}")
    if mode == "check":
        if cloud.is_geographic:
            raise OysterflowError(f"{path}: the point cloud declares a geographic CRS "
                                  f"({cloud.name}); lengths need metres {hint}")
        horizontal, vertical = _units(cloud)
        if horizontal - {"metre"} or vertical - {"metre"}:
            raise OysterflowError(
                f"{path}: the point cloud's CRS ({cloud.name}) has units "
                f"{sorted(horizontal | vertical)}; oysterflow works in metres and never mixes "
                "units silently (use crs mode 'transform' to convert)")
        if not cloud.equals(target, ignore_axis_order=True) and not _same_horizontal(cloud,
                                                                                    target):
            raise OysterflowError(
                f"{path}: CRS mismatch: the point cloud is in {cloud.name}, the outlines in "
                f"{target.name} (use crs mode 'transform' to reproject, or 'ignore' to trust "
                "the coordinates as they are)")
        return None
    if cloud.is_geographic and cloud.equals(target):
        raise OysterflowError(f"{path}: geographic CRS {cloud.name}; cannot measure metres")
    horizontal_cloud = cloud.sub_crs_list[0] if cloud.is_compound else cloud
    _, vertical = _units(cloud)
    z_factor = 1.0
    for axis in cloud.axis_info:
        if axis.direction == "up":
            z_factor = axis.unit_conversion_factor
    if not vertical:  # no vertical axis: heights are in the horizontal unit
        z_factor = horizontal_cloud.axis_info[0].unit_conversion_factor
    return CoordinateMap(Transformer.from_crs(horizontal_cloud, target, always_xy=True),
                         z_factor)


class CoordinateMap:
    """Cloud coordinates -> outline coordinates (reprojection, feet -> metres)."""

    def __init__(self, transformer, z_factor: float):
        self.transformer, self.z_factor = transformer, z_factor

    def __call__(self, xyz: np.ndarray) -> np.ndarray:
        x, y = self.transformer.transform(xyz[:, 0], xyz[:, 1])
        return np.column_stack([x, y, xyz[:, 2] * self.z_factor])

    def bounds_in_cloud(self, bounds):
        """2D bounds in outline coordinates -> enclosing bounds in cloud coordinates."""
        from pyproj.enums import TransformDirection

        return self.transformer.transform_bounds(*bounds, direction=TransformDirection.INVERSE)


def _same_horizontal(cloud, target):
    """A compound cloud CRS matches when its horizontal part equals the target."""
    if cloud.is_compound:
        return cloud.sub_crs_list[0].equals(target, ignore_axis_order=True)
    return False


def check_cloud(paths, outlines_crs=None, crs_mode: str = "check"):
    """Check every file's header and CRS before any point is decoded.

    Returns
    -------
    files : list of CloudFile
    transforms : list of callable or None, one per file
    """
    files = [check_file(p) for p in expand_paths(paths)]
    transforms = [crs_transform(read_crs(f.path), outlines_crs, crs_mode, f.path) for f in files]
    return files, transforms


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


def _iter_laz(path, header, chunk_size: int, start: int, stop: int):
    """Records of points ``start .. stop - 1`` of a LAZ file, decoded one chunk ahead.

    The compressed bytes of a run of chunks are read with ``os.pread`` and
    decoded by ``lazrs.decompress_points_with_chunk_table`` (on all cores),
    which skips laspy's per-chunk overhead. lazrs holds the GIL while it
    decodes, so the caller's work overlaps the decoding of the next run only
    while it is inside numpy calls: decoding and routing the benchmark cloud
    took 3.3 s this way against 3.5-3.8 s in turn. Point formats 6-10 decode
    only X, Y and Z.
    """
    import os
    from concurrent.futures import ThreadPoolExecutor

    import lazrs

    vlr, points, sizes, first_byte = _laz_layout(path, header.point_count)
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


def _laz_layout(path, count: int):
    """The laszip VLR's data, each chunk's points and compressed bytes, and where
    the first chunk starts (the file has passed :func:`check_file`)."""
    import lazrs

    with open(path, "rb") as f:
        head = f.read(375)
        header_size, offset, n_vlrs = struct.unpack_from("<HII", head, 94)
        pos, length = _walk_vlrs(f, path, header_size, offset, n_vlrs)[("laszip encoded",
                                                                          22204)]
        f.seek(pos)
        vlr = f.read(length)
        f.seek(offset)
        table = np.array(lazrs.read_chunk_table(f, lazrs.LazVlr(vlr)), dtype=np.int64)
        first_byte = f.tell()
    points, sizes = table.reshape(-1, 2).T
    # A fixed-size table gives every chunk the nominal size; the last one holds the rest.
    points = np.minimum(points, np.maximum(count - np.r_[0, np.cumsum(points)[:-1]], 0))
    return vlr, points, sizes, first_byte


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


def progress(message: str) -> None:
    """One line of progress on stderr (commands report long work there)."""
    print(message, file=sys.stderr, flush=True)


class Throttled:
    """:func:`progress`, at most one line every ``interval`` seconds (picklable, so
    that worker processes can report too)."""

    def __init__(self, interval: float = 5.0):
        self.interval, self.last = interval, 0.0

    def __call__(self, message: str) -> None:
        now = time.monotonic()
        if now - self.last > self.interval:
            self.last = now
            progress(message)
