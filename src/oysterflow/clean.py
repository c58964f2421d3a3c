"""Point cleaning: statistical outlier removal and Poisson surface reconstruction.

The paper (section 2.2) removed outliers and filtered the scan noise with
Poisson surface reconstruction (Kazhdan et al. 2006), whose implicit
averaging also merges the overlapping scans. Three modes:

``none``
    the points as scanned;
``outlier``
    statistical outlier removal: a point whose mean distance to its ``k``
    nearest neighbours exceeds the set's mean of that distance by more than
    ``std_ratio`` standard deviations is dropped (scipy ``cKDTree``; mean and
    spread estimated on a regular sample of at most 500 points);
``poisson``
    outlier removal, then a Poisson surface (open3d) trimmed where its
    density of supporting points is low, and every kept point projected onto
    it; points that would move more than ``max_shift`` are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from oysterflow.errors import OysterflowError

CLEANING_MODES = ("surface", "poisson", "outlier", "none")


@dataclass(frozen=True)
class Cleaning:
    """Cleaning settings (all lengths in metres).

    Attributes
    ----------
    mode : {"poisson", "outlier", "none"}
    k : int
        Neighbours for the outlier statistics.
    std_ratio : float
        Outlier threshold in standard deviations of the mean kNN distance.
    depth : int
        Octree depth of the Poisson reconstruction (2**depth cells across).
    density_quantile : float
        Share of the least-supported Poisson vertices trimmed away.
    max_shift : float
        Largest move of a point onto the Poisson surface, m.
    """

    mode: str = "outlier"
    k: int = 8
    std_ratio: float = 2.0
    depth: int = 7
    density_quantile: float = 0.05
    max_shift: float = 0.005
    fit_radius: float = 0.005
    fit_degree: int = 1

    def __post_init__(self):
        if self.mode not in CLEANING_MODES:
            raise OysterflowError(f"cleaning must be one of {CLEANING_MODES}, "
                                  f"not {self.mode!r}")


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
        self.xyz, self.k = xyz, k
        self.tree = cKDTree(xyz, **FAST_BUILD) if len(xyz) > k else None
        if self.tree is not None:
            sample = self.mean_distance(np.arange(0, len(xyz),
                                                  -(-len(xyz) // STATS_SAMPLE)))
            self.threshold = sample.mean() + std_ratio * sample.std()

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


def poisson_surface(xyz: np.ndarray, depth: int = 7, density_quantile: float = 0.05,
                    k_normals: int = 16):
    """Poisson surface (Kazhdan et al. 2006) through the points, low-density parts trimmed.

    Normals are estimated from ``k_normals`` neighbours and turned upwards
    (+z): a reef scan sees the shells from above.

    Returns
    -------
    open3d.geometry.TriangleMesh
    """
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k_normals))
    cloud.orient_normals_to_align_with_direction(np.array([0.0, 0.0, 1.0]))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            cloud, depth=depth, linear_fit=False)
    density = np.asarray(density)
    mesh.remove_vertices_by_mask(density < np.quantile(density, density_quantile))
    return mesh


def project_to_surface(mesh, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on ``mesh`` and the distance each point moved, m.

    open3d's ray-casting scene works in float32: pass coordinates near the
    origin (the caller centres them) to keep sub-micrometre precision.
    """
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    query = o3d.core.Tensor(xyz.astype(np.float32))
    closest = scene.compute_closest_points(query)["points"].numpy().astype(np.float64)
    return closest, np.linalg.norm(closest - xyz, axis=1)


def clean(xyz: np.ndarray, cleaning: Cleaning = Cleaning()) -> np.ndarray:
    """Clean a set of points by ``cleaning.mode``.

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
    >>> len(clean(pts, Cleaning("outlier", k=4))), len(clean(pts, Cleaning("none")))
    (99, 100)
    """
    if cleaning.mode == "none" or len(xyz) == 0:
        return xyz
    xyz = xyz[remove_outliers(xyz, cleaning.k, cleaning.std_ratio)]
    if cleaning.mode == "outlier" or len(xyz) < 4 * cleaning.k:
        return xyz
    # Poisson works in a unit cube: centre the points so float precision is kept.
    centre = xyz.mean(axis=0)
    mesh = poisson_surface(xyz - centre, cleaning.depth, cleaning.density_quantile)
    if len(mesh.triangles) == 0:
        return xyz[:0]
    moved, shift = project_to_surface(mesh, xyz - centre)
    return (moved + centre)[shift <= cleaning.max_shift]
