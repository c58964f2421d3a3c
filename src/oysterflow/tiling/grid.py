"""The tile grid: outline -> tile, halos and content digests, and the tile index file.

A reef is processed tile by tile so that no job holds more than one tile's
points. The grid is anchored at multiples of the tile size (plus an optional
origin), so tile ids stay the same when outlines are added and an incremental
re-run touches only the tiles whose outlines changed.

* Each outline belongs to exactly one tile: the one holding its
  representative point (:func:`shapely.point_on_surface`, always inside the
  outline). Outlines without a usable polygon (``failed:*``) go to the first
  tile so that they still appear exactly once in the results.
* A tile's points are those inside its *halo bounds*: the tile grown on each
  side far enough to hold every one of its outlines whole, plus ``margin``
  (for the neighbourhoods of cleaning), snapped outwards to the routing cells
  (:mod:`oysterflow.tiling.routing`). The growth never exceeds the largest
  outline's extent plus the margin, so a shell crossing a tile border gets
  exactly the same points whichever tile it is in.
* Each tile carries a content digest of its outlines (ids, geometry, status,
  attributes, halo); the workflow re-runs a tile only when it changes.
* The tile side is given, or ``"auto"`` (:func:`auto_tile_size`): the largest
  multiple of :data:`AUTO_STEP` whose fullest halo, at the density of the
  densest cloud file, fits a tile job's memory (:data:`TILE_MEMORY`).
"""

from __future__ import annotations

import hashlib
import struct

import numpy as np
import shapely

from oysterflow.errors import OysterflowError

DEFAULT_TILE_SIZE = "auto"
DEFAULT_MARGIN = 0.05
TILE_MEMORY = 2e9  # bytes a tile job may hold: the tile rule's mem_mb
BYTES_PER_POINT = 50  # a tile job's peak memory per halo point (docs/pointcloud.md)
AUTO_STEP = 0.5  # m, auto tile sides are multiples of it (the store's cell size)
_HALO = ("halo_xmin", "halo_ymin", "halo_xmax", "halo_ymax")
SNAP = 300  # routing cells per tile side (1 cm at 3 m tiles)



def tile_id(ix, iy) -> str:
    """Tile name from its grid column and row.

    Examples
    --------
    >>> tile_id(250012, -3)
    '250012_-3'
    """
    return f"{int(ix)}_{int(iy)}"



def index_of_file(path, tile_size=DEFAULT_TILE_SIZE, origin=(0.0, 0.0),
                  margin: float = DEFAULT_MARGIN, layer=None, id_field=None, points=()):
    """Read an outline file and tile it; every attribute enters the digests,
    so a changed field re-runs its tile. ``tile_size`` is a side in m or
    ``"auto"``, chosen from the headers of the cloud files ``points``
    (:func:`auto_tile_size`). Returns ``(tiles, outlines)``; ``tiles["auto"]``
    says how an auto size was chosen (None for a given size)."""
    from oysterflow.outlines import read_outlines

    outlines = read_outlines(path, layer=layer, id_field=id_field, keep_fields="all")
    auto = None
    if tile_size == "auto":
        auto = auto_tile_size(points_density(points), largest_outline(outlines), margin)
        tile_size = auto["tile_size"]
    tiles = tile_index(outlines, tile_size, origin, margin)
    tiles["auto_density"] = np.full(len(tiles["tile"]), np.nan if auto is None
                                    else auto["density"])
    tiles["auto"] = auto
    return tiles, outlines


def points_density(paths) -> float:
    """Points per m² of the densest cloud file: its point count over its header's
    plan extent (the headers only, so the dry run can afford it).

    A file whose extent holds large empty areas reads as sparser than it is
    where it has points; give such a cloud's ``tile_size`` by hand.
    """
    from oysterflow.pointcloud import check_file

    densest = 0.0
    for path in paths:
        f = check_file(path)
        area = (f.maxs[0] - f.mins[0]) * (f.maxs[1] - f.mins[1])
        if f.point_count and area > 0:
            densest = max(densest, f.point_count / area)
    if not densest:
        raise OysterflowError("tile size auto needs the cloud's density, and no cloud file "
                              f"of {[str(p) for p in paths]} has points over an extent; "
                              "give tile_size in m")
    return densest


def largest_outline(outlines) -> float:
    """The largest side of an outline's bounding box, m (0 without usable outlines)."""
    usable = [p for p in outlines.polygons if p is not None]
    if not usable:
        return 0.0
    b = shapely.bounds(np.array(usable, dtype=object))
    return float(np.max(b[:, 2:] - b[:, :2]))


