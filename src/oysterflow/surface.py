"""Robust local surface fits at the central line's nodes.

The paper (section 2.2) filters the scan noise by Poisson surface
reconstruction before taking the height of the nearest clipped point at each
node (step 7). The lift only needs the surface's height at the nodes, so the
same denoising can be had locally: through the points within ``radius`` (in
plan) of a node, fit a plane (``degree=1``) or a quadric (``degree=2``) by
iteratively reweighted least squares with Tukey's biweight, and take its
height at the node. Flying points and the noise then no longer lengthen the
line, and a node between points on a slope gets the surface's height, not
that of a point a few millimetres away.

All nodes are fitted together (one sort and a few ``bincount`` per
iteration), those of many shells too (:func:`fit_heights_many`), so a
shell costs about as much as its KD-tree query.
"""

from __future__ import annotations

import numpy as np

TUKEY = 4.685  # biweight tuning constant: 95% efficiency under Gaussian noise
MAD_TO_SIGMA = 1.4826


def design(dx: np.ndarray, dy: np.ndarray, degree: int) -> np.ndarray:
    """Columns of the local surface model at offsets ``(dx, dy)`` from the node, m.

    ``degree=1``: ``1, dx, dy`` (a plane); ``degree=2`` adds ``dx², dx·dy, dy²``.
    """
    columns = [np.ones_like(dx), dx, dy]
    if degree == 2:
        columns += [dx * dx, dx * dy, dy * dy]
    return np.stack(columns, axis=1)


def _group_median(owner: np.ndarray, value: np.ndarray, n_groups: int) -> np.ndarray:
    """Median of ``value`` per group (lower median; NaN for empty groups); owner sorted.

    The values are sorted, then stably by group (ties may fall in any order:
    they hold the same value), six times faster than ``np.lexsort``.
    """
    order = np.argsort(value)
    # radix sort on 16-bit groups
    groups = owner[order].astype(np.uint16) if n_groups <= 65536 else owner[order]
    order = order[np.argsort(groups, kind="stable")]
    counts = np.bincount(owner, minlength=n_groups)
    start = np.r_[0, np.cumsum(counts)[:-1]]
    out = np.full(n_groups, np.nan)
    has = counts > 0
    out[has] = value[order[start[has] + (counts[has] - 1) // 2]]
    return out


def fit_heights(nodes: np.ndarray, xyz: np.ndarray, tree, radius: float = 0.005,
                degree: int = 1, iterations: int = 3, min_points: int = 6,
                noise_floor: float = 1e-4):
    """Height of a robust local surface fit at each node.

    Parameters
    ----------
    nodes : ndarray, shape (m, 2)
        Plan positions, m.
    xyz : ndarray, shape (n, 3)
        The points, m.
    tree : scipy.spatial.cKDTree
        Over ``xyz[:, :2]``.
    radius : float or ndarray, shape (m,)
        Plan radius of the points fitted at each node, m.
    degree : {1, 2}
        Plane or quadric.
    iterations : int
        Reweighting steps after the start from the median height.
    min_points : int
        Nodes with fewer points within ``radius`` (or with degenerate
        geometry) get NaN.
    noise_floor : float
        Smallest residual scale, m (keeps a near-perfect fit from rejecting
        the points' rounding).

    Returns
    -------
    z : ndarray, shape (m,)
        Fitted heights, m (NaN where there is no fit).
    n_fit : ndarray of int, shape (m,)
        Points within ``radius`` of each node.

    Examples
    --------
    >>> from scipy.spatial import cKDTree
    >>> g = np.mgrid[0:21, 0:21].reshape(2, -1).T * 0.001
    >>> pts = np.c_[g, 0.2 * g[:, 0]]             # a plane rising 1:5 in x
    >>> pts[220, 2] += 0.05                       # a flying point at the node
    >>> z, n = fit_heights(np.array([[0.0105, 0.01]]), pts, cKDTree(pts[:, :2]))
    >>> round(float(z[0]), 6), int(n[0])
    (0.0021, 78)
    """
    return fit_heights_many([(nodes, xyz, tree, radius)], degree, iterations, min_points,
                            noise_floor)[0]


def fit_heights_many(fits, degree: int = 1, iterations: int = 3, min_points: int = 6,
                     noise_floor: float = 1e-4):
    """:func:`fit_heights` of many point sets (e.g. the shells of a tile) at once.

    Parameters
    ----------
    fits : list of (nodes, xyz, tree, radius)
        The first four arguments of :func:`fit_heights`, one tuple per set.
    degree, iterations, min_points, noise_floor
        As for :func:`fit_heights`.

    Returns
    -------
    list of (z, n_fit)
        What :func:`fit_heights` returns for each set: every node is fitted
        on its own points, so batching changes no result, only the cost
        (the reweighting's array operations run once for all the sets).
    """
    counts, near = [], []
    for nodes, xyz, tree, radius in fits:
        balls = tree.query_ball_point(nodes, radius)
        counts.append(np.fromiter(map(len, balls), dtype=np.int64, count=len(nodes)))
        if counts[-1].sum():
            near.append(xyz[np.concatenate(balls).astype(np.int64)])
    nodes = np.concatenate([f[0] for f in fits]).reshape(-1, 2)
    radius = np.concatenate([np.broadcast_to(np.asarray(f[3], dtype=float), (len(f[0]),))
                             for f in fits])
    z = _fit(nodes, np.concatenate(near) if near else None, np.concatenate(counts), radius,
             degree, iterations, min_points, noise_floor)
    cuts = np.cumsum([len(c) for c in counts])[:-1]
    return list(zip(np.split(z, cuts), counts, strict=True))


def _fit(nodes, near, n_fit, radius, degree, iterations, min_points, noise_floor):
    """The heights of :func:`fit_heights` given the points of each node (``near``,
    node after node; ``n_fit`` of them) and its radius."""
    m = len(nodes)
    z_out = np.full(m, np.nan)
    p = 3 if degree == 1 else 6
    if near is None:
        return z_out
    owner = np.repeat(np.arange(m), n_fit)
    # Offsets scaled by the radius keep the normal equations well conditioned.
    scale = radius[owner]
    dx = (near[:, 0] - nodes[owner, 0]) / scale
    dy = (near[:, 1] - nodes[owner, 1]) / scale
    z = near[:, 2]
    a = design(dx, dy, degree)
    columns = np.ascontiguousarray(a.T)  # one contiguous row per column of the model
    base = _group_median(owner, z, m)
    z = z - base[owner]  # heights relative to the node's median: small numbers
    fitted = np.zeros(len(z))
    ok = n_fit >= min_points
    beta = np.zeros((m, p))
    for _ in range(iterations + 1):
        residual = z - fitted
        scale = np.maximum(MAD_TO_SIGMA * _group_median(owner, np.abs(residual), m),
                           noise_floor)
        u = residual / (TUKEY * scale[owner])
        w = np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0)
        normal = np.zeros((m, p, p))
        rhs = np.zeros((m, p))
        for r in range(p):
            weighted = w * columns[r]
            rhs[:, r] = np.bincount(owner, weighted * z, minlength=m)
            for c in range(r, p):
                normal[:, r, c] = normal[:, c, r] = np.bincount(owner, weighted * columns[c],
                                                                minlength=m)
        solvable = ok & (np.linalg.cond(normal) < 1e8)
        beta[:] = 0.0
        beta[solvable] = np.linalg.solve(normal[solvable], rhs[solvable][..., None])[..., 0]
        fitted = np.einsum("ij,ij->i", a, beta[owner])
    z_out[solvable] = base[solvable] + beta[solvable, 0]
    return z_out
