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
    table = _part_table(columns, geometry, wkb, geometry_column)
    geo = _geo_metadata(geometry_column, _geometry_types(geometry), _bbox(geometry), crs)
    write_table(path, table.replace_schema_metadata({GEO_KEY: geo}))


class Writer:
    """A GeoParquet 1.1 file written part by part, each part a row group, so
    that each part is encoded and compressed (pyarrow, without Python's lock)
    while the next ones are still being made. The file is that of
    :func:`write` of the parts concatenated (the same table, the same
    metadata), renamed into place by :meth:`close` (or at the end of a
    ``with`` block without error).

    Examples
    --------
    >>> import tempfile
    >>> path = Path(tempfile.mkdtemp()) / "parts.parquet"
    >>> with Writer(path, crs=None) as out:
    ...     out.write({"n": np.array([1])}, np.array([shapely.Point(0, 1)]))
    ...     out.write({"n": np.array([2])}, np.array([None]))
    >>> table, geometry, crs = read(path)
    >>> table.column("n").to_pylist(), geometry[0].wkt, geometry[1], crs
    ([1, 2], 'POINT (0 1)', None, None)
    """

    def __init__(self, path, crs=None, geometry_column: str = "geometry"):
        from contextlib import ExitStack

        self.crs, self.geometry_column = crs, geometry_column
        self._stack = ExitStack()
        self._tmp = self._stack.enter_context(atomic_path(path))
        self._writer = None
        self._kinds: set[str] = set()
        self._bounds: list[np.ndarray] = []

    def write(self, columns: dict, geometry, wkb=None) -> None:
        """Append one part: ``columns``, ``geometry`` and ``wkb`` as in :func:`write`."""
        geometry = np.asarray(geometry, dtype=object)
        table = _part_table(columns, geometry, wkb, self.geometry_column)
        if self._writer is None:
            self._writer = pq.ParquetWriter(self._tmp, table.schema, compression="zstd",
                                           use_dictionary=_dictionary_columns(table.schema),
                                           store_schema=False)
        self._writer.write_table(table)
        self._kinds.update(_geometry_types(geometry))
        bbox = _bbox(geometry)
        if bbox is not None:
            self._bounds.append(bbox)

    def close(self) -> None:
        """Write the metadata and rename the file into place (after one part
        at least: the first part sets the columns)."""
        if self._writer is None:
            raise ValueError("a GeoParquet Writer needs one part at least")
        bounds = np.array(self._bounds).reshape(-1, 4)
        bbox = np.r_[bounds[:, :2].min(axis=0), bounds[:, 2:].max(axis=0)] if len(bounds) else None
        self._writer.add_key_value_metadata({GEO_KEY: _geo_metadata(
            self.geometry_column, sorted(self._kinds), bbox, self.crs)})
        self._writer.close()
        self._stack.close()

    def __enter__(self):
        return self

    def __exit__(self, kind, value, traceback):
        if kind is None:
            self.close()
        else:  # the temporary file is removed, nothing is renamed
            if self._writer is not None:
                self._writer.close()
            self._stack.__exit__(kind, value, traceback)


def _bbox(geometry):
    """(xmin, ymin, xmax, ymax) of the present, non-empty geometries; None without any."""
    present = geometry[~shapely.is_missing(geometry)]
    if len(present) and not shapely.is_empty(present).all():
        return shapely.total_bounds(present)
    return None


def _part_table(columns, geometry, wkb, geometry_column):
    arrays = {name: arrow_column(values) for name, values in columns.items()}
    if wkb is None:
        wkb = shapely.to_wkb(geometry, flavor="iso")
    arrays[geometry_column] = _variable_width(np.asarray(wkb, dtype=object).tolist(), binary=True)
    return pa.table(arrays)


def _geo_metadata(geometry_column, geometry_types, bbox, crs) -> bytes:
    """The ``geo`` metadata of a file of one geometry column."""
    column_meta = {
        "encoding": "WKB",
        "geometry_types": list(geometry_types),
        "crs": crs_to_projjson(crs),
    }
    if bbox is not None:
        column_meta["bbox"] = [float(v) for v in bbox]
    geo = {"version": "1.1.0", "primary_column": geometry_column,
           "columns": {geometry_column: column_meta}}
    return json.dumps(geo).encode()


def write_table(path, table: pa.Table) -> None:
    """Write any Arrow table to Parquet atomically."""
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd",
                       use_dictionary=_dictionary_columns(table.schema))


def _dictionary_columns(schema: pa.Schema) -> list[str]:
    """The columns worth dictionary-encoding: the strings (statuses, rules,
    flags repeat). For numbers, and above all for the geometry's WKB,
    Parquet tries a dictionary and falls back to plain encoding once it
    grows too large: for the central lines' table that attempt was about
    30% of the write."""
    return [field.name for field in schema
            if pa.types.is_string(field.type) or pa.types.is_large_string(field.type)
            or pa.types.is_dictionary(field.type)]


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


def read(path, geometry_column: str | None = None, read_geometry: bool = True,
         read_crs: bool = True):
    """Read a GeoParquet file.

    With ``read_geometry=False`` the geometry column is not read, and with
    ``read_crs=False`` its CRS is not parsed (nor pyproj imported): both are
    returned as None.

    Returns
    -------
    table : pyarrow.Table
        The attribute columns (the geometry column removed).
    geometry : ndarray of shapely geometries, or None
    crs : pyproj.CRS or None
    """
    path = Path(path)
    try:  # not pq.read_table: its dataset layer imports pandas, 0.2-0.3 s of every job
        f = pq.ParquetFile(path)
        meta = f.schema_arrow.metadata or {}
        if GEO_KEY not in meta:
            raise OysterflowError(f"{path} is Parquet but not GeoParquet (no 'geo' metadata)")
        geo = json.loads(meta[GEO_KEY])
        name = geometry_column or geo["primary_column"]
        table = f.read(columns=None if read_geometry else
                       [c for c in f.schema_arrow.names if c != name])
    except (OSError, pa.ArrowInvalid) as exc:
        raise OysterflowError(f"cannot read GeoParquet file {path}: {exc}") from None
    geometry = crs = None
    if read_geometry:
        geometry = shapely.from_wkb(table.column(name).to_numpy(zero_copy_only=False))
        table = table.drop_columns([name])
    crs_json = geo["columns"][name].get("crs", "OGC:CRS84")
    if read_crs and crs_json is not None:
        from pyproj import CRS

        crs = CRS.from_user_input(crs_json)
    return table, geometry, crs