def auto_tile_size(density: float, largest: float, margin: float = DEFAULT_MARGIN,
                   memory: float = TILE_MEMORY, bytes_per_point: float = BYTES_PER_POINT,
                   step: float = AUTO_STEP) -> dict:
    """The largest tile side whose fullest halo fits a tile job's memory.

    A tile's halo grows on each side by at most its largest outline plus the
    margin (:func:`tile_index`), so the side ``s`` must keep
    ``(s + 2 (largest + margin))² · density · bytes_per_point <= memory``;
    ``s`` is rounded down to a multiple of ``step``, so that the choice stays
    put (and no tile re-runs) unless the cloud or the largest outline change
    it by a whole step. More points per job mean fewer jobs, and a process's
    start-up becomes a small share of its work.

    Parameters
    ----------
    density : float
        Points per m² (:func:`points_density`).
    largest : float
        Largest outline extent, m (:func:`largest_outline`).
    margin : float
        The halo's margin beyond the outlines, m.
    memory, bytes_per_point : float
        A tile job's memory bound and its peak bytes per halo point.
    step : float
        The tile side is a multiple of it, m.

    Returns
    -------
    dict
        ``tile_size`` (m), ``density``, ``halo`` (the fullest halo's side, m),
        ``memory`` (its bytes) and ``message`` (for the log).

    Examples
    --------
    Stetten: 150 points/cm², outlines up to 0.4 m:

    >>> auto_tile_size(1.5e6, 0.4)["tile_size"]
    4.0
    """
    if not density > 0:
        raise OysterflowError(f"tile size auto needs a positive point density, not {density}")
    grow = 2 * (largest + margin)
    halo = float(np.sqrt(memory / (bytes_per_point * density)))
    size = np.floor((halo - grow) / step + 1e-9) * step
    if size < step:
        raise OysterflowError(
            f"tile size auto: at {density / 1e4:.0f} points/cm² a halo fitting "
            f"{memory / 1e9:g} GB is {halo:.2f} m wide, and the largest outline "
            f"({largest:.2f} m) leaves no tile inside it; give tile_size in m")
    size = float(size)
    used = (size + grow) ** 2 * density * bytes_per_point
    message = (f"tile size auto: {size:g} m (densest cloud file {density / 1e4:.1f} points/cm², "
               f"largest outline {largest:.2f} m: halos up to {size + grow:.2f} m, "
               f"{used / 1e9:.2f} GB at {bytes_per_point:g} B per point, within "
               f"{memory / 1e9:g} GB)")
    return {"tile_size": size, "density": float(density), "halo": size + grow,
            "memory": used, "message": message}



