"""Shell attitude relative to the local bed, not to the horizon.

The paper's azimuth and plunge (:mod:`oysterflow.metrics`) are measured
against the horizontal. Puttonen et al. (2018, Int J Earth Sci,
doi 10.1007/s00531-018-1591-0) measured the roll, pitch and yaw of the
Stetten shells relative to the tilted bed instead, to tell storm deposition
from in-place growth. Here the local bed is the plane fitted to the cloud
points in a ring around each outline, outside it and outside every other
outline, and each shell's hinge -> distal chord (its 3D central line) and
its own points are expressed in that bed's frame:

* ``bed_dip``, ``bed_dip_direction``: the fitted bed's dip (degrees from the
  horizontal) and the azimuth it dips towards (degrees clockwise from grid
  north; NaN for a level bed);
* ``pitch_to_bed``: the chord's angle to the bed plane, positive when the
  distal end lies below the plane through the hinge (as the plunge is
  positive when it lies lower);
* ``yaw_to_bed``: the chord's azimuth within the bed plane, degrees clockwise
  from north once the bed is turned level about its strike (the smallest
  rotation taking its normal to the vertical); on a level bed it is the
  azimuth;
* ``roll_to_bed``: the turn of the shell about its chord, from the principal
  axes of the shell's own points: the signed angle from the bed normal to the
  normal of the shell's best-fit plane (its axis of least spread), positive
  when the shell's left side (seen from the hinge towards the distal end) is
  raised.

Angles are degrees, lengths metres. The points are a tile's cloud in memory
(the tile job, :mod:`oysterflow.cli.tile`), queried through a
:class:`oysterflow.clip.CellIndex`.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.spatial.transform import Rotation

from oysterflow.clip import CellIndex

RING_WIDTH = 0.05  # m, width of the ring of bed points around each outline
MIN_POINTS = 20  # fewer ring (or shell) points give NaN
TRIM = 3.0  # bed points beyond this many robust sigmas of the plane are dropped
MIN_SIGMA = 2e-4  # m, floor of the robust sigma (a perfect plane has none)
BED_DENSITY = 3.0  # points per cm² the bed fit and the roll use (a 30 x 12 cm shell: ~900)
COLUMNS = ("bed_dip", "bed_dip_direction", "pitch_to_bed", "yaw_to_bed", "roll_to_bed")


def fit_bed(xyz, iterations: int = 3):
    """Unit upward normal of the plane fitted to bed points, robust to debris.

    Least squares of ``z = a + b x + c y``, refitted ``iterations`` times
    without the points farther than :data:`TRIM` robust sigmas (1.4826 MAD)
    from the plane: encrusters, neighbouring objects not outlined and flying
    points do not tilt it.

    Parameters
    ----------
    xyz : ndarray, shape (n, 3)
        Points, m.

    Returns
    -------
    ndarray, shape (3,)
        The normal, ``z`` component positive; NaN with fewer than
        :data:`MIN_POINTS` points.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> xy = rng.uniform(0, 1, (500, 2))
    >>> n = fit_bed(np.c_[xy, 0.25 * xy[:, 0]])          # rises 0.25 m per m east
    >>> round(float(np.degrees(np.arccos(n[2]))), 3)      # dip, degrees
    14.036
    """
    return _robust_plane(xyz, iterations)[0]


def _robust_plane(xyz, iterations: int = 3):
    """(upward unit normal, inlier mask) of :func:`fit_bed`."""
    xyz = np.asarray(xyz, dtype=float)
    if len(xyz) < MIN_POINTS:
        return np.full(3, np.nan), np.zeros(len(xyz), dtype=bool)
    d = xyz - xyz.mean(axis=0)
    design = np.c_[np.ones(len(d)), d[:, 0], d[:, 1]]
    keep = np.ones(len(d), dtype=bool)
    for _ in range(iterations):
        coef = np.linalg.lstsq(design[keep], d[keep, 2], rcond=None)[0]
        residual = d[:, 2] - design @ coef
        sigma = max(1.4826 * np.median(np.abs(residual[keep] - np.median(residual[keep]))),
                    MIN_SIGMA)
        inliers = np.abs(residual) <= TRIM * sigma
        if inliers.sum() < MIN_POINTS or (inliers == keep).all():
            break
        keep = inliers
    normal = np.array([-coef[1], -coef[2], 1.0])
    return normal / np.linalg.norm(normal), keep


def bed_attitude(normals):
    """Dip and dip direction (degrees) of planes given by upward unit normals.

    Examples
    --------
    >>> dip, direction = bed_attitude([[np.sin(0.2), 0, np.cos(0.2)], [0, 0, 1]])
    >>> dip.round(3).tolist(), direction.tolist()
    ([11.459, 0.0], [90.0, nan])
    """
    n = np.atleast_2d(np.asarray(normals, dtype=float))
    dip = np.degrees(np.arccos(np.clip(n[:, 2], -1.0, 1.0)))
    # the normal's horizontal part points down the dip
    direction = np.mod(np.degrees(np.arctan2(n[:, 0], n[:, 1])), 360.0)
    return dip, np.where(np.hypot(n[:, 0], n[:, 1]) > 0, direction, np.nan)


def level_bed(normals) -> Rotation:
    """The smallest rotations turning each bed level (its normal to the vertical).

    They turn about the bed's strike, so directions along the strike keep
    their azimuth.
    """
    n = np.atleast_2d(np.asarray(normals, dtype=float))
    axis = np.cross(n, [0.0, 0.0, 1.0])
    sin = np.linalg.norm(axis, axis=1)
    angle = np.arctan2(sin, n[:, 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = np.where(sin[:, None] > 0, axis / sin[:, None], 0.0)
    return Rotation.from_rotvec(unit * angle[:, None])


def chord_to_bed(chords, normals):
    """Pitch and yaw (degrees) of hinge -> distal chords relative to bed planes.

    Parameters
    ----------
    chords : array, shape (n, 3)
        Distal end minus hinge end, m.
    normals : array, shape (n, 3)
        Upward unit normals of the beds.

    Returns
    -------
    pitch : ndarray
        Angle of the chord to the bed plane, positive when the distal end lies
        below it.
    yaw : ndarray
        Azimuth of the chord in the levelled bed, clockwise from north, 0-360.

    Examples
    --------
    >>> bed = [[-np.sin(np.radians(30)), 0, np.cos(np.radians(30))]]  # rises 30° east
    >>> up = [np.cos(np.radians(30)), 1, np.sin(np.radians(30))]  # on the bed, NE-ward
    >>> pitch, yaw = chord_to_bed([up], bed)
    >>> abs(round(float(pitch[0]), 6)), round(float(yaw[0]), 6)  # its plan azimuth: 40.9°
    (0.0, 45.0)
    """
    c = np.atleast_2d(np.asarray(chords, dtype=float))
    n = np.atleast_2d(np.asarray(normals, dtype=float))
    length = np.linalg.norm(c, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        pitch = np.degrees(np.arcsin(np.clip(-(c * n).sum(axis=1) / length, -1.0, 1.0)))
    good = np.isfinite(c).all(axis=1) & np.isfinite(n).all(axis=1)
    yaw = np.full(len(c), np.nan)
    if good.any():
        levelled = level_bed(n[good]).apply(c[good])
        yaw[good] = np.mod(np.degrees(np.arctan2(levelled[:, 0], levelled[:, 1])), 360.0)
    return pitch, yaw


def shell_roll(xyz, chord, normal) -> float:
    """Roll (degrees) of a shell about its chord relative to the bed.

    The shell's plane is the principal plane of its own points (its normal is
    the axis of least spread, turned upwards), once the points farther than
    :data:`TRIM` robust sigmas from their least-squares plane (flying points,
    encrusters) are dropped; the roll is the signed angle
    from the bed normal to that normal, both seen along the chord, positive
    when the shell's left side (from the hinge towards the distal end) is
    raised. NaN with fewer than :data:`MIN_POINTS` points.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> u = rng.uniform(-1, 1, (400, 2)) * [0.15, 0.05]      # a 30 x 10 cm slab along y
    >>> tilt = np.radians(12)                                # left (west) side raised
    >>> pts = np.c_[u[:, 1] * np.cos(tilt), u[:, 0], -u[:, 1] * np.sin(tilt)]
    >>> round(shell_roll(pts, [0, 0.3, 0], [0, 0, 1]), 6)
    12.0
    """
    xyz = np.asarray(xyz, dtype=float)
    a = np.asarray(chord, dtype=float)
    n = np.asarray(normal, dtype=float)
    if len(xyz) < MIN_POINTS or not (np.isfinite(a).all() and np.isfinite(n).all()):
        return float("nan")
    a = a / np.linalg.norm(a)
    xyz = xyz[_robust_plane(xyz)[1]]
    if len(xyz) < MIN_POINTS:
        return float("nan")
    d = xyz - xyz.mean(axis=0)
    m = np.linalg.eigh(d.T @ d)[1][:, 0]  # eigenvalues ascend: least spread first
    m = m if m[2] >= 0 else -m
    n_perp, m_perp = n - (n @ a) * a, m - (m @ a) * a
    return float(np.degrees(np.arctan2(a @ np.cross(n_perp, m_perp), n_perp @ m_perp)))


def bed_ring(outlines, width: float = RING_WIDTH):
    """The outer edge of each bed ring: the outline's convex hull grown by ``width``
    (concavities of the outline are bed too; a hull has few vertices to buffer).

    Examples
    --------
    >>> round(float(bed_ring([shapely.box(0, 0, 0.3, 0.1)], 0.05)[0].area), 4)
    0.0771
    """
    return shapely.buffer(shapely.convex_hull(np.asarray(outlines, dtype=object)), width,
                          quad_segs=2)


def ring_and_shell_points(index: CellIndex, outline, grown, near=()):
    """The bed ring's points and the shell's own points of one outline, ``(m, 3)`` each.

    The ring holds the points inside ``grown`` (:func:`bed_ring`), outside the
    outline and outside every outline of ``near`` (the outlines nearby); the
    shell's points are those inside the outline. Both come from one query of
    the points under the ring's bounds, tested with :func:`shapely.contains_xy`.

    Examples
    --------
    >>> g = np.mgrid[-0.1:0.7:0.01, -0.1:0.2:0.01].reshape(2, -1).T + 0.005
    >>> index = CellIndex(np.c_[g, np.zeros(len(g))])
    >>> a, b = shapely.box(0, 0, 0.3, 0.1), shapely.box(0.32, 0, 0.6, 0.1)
    >>> ring, shell = ring_and_shell_points(index, a, bed_ring([a], 0.05)[0], near=[b])
    >>> len(ring), len(shell)      # 1 cm grid: a 471 cm² ring less b's 29 cm², 300 cm²
    (442, 300)
    """
    ids = index.in_bounds(grown.bounds)
    x, y = index.x[ids], index.y[ids]
    inside = shapely.contains_xy(outline, x, y)
    ring = shapely.contains_xy(grown, x, y) & ~inside
    for other in near:
        at = np.flatnonzero(ring)
        ring[at[shapely.contains_xy(other, x[at], y[at])]] = False
    return tuple(np.c_[index.x[k], index.y[k], index.z[k]] for k in (ids[ring], ids[inside]))


_MIX = np.array([0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB], dtype=np.uint64)


def thin(xyz, density: float = BED_DENSITY, cell: float = 0.05,
         cloud_density: float | None = None) -> np.ndarray:
    """An order-free sample of a cloud at about ``density`` points per cm².

    The cloud's density is ``cloud_density`` (points per m², e.g.
    :func:`oysterflow.tiling.cloud_density`), or else the median count of the
    occupied ``cell``-sized squares of ``xyz``; points are kept by a hash of
    their coordinates, so the sample depends on the points only, not on the
    order a file holds them in (the hash mixes the bits of the three
    coordinates). With ``cloud_density``, a point is kept or not whatever
    else ``xyz`` holds: a shell's bed points are the same in any tile. A
    cloud already that sparse is returned whole.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> pts = np.c_[rng.uniform(0, 1, (400000, 2)), np.zeros(400000)]   # 40 points/cm²
    >>> 0.08 < len(thin(pts, 4.0)) / len(pts) < 0.12
    True
    """
    xyz = np.asarray(xyz, dtype=float)
    if not len(xyz):
        return xyz
    if cloud_density is not None:
        step = int(cloud_density / 1e4 // density)
    else:
        step = _estimated_step(xyz[_hash_below(xyz, 2**60), :2], density, cell)
    if step <= 1:
        return xyz
    return xyz[_hash_below(xyz, 2**64 // step)]


HASH_BLOCK = 1 << 18  # points hashed at a time (buffers that stay in the cache)


def _hash_below(xyz, bound: int) -> np.ndarray:
    """Mask of the points whose coordinate hash is below ``bound``, block by block."""
    bits = xyz.view(np.uint64)
    n = len(xyz)
    keep = np.empty(n, dtype=bool)
    key, mixed = np.empty(min(n, HASH_BLOCK), np.uint64), np.empty(min(n, HASH_BLOCK), np.uint64)
    for lo in range(0, n, HASH_BLOCK):
        hi = min(lo + HASH_BLOCK, n)
        k, t = key[:hi - lo], mixed[:hi - lo]
        np.multiply(bits[lo:hi, 0], _MIX[0], out=k)
        for axis in (1, 2):
            np.multiply(bits[lo:hi, axis], _MIX[axis], out=t)
            k ^= t
        np.less(k, np.uint64(bound), out=keep[lo:hi])
    return keep


def _estimated_step(sample, density: float, cell: float) -> int:
    """Thinning step from a sixteenth of the points (picked by :func:`thin`'s hash)."""
    if len(sample) < 100:
        return 1
    grid = np.floor((sample - sample.min(axis=0)) / cell).astype(np.int64)
    counts = np.bincount(grid[:, 0] * (grid[:, 1].max() + 1) + grid[:, 1])
    return int(16 * np.median(counts[counts > 0]) / (cell * 100) ** 2 // density)


def bed_columns(xyz, outlines, lines, ring_width: float = RING_WIDTH, others=None,
                cloud_density: float | None = None) -> dict:
    """Every shell's bed and attitude to it (the columns of :data:`COLUMNS`).

    Parameters
    ----------
    xyz : ndarray, shape (n, 3)
        The tile's points (its halo), m.
    outlines : sequence of shapely.Polygon or None
    lines : sequence of shapely.LineString Z or None
        3D central lines, hinge -> distal; None where the shell failed.
    ring_width : float
        Width of the ring of bed points around each outline, m.
    others : sequence of shapely.Polygon, optional
        All outlines near the tile, kept out of the rings (default: ``outlines``).
    cloud_density : float, optional
        Points per m² of the whole cloud, for :func:`thin`; without it the
        thinning follows the density of ``xyz``.

    Returns
    -------
    dict of str -> ndarray
        NaN where the line is missing or too few points were found.
    """
    from oysterflow.metrics import _end_coordinates

    outlines = np.asarray(outlines, dtype=object)
    lines = np.asarray(lines, dtype=object)
    n = len(outlines)
    out = {name: np.full(n, np.nan) for name in COLUMNS}
    todo = ~shapely.is_missing(outlines) & ~shapely.is_missing(lines)
    if not todo.any():
        return out
    index = CellIndex(thin(xyz, cloud_density=cloud_density), cell=0.05)
    shells = outlines[todo]
    others = shells if others is None else np.asarray(others, dtype=object)
    others = others[~shapely.is_missing(others)]
    shapely.prepare(others)
    grown = bed_ring(shells, ring_width)
    pairs = shapely.STRtree(others).query(grown)
    near = np.split(others[pairs[1]], np.searchsorted(pairs[0], np.arange(1, len(shells))))
    start, end = _end_coordinates(lines[todo])
    chords = end - start
    normals, rolls = np.full((len(shells), 3), np.nan), np.full(len(shells), np.nan)
    for i, outline in enumerate(shells):
        ring, own = ring_and_shell_points(index, outline, grown[i],
                                          [g for g in near[i] if g is not outline])
        normals[i] = fit_bed(ring)
        rolls[i] = shell_roll(own, chords[i], normals[i])
    out["bed_dip"][todo], out["bed_dip_direction"][todo] = bed_attitude(normals)
    out["pitch_to_bed"][todo], out["yaw_to_bed"][todo] = chord_to_bed(chords, normals)
    out["roll_to_bed"][todo] = rolls
    return out
