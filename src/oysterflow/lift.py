"""Lifting 2D central lines to 3D (paper, step 7, and the jump rule of section 3).

Step 7 of the paper gives every central-line node "the height value of the
nearest clipped point". Here the 2D line is densified every ``step`` metres,
each node takes the Z of the nearest (in plan) inlier of its shell, or, by
the cleaning method, the height of a local surface fit or of the Poisson
surface at the node (:mod:`oysterflow.clean`); nodes within ``rim`` of the
outline (the line's ends, where the nearest points lie on the rim) are not
measured, and nodes whose height jumps away from their neighbours (the
paper's "unexpected or sudden jump in point height", from overhangs or
outlines cutting the neighbouring surface) are dropped and counted. Such
nodes are bridged by their neighbours (their height interpolated along the
line, and beyond the last measured node following the slope of the end
segment), so the LineString Z keeps the 2D line's ends on the outline;
``length_3d`` is its length.

Only the points within ``corridor`` of the central line can be the nearest
point of a node, so cleaning and the KD-tree use just that strip of the
shell (exactly the same strip whatever the tile grid). A node with no point
within ``corridor`` (a hole in the scan) is bridged the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import shapely
from scipy.spatial import cKDTree

from oysterflow.clean import (
    FAST_BUILD,
    Cleaning,
    NativeCrash,
    OutlierTest,
    Worker,
    poisson_heights,
    thinning,
)
from oysterflow.clip import CellIndex
from oysterflow.errors import OysterflowError
from oysterflow.surface import fit_heights_many

RADIUS_TO_EDGE = 0.7  # largest fit radius, as a share of the node's distance to the outline
POISSON_BATCH = 64  # shells per call of the Poisson worker (poisson_heights packs them)
FIT_BATCH = 256  # shells per call of the surface fit (its array operations, batched)


@dataclass(frozen=True)
class Lifting:
    """Lift settings: the keys of the workflow config's ``lift:`` section and
    the options of ``oysterflow tile``, ``clip`` and ``lift`` of the same names.

    Attributes
    ----------
    step : float
        Node spacing along the 2D central line, m.
    corridor : float
        Half-width of the strip of points around the line that the lift uses, m.
    jump : float
        Height jump that drops a node, m: a node whose Z differs from the
        running median of its neighbours by more than this is dropped.
    window : int
        Nodes in the running median (odd); internal (:data:`INTERNAL`): the
        jump rule was tuned with it, it is not a config key.
    min_points : int
        Fewer clipped points than this gives ``failed:no_points``.
    rim : float
        Nodes this close to the outline are extrapolated, m: there (the
        line's two ends) the nearest points lie on the rim or beside the
        crest, and the line would dip or rise at its tips; their height
        follows the slope of the measured nodes next to them.
    """

    INTERNAL: ClassVar[tuple[str, ...]] = ("window",)

    step: float = 0.01
    corridor: float = 0.01
    jump: float = 0.01
    window: int = 5
    min_points: int = 10
    rim: float = 0.002

    def __post_init__(self):
        if not self.step > 0 or not self.corridor > 0:
            raise OysterflowError("step and corridor must be positive")


def densify(line, step: float) -> np.ndarray:
    """Nodes every ~``step`` m along ``line`` (ends kept), as an ``(n, 2)`` array.

    Examples
    --------
    >>> densify(shapely.LineString([(0, 0), (0.1, 0)]), 0.03).round(3).tolist()
    [[0.0, 0.0], [0.025, 0.0], [0.05, 0.0], [0.075, 0.0], [0.1, 0.0]]
    """
    n = max(int(np.ceil(line.length / step)), 1) + 1
    at = np.linspace(0.0, line.length, n)
    return shapely.get_coordinates(shapely.line_interpolate_point(line, at))


def height_jumps(z: np.ndarray, jump: float = 0.01, window: int = 5) -> np.ndarray:
    """Mask of nodes whose height jumps away from the running median of their neighbours.

    Examples
    --------
    >>> z = np.array([0.0, 0.001, 0.002, 0.05, 0.004, 0.005, 0.006])
    >>> height_jumps(z).tolist()
    [False, False, False, True, False, False, False]
    """
    if len(z) < 3:
        return np.zeros(len(z), dtype=bool)
    return np.abs(z - running_median(z, min(window, len(z)))) > jump


def running_median(z: np.ndarray, size: int) -> np.ndarray:
    """Median of each value's ``size`` neighbours, the ends repeated beyond the line.

    That of ``scipy.ndimage.median_filter(z, size, mode="nearest")`` (for an even
    ``size``, the upper of the two middle values), without importing
    ``scipy.ndimage``, which costs a tile job more than all its medians.

    Examples
    --------
    >>> running_median(np.array([0.0, 1.0, 9.0, 3.0, 4.0]), 3).tolist()
    [0.0, 1.0, 3.0, 4.0, 4.0]
    """
    half = size // 2
    padded = np.pad(z, (half, size - 1 - half), mode="edge")
    return np.sort(np.lib.stride_tricks.sliding_window_view(padded, size), axis=1)[:, half]


def lift_line(line, xyz: np.ndarray, lifting: Lifting = Lifting(), outliers=None,
              fit: Cleaning | None = None, outline=None, worker=None):
    """Lift one 2D central line onto a shell's (cleaned) points.

    Parameters
    ----------
    line : shapely.LineString
        2D central line, m.
    xyz : ndarray, shape (n, 3)
        The shell's cleaned points near the line, m.
    lifting : Lifting
    outliers : oysterflow.clean.OutlierTest, optional
        Over ``xyz``: each node then takes the nearest *inlier*, and only the
        candidates near the nodes are tested (the same result as removing the
        outliers first, for a fraction of the cost).
    fit : oysterflow.clean.Cleaning, optional
        With method ``surface``: each node takes the height of a robust local
        surface fit (:func:`oysterflow.surface.fit_heights`) through the
        points within ``fit.fit_radius`` (less near the outline: at most
        ``RADIUS_TO_EDGE`` times the node's distance to it), the strip thinned
        to about ten points per ``fit_radius`` squared
        (:func:`oysterflow.clean.thinning`). With method
        ``poisson``: the height of the Poisson surface through the points
        (:func:`oysterflow.clean.poisson_heights`) above or below the
        nearest point. A node without such a height takes the nearest point
        within ``corridor``, as without ``fit``.
    outline : shapely.Polygon, optional
        The shell's outline: nodes within ``lifting.rim`` of it are not
        measured (their height is extrapolated from the measured nodes).
    worker : callable, optional
        Runs :func:`oysterflow.clean.poisson_heights` (e.g. a
        :class:`oysterflow.clean.Worker`, in a separate process).

    Returns
    -------
    line_3d : shapely.LineString (Z) or None
    n_nodes : int
        Nodes whose height was measured (not dropped).
    n_jumps : int
        Nodes dropped as height jumps; like nodes without points within
        ``corridor``, their height is interpolated from their neighbours.
    length_3d : float
        Length of ``line_3d``, m (NaN when None).

    Examples
    --------
    >>> g = np.mgrid[0:101, 0:3].reshape(2, -1).T * [0.001, 0.005]
    >>> pts = np.c_[g, 0.5 * g[:, 0]]           # a 1:2 ramp
    >>> line3d, n, jumps, length = lift_line(shapely.LineString([(0, 0.005), (0.1, 0.005)]), pts)
    >>> n, jumps, round(length, 4)
    (11, 0, 0.1118)
    """
    if fit is not None and fit.method == "surface":
        return _lift_surface(line, xyz, lifting, outliers, fit, outline)
    nearest = nearest_heights(line, xyz, lifting, outliers)
    if nearest is None:
        return None, 0, 0, np.nan
    nodes, z, covered, plan = nearest
    if fit is not None and fit.method == "poisson":
        fitted = (worker or poisson_heights)([(nodes, xyz, z)], fit)[0]
        z = np.where(np.isnan(fitted), z, fitted)
    return line_3d(nodes, z, covered, outline, lifting)


def _lift_surface(line, xyz, lifting: Lifting, outliers, fit: Cleaning, outline):
    """:func:`lift_line` with the local surface fit (:func:`_lift_surfaces` of one shell)."""
    return _lift_surfaces([(line, xyz, outliers, outline)], lifting, fit)[0]


def _lift_surfaces(shells, lifting: Lifting, fit: Cleaning) -> list:
    """:func:`lift_line` with the local surface fit, of shells ``(line, xyz, outliers,
    outline)``, all fitted in one :func:`oysterflow.surface.fit_heights_many`.

    A node the fit leaves without a height takes its nearest (inlier) point,
    as in :func:`nearest_heights`; the others never need it, nor do the nodes
    within ``lifting.rim`` of the outline, which are not measured: the outlier
    test and the KD-tree of the whole strip are made only for the few nodes
    left (none on most shells).
    """
    out = [(None, 0, 0, np.nan)] * len(shells)
    todo, fits = [], []
    for k, (line, xyz, _, outline) in enumerate(shells):
        if len(xyz) == 0:
            continue
        nodes = densify(line, lifting.step)
        # The fit's disc shrinks near the outline, where the surface bends to the rim.
        edge = _edge_distance(nodes, outline)
        radius = np.clip(RADIUS_TO_EDGE * edge, fit.fit_radius / 8, fit.fit_radius)
        step = thinning(xyz, fit.fit_radius)  # a few dozen points per disc are plenty
        sample = xyz[::step] if step > 1 else xyz
        plan = cKDTree(sample[:, :2], **FAST_BUILD)
        todo.append((k, edge, step, plan))
        fits.append((nodes, sample, plan, radius))
    heights = fit_heights_many(fits, fit.fit_degree)
    for (k, edge, step, plan), (nodes, *_), (z, _) in zip(todo, fits, heights, strict=True):
        _, xyz, outliers, outline = shells[k]
        covered = ~np.isnan(z)
        left = np.flatnonzero(~covered & (edge >= lifting.rim))
        if len(left):
            if step > 1:
                plan = cKDTree(xyz[:, :2], **FAST_BUILD)
            distance, nearest = _nearest(plan, nodes[left], outliers, lifting.corridor)
            z[left], covered[left] = xyz[nearest, 2], distance <= lifting.corridor
        out[k] = line_3d(nodes, z, covered, outline, lifting, edge)
    return out


def nearest_heights(line, xyz: np.ndarray, lifting: Lifting, outliers=None):
    """The nodes of ``line`` and the height of each one's nearest (inlier) point.

    Returns
    -------
    nodes : ndarray (m, 2)
    z : ndarray (m,)
    covered : ndarray of bool (m,)
        Nodes with that point within ``lifting.corridor``.
    plan : scipy.spatial.cKDTree
        Over ``xyz[:, :2]``.

    None when ``xyz`` is empty.
    """
    if len(xyz) == 0:
        return None
    nodes = densify(line, lifting.step)
    plan = cKDTree(xyz[:, :2], **FAST_BUILD)
    distance, nearest = _nearest(plan, nodes, outliers, lifting.corridor)
    return nodes, xyz[nearest, 2], distance <= lifting.corridor, plan


def _nearest(plan, nodes, outliers, reach: float):
    """Distance and index of each node's nearest point, or nearest inlier within ``reach``."""
    if outliers is None:
        return plan.query(nodes)
    return _nearest_inliers(plan, nodes, outliers, reach)


def _edge_distance(nodes, outline):
    if outline is None:
        return np.full(len(nodes), np.inf)
    return shapely.distance(outline.boundary, shapely.points(nodes))


def line_3d(nodes, z, covered, outline, lifting: Lifting, edge=None):
    """The 3D line from the nodes' heights (the tip rule, the jumps, the bridges).

    Nodes within ``lifting.rim`` of ``outline`` (``edge``: their distances to
    it, when known) and those not ``covered`` are not measured; height jumps
    are dropped; the rest is bridged (:func:`bridge`). Returns what
    :func:`lift_line` does.
    """
    edge = _edge_distance(nodes, outline) if edge is None else edge
    covered = covered & (edge >= lifting.rim)
    measured, z = np.flatnonzero(covered), z[covered]
    jumps = height_jumps(z, lifting.jump, lifting.window)
    measured, z = measured[~jumps], z[~jumps]
    if len(measured) < 2:
        return None, len(measured), int(jumps.sum()), np.nan
    along = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(nodes, axis=0), axis=1))]
    xyz_line = np.c_[nodes, bridge(along, along[measured], z)]
    steps = np.diff(xyz_line, axis=0)
    return (shapely.LineString(xyz_line), len(measured), int(jumps.sum()),
            float(np.linalg.norm(steps, axis=1).sum()))


