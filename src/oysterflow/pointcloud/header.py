"""The LAS/LAZ/COPC header, parsed once at named offsets and checked against the file.

Every file is checked *before* laspy touches it (:func:`check_file`): a
header whose VLR or point counts cannot fit in the file, a truncated point
block, a missing LAZ chunk table or an empty file is refused at once with a
message naming the file. laspy alone would try to read gigabytes or loop over
billions of VLRs. The result, a :class:`CloudFile`, also carries what the
readers and the CRS check need later (scales, offsets, the laszip and
projection VLRs), so no header is parsed twice.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

from oysterflow.errors import OysterflowError

# Byte offsets of the public header block (ASPRS LAS 1.4 R15, Table 3).
SIGNATURE = 0                    # 4s "LASF"
VERSION_MAJOR, VERSION_MINOR = 24, 25
HEADER_SIZE = 94                 # H header size, I offset to point data, I number of VLRs
POINT_FORMAT = 104               # B format (bits 6-7: compression), H record length, I count
SCALES = 131                     # 3d x, y, z scale
OFFSETS = 155                    # 3d x, y, z offset
BOUNDS = 179                     # 6d max x, min x, max y, min y, max z, min z
EVLR_START = 235                 # LAS 1.4: Q first EVLR, I number of EVLRs, Q point count
MIN_HEADER, HEADER_14 = 227, 375
VLR_HEADER, EVLR_HEADER = 54, 60
LASZIP_VLR = ("laszip encoded", 22204)
COPC_VLR = ("copc", 1)
PROJECTION = "LASF_Projection"
WKT_RECORD = 2112


@dataclass(frozen=True)
class CloudFile:
    """What the header check learnt about one point-cloud file.

    ``mins`` and ``maxs`` are the header's bounds (x, y, z) in the file's own
    CRS; ``wkt`` is the text of its WKT projection VLR (None without one),
    ``geotiff`` the bytes of its GeoTIFF key VLRs (None without any) and
    ``evlrs`` whether it has extended VLRs (which may hold a CRS too).
    """

    path: Path
    version: str
    point_format: int
    point_count: int
    compressed: bool
    copc: bool
    mins: tuple
    maxs: tuple
    wkt: str | None = None
    geotiff: bytes | None = None
    evlrs: bool = False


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
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise OysterflowError(f"{path}: cannot read the point-cloud file: {exc.strerror}") from None
    if size == 0:
        raise OysterflowError(f"{path}: empty file (0 bytes)")
    with open(path, "rb") as f:
        head = f.read(HEADER_14)
        if len(head) < MIN_HEADER or head[SIGNATURE:SIGNATURE + 4] != b"LASF":
            raise OysterflowError(f"{path}: not a LAS/LAZ file (no LASF signature or "
                                  f"shorter than a LAS header, {size} bytes)")
        major, minor = head[VERSION_MAJOR], head[VERSION_MINOR]
        if major != 1 or minor > 4:
            raise OysterflowError(f"{path}: unsupported LAS version {major}.{minor}")
        header_size, offset, n_vlrs = struct.unpack_from("<HII", head, HEADER_SIZE)
        fmt_byte, rec_len, count = struct.unpack_from("<BHI", head, POINT_FORMAT)
        n_evlrs, evlr_start = 0, 0
        if minor >= 4:
            if len(head) < HEADER_14 or header_size < HEADER_14:
                raise OysterflowError(f"{path}: LAS 1.4 header is truncated")
            evlr_start, n_evlrs, count_14 = struct.unpack_from("<QIQ", head, EVLR_START)
            count = count_14 or count
        if header_size < MIN_HEADER or not header_size <= offset <= size:
            raise OysterflowError(
                f"{path}: corrupt header: header size {header_size}, point data offset "
                f"{offset}, file size {size}")
        if n_vlrs * VLR_HEADER > offset - header_size:
            raise OysterflowError(
                f"{path}: corrupt header: it declares {n_vlrs} VLRs, but only "
                f"{offset - header_size} bytes lie before the point data")
        vlrs = walk_vlrs(f, path, header_size, offset, n_vlrs)
        compressed = bool(fmt_byte & 0xC0) or LASZIP_VLR in vlrs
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
        wkt = _read_vlr(f, vlrs, (PROJECTION, WKT_RECORD))
        geotiff = b"".join(_read_vlr(f, vlrs, key) for key in sorted(vlrs)
                           if key[0] == PROJECTION and key[1] != WKT_RECORD)
    raw = struct.unpack_from("<6d", head, BOUNDS)
    return CloudFile(path, f"{major}.{minor}", fmt_byte & 0x3F, int(count), compressed,
                     COPC_VLR in vlrs, (raw[1], raw[3], raw[5]), (raw[0], raw[2], raw[4]),
                     None if wkt is None else wkt.decode("utf-8", "replace").strip("\0 \n"),
                     geotiff or None, bool(n_evlrs))


def walk_vlrs(f, path, header_size: int, offset: int, n_vlrs: int) -> dict:
    """``(user_id, record_id) -> (position of the data, length)`` of every VLR; each
    must end before the point data starts."""
    vlrs, pos = {}, header_size
    for i in range(n_vlrs):
        f.seek(pos)
        raw = f.read(VLR_HEADER)
        if len(raw) < VLR_HEADER or pos + VLR_HEADER > offset:
            raise OysterflowError(f"{path}: corrupt header: VLR {i + 1} of {n_vlrs} "
                                  "runs into the point data")
        user_id = raw[2:18].split(b"\0")[0].decode("ascii", "replace")
        record_id, length = struct.unpack_from("<HH", raw, 18)
        if pos + VLR_HEADER + length > offset:
            raise OysterflowError(f"{path}: corrupt header: VLR {i + 1} ({user_id}) "
                                  "runs into the point data")
        vlrs[(user_id, record_id)] = (pos + VLR_HEADER, length)
        pos += VLR_HEADER + length
    return vlrs


def _read_vlr(f, vlrs, key) -> bytes | None:
    if key not in vlrs:
        return None
    pos, length = vlrs[key]
    f.seek(pos)
    return f.read(length)


def _check_evlrs(f, path, start, n_evlrs, size):
    if start > size or n_evlrs * EVLR_HEADER > size - start:
        raise OysterflowError(f"{path}: corrupt header: {n_evlrs} extended VLRs at byte "
                              f"{start} do not fit in the file ({size} bytes)")
    pos = start
    for i in range(n_evlrs):
        f.seek(pos)
        raw = f.read(EVLR_HEADER)
        if len(raw) < EVLR_HEADER:
            raise OysterflowError(f"{path}: truncated: extended VLR {i + 1} is cut off")
        (length,) = struct.unpack_from("<Q", raw, 20)
        pos += EVLR_HEADER + length
        if pos > size:
            raise OysterflowError(f"{path}: truncated: extended VLR {i + 1} is cut off")


def _check_laz_points(f, path, vlrs, offset, count, end, rec_len):
    """Compare the LAZ chunk table with the declared point count."""
    if LASZIP_VLR not in vlrs:
        raise OysterflowError(f"{path}: compressed point format but no laszip VLR")
    if count == 0:
        return
    vlr = _read_vlr(f, vlrs, LASZIP_VLR)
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


def laz_layout(path, count: int):
    """The laszip VLR's data, the chunk table as ``(points, bytes)`` pairs and the
    byte where the first chunk starts, for a file that passed :func:`check_file`."""
    import lazrs

    with open(path, "rb") as f:
        head = f.read(HEADER_14)
        header_size, offset, n_vlrs = struct.unpack_from("<HII", head, HEADER_SIZE)
        vlr = _read_vlr(f, walk_vlrs(f, path, header_size, offset, n_vlrs), LASZIP_VLR)
        f.seek(offset)
        table = lazrs.read_chunk_table(f, lazrs.LazVlr(vlr))
        return vlr, table, f.tell()
