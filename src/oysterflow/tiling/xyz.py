"""The ``.xyz`` tile-points files of the streaming pass.

A file is a 64-byte header (magic ``OYSTXYZ3``, point count) followed by one
block per chunk of the pass (a 64-byte header, then the x, y and z columns:
raw LAS int32 values with their scales and offsets, or float64 for a
reprojected cloud), bit-identical to the decoded LAS coordinates whatever the
grid.
"""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np

from oysterflow.atomic import atomic_path
from oysterflow.errors import OysterflowError

MAGIC = b"OYSTXYZ3"
HEADER = 64
_BLOCK = struct.Struct("<2Q3d3d")  # points, raw int32 columns?, scales, offsets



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
    with atomic_path(path) as tmp:
        _write_header(tmp, len(xyz))
        with open(tmp, "ab") as f:
            _write_block(f, xyz.T)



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



def _join_parts(parts, count):
    """Append the blocks of ``parts[1:]`` to ``parts[0]`` and set its point count."""
    with open(parts[0], "ab") as out:
        for part in parts[1:]:
            with open(part, "rb") as f:
                f.seek(HEADER)
                shutil.copyfileobj(f, out, 16 << 20)
            part.unlink()
    _write_header(parts[0], count, update=True)
