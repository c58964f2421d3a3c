"""The CRS of a point cloud against the outlines': the ``points_crs`` policy.

The header's CRS (its WKT VLR, else laspy's GeoTIFF parsing) is compared with
the outlines' CRS before any point is decoded (:func:`check_cloud`):

* a cloud that declares no CRS is taken to be in the outlines' CRS, and the
  command says so once;
* the files of a multi-file cloud must agree on their CRS;
* a declared CRS goes by the mode: ``check`` refuses a mismatch, a
  geographic CRS or feet; ``transform`` reprojects with pyproj and converts
  heights to metres; ``ignore`` trusts the coordinates as they are.

Coordinates always end in metres, in the CRS of the outlines.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from oysterflow.errors import OysterflowError
from oysterflow.pointcloud.header import CloudFile, check_file
from oysterflow.progress import progress

CRS_MODES = ("check", "ignore", "transform")


def read_crs(path):
    """The CRS a LAS/LAZ/COPC header declares (pyproj.CRS), or None.

    Parameters
    ----------
    path : str, Path or CloudFile
        A :class:`CloudFile` is not read again.

    Examples
    --------
    >>> read_crs("/work/shared/realdata/pdal-noise-dirty.las") is None   # doctest: +SKIP
    True
    """
    info = path if isinstance(path, CloudFile) else check_file(path)
    if info.wkt:
        crs = _from_wkt(info.wkt)
        if crs is not None:
            return crs
    if info.evlrs:
        return _laspy_crs(info.path)
    if info.geotiff is None:
        return None
    if info.geotiff not in _GEOTIFF:
        _GEOTIFF[info.geotiff] = _laspy_crs(info.path)
    return _GEOTIFF[info.geotiff]


# GeoTIFF key VLR bytes -> CRS: one laspy parse per distinct set of keys.
_GEOTIFF: dict = {}


def _laspy_crs(path):
    import laspy

    try:
        with laspy.open(path) as f:
            return f.header.parse_crs()
    except Exception as exc:  # laspy and pyproj raise many types on bad VLRs
        raise OysterflowError(f"{path}: cannot parse the CRS in the header: {exc}") from None


@lru_cache(maxsize=64)
def _from_wkt(wkt: str):
    """One parse per distinct WKT (the files of a cloud usually share one)."""
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    try:
        return CRS.from_wkt(wkt)
    except CRSError:
        return None


def _units(crs):
    horizontal = {a.unit_name for a in crs.axis_info if a.direction in ("east", "north")}
    vertical = {a.unit_name for a in crs.axis_info if a.direction == "up"}
    return horizontal, vertical


def crs_transform(cloud_crs, outlines_crs, mode: str = "check", path=""):
    """Decide how the cloud's coordinates map into the outlines' CRS.

    Parameters
    ----------
    cloud_crs, outlines_crs : pyproj.CRS or None
        A cloud without a CRS is taken to be in the outlines' CRS (many TLS
        exports declare none); outlines without one cannot be checked.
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
    if cloud is None:  # taken to be the outlines' (check_cloud says so)
        return None
    if target is None:
        raise OysterflowError(
            f"{path}: the outlines declare no CRS while the point cloud is in {cloud.name}; "
            f"cannot check they match {hint}")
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


def cloud_crs(files, crss, points_crs: str = "check"):
    """The one CRS the files of a cloud declare (None: none declares any).

    Raises
    ------
    OysterflowError
        When the files disagree (one declaring none counts as disagreeing),
        unless ``points_crs`` is ``ignore``; the message names one file of each CRS.
    """
    groups: dict = {}
    for f, crs in zip(files, crss, strict=True):
        key = None if crs is None else crs.to_wkt()
        groups.setdefault(key, (crs, f.path))
    if len(groups) > 1 and points_crs != "ignore":
        shown = "; ".join(f"{path}: {'no CRS' if crs is None else crs.name}"
                          for crs, path in list(groups.values())[:4])
        raise OysterflowError(
            f"the {len(files)} point-cloud files disagree on their CRS ({shown}); the files "
            "of one cloud must share one CRS (use crs mode 'ignore' to trust the coordinates "
            "as they are)")
    return next(iter(groups.values()))[0] if groups else None


def check_cloud(paths, outlines_crs=None, points_crs: str = "check", report=progress):
    """Check every file's header and CRS before any point is decoded.

    Parameters
    ----------
    paths : path, glob or list of them
    outlines_crs : pyproj.CRS, str or None
    points_crs : {"check", "ignore", "transform"}
    report : callable
        Told once when the cloud declares no CRS and the outlines' is assumed.

    Returns
    -------
    files : list of CloudFile
    transforms : list of callable or None, one per file
    """
    from oysterflow.pointcloud.read import expand_paths

    files = [check_file(p) for p in expand_paths(paths)]
    crs = cloud_crs(files, [read_crs(f) for f in files], points_crs)
    if crs is None and outlines_crs is not None and points_crs != "ignore":
        report(f"the point cloud declares no CRS: taken to be the outlines' "
               f"({_name(outlines_crs)})")
    transform = crs_transform(crs, outlines_crs, points_crs, files[0].path)
    return files, [transform] * len(files)


def _name(crs) -> str:
    from pyproj import CRS

    return CRS.from_user_input(crs).name
