"""Synthetic TLS point clouds of a generated reef, with a known 3D truth.

The scene is the top surface a scanner sees (paper, section 2.2, Fig. 2):

* a tilted, undulating reef bed;
* on it, each shell of :func:`oysterflow.synth.reef`: a convex-up valve is a
  dome over its outline, a convex-down valve a dish (rim high, central line
  low); shells with an ``arch`` are bent upwards along their length by
  ``arch`` times their length (0.15-0.3 makes the paper's "strongly curved"
  shells, with 3D lengths over 10-20% above 2D);
* encrusters (barnacles, oyster fragments) on shells with ``overlap > 0``:
  Gaussian bumps, which the true length ignores;
* scan noise (Gaussian in Z) and flying outlier points.

The true 3D length of a shell is its true central line draped on the shell
surface (without encrusters). Points are uniform in plan at a chosen
density (the Stetten reef: about 150 points/cm²) and are generated and
written strip by strip, so a cloud of any size is made in bounded memory.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from scipy.spatial import cKDTree

from oysterflow.clip import CellIndex

SAMPLE = 0.001  # spacing of the line and boundary samples that define a shell surface, m
THICKNESS_RATIO = 0.12  # shell relief as a share of its width
RIM = 0.25  # height of the outline edge above the bed, as a share of the relief


@dataclass(frozen=True)
class Bed:
    """A tilted, undulating reef bed ``z = z0 + slope·(x, y) + amplitude·sin·cos``, m."""

    x0: float
    y0: float
    z0: float = 180.0
    slope_x: float = 0.08
    slope_y: float = -0.05
    amplitude: float = 0.03
    wavelength_x: float = 1.7
    wavelength_y: float = 2.3

    def __call__(self, x, y):
        dx, dy = np.asarray(x) - self.x0, np.asarray(y) - self.y0
        return (self.z0 + self.slope_x * dx + self.slope_y * dy
                + self.amplitude * np.sin(2 * np.pi * dx / self.wavelength_x)
                * np.cos(2 * np.pi * dy / self.wavelength_y))

    def azimuth_at_yaw(self, yaw):
        """Plan azimuth (degrees) of a direction lying in the bed's mean plane at
        ``yaw``: its azimuth once the plane is turned level by the smallest
        rotation. For generating shells at a known yaw to the bed.

        Examples
        --------
        >>> bed = Bed(0.0, 0.0, slope_x=np.tan(np.radians(40)), slope_y=0.0)
        >>> bed.azimuth_at_yaw([0.0, 45.0, 90.0]).round(2).tolist()
        [0.0, 37.45, 90.0]
        """
        from scipy.spatial.transform import Rotation

        normal = np.array([-self.slope_x, -self.slope_y, 1.0])
        level = Rotation.align_vectors([[0.0, 0.0, 1.0]], [normal / np.linalg.norm(normal)])[0]
        yaw = np.radians(np.atleast_1d(np.asarray(yaw, dtype=float)))
        plan = level.inv().apply(np.c_[np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)])
        return np.mod(np.degrees(np.arctan2(plan[:, 0], plan[:, 1])), 360.0)


def _samples(line, spacing=SAMPLE):
    n = max(int(np.ceil(line.length / spacing)), 1) + 1
    at = np.linspace(0, line.length, n)
    return shapely.get_coordinates(shapely.line_interpolate_point(line, at)), at


class ShellSurface:
    """The top surface of one shell over its outline (height above the bed, m).

    Parameters
    ----------
    outline : shapely.Polygon
    true_line : shapely.LineString
    width : float
        Shell width, m (sets the relief).
    convexity : {"up", "down"}
    arch : float
        Upward bend along the length, as a share of the length.
    bumps : ndarray, shape (k, 4)
        Encrusters: x, y, height, radius (m).
    """

    def __init__(self, outline, true_line, width, convexity, arch, bumps=None):
        self.outline = outline
        self.line_xy, self.line_s = _samples(true_line)
        self.length = float(true_line.length)
        self.line_tree = cKDTree(self.line_xy)
        self.edge_tree = cKDTree(_samples(outline.exterior)[0])
        self.relief = THICKNESS_RATIO * float(width)
        self.up = convexity == "up"
        self.arch = float(arch)
        self.bumps = np.zeros((0, 4)) if bumps is None else np.asarray(bumps, dtype=float)

    def height(self, xy, encrusters: bool = True):
        """Height above the bed at points inside the outline, m."""
        d_line, j = self.line_tree.query(xy)
        d_edge, _ = self.edge_tree.query(xy)
        u = d_line / np.maximum(d_line + d_edge, 1e-12)  # 0 on the central line, 1 on the rim
        profile = 1 - u**2 if self.up else u**2
        s = self.line_s[j] / self.length
        h = self.relief * (RIM + (1 - RIM) * profile) + self.arch * self.length * 4 * s * (1 - s)
        if encrusters:
            for bx, by, bh, br in self.bumps:
                h = h + bh * np.exp(-((xy[:, 0] - bx) ** 2 + (xy[:, 1] - by) ** 2) / (2 * br**2))
        return h


class ReefScene:
    """A generated reef (:func:`oysterflow.synth.reef`) turned into a surface.

    Examples
    --------
    >>> from oysterflow.synth import reef
    >>> scene = ReefScene(reef(5, seed=1), seed=1)
    >>> truth = scene.truth()
    >>> bool((truth["length_3d_true"] >= truth["length_2d_true"]).all())
    True
    """

    def __init__(self, reef: dict, seed: int = 0, bed: Bed | None = None):
        self.reef = reef
        outlines = reef["outline"]
        xmin, ymin, xmax, ymax = shapely.total_bounds(outlines)
        self.bed = bed or Bed(x0=xmin, y0=ymin)
        rng = np.random.default_rng([seed, 7])
        self.shells = []
        for i, outline in enumerate(outlines):
            bumps = None
            if reef["overlap"][i] > 0:
                k = 2 * int(reef["overlap"][i])
                centres = _random_inside(outline, k, rng)
                bumps = np.c_[centres, rng.uniform(0.01, 0.025, k), rng.uniform(0.008, 0.015, k)]
            self.shells.append(ShellSurface(outline, reef["true_line"][i], reef["width"][i],
                                            reef["convexity"][i], reef["arch"][i], bumps))
        self.tree = shapely.STRtree(outlines)

    def z(self, xy: np.ndarray) -> np.ndarray:
        """Surface height (bed plus shells and encrusters) at plan positions ``xy``, m."""
        z = self.bed(xy[:, 0], xy[:, 1])
        if not len(xy):
            return z
        box = shapely.box(*xy.min(axis=0), *xy.max(axis=0))
        index = CellIndex(np.c_[xy, np.zeros(len(xy))], cell=0.02)
        for i in self.tree.query(box):
            shell = self.shells[int(i)]
            inside = index.within(shell.outline)
            if len(inside):
                z[inside] += shell.height(xy[inside])
        return z

    def truth(self) -> dict:
        """Per-shell truth: ids, 2D and 3D true lengths (m), azimuth, overlap, convexity, arch."""
        length_3d = np.empty(len(self.shells))
        for i, shell in enumerate(self.shells):
            xy = shell.line_xy
            z = self.bed(xy[:, 0], xy[:, 1]) + shell.height(xy, encrusters=False)
            length_3d[i] = np.linalg.norm(np.diff(np.c_[xy, z], axis=0), axis=1).sum()
        r = self.reef
        return {
            "shell_id": r["shell_id"],
            "length_2d_true": shapely.length(r["true_line"]),
            "length_3d_true": length_3d,
            "azimuth": r["azimuth"],
            "overlap": r["overlap"],
            "convexity": r["convexity"],
            "arch": r["arch"],
            "encrusted": r["overlap"] > 0,
        }


def _random_inside(polygon, k, rng):
    xmin, ymin, xmax, ymax = polygon.bounds
    found = np.zeros((0, 2))
    while len(found) < k:
        xy = rng.uniform([xmin, ymin], [xmax, ymax], size=(4 * k, 2))
        found = np.r_[found, xy[shapely.contains_xy(polygon, xy[:, 0], xy[:, 1])]]
    return found[:k]


def write_cloud(scene: ReefScene, paths, density: float = 20.0, seed: int = 0,
                noise: float = 0.0005, outlier_share: float = 0.001, crs=None,
                margin: float = 0.1, strip_points: int = 2_000_000, report=None) -> int:
    """Sample the scene and write it as LAZ (or LAS) files, strip by strip.

    Parameters
    ----------
    scene : ReefScene
    paths : list of str or Path
        One file per band of equal width in x (``.laz`` compresses).
    density : float
        Points per cm² in plan (the Stetten reef: about 150).
    seed : int
    noise : float
        Standard deviation of the Z noise, m.
    outlier_share : float
        Share of points moved 2-10 cm up or down (flying points).
    crs : optional
        Written into the headers (e.g. ``"EPSG:25833"``).
    margin : float
        Bed around the outlines' extent, m.
    strip_points : int
        Points generated at a time (bounds memory).

    Returns
    -------
    int
        Number of points written.
    """
    import laspy

    xmin, ymin, xmax, ymax = shapely.total_bounds(scene.reef["outline"])
    xmin, ymin, xmax, ymax = xmin - margin, ymin - margin, xmax + margin, ymax + margin
    per_m2 = density * 1e4
    n_strips = max(int(np.ceil((xmax - xmin) * (ymax - ymin) * per_m2 / strip_points)), 1)
    edges = np.linspace(ymin, ymax, n_strips + 1)
    bands = np.linspace(xmin, xmax, len(paths) + 1)
    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales = np.array([1e-4, 1e-4, 1e-4])
    header.offsets = np.array([np.floor(xmin), np.floor(ymin), np.floor(scene.bed.z0 - 10)])
    if crs is not None:
        from pyproj import CRS

        header.add_crs(CRS.from_user_input(crs))
    writers = []
    total = 0
    try:
        for p in paths:
            Path(p).parent.mkdir(parents=True, exist_ok=True)
            writers.append(laspy.open(p, mode="w", header=header,
                                      laz_backend=laspy.LazBackend.LazrsParallel
                                      if str(p).endswith(".laz") else None))
        for k in range(n_strips):
            rng = np.random.default_rng([seed, k])
            n = rng.poisson((xmax - xmin) * (edges[k + 1] - edges[k]) * per_m2)
            xy = rng.uniform([xmin, edges[k]], [xmax, edges[k + 1]], size=(n, 2))
            z = scene.z(xy) + rng.normal(0.0, noise, n)
            flying = rng.random(n) < outlier_share
            z[flying] += rng.choice([-1, 1], flying.sum()) * rng.uniform(0.02, 0.1, flying.sum())
            band = np.clip(np.searchsorted(bands, xy[:, 0], side="right") - 1, 0, len(paths) - 1)
            for b, writer in enumerate(writers):
                sel = band == b
                record = laspy.ScaleAwarePointRecord.zeros(int(sel.sum()), header=header)
                record.x, record.y, record.z = xy[sel, 0], xy[sel, 1], z[sel]
                writer.write_points(record)
            total += n
            if report is not None:
                report(f"synthetic cloud: strip {k + 1} / {n_strips}, {total:,} points")
    finally:
        for w in writers:
            w.close()
    return total


def sample_cloud(scene: ReefScene, density: float = 20.0, seed: int = 0,
                 noise: float = 0.0005, outlier_share: float = 0.001, scanners=None,
                 margin: float = 0.02, cell: float = 0.05) -> np.ndarray:
    """Sample the scene around its shells, in memory (for tests and benchmarks).

    Points are uniform in plan at ``density`` over the ``cell``-sized squares
    that come within ``margin`` of an outline, so a reef of a few hundred
    shells costs a few million points even at 150 points/cm².

    Parameters
    ----------
    scene : ReefScene
    density : float
        Points per cm² in plan.
    seed : int
    noise : float
        Standard deviation of the range noise, m.
    outlier_share : float
        Share of points moved 2-10 cm up or down (flying points).
    scanners : ndarray, shape (k, 3), optional
        Scanner positions, m. Without them the noise is in Z; with them
        (TLS-like) each point is seen from one scanner at random, as in
        merged scans, and its noise is along that scanner's beam, so a low
        beam moves the point mostly in plan.
    margin, cell : float
        m.

    Returns
    -------
    ndarray, shape (n, 3)

    Examples
    --------
    >>> from oysterflow.synth import reef
    >>> scene = ReefScene(reef(3, seed=2), seed=2)
    >>> xyz = sample_cloud(scene, density=5, seed=2)
    >>> xyz.shape[1], bool(len(xyz) > 1000)
    (3, True)
    """
    rng = np.random.default_rng([seed, 11])
    outlines = shapely.buffer(scene.reef["outline"], margin)
    xmin, ymin, xmax, ymax = shapely.total_bounds(outlines)
    gx, gy = np.meshgrid(np.arange(xmin, xmax, cell), np.arange(ymin, ymax, cell))
    boxes = shapely.box(gx.ravel(), gy.ravel(), gx.ravel() + cell, gy.ravel() + cell)
    used = np.unique(shapely.STRtree(boxes).query(outlines, predicate="intersects")[1])
    corner = np.c_[gx.ravel(), gy.ravel()][used]
    per_cell = rng.poisson(density * 1e4 * cell * cell, len(corner))
    xy = np.repeat(corner, per_cell, axis=0) + rng.uniform(0, cell, (per_cell.sum(), 2))
    xyz = np.c_[xy, scene.z(xy)]
    n = len(xyz)
    if scanners is None:
        xyz[:, 2] += rng.normal(0.0, noise, n)
    else:
        beam = xyz - np.asarray(scanners, dtype=float)[rng.integers(0, len(scanners), n)]
        xyz += beam / np.linalg.norm(beam, axis=1)[:, None] * rng.normal(0.0, noise, n)[:, None]
    flying = rng.random(n) < outlier_share
    xyz[flying, 2] += rng.choice([-1, 1], flying.sum()) * rng.uniform(0.02, 0.1, flying.sum())
    return xyz
