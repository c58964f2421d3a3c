"""One tile's job: its outlines and points, and the table it writes.

``oysterflow tile`` runs the whole job in one process; ``oysterflow clip``
then ``oysterflow lift`` run it in two steps, through the clipped points
file (:data:`CLIP_META`), and give the same table. The table has one row per
outline of the tile, failed ones included (docs/architecture.md), and the
``length_spread`` of its ok shells, from which the merge makes the length
intervals (:mod:`oysterflow.uncertainty`).
"""

from __future__ import annotations

import json
import time

import numpy as np

from oysterflow import metrics
from oysterflow.errors import OysterflowError
from oysterflow.progress import progress

AUTO_FIELDS = ("overlap", "convexity")
CENTERLINE_COLUMNS = ("length_2d", "area", "max_width", "hinge_width", "distal_width",
                      "n_branches", "hinge_rule", "distal_rule", "line_corrected")
#: Schema metadata key of the clipped points file (``oysterflow clip``).
CLIP_META = b"oysterflow_clip"


def tile_outlines(index, outlines_path, tile, layer=None, id_field=None):
    """The tile's row in the index and its outlines (with overlap/convexity when
    present): ``(tiles, row, crs, outlines, rows)``, ``rows`` the tile's shells
    in the index's order."""
    from oysterflow import tiling
    from oysterflow.outlines import read_outlines

    tiles, crs = tiling.read_index(index)
    row = tiling.tile_row(tiles, tile)
    # only the tile's neighbourhood is read: every outline of the tile meets its halo
    outlines = read_outlines(outlines_path, layer=layer, id_field=id_field,
                             keep_fields="all", bbox=tiling.halo_bounds(tiles, row))
    outlines.attributes = {k: v for k, v in outlines.attributes.items() if k in AUTO_FIELDS}
    wanted = np.asarray(tiles["shell_ids"][row], dtype=object).astype(str)
    have = outlines.ids.astype(str)
    missing = np.setdiff1d(wanted, have)
    if len(missing):
        raise OysterflowError(f"{outlines_path} lacks {len(missing)} id(s) of tile {tile} "
                              f"(e.g. {missing[:5].tolist()}); was the index made of another "
                              "outline file? Re-run `oysterflow tiles`.")
    order = {v: i for i, v in enumerate(have)}
    rows = np.array([order[v] for v in wanted], dtype=np.int64)
    return tiles, row, crs, outlines, rows


def tile_points(points, points_crs, tile, tiles, row, crs, outlines=None, margin: float = 0.0):
    """The tile's halo points; with the tile's ``outlines``, only those within
    ``margin`` (m) of them."""
    from oysterflow import tiling

    t0 = time.perf_counter()
    router = None if outlines is None else tiling.router_of(tiles, row, outlines, margin)
    xyz = tiling.load_tile_points(points, tiling.halo_bounds(tiles, row), crs,
                                  points_crs, router=router)
    near = "" if router is None else " near its outlines"
    progress(f"tile {tile}: {len(xyz):,} points{near} read in "
             f"{time.perf_counter() - t0:.1f} s")
    return xyz


def combine_status(outline_status, line_status, lift_status):
    """The first failure wins: outline, then 2D central line, then lift."""
    status = np.where(outline_status != "ok", outline_status, line_status).astype(object)
    late = (status == "ok") & (lift_status != "")
    status[late] = lift_status[late]
    return status


def tile_table(tile, outlines, rows, lines2d, lifted):
    """Columns of a tile's output table (docs/architecture.md)."""
    n = len(rows)
    status = combine_status(outlines.status[rows], lines2d["status"], lifted["status"])
    failed = status != "ok"
    columns = {"shell_id": outlines.ids[rows], "tile": np.full(n, tile, dtype=object),
               "status": status, "flags": outlines.flags[rows]}
    for name in CENTERLINE_COLUMNS:
        columns[name] = lines2d[name]
    for name in ("n_points", "n_nodes", "n_jumps"):
        columns[name] = lifted[name]
    columns["length_3d"] = np.where(failed, np.nan, lifted["length_3d"])
    for name, values in outlines.attributes.items():
        columns[name] = values[rows]
    # here, not in the merge: a rebuild's merge then reads no outline geometry
    columns["feret_length"] = metrics.feret_length(outlines.polygons[rows])
    geometry = np.where(failed, None, lifted["geometry"])
    return columns, geometry