def tile_index(outlines, tile_size: float, origin=(0.0, 0.0),
               margin: float = DEFAULT_MARGIN) -> dict:
    """Assign outlines to tiles and compute each tile's halo and digest.

    Parameters
    ----------
    outlines : oysterflow.outlines.Outlines
    tile_size : float
        Tile side, m.
    origin : (float, float)
        Grid origin, m; tiles are ``[origin + i*size, origin + (i+1)*size)``.
    margin : float
        Extra halo beyond the farthest outline of a tile, m.

    Returns
    -------
    dict of str -> ndarray
        One entry per non-empty tile, sorted by (ix, iy): ``tile``, ``ix``,
        ``iy``, ``xmin``, ``ymin``, ``xmax``, ``ymax``, the four ``halo_*``
        bounds, ``n_outlines``, ``digest``, ``shell_ids`` (list per tile),
        ``tile_size``, ``origin_x``, ``origin_y``; and under the key
        ``"assignment"`` the tile of every outline (input order).

    Examples
    --------
    >>> import numpy as np, shapely
    >>> from oysterflow.outlines import Outlines
    >>> box = shapely.box(1.9, 0.1, 2.3, 0.3)    # crosses the border x = 2
    >>> o = Outlines(np.array([7]), np.array([box]), np.array(["ok"], dtype=object),
    ...              np.array([""], dtype=object))
    >>> t = tile_index(o, tile_size=2.0, margin=0.0)
    >>> t["tile"].tolist(), round(float(t["halo_xmin"][0]), 6), float(t["halo_xmax"][0])
    (['1_0'], 1.893333, 4.0)
    """
    if not tile_size > 0:
        raise OysterflowError(f"tile size must be positive, not {tile_size}")
    polygons = outlines.polygons
    usable = np.array([p is not None for p in polygons], dtype=bool)
    if not usable.any():
        raise OysterflowError("no outline has a usable polygon; nothing to tile")
    ox, oy = map(float, origin)
    rep = shapely.point_on_surface(polygons[usable])
    ix = np.floor((shapely.get_x(rep) - ox) / tile_size).astype(np.int64)
    iy = np.floor((shapely.get_y(rep) - oy) / tile_size).astype(np.int64)
    keys, member = np.unique(np.c_[ix, iy], axis=0, return_inverse=True)
    member = member.ravel()
    n_tiles = len(keys)
    bounds = shapely.bounds(polygons[usable])
    tiles = {
        "tile": np.array([tile_id(a, b) for a, b in keys], dtype=object),
        "ix": keys[:, 0], "iy": keys[:, 1],
        "xmin": ox + keys[:, 0] * tile_size, "ymin": oy + keys[:, 1] * tile_size,
    }
    tiles["xmax"] = tiles["xmin"] + tile_size
    tiles["ymax"] = tiles["ymin"] + tile_size
    lo = np.full((n_tiles, 2), np.inf)
    hi = np.full((n_tiles, 2), -np.inf)
    np.minimum.at(lo, member, bounds[:, :2])
    np.maximum.at(hi, member, bounds[:, 2:])
    # Halos are snapped outwards to the routing cells (tile_size / SNAP), so that
    # each cell lies wholly inside or outside every halo.
    cell = tile_size / SNAP
    tiles["halo_xmin"] = ox + np.floor((np.minimum(tiles["xmin"], lo[:, 0]) - margin - ox)
                                       / cell) * cell
    tiles["halo_ymin"] = oy + np.floor((np.minimum(tiles["ymin"], lo[:, 1]) - margin - oy)
                                       / cell) * cell
    tiles["halo_xmax"] = ox + np.ceil((np.maximum(tiles["xmax"], hi[:, 0]) + margin - ox)
                                      / cell) * cell
    tiles["halo_ymax"] = oy + np.ceil((np.maximum(tiles["ymax"], hi[:, 1]) + margin - oy)
                                      / cell) * cell
    assignment = np.empty(len(polygons), dtype=object)
    assignment[usable] = tiles["tile"][member]
    assignment[~usable] = tiles["tile"][0]
    tile_of = np.zeros(len(polygons), dtype=np.int64)
    tile_of[usable] = member
    shell_ids = np.empty(n_tiles, dtype=object)
    digests = []
    wkb = shapely.to_wkb(outlines.polygons)  # one call: GEOS per outline costs more
    for t in range(n_tiles):
        rows = np.flatnonzero(tile_of == t)
        shell_ids[t] = outlines.ids[rows].tolist()
        digests.append(_digest(outlines, wkb, rows, [tiles[k][t] for k in _HALO]))
    tiles["n_outlines"] = np.array([len(s) for s in shell_ids], dtype=np.int64)
    tiles["digest"] = np.array(digests, dtype=object)
    tiles["shell_ids"] = shell_ids
    tiles["tile_size"] = np.full(n_tiles, float(tile_size))
    tiles["origin_x"], tiles["origin_y"] = np.full(n_tiles, ox), np.full(n_tiles, oy)
    tiles["assignment"] = assignment
    return tiles



def _digest(outlines, wkb, rows, halo) -> str:
    """sha256 of everything a tile's results depend on from its outlines
    (``wkb``: their polygons as WKB, None where absent)."""
    h = hashlib.sha256()
    h.update(struct.pack("<4d", *halo))
    order = rows[np.argsort(outlines.ids[rows].astype(str), kind="stable")]
    for i in order:
        h.update(repr((outlines.ids[i], outlines.status[i], outlines.flags[i])).encode())
        h.update(wkb[i] or b"")
        for name in sorted(outlines.attributes):
            h.update(repr((name, outlines.attributes[name][i])).encode())
    return h.hexdigest()[:16]



def write_index(path, tiles: dict, crs=None) -> None:
    """Write the tile index as GeoParquet (one row per tile, tile squares as geometry)."""
    from oysterflow import geoparquet

    columns = {k: v for k, v in tiles.items() if k not in ("assignment", "auto")}
    boxes = shapely.box(tiles["xmin"], tiles["ymin"], tiles["xmax"], tiles["ymax"])
    geoparquet.write(path, columns, boxes, crs)



def read_index(path) -> tuple[dict, object]:
    """Read a tile index written by :func:`write_index`; returns (tiles, crs)."""
    from oysterflow import geoparquet

    table, _, crs = geoparquet.read(path)
    missing = {"tile", "shell_ids", *_HALO} - set(table.column_names)
    if missing:
        raise OysterflowError(f"{path} is not a tile index (no columns {sorted(missing)})")
    tiles = {name: table.column(name).to_numpy(zero_copy_only=False)
             for name in table.column_names}
    return tiles, crs



def tile_row(tiles: dict, name: str) -> int:
    """Row of tile ``name`` in an index, or a clear error."""
    rows = np.flatnonzero(tiles["tile"] == name)
    if not len(rows):
        raise OysterflowError(f"tile {name!r} is not in the tile index "
                              f"(it has {len(tiles['tile'])} tiles)")
    return int(rows[0])



def halo_bounds(tiles: dict, row: int) -> tuple:
    return tuple(float(tiles[k][row]) for k in _HALO)
