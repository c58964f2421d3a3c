"""Clipping a tile's points to each shell outline (paper, step 6).

The points are bucketed once into square cells (a radix sort on 16-bit cell
keys). A shell then looks only at the cells under its bounding box, and sorts
them with two vectorised predicates on the cells themselves: a cell inside
the outline gives all its points, a cell apart from it none, and only the
points of the cells its boundary crosses are tested, with
:func:`shapely.contains_xy` in one call. No shapely object is ever made per
point.
"""

from __future__ import annotations

import math

import numpy as np
import shapely

MAX_CELLS = 65535  # keys must fit in uint16 for numpy's radix sort
SLACK = 1e-6  # m; cell boxes are grown by this, beyond any rounding of the bucketing


class CellIndex:
    """Points of a tile bucketed into square cells for fast outline queries.

    Parameters
    ----------
    xyz : ndarray, shape (n, 3)
        Point coordinates, m.
    cell : float
        Smallest cell side, m; grown when needed so that at most 65535 cells
        cover the points.

    Examples
    --------
    >>> pts = np.array([[0.0, 0.0, 1.0], [0.5, 0.5, 2.0], [0.9, 0.1, 3.0]])
    >>> index = CellIndex(pts, cell=0.25)
    >>> sorted(index.in_bounds((0.4, 0.0, 1.0, 0.6)).tolist())
    [1, 2]
    >>> index.count_within(shapely.box(0.4, 0.05, 1.0, 0.6))
    2
    """

    def __init__(self, xyz: np.ndarray, cell: float = 0.01):
        n = len(xyz)
        if n:
            self.x0, self.y0 = xyz[:, 0].min(), xyz[:, 1].min()
            w = xyz[:, 0].max() - self.x0
            h = xyz[:, 1].max() - self.y0
        else:
            self.x0 = self.y0 = w = h = 0.0
        cell = max(cell, math.sqrt(max(w * h, 0.0) / MAX_CELLS), 1e-6)
        while (math.floor(w / cell) + 1) * (math.floor(h / cell) + 1) > MAX_CELLS:
            cell *= 1.1
        self.cell = cell
        self.nx, self.ny = math.floor(w / cell) + 1, math.floor(h / cell) + 1
        keys = self._keys(xyz)
        # A cell's points are one slice of ``order``; the coordinates are gathered
        # only for the cells a query meets (a tile-wide copy in cell order cost
        # more than all the queries of a tile).
        self.order = np.argsort(keys, kind="stable")
        self.x, self.y, self.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        self.counts = np.bincount(keys, minlength=self.nx * self.ny)
        self.starts = np.zeros(self.nx * self.ny + 1, dtype=np.int64)
        np.cumsum(self.counts, out=self.starts[1:])

    def _keys(self, xyz) -> np.ndarray:
        """Cell key of each point, computed in one float buffer (fresh memory is
        costly: a tile may hold tens of millions of points)."""
        q = np.subtract(xyz[:, 0], self.x0)
        q *= 1 / self.cell
        # Cell keys stay in uint16 throughout: nx * ny <= 65535 cannot overflow.
        keys = q.astype(np.uint16)
        keys *= np.uint16(self.ny)
        np.subtract(xyz[:, 1], self.y0, out=q)
        q *= 1 / self.cell
        keys += q.astype(np.uint16)
        return keys

    def in_bounds(self, bounds) -> np.ndarray:
        """Indices of the points inside ``(xmin, ymin, xmax, ymax)`` (in cell order)."""
        index = self.order[self._positions(self._cells(bounds)[0])]
        x, y = self.x[index], self.y[index]
        xmin, ymin, xmax, ymax = bounds
        return index[(x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)]

    def within(self, polygon) -> np.ndarray:
        """Indices of the points inside ``polygon`` (boundary excluded, grouped by cell)."""
        inner, edge = self._classify(polygon)
        return np.concatenate([self.order[self._positions(inner)], self._test(polygon, edge)])

    def points_within(self, polygon) -> np.ndarray:
        """Coordinates of the points inside ``polygon``, ``(m, 3)``."""
        index = self.within(polygon)
        out = np.empty((3, len(index)))
        for k, column in enumerate((self.x, self.y, self.z)):
            np.take(column, index, out=out[k])
        return out.T

    def count_within(self, polygon) -> int:
        """Number of points inside ``polygon``; the cells inside it are counted
        without touching their points."""
        inner, edge = self._classify(polygon)
        return int(self.counts[inner].sum()) + int(self._test(polygon, edge).size)

    def _cells(self, bounds):
        """Keys and grid columns/rows of the non-empty cells meeting ``bounds``."""
        xmin, ymin, xmax, ymax = bounds
        c = self.cell
        ix0 = max(math.floor((xmin - self.x0) / c), 0)
        ix1 = min(math.floor((xmax - self.x0) / c), self.nx - 1)
        iy0 = max(math.floor((ymin - self.y0) / c), 0)
        iy1 = min(math.floor((ymax - self.y0) / c), self.ny - 1)
        if ix0 > ix1 or iy0 > iy1:
            empty = np.empty(0, dtype=np.int64)
            return empty, empty, empty
        gx, gy = np.meshgrid(np.arange(ix0, ix1 + 1), np.arange(iy0, iy1 + 1), indexing="ij")
        keys = (gx * self.ny + gy).ravel()
        full = self.counts[keys] > 0
        return keys[full], gx.ravel()[full], gy.ravel()[full]

    def _classify(self, polygon):
        """Keys of the cells inside ``polygon`` and of those its boundary may cross."""
        keys, gx, gy = self._cells(polygon.bounds)
        if not len(keys):
            return keys, keys
        c = self.cell
        boxes = shapely.box(self.x0 + gx * c - SLACK, self.y0 + gy * c - SLACK,
                            self.x0 + (gx + 1) * c + SLACK, self.y0 + (gy + 1) * c + SLACK)
        shapely.prepare(polygon)
        inner = shapely.contains_properly(polygon, boxes)
        edge = ~inner & shapely.intersects(polygon, boxes)
        return keys[inner], keys[edge]

    def _test(self, polygon, keys) -> np.ndarray:
        """Indices of the points of cells ``keys`` that lie inside ``polygon``."""
        index = self.order[self._positions(keys)]
        return index[shapely.contains_xy(polygon, self.x[index], self.y[index])]

    def _positions(self, keys) -> np.ndarray:
        """Positions (in cell order) of all points of the cells ``keys``."""
        lo, n = self.starts[keys], self.counts[keys]
        # each cell's points are the slice lo .. lo + n: one arange, shifted per cell
        return np.repeat(lo - (np.cumsum(n) - n), n) + np.arange(n.sum())


def clip(xyz: np.ndarray, polygons, cell: float = 0.01) -> list[np.ndarray]:
    """Each outline's points (paper, step 6: clipping by the shell boundary).

    Parameters
    ----------
    xyz : ndarray, shape (n, 3)
        A tile's points, m.
    polygons : sequence of shapely.Polygon or None
        Outlines; None gives an empty selection.
    cell : float
        Cell side of the bucketing, m.

    Returns
    -------
    list of ndarray
        Point indices inside each outline, ascending.

    Examples
    --------
    >>> pts = np.array([[0.1, 0.1, 0.0], [0.5, 0.5, 0.0], [2.0, 2.0, 0.0]])
    >>> [i.tolist() for i in clip(pts, [shapely.box(0, 0, 1, 1), None])]
    [[0, 1], []]
    """
    index = CellIndex(xyz, cell)
    empty = np.empty(0, dtype=np.int64)
    return [empty if p is None else np.sort(index.within(p)) for p in polygons]
