"""Helpers shared by the test modules (``from conftest import ...``): LAS/LAZ files,
points, the real data folder and the length of a 3D line."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import laspy
import numpy as np
import shapely

# ../shared/realdata beside the repository; OYSTERFLOW_REALDATA names another place
# (a git worktree elsewhere).
REALDATA = Path(os.environ.get("OYSTERFLOW_REALDATA",
                               Path(__file__).resolve().parents[2] / "shared" / "realdata"))


def write_las(path, xyz, crs=None, version="1.2", point_format=0, scale=1e-4):
    """Write points as LAS or LAZ (by suffix) with an optional CRS."""
    header = laspy.LasHeader(point_format=point_format, version=version)
    header.scales = np.full(3, scale)
    header.offsets = np.floor(np.asarray(xyz).min(axis=0))
    if crs is not None:
        from pyproj import CRS

        header.add_crs(CRS.from_user_input(crs))
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.write(str(path))
    return Path(path)


def plane_points(n=20000, seed=0, x0=500000.0, y0=5300000.0, size=1.0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, size, (n, 2))
    z = 180 + 0.1 * xy[:, 0]
    return np.c_[xy[:, 0] + x0, xy[:, 1] + y0, z]


def patch_header(path, fmt, offset, value):
    """Overwrite one header field in place (to make garbage headers)."""
    with open(path, "r+b") as f:
        f.seek(offset)
        f.write(struct.pack(fmt, value))


def length_3d(line):
    """Length of a LineString Z, m (the sum of its 3D segments)."""
    xyz = shapely.get_coordinates(line, include_z=True)
    return float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())