def length_spread(polygons, status, params=None, redrawing=None) -> dict:
    """The ``length_spread`` column of a tile table: how each ok shell's 2D length
    moves when its outline is redrawn (m, NaN for failed shells), or no column
    with ``uncertainty_draws`` 0.

    Parameters
    ----------
    polygons : array of shapely.Polygon
        The tile's outlines, in the table's order.
    status : array of str
        The table's ``status``: only ``ok`` shells are redrawn.
    params : oysterflow.centerline.Params, optional
        The central line's settings of the tile's own lines.
    redrawing : oysterflow.uncertainty.Redrawing, optional

    Examples
    --------
    >>> import shapely
    >>> box = shapely.box(0, 0, 0.3, 0.1).segmentize(0.005)
    >>> out = length_spread([box, box], np.array(["ok", "failed:no_points"]))
    >>> bool(out["length_spread"][0] < 0.01), bool(np.isnan(out["length_spread"][1]))
    (True, True)
    """
    from oysterflow import uncertainty

    redrawing = redrawing or uncertainty.Redrawing()
    if redrawing.uncertainty_draws < 2:
        return {}
    ok = np.asarray(status).astype(str) == "ok"
    spread = np.full(len(ok), np.nan)
    spread[ok] = uncertainty.length_spread(np.asarray(polygons, dtype=object)[ok], params,
                                           redrawing.uncertainty_draws,
                                           redrawing.digitising_error)["spread"]
    return {"length_spread": spread}


def read_lines(path, ids):
    """2D central-line columns of a centerlines table, in the order of ``ids``."""
    from oysterflow import geoparquet

    table, geometry, _ = geoparquet.read(path)
    have = np.asarray(table.column("shell_id").to_numpy(zero_copy_only=False)).astype(str)
    where = {v: i for i, v in enumerate(have)}
    missing = [v for v in np.asarray(ids).astype(str) if v not in where]
    if missing:
        raise OysterflowError(f"{path} has no central line for {len(missing)} shell(s) of the "
                              f"tile, e.g. {missing[:5]}")
    rows = np.array([where[v] for v in np.asarray(ids).astype(str)], dtype=np.int64)
    lines = {name: table.column(name).to_numpy(zero_copy_only=False)[rows]
             for name in table.column_names if name != "shell_id"}
    lines["geometry"] = geometry[rows]
    return lines


def read_clipped(path, ids):
    """The metadata, point counts and points (in the order of ``ids``) of a
    clipped points file written by ``oysterflow clip``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.ParquetFile(path).read()
    except (OSError, pa.ArrowInvalid) as exc:
        raise OysterflowError(f"cannot read clipped points {path}: {exc}") from None
    meta = json.loads((table.schema.metadata or {}).get(CLIP_META, b"null"))
    if meta is None:
        raise OysterflowError(f"{path} was not written by `oysterflow clip`")
    have = np.asarray(table.column("shell_id").to_pylist()).astype(str)
    if sorted(have) != sorted(np.asarray(ids).astype(str)):
        raise OysterflowError(f"{path} holds other shells than the tile {meta['tile']!r}")
    where = {v: i for i, v in enumerate(have)}
    columns = {a: table.column(a).combine_chunks() for a in "xyz"}
    points = []
    for v in np.asarray(ids).astype(str):
        i = where[v]
        points.append(np.column_stack([columns[a][i].values.to_numpy() for a in "xyz"]))
    return meta, table.column("n_points").to_numpy()[[where[v] for v in
                                                     np.asarray(ids).astype(str)]], points
