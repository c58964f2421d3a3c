"""Routing points to tiles: a lookup table over cells of tile size / SNAP."""

from __future__ import annotations

import numpy as np
import shapely

from oysterflow.errors import OysterflowError
from oysterflow.tiling.grid import _HALO, SNAP

MAX_ROUTING_CELLS = 60_000_000  # ~0.25 GB per table layer; 0.05 km² at 3 m tiles



class TileRouter:
    """Route points to every tile whose halo bounds hold them, chunk by chunk.

    Halo bounds are snapped to a grid of routing cells (``tile_size / SNAP``),
    so a lookup table over those cells lists, for each cell, the tiles whose
    halo holds it. Routing a point is then two float-to-int conversions and a
    table lookup per overlapping halo, however many tiles there are.

    Given the outlines, a tile keeps only the cells of its halo that touch
    one of its outlines, or lie within ``margin`` (m) of its convex hull:
    every point inside an outline, or in the bed ring around it
    (:func:`oysterflow.orientation.bed_ring`), still reaches the outline's
    tile, and the points no shell can use are never written.
    """

    def __init__(self, tiles: dict, outlines=None, margin: float = 0.0):
        self.margin = margin
        size = float(tiles["tile_size"][0])
        self.ox, self.oy = float(tiles["origin_x"][0]), float(tiles["origin_y"][0])
        self.cell = size / SNAP
        q = {k: np.round((tiles[k].astype(float) - (self.ox if "x" in k[5:] else self.oy))
                         / self.cell).astype(np.int64) for k in _HALO}
        # A ring of empty cells catches the points beyond every halo.
        self.qx0, self.qy0 = int(q["halo_xmin"].min()) - 1, int(q["halo_ymin"].min()) - 1
        self.nx = int(q["halo_xmax"].max()) - self.qx0 + 1
        self.ny = int(q["halo_ymax"].max()) - self.qy0 + 1
        if self.nx * self.ny > MAX_ROUTING_CELLS:
            raise OysterflowError(
                f"the tiles span {self.nx * self.cell:.0f} m x {self.ny * self.cell:.0f} m: "
                f"too large for one routing table at {self.cell:.3f} m cells; use a larger tile "
                "size or split the outlines into areas")
        count = np.zeros((self.nx, self.ny), dtype=np.int32)
        layers = []
        for t in range(len(tiles["tile"])):
            x0, x1 = q["halo_xmin"][t], q["halo_xmax"][t]
            y0, y1 = q["halo_ymin"][t], q["halo_ymax"][t]
            xs, ys = slice(x0 - self.qx0, x1 - self.qx0), slice(y0 - self.qy0, y1 - self.qy0)
            used = (np.ones((x1 - x0, y1 - y0), dtype=bool) if outlines is None
                    else self._touched(outlines, tiles["shell_ids"][t], x0, y0, x1, y1))
            depth = count[xs, ys]
            for m in np.unique(depth[used]):
                if m == len(layers):
                    layers.append(np.full((self.nx, self.ny), -1, dtype=np.int32))
                layers[m][xs, ys][(depth == m) & used] = t
            depth += used
        self.n_tiles = len(tiles["tile"])
        self.layers = [layer.ravel() for layer in layers]
        if self.layers:  # a cell held by several halos says so in its first layer
            self.layers[0][count.ravel() > 1] += self.n_tiles

    def _touched(self, outlines, ids, x0, y0, x1, y1):
        """Cells of a halo (cell range x0..x1, y0..y1) touching the tile's outlines."""
        used = np.zeros((x1 - x0, y1 - y0), dtype=bool)
        where = {v: i for i, v in enumerate(outlines.ids.astype(str))}
        # A cell touching the outline has its centre within half a diagonal of it; the
        # buffer's chords (quad_segs=2) cut arcs by up to 1 - cos(22.5°): allow for both.
        reach = self.cell * np.sqrt(0.5) / np.cos(np.pi / 8) * 1.001
        grow = int(np.ceil(self.margin / self.cell))
        for shell_id in np.asarray(ids, dtype=object).astype(str):
            polygon = outlines.polygons[where[shell_id]]
            if polygon is None:
                continue
            bx0, by0, bx1, by1 = polygon.bounds
            cx0 = max(int(np.floor((bx0 - self.ox) / self.cell)) - 1 - grow, x0)
            cy0 = max(int(np.floor((by0 - self.oy) / self.cell)) - 1 - grow, y0)
            cx1 = min(int(np.floor((bx1 - self.ox) / self.cell)) + 2 + grow, x1)
            cy1 = min(int(np.floor((by1 - self.oy) / self.cell)) + 2 + grow, y1)
            gx, gy = np.meshgrid(np.arange(cx0, cx1), np.arange(cy0, cy1), indexing="ij")
            centres_x = self.ox + (gx + 0.5) * self.cell
            centres_y = self.oy + (gy + 0.5) * self.cell
            # A cell touching the outline lies inside it or near its boundary. The boundary
            # is simplified first (freehand outlines have hundreds of vertices) and grown by
            # the tolerance too: every vertex lies within it of the simplified line. As a
            # line it may cross itself, so topology need not be preserved (8x faster).
            near = shapely.buffer(shapely.simplify(polygon.boundary, reach / 2,
                                                   preserve_topology=False),
                                  reach * 1.5, quad_segs=2)
            shapely.prepare(near)
            shapely.prepare(polygon)
            keep = (shapely.contains_xy(near, centres_x, centres_y)
                    | shapely.contains_xy(polygon, centres_x, centres_y))
            if self.margin > 0:  # the bed ring: the hull grown by the margin
                ring = shapely.buffer(shapely.convex_hull(polygon), self.margin + reach * 1.5,
                                      quad_segs=2)
                keep |= shapely.contains_xy(ring, centres_x, centres_y)
            used[cx0 - x0:cx1 - x0, cy0 - y0:cy1 - y0] |= keep
        return used

    def route(self, x, y, scales=(1.0, 1.0), offsets=(0.0, 0.0)):
        """Return ``(point_indices, tile_rows)`` of every (point, tile) pair.

        The points are at ``x * scale + offset``, ``y * scale + offset``: raw
        LAS integers (with the header's scales and offsets) are routed without
        first being turned into coordinates.
        """
        return self._route_cells(self._cells(x, y, scales, offsets))

    def kept(self, x, y, scales=(1.0, 1.0), offsets=(0.0, 0.0)) -> np.ndarray:
        """Indices (ascending) of the points that :meth:`route` sends to any tile."""
        if not self.layers:
            return np.empty(0, dtype=np.int64)
        # a cell held by any halo is held in the first layer
        return np.flatnonzero(self.layers[0][self._cells(x, y, scales, offsets)] >= 0)

    def kept_offsets(self, columns, bases, tops, scales, offsets) -> np.ndarray | None:
        """:meth:`kept` of the points ``column + base`` of a point-store cell, or None
        when it keeps them all.

        ``columns`` are the x and y offsets (unsigned integers up to ``tops``)
        from ``bases``. Each distinct offset is routed once, into a table the
        points then look up: the same cells as :meth:`kept` computes point by
        point, at a fraction of the cost (a 0.5 m cell at 0.1 mm steps has
        5,000 distinct offsets a side for hundreds of thousands of points); a
        cell with more distinct offsets than points is routed point by point.
        """
        if not self.layers:
            return np.empty(0, dtype=np.int64)
        if max(tops) > 4 * len(columns[0]) + 65536:  # more distinct offsets than points
            return self.kept(*(np.add(c, b) for c, b in zip(columns, bases, strict=True)),
                             scales, offsets)
        axes = [self._axis_cells(np.arange(top + 1.0) + base, scale, offset, axis)
                for axis, (base, top, scale, offset)
                in enumerate(zip(bases, tops, scales, offsets, strict=True))]
        (x0, x1), (y0, y1) = [(int(q.min()), int(q.max()) + 1) for q in axes]
        held = self.layers[0].reshape(self.nx, self.ny)[x0:x1, y0:y1] >= 0
        if held.all():
            return None
        if not held.any():
            return np.empty(0, dtype=np.int64)
        key = np.take((axes[0] - x0) * (y1 - y0), columns[0])
        key += np.take(axes[1] - y0, columns[1])
        return np.flatnonzero(np.take(held.ravel(), key))

    def _cells(self, x, y, scales, offsets) -> np.ndarray:
        """Routing cell of each point; cells beyond every halo map to the empty ring."""
        cell = self._axis_cells(x, scales[0], offsets[0], 0)
        cell *= self.ny  # nx * ny <= MAX_ROUTING_CELLS < 2**31
        cell += self._axis_cells(y, scales[1], offsets[1], 1)
        return cell

    def _axis_cells(self, raw, scale, offset, axis) -> np.ndarray:
        """Routing column (``axis`` 0) or row (1) of points at ``raw * scale + offset``."""
        o, q0, n = (self.ox, self.qx0, self.nx) if axis == 0 else (self.oy, self.qy0, self.ny)
        q = np.multiply(raw, scale / self.cell)
        q += (offset - o) / self.cell - q0
        np.clip(q, 0, n - 1, out=q)  # clamped to the empty ring, then truncation is floor
        return q.astype(np.int32)

    def _route_cells(self, cell: np.ndarray):
        if not self.layers:
            empty = np.empty(0, dtype=np.int64)
            return empty, empty
        own = self.layers[0][cell]
        points = np.flatnonzero(own >= 0)
        rows = own[points]
        many = rows >= self.n_tiles
        rows[many] -= self.n_tiles
        points, rows = [points], [rows]
        shared = points[0][many]
        for layer in self.layers[1:]:
            t = layer[cell[shared]]
            points.append(shared[t >= 0])
            rows.append(t[t >= 0])
        return np.concatenate(points), np.concatenate(rows)



def router_of(tiles: dict, row: int, outlines, margin: float = 0.0) -> TileRouter:
    """The :class:`TileRouter` of tile ``row`` alone, keeping the routing cells
    (tile size / :data:`SNAP`) of its halo that touch one of its outlines or lie
    within ``margin`` (m, the bed ring's width) of its hull: every point its
    shells can use. ``outlines`` must hold the tile's outlines."""
    return TileRouter({k: v[row:row + 1] for k, v in tiles.items() if k != "assignment"},
                      outlines, margin)
