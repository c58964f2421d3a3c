"""LAS/LAZ/COPC point clouds: the header, the CRS policy and the readers.

* :mod:`~oysterflow.pointcloud.header`: the header parsed once at named
  offsets and checked against the file's size before laspy reads it;
* :mod:`~oysterflow.pointcloud.crs`: the cloud's CRS against the outlines'
  (``points_crs``: check, transform, ignore; a cloud without a CRS takes the
  outlines');
* :mod:`~oysterflow.pointcloud.read`: points in chunks or by bounds, metres.

Every name is importable from here, e.g. ``from oysterflow.pointcloud import
check_cloud, iter_chunks``.
"""

from oysterflow.pointcloud.crs import (
    CRS_MODES,
    CoordinateMap,
    check_cloud,
    cloud_crs,
    crs_transform,
    read_crs,
)
from oysterflow.pointcloud.header import CloudFile, check_file
from oysterflow.pointcloud.read import (
    DEFAULT_CHUNK,
    coordinates,
    expand_paths,
    iter_chunks,
    iter_records,
    read_copc_bounds,
)
from oysterflow.progress import Throttled, progress

__all__ = [
    "CRS_MODES",
    "DEFAULT_CHUNK",
    "CloudFile",
    "CoordinateMap",
    "Throttled",
    "check_cloud",
    "check_file",
    "cloud_crs",
    "coordinates",
    "crs_transform",
    "expand_paths",
    "iter_chunks",
    "iter_records",
    "progress",
    "read_copc_bounds",
    "read_crs",
]
