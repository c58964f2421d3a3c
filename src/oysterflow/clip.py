"""Clipping a tile's points to each shell outline (paper, step 6).

The points are bucketed once into square cells (a radix sort on 16-bit cell
keys), each cell split into 8 x 8 sub-cells. A shell then looks only at the
cells under its bounding box: its boundary is traced through their
sub-cells, a cell it does not meet gives all its points or none (its centre
tells), and so does a sub-cell it does not meet; only the points of the
sub-cells it meets are tested, with :func:`shapely.contains_xy` in one call.
Finer sub-cells leave fewer points to test and more centres; 8 x 8 costs
the least of 4, 8 and 16 at 150 points/cm² (docs/benchmarks.md). The
answer is the same whatever the subdivision. No shapely object is ever made
per point.
"""

from __future__ import annotations

import math

import numpy as np
import shapely

MAX_CELLS = 65535  # keys must fit in uint16 for numpy's radix sort
SLACK = 1e-6  # m; cell boxes are grown by this, beyond any rounding of the bucketing
SUBDIVIDE = 8  # sub-cells per cell side (at most 16: sub-cells are uint8)
KEY_BLOCK = 1 << 18  # points whose cell keys are computed at a time (2 MB of floats)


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
        keys, sub = self._keys(xyz)
        # A cell's points are one slice of ``order``; the coordinates are gathered
        # only for the cells a query meets (a tile-wide copy in cell order cost
        # more than all the queries of a tile).
        self.order = np.argsort(keys, kind="stable")
        self.sub = np.take(sub, self.order)  # each point's sub-cell, in cell order
        self.x, self.y, self.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        self.counts = np.bincount(keys, minlength=self.nx * self.ny)
        self.starts = np.zeros(self.nx * self.ny + 1, dtype=np.int64)
        np.cumsum(self.counts, out=self.starts[1:])

    def _keys(self, xyz):
        """Cell key and sub-cell (``SUBDIVIDE * column + row`` within the cell) of
        each point, computed block by block in small buffers that stay in the cache
        (fresh memory is costly: a tile may hold tens of millions of points)."""
        n = len(xyz)
        keys, sub = np.empty(n, dtype=np.uint16), np.empty(n, dtype=np.uint8)
        size = min(n, KEY_BLOCK)
        q, whole, part = np.empty(size), np.empty(size, np.uint16), np.empty(size, np.uint8)
        for lo in range(0, n, KEY_BLOCK):
            hi = min(lo + KEY_BLOCK, n)
            m = hi - lo
            for axis, origin in ((0, self.x0), (1, self.y0)):
                np.subtract(xyz[lo:hi, axis], origin, out=q[:m])
                q[:m] *= 1 / self.cell
                # Cell keys stay in uint16 throughout: nx * ny <= 65535 cannot overflow.
                np.copyto(whole[:m], q[:m], casting="unsafe")
                q[:m] -= whole[:m]  # exact: the fraction of the cell, in [0, 1)
                q[:m] *= SUBDIVIDE
                np.copyto(part[:m], q[:m], casting="unsafe")
                if axis == 0:
                    np.multiply(whole[:m], np.uint16(self.ny), out=keys[lo:hi])
                    np.multiply(part[:m], np.uint8(SUBDIVIDE), out=sub[lo:hi])
                else:
                    keys[lo:hi] += whole[:m]
                    sub[lo:hi] += part[:m]
        return keys, sub

    def in_bounds(self, bounds) -> np.ndarray:
        """Indices of the points inside ``(xmin, ymin, xmax, ymax)`` (in cell order)."""
        index = self.order[self._positions(self._cells(bounds)[0])]
        x, y = self.x[index], self.y[index]
        xmin, ymin, xmax, ymax = bounds
        return index[(x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)]

    def within(self, polygon) -> np.ndarray:
        """Indices of the points inside ``polygon`` (boundary excluded, grouped by cell)."""
        inner, edge = self._split(polygon)
        return np.concatenate([self.order[self._positions(inner)], edge])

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
        inner, edge = self._split(polygon)
        return int(self.counts[inner].sum()) + len(edge)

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

    def _split(self, polygon):
        """Keys of the cells inside ``polygon``, and indices of the points inside it
        in the cells its boundary meets.

        The boundary is traced through the sub-cells of the cells under the
        polygon's bounds (:func:`boundary_cells`). A cell it meets is an edge
        cell; any other cell, and in an edge cell any sub-cell it does not
        meet, lies wholly on one side, which its centre tells. Only the
        points of the sub-cells the boundary meets are tested one by one.
        """
        keys, gx, gy = self._cells(polygon.bounds)
        if not len(keys):
            return keys, keys
        f, c = SUBDIVIDE, self.cell
        # cells and sub-cells counted from the corner of the cells under the bounds
        x0, y0 = self.x0 + gx.min() * c, self.y0 + gy.min() * c
        gx, gy = gx - gx.min(), gy - gy.min()
        touched = np.zeros(((gx.max() + 1) * f, (gy.max() + 1) * f), dtype=bool)
        i, j = boundary_cells(polygon, x0, y0, c / f, SLACK)
        keep = (i >= 0) & (i < touched.shape[0]) & (j >= 0) & (j < touched.shape[1])
        touched[i[keep], j[keep]] = True
        edge = touched.reshape(gx.max() + 1, f, gy.max() + 1, f).any(axis=(1, 3))[gx, gy]
        shapely.prepare(polygon)
        inner = shapely.contains_xy(polygon, x0 + (gx[~edge] + 0.5) * c, y0 + (gy[~edge] + 0.5) * c)
        return keys[~edge][inner], self._test(polygon, keys[edge], gx[edge], gy[edge], touched,
                                              x0, y0)

    def _test(self, polygon, keys, gx, gy, touched, x0, y0) -> np.ndarray:
        """Indices of the points of edge cells ``keys`` (at ``gx, gy`` of the grid
        from ``x0, y0``) inside ``polygon``: one by one in the sub-cells marked in
        ``touched``, by their sub-cell's centre elsewhere."""
        f, w = SUBDIVIDE, touched.shape[1]
        size = self.cell / f
        step = np.arange(f)
        si = np.repeat((gx[:, None] * f + step)[:, :, None], f, axis=2).ravel()
        sj = np.repeat((gy[:, None] * f + step)[:, None, :], f, axis=1).ravel()
        centre = np.zeros(touched.size, dtype=bool)
        free = ~touched[si, sj]
        si, sj = si[free], sj[free]
        centre[si * w + sj] = shapely.contains_xy(polygon, x0 + (si + 0.5) * size,
                                                  y0 + (sj + 0.5) * size)
        pos = self._positions(keys)
        n = self.counts[keys]
        sub = self.sub[pos]
        cell = (np.repeat(gx * f, n) + sub // f) * w + np.repeat(gy * f, n) + sub % f
        test = touched.ravel()[cell]
        inside = centre[cell]
        index = self.order[pos]
        tested = index[test]
        inside[test] = shapely.contains_xy(polygon, self.x[tested], self.y[tested])
        return index[inside]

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


def boundary_cells(polygon, x0: float, y0: float, size: float, slack: float = 0.0):
    """Grid cells that the boundary of ``polygon`` may meet (with repeats).

    The grid has square cells of side ``size`` from ``(x0, y0)``; a cell is
    ``(i, j)`` = ``floor((x - x0) / size), floor((y - y0) / size)``. The rings
    are cut into pieces no longer than half a cell, and every cell meeting a
    piece's bounding box grown by ``slack`` (< a quarter cell) is returned:
    all the cells whose box grown by ``slack`` meets the boundary, and a few
    more.

    Examples
    --------
    >>> i, j = boundary_cells(shapely.box(0.5, 0.5, 2.5, 1.5), 0, 0, 1.0)
    >>> sorted(set(zip(i.tolist(), j.tolist())))
    [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]
    """
    rings = shapely.segmentize(shapely.get_rings(shapely.get_parts(polygon)), size / 2)
    coords, ring = shapely.get_coordinates(rings, return_index=True)
    same = ring[1:] == ring[:-1]
    grid = (coords - (x0, y0)) / size
    lo = np.floor(np.minimum(grid[:-1], grid[1:])[same] - slack / size).astype(np.int64)
    hi = np.floor(np.maximum(grid[:-1], grid[1:])[same] + slack / size).astype(np.int64)
    # a grown piece spans less than a cell a side, so at most two cells: its box's four
    # corner cells are all the cells it meets
    return (np.concatenate([lo[:, 0], hi[:, 0], lo[:, 0], hi[:, 0]]),
            np.concatenate([lo[:, 1], lo[:, 1], hi[:, 1], hi[:, 1]]))