def bridge(along: np.ndarray, at: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Heights at every node from those measured at ``at`` (m along the line).

    Between measured nodes the height is interpolated; beyond the first and
    the last it follows the slope of the end segment, so the 3D line keeps
    the 2D line's ends on the outline and an arched shell keeps its descent.

    Examples
    --------
    >>> bridge(np.arange(5.0), np.array([1.0, 2.0, 3.0]), np.array([1.0, 3.0, 2.0])).tolist()
    [-1.0, 1.0, 3.0, 2.0, 1.0]
    """
    out = np.interp(along, at, z)
    if len(at) >= 2:
        head, tail = along < at[0], along > at[-1]
        out[head] = z[0] + (along[head] - at[0]) * (z[1] - z[0]) / (at[1] - at[0])
        out[tail] = z[-1] + (along[tail] - at[-1]) * (z[-1] - z[-2]) / (at[-1] - at[-2])
    return out


def _nearest_inliers(plan, nodes, outliers, reach: float, candidates: int = 8):
    """Nearest inlier (in plan) within ``reach`` of each node; distance inf where none is.

    Most nearest points are inliers, so the ``candidates`` nearest points are
    tested rank by rank, each rank only for the nodes still without an inlier;
    a node whose candidates are all outliers then tests every point within reach.
    """
    k = min(candidates, plan.n)
    # the bound is exclusive: nextafter keeps a point at exactly ``reach``
    d, i = plan.query(nodes, k=k, distance_upper_bound=np.nextafter(reach, np.inf))
    d, i = d.reshape(len(nodes), k), i.reshape(len(nodes), k)
    distance, nearest = np.full(len(nodes), np.inf), np.zeros(len(nodes), dtype=np.int64)
    todo = np.arange(len(nodes))
    for rank in range(k):
        todo = todo[np.isfinite(d[todo, rank])]  # no more points within reach
        found = todo[_inliers(outliers, i[todo, rank])]
        distance[found], nearest[found] = d[found, rank], i[found, rank]
        todo = np.setdiff1d(todo, found, assume_unique=True)
        if not len(todo):
            return distance, nearest
    balls = plan.query_ball_point(nodes[todo], reach)
    owner = np.repeat(todo, [len(b) for b in balls])
    near = np.concatenate(balls).astype(np.int64)
    keep = _inliers(outliers, near)
    owner, near = owner[keep], near[keep]
    gap = np.hypot(*(plan.data[near] - nodes[owner]).T)
    first = np.lexsort((gap, owner))
    owner, near, gap = owner[first], near[first], gap[first]
    lead = np.r_[True, owner[1:] != owner[:-1]][:len(owner)]  # no inlier left: none
    distance[owner[lead]], nearest[owner[lead]] = gap[lead], near[lead]
    return distance, nearest


def _inliers(outliers, index) -> np.ndarray:
    """Inlier mask of points ``index`` (repeats tested once)."""
    unique, where = np.unique(index, return_inverse=True)
    return outliers.inliers(unique)[where]


def corridor_points(index: CellIndex, outline, line, corridor: float) -> np.ndarray:
    """The points of a shell within ``corridor`` of its central line.

    Those inside both the outline and the line's buffer, in a canonical order
    (by a hash of their coordinates), so the result depends only on the
    points, not on the order a tile file holds them in.

    Examples
    --------
    >>> pts = np.array([[0.5, 0.02, 1.0], [0.2, 0.0, 2.0], [0.5, 0.3, 3.0], [1.5, 0.0, 4.0]])
    >>> strip = corridor_points(CellIndex(pts), shapely.box(0, -1, 1, 1),
    ...                         shapely.LineString([(0, 0), (1, 0)]), 0.05)
    >>> sorted(strip[:, 2].tolist())
    [1.0, 2.0]
    """
    strip = shapely.intersection(shapely.buffer(line, corridor), outline)
    pts = index.points_within(strip)
    return pts[np.argsort(_coordinate_hash(pts))]


_MIX = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9], dtype=np.uint64)


def _coordinate_hash(xyz: np.ndarray) -> np.ndarray:
    """A 64-bit hash of each point's coordinate bits: equal only for equal points
    (barring a 2**-64 chance), and five times cheaper to sort by than (x, y, z)."""
    bits = xyz.view(np.uint64)
    key = bits[:, 0] * _MIX[0]
    key ^= bits[:, 1] * _MIX[1]
    key ^= bits[:, 2] * _MIX[2]
    return key


def lift_shells(xyz: np.ndarray, outlines, lines, cleaning: Cleaning | None = None,
                lifting: Lifting | None = None, report=None) -> dict:
    """Clip, clean and lift every shell of a tile.

    Parameters
    ----------
    xyz : ndarray, shape (n, 3)
        The tile's points (its halo bounds), m.
    outlines : sequence of shapely.Polygon or None
    lines : sequence of shapely.LineString or None
        2D central lines, one per outline (None where it failed).
    cleaning : Cleaning, optional
        Default: ``Cleaning()``, the local surface fit.
    lifting : Lifting, optional
    report : callable, optional
        Gets a progress line now and then.

    Returns
    -------
    dict of str -> ndarray
        ``status`` (``ok``, ``failed:no_points``, ``failed:too_few_nodes``,
        ``failed:poisson`` where the Poisson worker process died twice, or
        ``""`` where there was no 2D line to lift), ``n_points``,
        ``n_nodes``, ``n_jumps``, ``length_3d`` and ``geometry``.
    """
    cleaning = cleaning or Cleaning()
    lifting = lifting or Lifting()
    n = len(outlines)
    out = _lifted(n)
    index = CellIndex(xyz)
    fit = cleaning if cleaning.method == "surface" else None
    batch = []  # Poisson: shells waiting for one call of the worker
    fits = []  # surface: shells waiting for one fit
    with Worker(poisson_heights, lean_open3d=True) as worker:
        for i, (outline, line) in enumerate(zip(outlines, lines, strict=True)):
            if outline is None or line is None:
                continue
            out["n_points"][i], strip = shell_points(index, outline, line, lifting)
            if strip is None:
                out["status"][i] = "failed:no_points"
                continue
            # Only the points near the nodes are tested for outliers (lift_line).
            outliers = (None if cleaning.method == "none"
                        else OutlierTest(strip, cleaning.outlier_neighbors, cleaning.outlier_std))
            if cleaning.method == "poisson":
                batch.append((i, strip, outline, nearest_heights(line, strip, lifting, outliers)))
                if len(batch) == POISSON_BATCH:
                    _lift_batch(batch, worker, cleaning, lifting, out)
                    batch = []
            elif fit is not None:
                fits.append((i, (line, strip, outliers, outline)))
                if len(fits) == FIT_BATCH:
                    _fit_batch(fits, lifting, fit, out)
                    fits = []
            else:
                _store(out, i, lift_line(line, strip, lifting, outliers, fit, outline))
            if report is not None and (i + 1) % 200 == 0:
                report(f"lifted {i + 1} / {n} shells")
        _lift_batch(batch, worker, cleaning, lifting, out)
        _fit_batch(fits, lifting, fit, out)
    return out


def _fit_batch(fits, lifting, fit, out):
    """Lift shells ``(i, (line, strip, outliers, outline))`` on one surface fit."""
    if fits:
        for (i, _), lifted in zip(fits, _lift_surfaces([f for _, f in fits], lifting, fit),
                                  strict=True):
            _store(out, i, lifted)


def lift_clipped(points, n_points, outlines, lines, cleaning: Cleaning,
                 lifting: Lifting | None = None, whole_outlines: bool = False) -> dict:
    """Lift every shell of a tile onto points that ``oysterflow clip`` cleaned.

    The second half of :func:`lift_shells`, for the clip-then-lift path:
    ``clip`` kept each shell's strip (or, with ``whole_outlines``, all the
    points inside its outline, of which the strip is taken here), cleaned
    by ``cleaning``; ``surface`` cleaning is the fit at the nodes, done
    here as :func:`lift_shells` does it.

    Parameters
    ----------
    points : sequence of ndarray (m, 3)
        Each shell's clipped points, m.
    n_points : ndarray of int
        Each shell's number of points inside its outline.
    outlines, lines : sequence of shapely geometries or None
    cleaning : Cleaning
        The cleaning ``clip`` applied.
    lifting : Lifting, optional
    whole_outlines : bool
        ``points`` hold whole outlines, not strips.

    Returns
    -------
    dict of str -> ndarray
        The columns of :func:`lift_shells`.
    """
    lifting = lifting or Lifting()
    out = _lifted(len(outlines))
    out["n_points"][:] = n_points
    fit = cleaning if cleaning.method == "surface" else None
    for i, (outline, line, pts) in enumerate(zip(outlines, lines, points, strict=True)):
        if outline is None or line is None:
            continue
        if n_points[i] < lifting.min_points:
            out["status"][i] = "failed:no_points"
            continue
        if whole_outlines:
            pts = corridor_points(CellIndex(pts), outline, line, lifting.corridor)
        outliers = (OutlierTest(pts, cleaning.outlier_neighbors, cleaning.outlier_std)
                    if fit is not None else None)
        _store(out, i, lift_line(line, pts, lifting, outliers, fit, outline))
    return out


def _lifted(n: int) -> dict:
    """The empty columns of ``n`` lifted shells (status ``""``: nothing to lift)."""
    return {
        "status": np.full(n, "", dtype=object),
        "n_points": np.zeros(n, dtype=np.int64),
        "n_nodes": np.zeros(n, dtype=np.int64),
        "n_jumps": np.zeros(n, dtype=np.int64),
        "length_3d": np.full(n, np.nan),
        "geometry": np.full(n, None, dtype=object),
    }


def _store(out, i, lifted):
    geometry, out["n_nodes"][i], out["n_jumps"][i], out["length_3d"][i] = lifted
    out["geometry"][i] = geometry
    out["status"][i] = "ok" if geometry is not None else "failed:too_few_nodes"


def _lift_batch(batch, worker, cleaning, lifting, out):
    """Lift shells ``(i, strip, outline, nearest_heights)`` on one Poisson call.

    If the worker dies on the batch, each shell is tried alone; one whose
    worker dies twice gets ``failed:poisson``.
    """
    batch = [b for b in batch if b[3] is not None]
    if not batch:
        return
    strips = [(near[0], strip, near[1]) for _, strip, _, near in batch]
    try:
        heights = worker(strips, cleaning)
    except NativeCrash:
        heights = []
        for one in strips:
            try:
                heights.append(worker([one], cleaning)[0])
            except NativeCrash:
                heights.append(None)
    for (i, _, outline, (nodes, z, covered, _)), fitted in zip(batch, heights, strict=True):
        if fitted is None:
            out["status"][i] = "failed:poisson"
            continue
        _store(out, i, line_3d(nodes, np.where(np.isnan(fitted), z, fitted), covered,
                               outline, lifting))


def shell_points(index: CellIndex, outline, line, lifting: Lifting):
    """A shell's number of clipped points and its strip of points along the line.

    Returns
    -------
    n_points : int
        Points inside the outline.
    strip : ndarray (m, 3) or None
        Points inside the outline within ``lifting.corridor`` of ``line``,
        not yet cleaned; None when the outline holds fewer than
        ``lifting.min_points`` points.
    """
    n_points = index.count_within(outline)
    if n_points < lifting.min_points:
        return n_points, None
    return n_points, corridor_points(index, outline, line, lifting.corridor)
