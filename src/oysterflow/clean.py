"""Point cleaning: statistical outlier removal and Poisson surface reconstruction.

The paper (section 2.2) removed outliers and filtered the scan noise with
Poisson surface reconstruction (Kazhdan et al. 2006), whose implicit
averaging also merges the overlapping scans. Four methods
(:class:`Cleaning`); the lift (:func:`oysterflow.lift.lift_shells`) reads
``surface`` and ``poisson`` as heights at its nodes, :func:`clean` gives
cleaned points:

``surface``
    a robust local surface fit at each node of the central line
    (:mod:`oysterflow.surface`); :func:`clean` leaves the points as they are;

``none``
    the points as scanned;
``outlier``
    statistical outlier removal: a point whose mean distance to its
    ``outlier_neighbors`` nearest neighbours exceeds the set's mean of that
    distance by more than ``outlier_std`` standard deviations is dropped
    (scipy ``cKDTree``; mean and spread estimated on a regular sample of at
    most 500 points);
``poisson``
    outlier removal, then a Poisson surface (open3d) trimmed where its
    density of supporting points is low; the lift reads its height at the
    nodes (:func:`poisson_heights`: the strips of many shells packed into
    one reconstruction, run in a separate process by :class:`Worker` so a
    crash of the native code costs one shell, not the tile job);
    :func:`clean` projects every kept point onto it and drops those that
    would move more than ``poisson_max_shift``.
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from oysterflow.errors import OysterflowError

Method = Literal["surface", "poisson", "outlier", "none"]
METHODS = get_args(Method)


@dataclass(frozen=True)
class Cleaning:
    """Cleaning settings (all lengths in metres): the keys of the workflow
    config's ``cleaning:`` section and the options of ``oysterflow tile`` and
    ``oysterflow clip`` of the same names.

    Attributes
    ----------
    method : {"surface", "poisson", "outlier", "none"}
        Point cleaning: a surface fit at the nodes, a Poisson surface,
        outlier removal or none (the module's docstring).
    outlier_neighbors : int
        Neighbours of the kNN statistical outlier removal.
    outlier_std : float
        Outlier threshold in standard deviations of the mean kNN distance.
    poisson_depth : int
        Largest octree depth of the Poisson reconstruction (2**depth cells
        across the points' extent).
    poisson_trim : float
        Share of the least-supported Poisson vertices trimmed away.
    poisson_max_shift : float
        Largest move of a point onto the Poisson surface, m.
    poisson_cell : float
        Size of the Poisson octree's finest cells, m: the depth is chosen
        from the strips' extent (:func:`poisson_depth`) and the cube widened
        to cells of exactly this size (unless ``poisson_depth`` caps it), so
        the surface averages the noise over a few millimetres whatever the
        shell's size.
    fit_radius : float
        Plan radius of the points of the local surface fit at a node (method
        ``surface``, :func:`oysterflow.surface.fit_heights`), m.
    fit_degree : {1, 2}
        Local surface fit: 1 = plane, 2 = quadric.
    """

    method: Method = "surface"
    outlier_neighbors: int = 8
    outlier_std: float = 2.0
    poisson_depth: int = 8
    poisson_trim: float = 0.05
    poisson_max_shift: float = 0.005
    poisson_cell: float = 0.005
    fit_radius: float = 0.007
    fit_degree: Literal[1, 2] = 2

    def __post_init__(self):
        if self.method not in METHODS:
            raise OysterflowError(f"cleaning must be one of {METHODS}, "
                                  f"not {self.method!r}")
        if self.fit_degree not in (1, 2) or not self.fit_radius > 0 or not self.poisson_cell > 0:
            raise OysterflowError("fit_degree must be 1 or 2, fit_radius and poisson_cell "
                                  "positive")


FULL_DEPTH = 2  # depth to which the Poisson octree is complete
POINTS_PER_CELL = 10  # points per cell kept by default by thinning (the surface fit's disc)
POISSON_POINTS = 6  # points per finest Poisson cell (at 4: p90 0.55% against 0.48% on a TLS bed)
GAP_CELLS = 4  # Poisson cells between strips reconstructed together (B-spline support: 3)
PACK_DEPTH = 7  # deepest octree that packs strips: one square at 8 cost as much as three at 7
MARGIN = 1.1  # open3d's reconstruction cube over the points' extent (its default scale)
STATS_SAMPLE = 500  # points that estimate the mean and spread of kNN distances
# A tree queried a few hundred times is built faster unbalanced (same neighbours).
FAST_BUILD = {"balanced_tree": False, "compact_nodes": False}


class OutlierTest:
    """Statistical outlier removal that can be evaluated for a few points only.

    The mean and standard deviation of the mean kNN distance are estimated on
    every m-th point (at most ``STATS_SAMPLE`` of them), so the lift can test
    just the candidate points near its nodes, with the same verdicts as
    testing every point.

    Parameters
    ----------
    xyz : ndarray, shape (n, 3)
        Points, m.
    k : int
        Neighbours per point.
    std_ratio : float
        Threshold above the mean, in standard deviations.
    """

    def __init__(self, xyz: np.ndarray, k: int = 8, std_ratio: float = 2.0):
        self.xyz, self.k, self.std_ratio = xyz, k, std_ratio

    @functools.cached_property
    def tree(self):
        """KD-tree over the points (None with ``k`` points or fewer), built on first use:
        the surface fit's lift tests only the nodes its fit leaves without a height."""
        from scipy.spatial import cKDTree  # on use: the Poisson worker needs no scipy

        return cKDTree(self.xyz, **FAST_BUILD) if len(self.xyz) > self.k else None

    @functools.cached_property
    def threshold(self) -> float:
        """Largest mean kNN distance of an inlier, m."""
        n = len(self.xyz)
        sample = self.mean_distance(np.arange(0, n, -(-n // STATS_SAMPLE)))
        return sample.mean() + self.std_ratio * sample.std()

    def mean_distance(self, index) -> np.ndarray:
        """Mean distance of points ``xyz[index]`` to their k nearest neighbours, m."""
        distance, _ = self.tree.query(self.xyz[index], k=self.k + 1)
        return distance[:, 1:].mean(axis=1)

    def inliers(self, index=None) -> np.ndarray:
        """Inlier mask of ``xyz[index]`` (all points by default)."""
        index = np.arange(len(self.xyz)) if index is None else np.asarray(index)
        if self.tree is None:
            return np.ones(len(index), dtype=bool)
        return self.mean_distance(index) <= self.threshold


def remove_outliers(xyz: np.ndarray, k: int = 8, std_ratio: float = 2.0) -> np.ndarray:
    """Inlier mask of statistical outlier removal (see :class:`OutlierTest`).

    A point whose mean distance to its ``k`` nearest neighbours exceeds the
    mean of that distance by more than ``std_ratio`` standard deviations is
    an outlier.

    Returns
    -------
    ndarray of bool, shape (n,)

    Examples
    --------
    >>> g = np.mgrid[0:10, 0:10].reshape(2, -1).T * 0.001
    >>> pts = np.c_[g, np.zeros(100)]
    >>> pts[5, 2] = 0.05                       # a flying point 5 cm up
    >>> mask = remove_outliers(pts, k=4)
    >>> bool(mask[5]), int(mask.sum())
    (False, 99)
    """
    return OutlierTest(xyz, k, std_ratio).inliers()


def poisson_depth(extent: float, cell: float, max_depth: int) -> int:
    """Octree depth whose finest cells are at most ``cell`` (m) over ``extent`` (m).

    open3d fits the octree to a cube ``MARGIN`` (1.1) times the points'
    largest extent; :func:`poisson_surface` then widens the cube so its
    cells are ``cell`` exactly, unless ``max_depth`` caps the depth.

    Examples
    --------
    >>> poisson_depth(0.15, 0.005, 8), poisson_depth(0.15, 0.001, 8), poisson_depth(0.01, 0.005, 8)
    (6, 8, 3)
    """
    depth = int(np.ceil(np.log2(max(MARGIN * extent / cell, 1.0))))
    return int(np.clip(depth, 3, max_depth))


def thinning(xyz: np.ndarray, cell: float, per_cell: int = POINTS_PER_CELL) -> int:
    """Step ``m`` such that every m-th point leaves about ``per_cell`` points per cell.

    The density is the points per occupied ``cell`` x ``cell`` square in plan
    (the first two columns of ``xyz``).
    Points in a canonical, pseudo-random order (:func:`oysterflow.lift.corridor_points`)
    make every m-th point a uniform sample.

    Examples
    --------
    >>> g = np.mgrid[0:100, 0:100].reshape(2, -1).T * 0.0005    # 400 points/cm²
    >>> thinning(np.c_[g, np.zeros(len(g))], 0.005)
    10
    """
    keys = np.floor(xyz[:, :2] / cell).astype(np.int64)
    occupied = len(np.unique(keys[:, 0] * 2**32 + keys[:, 1]))
    return max(int(len(xyz) // (occupied * per_cell)), 1)


def poisson_surface(xyz: np.ndarray, depth: int = 7, density_quantile: float = 0.05,
                    k_normals: int = 16, cell: float | None = None):
    """Poisson surface (Kazhdan et al. 2006) through the points, low-density parts trimmed.

    Normals are estimated from ``k_normals`` neighbours and turned upwards
    (+z): a reef scan sees the shells from above. The reconstruction runs on
    one thread: open3d's multi-threaded Poisson crashes now and then
    (a data race; Open3D issue 6828), and the tile jobs run side by side anyway.
    The octree is complete only to depth ``FULL_DEPTH``, and adapts to the
    points below it: a strip fills a small part of its cube, and open3d's
    default (5) costs four times the solve. With ``cell`` (m), the cube is
    widened (never narrowed) to ``2**depth`` cells of that size.

    Returns
    -------
    open3d.geometry.TriangleMesh
    """
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k_normals))
    cloud.orient_normals_to_align_with_direction(np.array([0.0, 0.0, 1.0]))
    extent = float(np.ptp(xyz, axis=0).max()) if len(xyz) else 0.0
    scale = MARGIN if cell is None or extent == 0 else max(MARGIN, 2**depth * cell / extent)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            cloud, depth=depth, scale=scale, linear_fit=False, n_threads=1,
            full_depth=min(FULL_DEPTH, depth))
    density = np.asarray(density)
    mesh.remove_vertices_by_mask(density < np.quantile(density, density_quantile))
    return mesh


def _scene(mesh):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene


def project_to_surface(mesh, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on ``mesh`` and the distance each point moved, m.

    open3d's ray-casting scene works in float32: pass coordinates near the
    origin (the caller centres them) to keep sub-micrometre precision.
    """
    import open3d as o3d

    query = o3d.core.Tensor(xyz.astype(np.float32))
    closest = _scene(mesh).compute_closest_points(query)["points"].numpy().astype(np.float64)
    return closest, np.linalg.norm(closest - xyz, axis=1)


def surface_heights(mesh, start: np.ndarray, reach: float) -> np.ndarray:
    """Height of ``mesh`` straight above or below each of ``start`` (n, 3), m.

    A vertical ray goes up and one down from each start; the nearer hit within
    ``reach`` wins (NaN where neither hits), so a node takes the sheet of the
    surface through its own points, not a fold of the closed Poisson surface.
    Coordinates near the origin, as for :func:`project_to_surface`.
    """
    import open3d as o3d

    rays = np.zeros((2 * len(start), 6), dtype=np.float32)
    rays[:, :3] = np.r_[start, start]
    rays[:len(start), 5], rays[len(start):, 5] = 1.0, -1.0
    hit = _scene(mesh).cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(2, -1)
    up = hit[0] <= hit[1]
    t = np.where(up, hit[0], hit[1]).astype(np.float64)
    z = start[:, 2] + np.where(up, t, -t)
    return np.where(t <= reach, z, np.nan)


def poisson_heights(strips, cleaning: Cleaning) -> list[np.ndarray]:
    """Heights of the Poisson surface through each strip's points at its nodes.

    Each strip's points are thinned to about ``POISSON_POINTS`` per cell
    (:func:`thinning`; the paper also "reduced the amount of data") and
    cleared of outliers, then turned so its chord runs along x and laid with
    the others, ``GAP_CELLS`` cells apart, in rows across a square: the
    smallest whose octree of ``cleaning.poisson_cell`` cells (:func:`poisson_depth`,
    at most ``cleaning.poisson_depth`` levels) holds them all, else the largest,
    again for those left. One Poisson reconstruction (:func:`poisson_surface`)
    serves many shells, since much of its cost is fixed per call and grows
    with the depth, while the rest follows the area covered by points.
    Vertical rays read it at each node (:func:`surface_heights`, within
    ``cleaning.poisson_max_shift`` of the start).

    Parameters
    ----------
    strips : sequence of (nodes, xyz, start)
        ``nodes`` (m, 2) and ``xyz`` (n, 3), m, and ``start`` (m,), a height
        near the surface at each node (e.g. the nearest point's), m.
    cleaning : Cleaning

    Returns
    -------
    list of ndarray, shape (m,)
        Heights, m; NaN where the surface is not within ``max_shift`` (all
        NaN for a strip with fewer than ``4 k`` inliers).

    Examples
    --------
    >>> x, y = np.mgrid[0:0.1:0.002, -0.01:0.01:0.002].reshape(2, -1)
    >>> xyz = np.c_[x, y, 0.2 * x + 0.0005 * np.sin(1e4 * x * y)]   # a noisy 1:5 ramp
    >>> nodes = np.c_[np.linspace(0.01, 0.09, 5), np.zeros(5)]
    >>> z = poisson_heights([(nodes, xyz, 0.2 * nodes[:, 0])], Cleaning("poisson"))[0]
    >>> bool(np.all(np.abs(z - 0.2 * nodes[:, 0]) < 0.001))
    True
    """
    heights = [np.full(len(nodes), np.nan) for nodes, _, _ in strips]
    laid = [_lay(nodes, xyz, start, cleaning) for nodes, xyz, start in strips]
    todo = sorted((i for i, piece in enumerate(laid) if piece is not None),
                  key=lambda i: -laid[i][2])
    while todo:
        depth, offsets, todo = _pack([laid[i][2:4] for i in todo], todo, cleaning)
        points = np.concatenate([laid[i][0] + [*xy, 0.0] for i, xy in offsets.items()])
        # float32 rays and open3d's unit cube: coordinates near the origin
        centre = points.mean(axis=0)
        mesh = poisson_surface(points - centre, depth, cleaning.poisson_trim,
                               cell=cleaning.poisson_cell)
        if len(mesh.triangles) == 0:
            continue
        starts = [laid[i][1] + [*xy, 0.0] - centre for i, xy in offsets.items()]
        z = surface_heights(mesh, np.concatenate(starts), cleaning.poisson_max_shift)
        for i, part in zip(offsets, np.split(z, np.cumsum([len(s) for s in starts])[:-1]),
                           strict=True):
            heights[i] = part + centre[2] + laid[i][4]
    return heights


def _pack(sizes, ids, cleaning):
    """Shelf packing of strips (length, width) into the smallest square that holds them.

    ``ids`` are sorted by decreasing length. The square's side is what an
    octree of ``cleaning.poisson_cell`` cells spans at a depth up to
    ``cleaning.poisson_depth`` (at least the longest strip). Returns the depth, the
    plan offset of each strip placed, and the ids left for the next square.
    """
    gap = GAP_CELLS * cleaning.poisson_cell
    low = poisson_depth(sizes[0][0], cleaning.poisson_cell, cleaning.poisson_depth)
    for depth in range(low, max(low, min(PACK_DEPTH, cleaning.poisson_depth)) + 1):
        side = max(2**depth * cleaning.poisson_cell / MARGIN, sizes[0][0])
        offsets, left = _shelves(sizes, ids, gap, side)
        if not left:
            break
    return depth, offsets, left


def _shelves(sizes, ids, gap, side):
    """Strips placed in rows across a square of ``side``: offsets and the ids left."""
    rows = []  # [y, height, x used]
    offsets, left, top = {}, [], 0.0
    for i, (length, width) in zip(ids, sizes, strict=True):
        row = next((r for r in rows if r[2] + length <= side and width <= r[1]), None)
        if row is None and (not rows or top + width <= side):
            row = [top, width, 0.0]
            rows.append(row)
            top += width + gap
        if row is None:
            left.append(i)
            continue
        offsets[i] = (row[2], row[0])
        row[2] += length + gap
    return offsets, left


def _lay(nodes, xyz, start, cleaning):
    """A strip's inliers and ray starts turned to run along x from the origin.

    Returns ``(points, starts, length, width, z0)``, or None with too few
    inliers; heights are relative to ``z0``, the strip's median. The strip
    is thinned in the turned frame, so a strip gives the same points wherever
    it lies; the outlier test is open3d's (the same statistic as
    :func:`remove_outliers` over all the thinned points), so the worker
    process needs no scipy.
    """
    import open3d as o3d

    chord = nodes[-1] - nodes[0]
    angle = np.arctan2(chord[1], chord[0]) if np.any(chord) else 0.0
    turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    plan = (xyz[:, :2] - nodes[0]) @ turn  # rows times the rotation by -angle
    z0 = float(np.median(xyz[:, 2]))
    local = np.c_[plan, xyz[:, 2] - z0][::thinning(plan, cleaning.poisson_cell, POISSON_POINTS)]
    if len(local) > cleaning.outlier_neighbors:
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(local))
        kept = cloud.remove_statistical_outlier(cleaning.outlier_neighbors + 1,
                                                cleaning.outlier_std)[1]
        local = local[kept]
    if len(local) < 4 * cleaning.outlier_neighbors:
        return None
    at = (nodes - nodes[0]) @ turn
    low = np.minimum(local[:, :2].min(axis=0), at.min(axis=0))
    high = np.maximum(local[:, :2].max(axis=0), at.max(axis=0))
    local[:, :2] -= low
    return (local, np.c_[at - low, start - z0], float(high[0] - low[0]),
            float(high[1] - low[1]), z0)


class NativeCrash(RuntimeError):
    """The worker process of a native call died (e.g. a segmentation fault)."""


# The worker: the parent's sys.path arrives first on standard input, then
# pickled (target, args) requests; replies go back on the original stdout.
_SERVE = ("import pickle, sys; sys.path[:] = pickle.load(sys.stdin.buffer); "
          "from oysterflow.clean import _serve; _serve({lean})")


def _serve(lean: bool = False):
    """Answer pickled ``(target, args)`` requests on standard input until it closes.

    Each reply is ``(True, result)`` or ``(False, exception)``. Standard output
    and error then go to /dev/null (PoissonRecon prints warnings there that
    no verbosity setting silences), and the process ends with its parent
    (Linux: a killed tile job leaves no idle worker behind). With ``lean``,
    open3d is imported first, without its ``visualization`` package: that
    package imports dash and plotly, half the CPU of importing open3d, and
    the worker draws nothing.
    """
    import ctypes
    import os
    import pickle
    import signal
    import sys

    requests, replies = sys.stdin.buffer, os.fdopen(os.dup(1), "wb")
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.dup2(null, 2)
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if lean:
        import types

        sys.modules["open3d.visualization"] = types.ModuleType("open3d.visualization")
        import open3d  # noqa: F401
    while True:
        try:
            target, args = pickle.load(requests)
        except EOFError:
            return
        try:
            reply = pickle.dumps((True, target(*args)), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # noqa: BLE001 - the caller re-raises it
            try:
                reply = pickle.dumps((False, exc))
            except Exception:  # noqa: BLE001 - an exception that does not pickle
                reply = pickle.dumps((False, RuntimeError(repr(exc))))
        replies.write(reply)
        replies.flush()


class Worker:
    """Calls ``target`` in a separate process, so a crash of native code is caught.

    One process (started on first use, a fresh interpreter that imports
    only what ``target`` needs: no state inherited from threads of the
    parent, no re-import of its main script) serves the calls in turn. If it
    dies, the call is retried once in a fresh process; a second death raises
    :class:`NativeCrash`, and the next call starts a fresh process again.
    Exceptions of ``target`` reach the caller. With ``lean_open3d``, the
    process imports open3d without its drawing code (see :func:`_serve`);
    once a process has died, the next ones import all of it, in case that
    was the cause. Use as a context manager, or call :meth:`close`.

    Examples
    --------
    >>> with Worker(abs) as worker:
    ...     worker(-3)
    3
    """

    def __init__(self, target, lean_open3d: bool = False):
        self.target, self.lean, self.process = target, lean_open3d, None

    def __call__(self, *args):
        import pickle

        for _ in range(2):
            try:
                if self.process is None:
                    self._start()
                pickle.dump((self.target, args), self.process.stdin,
                            protocol=pickle.HIGHEST_PROTOCOL)
                self.process.stdin.flush()
                done, value = pickle.load(self.process.stdout)
            except (BrokenPipeError, EOFError, pickle.UnpicklingError):
                status, self.lean = self.close(), False
                continue
            if not done:
                raise value
            return value
        raise NativeCrash(f"the worker process of {getattr(self.target, '__name__', 'a call')} "
                          f"died twice (exit status {status})")

    def _start(self):
        import pickle
        import subprocess
        import sys

        self.process = subprocess.Popen([sys.executable, "-c", _SERVE.format(lean=self.lean)],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        pickle.dump(sys.path, self.process.stdin)
        self.process.stdin.flush()

    def close(self):
        """End the process (if any); returns its exit status (negative: the signal)."""
        if self.process is None:
            return None
        process, self.process = self.process, None
        for pipe in (process.stdin, process.stdout):
            with contextlib.suppress(OSError):  # a dead worker's pipe
                pipe.close()
        return process.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def clean(xyz: np.ndarray, cleaning: Cleaning = Cleaning()) -> np.ndarray:
    """Clean a set of points by ``cleaning.method``.

    Parameters
    ----------
    xyz : ndarray, shape (n, 3)
        Points, m.
    cleaning : Cleaning

    Returns
    -------
    ndarray, shape (m, 3)
        The cleaned points (m <= n), in the order of the input.

    Examples
    --------
    >>> g = np.mgrid[0:10, 0:10].reshape(2, -1).T * 0.001
    >>> pts = np.c_[g, np.zeros(100)]
    >>> pts[5, 2] = 0.05
    >>> len(clean(pts, Cleaning("outlier", outlier_neighbors=4))), len(clean(pts, Cleaning("none")))
    (99, 100)
    """
    if cleaning.method in ("none", "surface") or len(xyz) == 0:
        return xyz
    xyz = xyz[remove_outliers(xyz, cleaning.outlier_neighbors, cleaning.outlier_std)]
    if cleaning.method == "outlier" or len(xyz) < 4 * cleaning.outlier_neighbors:
        return xyz
    # Poisson works in a unit cube: centre the points so float precision is kept.
    centre = xyz.mean(axis=0)
    extent = float(np.ptp(xyz, axis=0).max())
    depth = poisson_depth(extent, cleaning.poisson_cell, cleaning.poisson_depth)
    mesh = poisson_surface(xyz - centre, depth, cleaning.poisson_trim, cell=cleaning.poisson_cell)
    if len(mesh.triangles) == 0:
        return xyz[:0]
    moved, shift = project_to_surface(mesh, xyz - centre)
    return (moved + centre)[shift <= cleaning.poisson_max_shift]
