"""GeoParquet 1.1 reading and writing (WKB geometry, PROJJSON CRS).

Files written here are read as geometry by geopandas, DuckDB (spatial) and
GDAL 3.9+. Writes are atomic: a temporary file is renamed into place, so a
killed job never leaves a half-written table behind.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import shapely

from oysterflow.atomic import atomic_path
from oysterflow.errors import OysterflowError

GEO_KEY = b"geo"


def crs_to_projjson(crs):
    """Return the CRS as a PROJJSON dict, or None when it is unknown.

    ``crs`` may be None, a :class:`pyproj.CRS`, or anything
    :meth:`pyproj.CRS.from_user_input` takes (WKT, ``"EPSG:25833"``, PROJJSON).
    """
    if crs is None:
        return None
    from pyproj import CRS

    return json.loads(CRS.from_user_input(crs).to_json())


def _geometry_types(geoms) -> list[str]:
    names = {
        shapely.GeometryType.POINT: "Point",
        shapely.GeometryType.LINESTRING: "LineString",
        shapely.GeometryType.POLYGON: "Polygon",
        shapely.GeometryType.MULTIPOINT: "MultiPoint",
        shapely.GeometryType.MULTILINESTRING: "MultiLineString",
        shapely.GeometryType.MULTIPOLYGON: "MultiPolygon",
        shapely.GeometryType.GEOMETRYCOLLECTION: "GeometryCollection",
    }
    present = geoms[~shapely.is_missing(geoms)]
    # a count of the 16 codes, not np.unique: that imports numpy.ma, at the
    # end of every job and for nothing else
    kinds = np.flatnonzero(np.bincount(shapely.get_type_id(present) * 2 + shapely.has_z(present),
                                       minlength=16))
    return sorted(names[k // 2] + (" Z" if k % 2 else "") for k in kinds.tolist())


def write(path, columns: dict, geometry, crs=None, geometry_column: str = "geometry",
          wkb=None) -> None:
    """Write a GeoParquet 1.1 file.

    Parameters
    ----------
    path : str or Path
        Output file; its parent folder is created.
    columns : dict of str -> array-like
        Attribute columns, all of the same length as ``geometry``.
    geometry : array of shapely geometries (None for missing)
    crs : optional
        Anything pyproj understands; None writes an explicit unknown CRS.
    wkb : array of bytes, optional
        ``shapely.to_wkb(geometry, flavor="iso")``, where the caller made it
        already (on threads of its own: shapely's WKB writer holds the GIL).
    """
    geometry = np.asarray(geometry, dtype=object)
    arrays = {name: arrow_column(values) for name, values in columns.items()}
    if wkb is None:
        wkb = shapely.to_wkb(geometry, flavor="iso")
    arrays[geometry_column] = _variable_width(np.asarray(wkb, dtype=object).tolist(), binary=True)
    table = pa.table(arrays)
    present = geometry[~shapely.is_missing(geometry)]
    column_meta = {
        "encoding": "WKB",
        "geometry_types": _geometry_types(geometry),
        "crs": crs_to_projjson(crs),
    }
    if len(present) and not shapely.is_empty(present).all():
        column_meta["bbox"] = [float(v) for v in shapely.total_bounds(present)]
    geo = {"version": "1.1.0", "primary_column": geometry_column,
           "columns": {geometry_column: column_meta}}
    table = table.replace_schema_metadata({GEO_KEY: json.dumps(geo).encode()})
    write_table(path, table)


def write_table(path, table: pa.Table) -> None:
    """Write any Arrow table to Parquet atomically."""
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def arrow_table(columns: dict, nan_as_null: bool = False) -> pa.Table:
    """An Arrow table of numpy columns (:func:`arrow_column`)."""
    return pa.table({name: arrow_column(values, nan_as_null) for name, values in columns.items()})


def arrow_column(values, nan_as_null: bool = False):
    """An Arrow array of a numpy column, built from its buffers: zero copy for
    numbers, and never through ``pa.array`` for numbers, flags and text, as it
    loads pandas (0.3 s) to check whether its input is a pandas object. With
    ``nan_as_null``, the nulls are those of ``pa.array(values,
    from_pandas=True)``: NaN becomes null (an empty CSV field), and an object
    column without any value (empty, or all None) is of Arrow's null type;
    without, such a column is text, so that tile tables concatenate.

    Examples
    --------
    >>> arrow_column(np.array([1.5, np.nan]), nan_as_null=True).to_pylist()
    [1.5, None]
    >>> arrow_column(np.array(["a", None], dtype=object)).to_pylist()
    ['a', None]
    >>> empty = np.array([], dtype=object)
    >>> arrow_column(empty).type, arrow_column(empty, nan_as_null=True).type
    (DataType(string), DataType(null))
    """
    if isinstance(values, pa.Array | pa.ChunkedArray):
        return values
    values = np.asarray(values)
    if values.dtype.kind in "iuf":
        values = np.ascontiguousarray(values)
        valid = None
        missing = np.isnan(values) if nan_as_null and values.dtype.kind == "f" else None
        if missing is not None and missing.any():
            valid = pa.py_buffer(np.packbits(~missing, bitorder="little"))
        return pa.Array.from_buffers(pa.from_numpy_dtype(values.dtype), len(values),
                                     [valid, pa.py_buffer(values)],
                                     null_count=0 if valid is None else int(missing.sum()))
    if values.dtype.kind == "b":
        return pa.Array.from_buffers(pa.bool_(), len(values),
                                     [None, pa.py_buffer(np.packbits(values, bitorder="little"))])
    items = values.tolist()
    kinds = {type(v) for v in items if v is not None}
    if nan_as_null and not kinds and values.dtype == object:
        return pa.nulls(len(items))  # the type pa.array(from_pandas=True) gives it
    if kinds <= {str} or kinds == {bytes}:
        return _variable_width(items, binary=kinds == {bytes})
    return pa.array(items)


def _variable_width(items, binary):
    """Arrow string (or binary) array of str/bytes items, None for null."""
    encoded = [b"" if v is None else v if isinstance(v, bytes) else v.encode() for v in items]
    valid = np.array([v is not None for v in items], dtype=bool)
    offsets = np.zeros(len(items) + 1, dtype=np.int64)
    np.cumsum([len(v) for v in encoded], out=offsets[1:])
    small = offsets[-1] < 2**31  # 32-bit offsets, as most readers expect
    kind = ((pa.binary() if small else pa.large_binary()) if binary
            else (pa.string() if small else pa.large_string()))
    bitmap = None if valid.all() else pa.py_buffer(np.packbits(valid, bitorder="little"))
    return pa.Array.from_buffers(kind, len(items), [
        bitmap, pa.py_buffer(offsets.astype(np.int32) if small else offsets),
        pa.py_buffer(b"".join(encoded))])


def read(path, geometry_column: str | None = None):
    """Read a GeoParquet file.

    Returns
    -------
    table : pyarrow.Table
        The attribute columns (the geometry column removed).
    geometry : ndarray of shapely geometries
    crs : pyproj.CRS or None
    """
    path = Path(path)
    try:  # not pq.read_table: its dataset layer imports pandas, 0.2-0.3 s of every job
        table = pq.ParquetFile(path).read()
    except (OSError, pa.ArrowInvalid) as exc:
        raise OysterflowError(f"cannot read GeoParquet file {path}: {exc}") from None
    meta = table.schema.metadata or {}
    if GEO_KEY not in meta:
        raise OysterflowError(f"{path} is Parquet but not GeoParquet (no 'geo' metadata)")
    geo = json.loads(meta[GEO_KEY])
    name = geometry_column or geo["primary_column"]
    geometry = shapely.from_wkb(table.column(name).to_numpy(zero_copy_only=False))
    crs_json = geo["columns"][name].get("crs", "OGC:CRS84")
    crs = None
    if crs_json is not None:
        from pyproj import CRS

        crs = CRS.from_user_input(crs_json)
    return table.drop_columns([name]), geometry, crs
