"""A tile's points, from any source: the point store, a ``.xyz`` file or the cloud."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oysterflow.tiling.xyz import read_points


def load_tile_points(points, bounds, outlines_crs=None, points_crs: str = "check",
                     chunk_size: int = 2_000_000, router=None) -> np.ndarray:
    """A tile's points, from a ``.xyz`` tile-points file or from the cloud itself.

    Parameters
    ----------
    points : str or list of str
        One ``.xyz`` file written by :func:`write_tile_points`, the ``.cells``
        parts of a point store (:mod:`oysterflow.tiling.store`), or LAS/LAZ/COPC
        files (paths or globs). COPC files are read by ``bounds`` only; LAS
        and LAZ files whose header extent misses the bounds are skipped, the
        others streamed and filtered.
    bounds : (xmin, ymin, xmax, ymax)
        The tile's halo bounds in the outlines' CRS, m.
    outlines_crs, points_crs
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
        from oysterflow.tiling import store

        return store.read_bounds(items, bounds, outlines_crs, points_crs, router)
    files, transforms = pointcloud.check_cloud(items, outlines_crs, points_crs)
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


def cloud_density(points, outlines_crs=None, points_crs: str = "check") -> float | None:
    """Points per m² of the cloud behind ``points``, the same for every tile.

    The densest cloud file's header count over its extent
    (:func:`oysterflow.tiling.points_density`), for cloud files and for the
    parts of a point store alike (each part names its cloud file), so that a
    shell's thinned bed points do not depend on the tile it falls in. None
    for a ``.xyz`` file, for a cloud reprojected to the outlines' CRS (its
    header extent is in other units), for a header without an extent and
    for a store whose cloud files are gone: the bed fit then estimates the
    density from the tile's own points.

    Examples
    --------
    >>> cloud_density(["tile.xyz"]) is None
    True
    """
    from oysterflow import pointcloud
    from oysterflow.errors import OysterflowError
    from oysterflow.tiling.grid import points_density

    items = [points] if isinstance(points, str | Path) else list(points)
    if not items or any(str(p).endswith(".xyz") for p in items):
        return None
    if all(str(p).endswith(".cells") for p in items):
        from oysterflow.tiling import store

        items = sorted({store.read_part_table(p)[0]["source"] for p in items})
    try:
        files, transforms = pointcloud.check_cloud(items, outlines_crs, points_crs,
                                                   report=lambda message: None)
        if any(t is not None for t in transforms):
            return None
        return points_density([f.path for f in files])
    except OysterflowError:  # e.g. a store whose cloud files are gone
        return None
