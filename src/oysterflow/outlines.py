"""Reading and validating hand-drawn shell outlines.

Outlines come from any vector file that pyogrio (GDAL) reads: GeoPackage,
Shapefile, GeoJSON, FlatGeobuf, GeoParquet. Coordinates must be in a
projected CRS with metre units; every length oysterflow reports is in metres.

Layer-level problems (no such layer, no id field, duplicate or missing ids, a
layer of points or lines, a geographic or non-metre CRS) raise
:class:`~oysterflow.errors.OysterflowError` before any work is done.
Feature-level problems never stop a run: each feature gets a ``status``
(``ok`` or ``failed:<reason>``) and a comma-separated list of ``flags``
(``repaired``, ``multipart``, ``holes``) describing what was done to it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely

from oysterflow.errors import OysterflowError

ID_CANDIDATES = ("shell_id", "id", "fid")
# Below this isoperimetric quotient (4*pi*A/P^2; a circle is 1, a 10:1 ellipse
# about 0.3) an outline is a sliver, not a shell.
MIN_COMPACTNESS = 0.01
# make_valid may split a polygon; the repair is safe only if one part keeps this
# share of the area (a bow-tie splits into halves and is refused).
SAFE_REPAIR_SHARE = 0.9


@dataclass
class Outlines:
    """Validated outlines, one entry per input feature, in input order.

    Attributes
    ----------
    ids : ndarray
        Shell ids (int or str), unique.
    polygons : ndarray of shapely.Polygon or None
        Cleaned single-part polygons without holes; None where ``status`` failed.
    status : ndarray of str
        ``"ok"`` or ``"failed:<reason>"``.
    flags : ndarray of str
        Comma-separated repairs applied (empty when none).
    attributes : dict of str -> ndarray
        Extra fields asked for with ``keep_fields``.
    crs : pyproj.CRS or None
    """

    ids: np.ndarray
    polygons: np.ndarray
    status: np.ndarray
    flags: np.ndarray
    attributes: dict = field(default_factory=dict)
    crs: object = None
    id_field: str = "shell_id"

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def ok(self) -> np.ndarray:
        return self.status == "ok"


def check_crs(crs, what: str = "outlines"):
    """Return a pyproj CRS (or None), refusing geographic and non-metre CRSs."""
    if crs is None:
        return None
    from pyproj import CRS

    crs = CRS.from_user_input(crs)
    if crs.is_geographic:
        raise OysterflowError(
            f"the {what} are in a geographic CRS ({crs.name}); oysterflow measures lengths in "
            "metres and needs a projected CRS (e.g. UTM or a national grid). Reproject first, "
            "e.g. `ogr2ogr -t_srs EPSG:32633 out.gpkg in.gpkg`."
        )
    units = {axis.unit_name for axis in crs.axis_info if axis.direction in ("east", "north")}
    if units and units != {"metre"}:
        raise OysterflowError(
            f"the {what}' CRS ({crs.name}) has units {sorted(units)}; oysterflow needs metres. "
            "Reproject to a metric CRS first."
        )
    return crs


def read_outlines(path, layer=None, id_field: str | None = None, keep_fields=(),
                  bbox=None, ids=None) -> Outlines:
    """Read and validate the shell outlines of a vector file.

    Parameters
    ----------
    path : str or Path
        Any vector file pyogrio reads.
    layer : str or int, optional
        Layer name or index; the first layer by default.
    id_field : str, optional
        Field holding the shell id; auto-detected as ``shell_id``, ``id`` or
        ``fid`` (a field, or the GeoPackage feature id) when not given.
    keep_fields : sequence of str or "all"
        Further fields to carry through (e.g. the overlap level); ``"all"``
        keeps every field but the id.
    bbox : (xmin, ymin, xmax, ymax), optional
        Read only the outlines whose envelope meets this box (a spatial-index
        query where the format has one, e.g. GeoPackage).
    ids : sequence, optional
        Read only the outlines of these ids (matched by value), in the file's
        order; the ids of the whole file are still checked. Each outline is
        validated alone, so it is the same as in a read of the whole file.

    Returns
    -------
    Outlines
    """
    features = read_outline_features(path, layer, id_field, keep_fields, bbox=bbox, ids=ids)
    return validated(features, slice(None))


def read_outline_features(path, layer=None, id_field: str | None = None, keep_fields=(),
                          bbox=None, crs_checked=True, ids=None) -> dict:
    """The features of an outline file, checked at the layer level (ids, fields,
    CRS, a polygon layer) but not yet parsed nor validated: ``geometry`` holds
    WKB where the layer declares polygons. :func:`validated` turns any range of
    them into :class:`Outlines`, so that reading can share the threads of the
    work that follows (shapely's WKB parser holds the GIL, its validity test
    does not).

    Parameters and errors are those of :func:`read_outlines`; with
    ``crs_checked=False``, ``crs`` is the layer's CRS as the file gives it,
    to be passed to :func:`check_crs` by the caller (which imports pyproj:
    the caller may do so while other work runs).

    Returns
    -------
    dict
        As :func:`read_features`, and ``wkb`` (bool): whether ``geometry``
        still holds WKB.
    """
    features = read_features(path, layer, id_field, keep_fields, bbox=bbox, parse=False,
                             crs_checked=crs_checked, ids=ids)
    if features["wkb"] and "polygon" not in (features["meta"].get("geometry_type") or "").lower():
        features["geometry"], features["wkb"] = from_wkb(features["geometry"]), False
    if not features["wkb"] and (ids is None or len(features["ids"])):
        # (of the outlines read: none asked for, none to check)
        _check_polygonal_layer(features["meta"], features["geometry"], path)
    return features


def validated(features, rows) -> Outlines:
    """The :class:`Outlines` of ``features`` (:func:`read_outline_features`) at
    ``rows`` (an index or slice): parsed and validated (:func:`validate`) feature
    by feature, so that any split into ranges gives the same outlines."""
    geometry = features["geometry"][rows]
    polygons, status, flags = validate(polygons_from_wkb(geometry) if features["wkb"]
                                       else geometry)
    return Outlines(
        ids=features["ids"][rows],
        polygons=polygons,
        status=status,
        flags=flags,
        attributes={k: v[rows] for k, v in features["attributes"].items()},
        crs=features["crs"],
        id_field=features["id_field"],
    )


# ISO WKB of a 2D polygon of one ring: byte order 1 (little-endian), type 3,
# one ring, its point count, then the points as pairs of float64
_WKB_HEADER = 13


def polygons_from_wkb(wkb):
    """``shapely.from_wkb(wkb)``, for an array of WKB items (None allowed),
    with the common case taken apart by numpy: the points of 2D single-ring
    polygons (little-endian, closed) are cut from their WKB and the polygons
    built by :func:`shapely.from_ragged_array`, which runs without Python's
    lock (shapely's WKB reader holds it: reading would then not share the
    threads). Any other item goes to :func:`from_wkb`. Both give the same
    geometries, coordinate for coordinate.

    Examples
    --------
    >>> ring = shapely.Polygon([(0, 0), (2, 0), (2, 1), (0, 0)])
    >>> wkb = np.array([shapely.to_wkb(ring), None], dtype=object)
    >>> polygons_from_wkb(wkb)[0].area, polygons_from_wkb(wkb)[1]
    (1.0, None)
    """
    wkb = np.asarray(wkb, dtype=object)
    items = wkb.tolist()
    sizes = np.fromiter((len(w) if isinstance(w, bytes) else 0 for w in items), np.int64,
                        len(items))
    whole = sizes >= _WKB_HEADER + 16
    head = np.frombuffer(b"".join([w[:_WKB_HEADER] for w, ok in zip(items, whole.tolist(),
                                                                     strict=True) if ok]),
                         np.uint8).reshape(-1, _WKB_HEADER)
    kind, n_rings, n_points = head[:, 1:].copy().view("<u4").T
    simple = np.zeros(len(items), dtype=bool)
    simple[whole] = ((head[:, 0] == 1) & (kind == 3) & (n_rings == 1)
                     & (sizes[whole] == _WKB_HEADER + 16 * n_points.astype(np.int64)))
    rows = np.flatnonzero(simple)
    counts = (sizes[rows] - _WKB_HEADER) // 16
    xy = (np.concatenate([np.frombuffer(items[i], "<f8", offset=_WKB_HEADER)
                          for i in rows.tolist()]) if len(rows) else np.zeros(0)).reshape(-1, 2)
    ends = np.cumsum(counts)
    # from_ragged_array would close an open ring and refuse a short one:
    # those go to from_wkb, and with them a ring whose first point is NaN
    closed = (xy[ends - counts] == xy[ends - 1]).all(axis=1) & (counts >= 4)
    if not closed.all():
        xy = xy[np.repeat(closed, counts)]
        rows, counts = rows[closed], counts[closed]
    out = np.empty(len(items), dtype=object)
    if len(rows):
        out[rows] = shapely.from_ragged_array(shapely.GeometryType.POLYGON, xy,
                                              (np.r_[0, np.cumsum(counts)],
                                               np.arange(len(rows) + 1)))
    rest = np.ones(len(items), dtype=bool)
    rest[rows] = False
    out[rest] = from_wkb(wkb[rest])
    return out


def from_wkb(wkb):
    """:func:`shapely.from_wkb`, closing a ring whose last point is not its
    first, as GDAL reads such a ring (with the warning "Non closed ring
    detected"); the outline is then validated like any other.

    Examples
    --------
    >>> open_ring = bytes.fromhex("01030000000100000003000000") + np.array(
    ...     [0, 0, 2, 0, 2, 1], dtype="<f8").tobytes()
    >>> from_wkb([open_ring])[0].area
    1.0
    """
    return shapely.from_wkb(wkb, on_invalid="fix")


def read_features(path, layer=None, id_field=None, keep_fields=(), what="outlines", bbox=None,
                  parse=True, crs_checked=True, geometry=True, ids=None):
    """Read the features of a vector file with their ids, checked for
    uniqueness, the fields asked for and the (metric) CRS.

    With ``geometry=False`` no geometry is read (``geometry`` is None): the
    ids and fields of a file cost a fraction of its polygons. With ``ids``
    (matched by value, :func:`oysterflow.evaluate.match`), only the features
    of these ids are returned, in the file's order; the ids of the whole file
    are read and checked first.

    Returns
    -------
    dict
        ``ids``, ``id_field``, ``geometry`` (shapely array; with
        ``parse=False``, WKB where the file is read by GDAL), ``wkb``
        (whether it is WKB), ``attributes``, ``crs`` (checked by
        :func:`check_crs`; with ``crs_checked=False``, as the file gives it)
        and ``meta`` (pyogrio's layer description).
    """
    path = Path(path)
    if not path.exists():
        raise OysterflowError(f"{what} file not found: {path}")
    # with ids, GDAL reads the features asked for again, by feature id; a
    # GeoParquet file is read whole, once
    whole = geometry and (ids is None or _is_geoparquet(path))
    meta, fids, shapes, field_data, wkb = _read_features(path, layer, what, bbox,
                                                         geometry=whole)
    fields = list(meta["fields"])
    values = dict(zip(fields, field_data, strict=True))
    feature_ids, id_name = _ids(values, fids, meta, id_field, path)
    _check_unique(feature_ids, id_name, path)
    if isinstance(keep_fields, str) and keep_fields == "all":
        keep_fields = [f for f in fields if f != id_name]
    missing = [f for f in keep_fields if f not in values]
    if missing:
        raise OysterflowError(f"{path} has no field(s) {missing}; its fields are {fields}")
    if ids is not None:
        from oysterflow.evaluate import match

        rows = np.flatnonzero(match(feature_ids, np.asarray(ids)) >= 0)
        feature_ids, values = feature_ids[rows], {f: np.asarray(v)[rows] for f, v in values.items()}
        if geometry:
            shapes, wkb = (shapes[rows], wkb) if whole else _read_rows(path, layer, fids, rows)
    if wkb and parse:
        shapes, wkb = from_wkb(shapes), False
    return {
        "ids": feature_ids,
        "id_field": id_name,
        "geometry": shapes,
        "wkb": wkb,
        "attributes": {f: np.asarray(values[f]) for f in keep_fields},
        "crs": check_crs(meta["crs"], what) if crs_checked else meta["crs"],
        "meta": meta,
    }


def _is_geoparquet(path) -> bool:
    return path.suffix.lower() in (".parquet", ".geoparquet")


def _read_features(path, layer, what, bbox=None, geometry=True):
    """(meta, fids, geometry, field_data, wkb), as pyogrio.raw.read returns
    them (geometry as WKB, ``wkb`` True; None without ``geometry``), or
    GeoParquet's, parsed.

    GeoParquet is read with pyarrow: GDAL builds without the Parquet driver
    (such as pyogrio's wheels) are common.
    """
    if _is_geoparquet(path):
        from oysterflow import geoparquet

        table, shapes, crs = geoparquet.read(path, read_geometry=geometry or bbox is not None)
        meta = {"fields": table.column_names, "crs": crs, "fid_column": None,
                "geometry_type": None}
        columns = [table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names]
        if bbox is not None:
            near = shapely.intersects(shapely.envelope(shapes), shapely.box(*bbox))
            shapes, columns = shapes[near], [c[near] for c in columns]
        return meta, None, shapes if geometry else None, columns, False
    import pyogrio
    try:
        meta, fids, wkb, field_data = pyogrio.raw.read(
            path, layer=layer, return_fids=True, bbox=None if bbox is None else tuple(bbox),
            read_geometry=geometry)
    except pyogrio.errors.DataLayerError as exc:
        raise OysterflowError(f"cannot read layer {layer!r} of {path}: {exc}") from None
    except pyogrio.errors.DataSourceError as exc:
        raise OysterflowError(f"cannot read {what} from {path}: {exc}") from None
    return meta, fids, wkb, field_data, geometry


def _read_rows(path, layer, fids, rows):
    """The geometry of the features at ``rows`` of a first read by GDAL that gave
    ``fids``: ``(geometry, wkb)``, WKB read by feature id."""
    import pyogrio

    if not len(rows):
        return np.empty(0, dtype=object), True
    _, got, wkb, _ = pyogrio.raw.read(path, layer=layer, fids=fids[rows], columns=[],
                                      return_fids=True)
    # GDAL gives the features in the order asked, or in its own: put them in ours
    order = np.argsort(got, kind="stable")[np.searchsorted(np.sort(got), fids[rows])]
    return np.asarray(wkb, dtype=object)[order], True


def _ids(values, fids, meta, id_field, path):
    if id_field is not None:
        if id_field in values:
            return np.asarray(values[id_field]), id_field
        if id_field == "fid" and fids is not None:
            return np.asarray(fids), "fid"
        raise OysterflowError(
            f"{path} has no id field {id_field!r}; its fields are {list(values)}"
        )
    for name in ID_CANDIDATES:
        if name in values:
            return np.asarray(values[name]), name
    if meta.get("fid_column") and fids is not None:
        return np.asarray(fids), "fid"
    raise OysterflowError(
        f"{path} has none of the id fields {list(ID_CANDIDATES)}; name one with --id-field "
        f"(its fields are {list(values)})"
    )


def _check_unique(ids, id_name, path):
    if ids.dtype == object or ids.dtype.kind in "fU":
        nulls = [i for i, v in enumerate(ids) if v is None or v != v or v == ""]
        if nulls:
            raise OysterflowError(
                f"{path}: {len(nulls)} feature(s) have no {id_name!r} (rows {nulls[:10]})"
            )
    uniq, counts = np.unique(ids.astype(str), return_counts=True)
    dup = uniq[counts > 1]
    if len(dup):
        shown = ", ".join(map(str, dup[:20])) + (" ..." if len(dup) > 20 else "")
        raise OysterflowError(
            f"{path}: duplicate {id_name!r} values ({len(dup)}): {shown}. "
            "Each outline needs its own id."
        )


def _check_polygonal_layer(meta, geoms, path):
    declared = (meta.get("geometry_type") or "").lower()
    if "polygon" in declared:
        return
    present = geoms[~shapely.is_missing(geoms)]
    kinds = set(shapely.get_type_id(present).tolist())
    polygonal = {shapely.GeometryType.POLYGON, shapely.GeometryType.MULTIPOLYGON}
    if not present.size or not kinds & polygonal:
        raise OysterflowError(
            f"{path} holds {meta.get('geometry_type') or 'no'} geometries, not polygons; "
            "shell outlines must be polygons"
        )


def validate(geoms):
    """Clean polygons feature by feature.

    Parameters
    ----------
    geoms : ndarray of shapely geometries (None allowed)

    Returns
    -------
    polygons : ndarray of Polygon or None
    status : ndarray of str
    flags : ndarray of str

    Examples
    --------
    >>> import shapely
    >>> bowtie = shapely.Polygon([(0, 0), (1, 1), (1, 0), (0, 1)])
    >>> validate(np.array([bowtie]))[1]
    array(['failed:self_intersection'], dtype=object)
    """
    geoms = np.asarray(geoms, dtype=object)
    polygons = np.empty(len(geoms), dtype=object)
    status = np.full(len(geoms), "ok", dtype=object)
    flags = np.full(len(geoms), "", dtype=object)
    # The common case (a valid polygon without holes) is handled vectorised;
    # only the rest goes through the feature-by-feature repair.
    simple = (
        (shapely.get_type_id(geoms) == shapely.GeometryType.POLYGON)
        & ~shapely.is_empty(geoms)
        & shapely.is_valid(geoms)  # NaN coordinates are invalid too
        & (shapely.get_num_interior_rings(geoms) == 0)
    )
    polygons[simple] = geoms[simple]
    for i in np.flatnonzero(~simple):
        polygons[i], status[i], flags[i] = _repair(geoms[i])
    todo = status == "ok"
    polygons[todo], status[todo] = _check_shape(polygons[todo])
    polygons[status != "ok"] = None
    return polygons, status, flags


def _has_nan(geoms):
    coords, index = shapely.get_coordinates(geoms, return_index=True)
    nan = np.zeros(len(geoms), dtype=bool)
    nan[index[np.isnan(coords).any(axis=1)]] = True
    return nan


def _repair(geom):
    """Repair one non-simple feature; return (polygon, status, flags)."""
    if geom is None or geom.is_empty:
        return None, "failed:empty_geometry", ""
    if _has_nan(np.array([geom]))[0]:
        return None, "failed:nan_coordinates", ""
    if geom.geom_type not in ("Polygon", "MultiPolygon"):
        return None, f"failed:not_polygon({geom.geom_type})", ""
    flags = []
    if not geom.is_valid:
        repaired = shapely.make_valid(geom)
        part = _largest_polygon(repaired)
        if part is None or part.area < SAFE_REPAIR_SHARE * max(repaired.area, 1e-300):
            return None, "failed:self_intersection", ""
        geom = part
        flags.append("repaired")
    if geom.geom_type == "MultiPolygon":
        geom = _largest_polygon(geom)
        flags.append("multipart")
    if len(geom.interiors):
        geom = shapely.Polygon(geom.exterior)
        flags.append("holes")
    return geom, "ok", ",".join(flags)


def _check_shape(polygons):
    """Refuse outlines too small or too thin to hold a central line."""
    status = np.full(len(polygons), "ok", dtype=object)
    n_vertices = shapely.get_num_coordinates(polygons) - 1
    few = n_vertices < 8  # only small rings can fall below 4 distinct vertices
    n_vertices[few] = shapely.get_num_coordinates(shapely.remove_repeated_points(
        polygons[few])) - 1
    area = shapely.area(polygons)
    status[4 * np.pi * area < MIN_COMPACTNESS * shapely.length(polygons) ** 2] = "failed:sliver"
    status[n_vertices < 4] = "failed:too_few_vertices"
    return polygons, status


def _largest_polygon(geom):
    parts = [p for p in shapely.get_parts(geom) if p.geom_type == "Polygon" and p.area > 0]
    if not parts:
        return None
    return max(parts, key=lambda p: p.area)


def write_vector(path, geometries, fields: dict, crs=None, layer=None) -> None:
    """Write geometries and attribute columns to any vector format GDAL writes
    (by extension: .gpkg, .shp, .geojson, .fgb, ...)."""
    geometries = np.asarray(geometries, dtype=object)
    kinds = {g.geom_type for g in geometries if g is not None}
    geometry_type = kinds.pop() if len(kinds) == 1 else "Unknown"
    crs_wkt = None
    if crs is not None:
        from pyproj import CRS

        crs_wkt = CRS.from_user_input(crs).to_wkt()
    import pyogrio

    pyogrio.raw.write(
        str(path),
        geometry=shapely.to_wkb(geometries),
        field_data=[np.asarray(v) for v in fields.values()],
        fields=list(fields),
        crs=crs_wkt,
        geometry_type=geometry_type,
        layer=layer,
    )
