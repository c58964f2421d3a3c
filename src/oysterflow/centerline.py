"""The 2D central line of a shell outline.

Implements steps 1-5 of Djuricic et al. (2016), section 2.3:

1. the outline is resampled to at most 100 points at close-to-even spacing
   (Discussion) and triangulated by a constrained Delaunay triangulation with
   the outline segments as constraints (the CDT library);
2. the Voronoi vertices (triangle circumcentres) inside the outline, joined
   where their triangles share an edge, form a tree (the medial axis);
3. the longest path of that tree is the raw central line; the tree is swept
   twice, which on a tree equals the paper's Dijkstra between all leaves;
   a path that turns into a lobe of the outline beyond 30% of its length,
   where a straighter side branch reaches about as far, takes that branch;
4. each end is extended to the outline, under the continuity rules: a
   junction within 30% of the line's length from the end (beyond 70% from the
   other end) whose opening angle, net of the path's own curvature, is under
   155 degrees marks a branch into a corner of the outline; the line is cut
   back to the sharpest such junction and extended from there by a line fit
   to the boundary;
5. the extended line is smoothed by a least-squares cubic Bézier curve
   whose ends stay on the outline, corrected locally where it would leave
   the outline.

Everything after the triangulation is vectorised over all shells of a batch,
and batches run side by side on threads. All lengths are in the outline's
CRS units (metres), angles in degrees. docs/centerline.md says how the
paper's words were read.

References
----------
Djuricic, A., Puttonen, E., Harzhauser, M., Mandic, O., Székely, B. and
Pfeifer, N. (2016). 3D central line extraction of fossil oyster shells.
ISPRS Annals of the Photogrammetry, Remote Sensing and Spatial Information
Sciences, III-5, 121 (XXIII ISPRS Congress, Prague).

Amirkhanov, A. CDT: constrained Delaunay triangulation, C++ library with
Python bindings (pythoncdt), MPL-2.0. https://github.com/artem-ogre/CDT

Examples
--------
>>> from oysterflow.synth import shell
>>> s = shell(length=0.30, width=0.12)
>>> out = centerlines([s.outline])
>>> out["status"][0], round(float(out["length_2d"][0]), 2)
('ok', 0.3)
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pythoncdt as cdt
import shapely

__all__ = ["Params", "centerlines"]

_RULES = np.array(["end", "junction", "fit"], dtype=object)


@dataclass(frozen=True)
class Params:
    """Thresholds of the method; defaults are the paper's values.

    The three thresholds the paper names (``max_points``, ``junction_share``,
    ``max_opening_angle``) and ``prune_ratio`` are the keys of the workflow
    config's ``centerline:`` section and the options of ``oysterflow
    centerlines``, ``tile`` and ``merge`` of the same names. The others,
    listed in :data:`INTERNAL`, are internal: they were tuned on generated
    shells against the rules above (docs/centerline.md) and are no config
    keys and no options; the library takes them (``Params(n_out=80)``).

    Attributes
    ----------
    max_points : int
        Outline points after resampling (paper: "limited up to 100").
    junction_share : float
        Junctions closer to an end than this share of the line's length are
        inspected (paper: 30% / 70%).
    max_opening_angle : float
        A junction whose opening angle is below this marks a corner branch,
        degrees (paper: 155).
    prune_ratio : float
        Side branches of the Voronoi tree shorter than this many inscribed
        radii at their junction are pruned, 0 = none: such a branch
        may be a trace of the outline's wiggles (a growth lamella, a corner
        of the distal margin), not of the shell's axis.
    prune_overhang : float
        Internal. Such a branch is pruned before the longest path is sought
        only if the inscribed disc at its leaf reaches out of the disc at its
        junction by less than this many junction radii. On generated shells
        a wiggle's disc reaches out by 0-2%, the disc at the end of the
        shell's axis (a broad hinge, the centre of a rounded distal margin,
        left bare by the first round) mostly by 15-95%.
    prune_passes : int
        Internal. Pruning rounds; a second round removes the branches of
        branches that the wobble of a freehand outline leaves on a rounded
        margin.
    cover_tolerance : float
        Internal. An end node whose inscribed disc lies within the disc of a
        node further in, grown by this share of its radius, is passed over
        before extending: at a rounded margin the path runs on from the
        centre of the margin's circle in an arbitrary direction.
    cover_depth : int
        Internal. End nodes inspected for such covered discs.
    fit_share : float
        Internal. Share of the line's length used for the line fit that
        extends an end.
    lobe_tolerance : float
        Internal. The path is re-routed at a junction farther than
        ``junction_share`` of its length from an end, where it turns into a
        corner (opening angle under ``max_opening_angle``), if the junction's
        side branch (in the unpruned tree) runs on straighter and its
        farthest disc reaches at least ``1 - lobe_tolerance`` times as far
        from the junction's centre as the disc at the path's end does: that
        end then lies in a lobe of the outline (a lamella beside a broad
        hinge), and the side branch is the shell's axis. On generated shells
        the axis reaches 0.94-1.02 times as far as such a lobe, and no side
        branch of a correct path passes both tests; 0 turns this off.
    max_extension : float
        Internal. An extension longer than this many inscribed radii at its
        start means the fit ran along the shell, not to the margin; the end
        then falls back to the sharpest junction (rule ``fit``).
    n_out : int
        Internal. Vertices of the output LineString.
    end_share : float
        Internal. Share of the length at each end over which hinge and
        distal widths are averaged to tell the (narrower) hinge from the
        distal margin.
    """

    INTERNAL: ClassVar[tuple[str, ...]] = (
        "prune_overhang", "prune_passes", "lobe_tolerance", "cover_tolerance", "cover_depth",
        "fit_share", "max_extension", "n_out", "end_share")

    max_points: int = 100
    prune_ratio: float = 1.0
    prune_overhang: float = 0.10
    prune_passes: int = 2
    junction_share: float = 0.30
    max_opening_angle: float = 155.0
    lobe_tolerance: float = 0.15
    cover_tolerance: float = 0.02
    cover_depth: int = 12
    fit_share: float = 0.10
    max_extension: float = 3.0
    n_out: int = 50
    end_share: float = 0.25

    def __post_init__(self):
        if self.max_points < 8 or self.n_out < 4:
            raise ValueError("max_points >= 8 and n_out >= 4 are required")




@dataclass(frozen=True)
class _Source:
    """The input rings of a batch, for extensions that end exactly on them.

    ``vertices`` holds the x and y of the closed rings laid end to end, ring
    ``i`` starting at ``first[i]`` with ``count[i]`` segments (subtract
    ``origin[i]`` for local coordinates); ``segment`` (S, n) the input
    segment each resampled point lies on.
    """

    vertices: tuple
    origin: np.ndarray
    first: np.ndarray
    count: np.ndarray
    segment: np.ndarray


@dataclass(frozen=True)
class _Triangles:
    """The constrained Delaunay triangles of a batch's resampled rings.

    ``points`` (V, 2), ``triangles`` (T, 3) and ``neighbors`` (T, 3) are
    global indices (-1: no neighbour); ``shell`` (T,) the row of each
    triangle's shell, ``degree`` (T,) its neighbours in the dual tree,
    ``start`` the first triangle of each triangulated shell and ``group``
    (T,) the rank of each triangle's shell among them.
    """

    points: np.ndarray
    triangles: np.ndarray
    neighbors: np.ndarray
    shell: np.ndarray
    degree: np.ndarray
    start: np.ndarray
    group: np.ndarray


@dataclass(frozen=True)
class _Tree:
    """The Voronoi tree of a batch (paper step 2): one vertex per triangle,
    at ``nodes`` (T, 2) with inscribed radius ``radius`` (T,), joined to the
    vertices of the ``neighbors`` (T, 3) triangles by edges of length
    ``edge`` (T, 3); ``degree``, ``shell``, ``start`` and ``group`` as in
    :class:`_Triangles`."""

    nodes: np.ndarray
    radius: np.ndarray
    neighbors: np.ndarray
    edge: np.ndarray
    degree: np.ndarray
    shell: np.ndarray
    start: np.ndarray
    group: np.ndarray


@dataclass(frozen=True)
class _Paths:
    """Padded paths through the tree, one per shell: vertex ``index`` (S, K,
    -1 padded), ``n_nodes`` (S,), and along them the ``points`` (S, K, 2),
    inscribed ``radius``, tree ``degree`` and arc length ``cum`` (S, K);
    padding repeats each path's last node."""

    index: np.ndarray
    n_nodes: np.ndarray
    points: np.ndarray
    radius: np.ndarray
    degree: np.ndarray
    cum: np.ndarray

    def reversed(self):
        """The same paths run from their other end."""
        P, R, D = _reverse(self.n_nodes, self.points, self.radius, self.degree)
        return _Paths(self.index, self.n_nodes, P, R, D, _arclength(P))


@dataclass(frozen=True)
class _End:
    """How each path is extended at one end (paper step 4): from node
    ``cut`` under ``rule`` (0 end, 1 junction, 2 fit) to ``hit`` (S, 2) on
    the outline."""

    cut: np.ndarray
    rule: np.ndarray
    hit: np.ndarray


def centerlines(polygons, params: Params | None = None, batch_size=1000, progress=None,
                threads=1, **kw):
    """Central lines of many outlines.

    Parameters
    ----------
    polygons : sequence of shapely.Polygon or None
        Valid, single-part outlines in a metric CRS (see
        :func:`oysterflow.outlines.read_outlines`); None gives a failed row.
    params : Params, optional
        Thresholds; keyword arguments override single fields.
    batch_size : int
        Shells per vectorised batch: larger batches share the fixed cost of
        each step of the tree sweeps, smaller ones keep temporaries small and
        spread over the threads.
    progress : callable(done, total), optional
        Called after each batch.
    threads : int
        Batches run side by side on this many threads: the triangulation and
        most of numpy's and shapely's work release the GIL. The results do
        not depend on it.

    Returns
    -------
    dict of str -> ndarray
        ``status``, ``length_2d`` (m), ``area`` (m²), ``max_width`` (m),
        ``hinge_width``, ``distal_width`` (m), ``n_branches``,
        ``hinge_rule``, ``distal_rule``, ``line_corrected`` (the smoothed
        curve left the outline and was corrected, :func:`_keep_inside`) and
        ``geometry`` (LineString, hinge -> distal, inside the outline with
        both ends on it; None where failed).
    """
    params = Params(**kw) if params is None else Params(**{**params.__dict__, **kw})
    polygons = np.asarray(polygons, dtype=object).reshape(-1)
    n = len(polygons)
    out = {
        "status": np.full(n, "failed:no_outline", dtype=object),
        "length_2d": np.full(n, np.nan),
        "area": shapely.area(polygons),
        "max_width": np.full(n, np.nan),
        "hinge_width": np.full(n, np.nan),
        "distal_width": np.full(n, np.nan),
        "n_branches": np.zeros(n, dtype=np.int64),
        "hinge_rule": np.full(n, "", dtype=object),
        "distal_rule": np.full(n, "", dtype=object),
        "line_corrected": np.zeros(n, dtype=bool),
        "geometry": np.full(n, None, dtype=object),
    }
    todo = np.flatnonzero(~shapely.is_missing(polygons) & ~shapely.is_empty(polygons))
    batches = [todo[start : start + batch_size] for start in range(0, len(todo), batch_size)]
    with ThreadPoolExecutor(max(1, min(threads, len(batches)))) as pool:
        # the batches do not depend on the thread count: nor do the results
        run = map if threads == 1 else pool.map
        done = 0
        for idx, result in zip(batches, run(lambda i: _batch(polygons[i], params), batches),
                               strict=True):
            for key, values in result.items():
                out[key][idx] = values
            done += len(idx)
            if progress is not None:
                progress(done, len(todo))
    return out


def _batch(polygons, p: Params):
    rings, origin, source = _resample_outlines(polygons, p.max_points)
    local = shapely.polygons(rings)
    shapely.prepare(local)
    tri = _triangulate(rings)
    tree = _voronoi_tree(tri, local)
    keep = _prune_spurs(tree, p)
    path, n_nodes = _longest_paths(tree, keep)
    paths = _path_values(path, n_nodes, tree)
    changed, path, n_nodes = _reroute_lobes(tree, paths, p)
    if len(changed):
        paths = _set_paths(paths, changed, _path_values(path[changed], n_nodes[changed], tree),
                           path, n_nodes)
    ok = paths.n_nodes >= 2
    head, tail, hinge_first = _orient(paths, p)
    margin = _segments(rings, np.roll(rings, -1, axis=1))
    ext_a = _extend_end(paths, margin, source, p)
    ext_b = _extend_end(paths.reversed(), margin, source, p)
    raw = _extended_path(paths.points, paths.n_nodes, ext_a, ext_b)
    outlines = _exteriors(polygons)
    line, corrected, left = _keep_inside(_smooth(raw, p), raw, origin, outlines, ok, p)
    line = np.where(hinge_first[:, None, None], line, line[:, ::-1])
    rule_a, rule_b = _RULES[ext_a.rule], _RULES[ext_b.rule]
    world = line + origin[:, None, :]
    geometry = shapely.linestrings(world.reshape(-1, 2),
                                   indices=np.repeat(np.arange(len(world)), world.shape[1]))
    geometry[left] = [_clip_inside(g, o) for g, o in zip(geometry[left], outlines[left],
                                                         strict=True)]
    status = np.where(ok, "ok", "failed:no_central_line").astype(object)
    geometry[~ok] = None
    return {
        "status": status,
        "length_2d": np.where(ok, shapely.length(geometry), np.nan),
        "max_width": np.where(ok, 2 * np.nanmax(np.where(np.isnan(paths.radius), -1, paths.radius),
                                                axis=1), np.nan),
        "hinge_width": np.where(ok, np.where(hinge_first, head, tail), np.nan),
        "distal_width": np.where(ok, np.where(hinge_first, tail, head), np.nan),
        "n_branches": np.bincount(tree.shell[tree.degree == 1], minlength=len(polygons)),
        "hinge_rule": np.where(ok, np.where(hinge_first, rule_a, rule_b), ""),
        "distal_rule": np.where(ok, np.where(hinge_first, rule_b, rule_a), ""),
        "line_corrected": corrected & ok,
        "geometry": geometry,
    }


def _resample_outlines(polygons, n_points):
    """Resample each exterior ring to ``n_points`` at even spacing.

    Returns
    -------
    rings : ndarray, shape (S, n_points, 2)
        Local coordinates (relative to ``origin``), open rings in the input's
        orientation (nothing downstream depends on it).
    origin : ndarray, shape (S, 2)
        The first vertex of each ring; subtracting it keeps the circumcentre
        arithmetic exact for large (e.g. UTM) coordinates.
    source : _Source
        The input rings and, for every resampled point, the input segment it
        lies on, so that extensions can end exactly on the input.
    """
    if shapely.get_num_interior_rings(polygons).any():
        polygons = shapely.polygons(shapely.get_exterior_ring(polygons))
    # a polygon's coordinates are its exterior ring's: no ring objects needed
    # x and y on their own: numpy is several times faster on contiguous arrays
    # than on the strided columns of (n, 2)
    x, y = shapely.get_coordinates(polygons).T.copy()
    count = shapely.get_num_coordinates(polygons) - 1
    first = np.r_[0, np.cumsum(count[:-1] + 1)]
    origin = np.c_[x[first], y[first]]
    dx, dy = np.diff(x), np.diff(y)
    seg = np.sqrt(dx**2 + dy**2)
    segment, frac = _even_positions(seg, first, count, n_points)
    rings = np.empty(segment.shape + (2,))
    for axis, (v, d) in enumerate(((x, dx), (y, dy))):
        rings[..., axis] = v.take(segment) + frac * d.take(segment) - origin[:, axis, None]
    return rings, origin, _Source((x, y), origin, first, count, segment)


def _even_positions(seg, first, count, n_points):
    """Input segment and fraction along it of ``n_points`` evenly spaced points on
    each ring. Each ring's arc length is summed on its own, so that a shell's
    line does not depend on the shells batched before it (a sum running over
    the whole batch rounds differently, and a threshold can then flip)."""
    at = np.arange(n_points) / n_points
    cum = np.empty(len(seg))
    where = np.empty((len(first), n_points))
    k = np.empty((len(first), n_points), dtype=np.int64)
    # only what needs the ring on its own is looped; the rest runs on the batch
    for i, (lo, hi) in enumerate(zip(first.tolist(), (first + count).tolist(), strict=True)):
        ring = np.cumsum(seg[lo:hi], out=cum[lo:hi])
        k[i] = ring.searchsorted(np.multiply(at, ring[-1], out=where[i]), side="right")
    segment = first[:, None] + np.minimum(k, count[:, None] - 1)
    start = cum[segment] - seg[segment]
    return segment, (where - start) / np.maximum(seg[segment], 1e-300)


def _triangulate(rings):
    """Constrained Delaunay triangulation of each ring (outline segments as
    constraints), with the CDT library (``pythoncdt``, MPL-2.0).

    The triangles inside a ring are told from those outside it without
    CDT's own flood fill, which costs about as much as the triangulation
    itself: a triangle of a simple polygon's vertices lies inside it exactly
    when its corners, taken in ring order, turn the way the ring turns (its
    sides cut the ring into pieces that keep their order), and one beside a
    concavity turns the other way; one with a corner of CDT's enclosing
    super-triangle is outside. A ring that crosses itself (a narrow neck
    after resampling) gains a vertex at each crossing, and there CDT's flood
    fill decides.

    Returns
    -------
    _Triangles
    """
    n = rings.shape[1]
    edges = np.c_[np.arange(n), (np.arange(n) + 1) % n].astype(np.uintc)
    # x and y contiguous: a reduction over the strided (S, n, 2) is 20x slower
    xy = np.ascontiguousarray(rings.transpose(0, 2, 1))
    span = (xy.max(axis=2) - xy.min(axis=2)).max(axis=1)
    # CDT loops forever or crashes on coordinates its super-triangle cannot hold
    usable = np.isfinite(span) & (span > 0) & (span < 1e100)
    points, tris, shell, simple, built = [], [], [], [], []
    for i in np.flatnonzero(usable).tolist():
        # the Delaunay triangulation first: a resampled ring's segments are
        # nearly always among its edges already, and then it is the CDT
        t = _cdt(rings[i])
        res = (rings[i], t.triangles_array(), True) if t is not None else _merged_cdt(rings[i],
                                                                                      edges)
        if res is not None:
            points.append(res[0])
            tris.append(res[1])
            simple.append(res[2])
            shell.append(i)
            built.append(t)
    table = _table(tris)
    lacking = _lacks_segments(table, tris, simple, n)
    for j in np.flatnonzero(lacking).tolist():
        t = built[j]
        try:
            t.insert_edges(edges)
        except RuntimeError:
            tris[j] = tris[j][:0]
            continue
        if t.vertices_count() == n + 3:
            tris[j] = t.triangles_array()
        else:  # the ring crosses itself: CDT's flood fill tells inside from outside
            t.erase_outer_triangles_and_holes()
            v = t.vertices_array()
            points[j], tris[j], simple[j] = np.c_[v["x"], v["y"]], t.triangles_array(), False
    if lacking.any():
        table = _table(tris)
    return _assemble(points, tris, table, np.array(shell, dtype=np.int64),
                     np.array(simple, dtype=bool), rings)


def _table(tris):
    """CDT's triangle records (three corners, three neighbours each) laid end
    to end as six uint32 rows."""
    if not tris:
        return np.zeros((6, 0), dtype=np.uint32)
    return np.concatenate([t.view(np.uint32).reshape(-1, 6) for t in tris]).T.copy()


def _lacks_segments(table, tris, simple, n):
    """Whether each simple ring's Delaunay triangulation (``table``, see
    :func:`_table`) lacks one of the ring's ``n`` segments among its edges
    (then they are inserted as constraints). Every edge of the triangulation,
    super-triangle included, borders two triangles, so the segments are all
    there exactly when ``2 n`` triangle sides join two ring neighbours."""
    sizes = np.array([len(t) for t in tris], dtype=np.int64)
    if not sizes.sum():
        return np.zeros(len(tris), dtype=bool)
    p, q, r = table[:3].astype(np.int64)
    sides = np.zeros(len(p), dtype=np.int64)
    for a, b in ((p, q), (q, r), (r, p)):
        gap = np.abs(a - b)
        # ring vertex i is CDT's vertex i + 3, after the super-triangle's
        sides += ((gap == 1) | (gap == n - 1)) & (np.minimum(a, b) >= 3)
    starts = np.cumsum(sizes) - sizes
    count = np.add.reduceat(sides, np.minimum(starts, len(sides) - 1)) * (sizes > 0)
    return np.asarray(simple, dtype=bool) & (count != 2 * n)


def _merged_cdt(ring, edges):
    """CDT of a ring with a point repeated (a ring touching itself): the
    copies are merged, the ring's segments kept as constraints and CDT's
    flood fill tells inside from outside. Returns the points, CDT's triangle
    table and False (no triangles outside left in it), or None."""
    ring, index = np.unique(ring, axis=0, return_inverse=True)
    edges = index.reshape(-1)[edges]
    t = _cdt(ring, edges[edges[:, 0] != edges[:, 1]].astype(np.uintc))
    if t is None:
        return None
    t.erase_outer_triangles_and_holes()
    v = t.vertices_array()
    return np.c_[v["x"], v["y"]], t.triangles_array(), False


def _cdt(ring, edges=None):
    """CDT's triangulation of the points ``ring`` (with the constraint
    ``edges``, crossings split); None where CDT refuses them (repeated
    points)."""
    t = cdt.Triangulation(cdt.VertexInsertionOrder.AUTO,
                          cdt.IntersectingConstraintEdges.TRY_RESOLVE, 0.0)
    try:
        t.insert_vertices(ring)
        if edges is not None:
            t.insert_edges(edges)
    except RuntimeError:
        return None
    return t


def _assemble(points, tris, table, shell, simple, rings):
    """The triangles inside each ring, from CDT's output (``tris`` and their
    :func:`_table`), with global indices (see :func:`_triangulate`)."""
    n_all = np.array([len(t) for t in tris], dtype=np.int64)
    if not n_all.sum():
        empty = np.zeros((0, 3), dtype=np.int64)
        none = np.zeros(0, dtype=np.int64)
        return _Triangles(np.zeros((0, 2)), empty, empty, none, none, none, none)
    # CDT's triangles turn anticlockwise: a simple ring's triangle is inside
    # when its corners come in ring order (cyclically increasing) on an
    # anticlockwise ring, in reverse order on a clockwise one
    p, q, r = table[:3]
    increasing = (p < q).view(np.uint8) + (q < r).view(np.uint8) + (r < p).view(np.uint8) == 2
    anticlockwise = _ring_turn(rings[shell]) > 0
    on_simple = np.repeat(simple, n_all)
    keep = ~on_simple | ((increasing == np.repeat(anticlockwise, n_all))
                         & (p >= 3) & (q >= 3) & (r >= 3))
    kept = np.flatnonzero(keep)
    tri_shell = np.repeat(np.arange(len(tris)), n_all).take(kept)
    # the super-triangle's vertices come first in a table that still holds them
    v_off = np.cumsum([0] + [len(v) for v in points[:-1]], dtype=np.int64) - 3 * simple
    t_off = (np.cumsum(n_all) - n_all).take(tri_shell)
    neighbors = table[3:].take(kept, axis=1).T.astype(np.int64)
    neighbors = np.where(neighbors == cdt.NO_NEIGHBOR, -1, neighbors + t_off[:, None])
    new_index = np.full(len(p) + 1, -1)
    new_index[kept] = np.arange(len(kept))
    neighbors = new_index.take(neighbors)
    new_shell = np.r_[True, tri_shell[1:] != tri_shell[:-1]]
    return _Triangles(
        points=np.concatenate(points),
        triangles=table[:3].take(kept, axis=1).T.astype(np.int64)
        + v_off.take(tri_shell)[:, None],
        neighbors=neighbors,
        shell=shell.take(tri_shell),
        degree=_degree(neighbors),
        start=np.flatnonzero(new_shell),
        group=np.cumsum(new_shell) - 1,
    )


def _ring_turn(rings):
    """Sign of each ring's area (S,): +1 anticlockwise, -1 clockwise."""
    x, y = rings[..., 0], rings[..., 1]
    return np.sign((x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1))


def _voronoi_tree(tri, outlines):
    """The Voronoi tree of the triangles (:func:`_voronoi_vertices`)."""
    nodes, radius = _voronoi_vertices(tri, outlines)
    return _Tree(nodes, radius, tri.neighbors, _edge_lengths(nodes, tri.neighbors), tri.degree,
                 tri.shell, tri.start, tri.group)


def _voronoi_vertices(tri, outlines):
    """Voronoi vertices (circumcentres) of the triangles and their radii.

    A circumcentre outside the outline is not a Voronoi vertex inside the
    shell (paper step 2); it is replaced by its triangle's incentre, which
    always lies inside, so that the tree stays connected. The radius is the
    distance to the triangle's corners, i.e. the half-width of the shell at
    that vertex (for a replaced vertex, its distance to the outline).
    """
    # corner coordinates as contiguous (T,) arrays: strided columns are slow
    corners, (x, y) = tri.triangles.T.copy(), tri.points.T.copy()
    (ax, bx, cx), (ay, by, cy) = x.take(corners), y.take(corners)
    d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    sa, sb, sc = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (sa * (by - cy) + sb * (cy - ay) + sc * (ay - by)) / d
        uy = (sa * (cx - bx) + sb * (ax - cx) + sc * (bx - ax)) / d
    degenerate = ~(np.isfinite(ux) & np.isfinite(uy))
    if degenerate.any():
        ux[degenerate] = ((ax + bx + cx) / 3)[degenerate]
        uy[degenerate] = ((ay + by + cy) / 3)[degenerate]
    radius = np.hypot(ux - ax, uy - ay)
    centre = np.c_[ux, uy]
    cand = np.flatnonzero(~_in_triangle(ux, uy, (ax, ay), (bx, by), (cx, cy)))
    if len(cand):
        shell = tri.shell[cand]
        lost = cand[~shapely.contains_xy(outlines[shell], ux[cand], uy[cand])]
        a, b, c = (np.c_[x[lost], y[lost]] for x, y in ((ax, ay), (bx, by), (cx, cy)))
        side_a, side_b, side_c = (np.hypot(*(u - v).T)[:, None] for u, v in
                                  ((b, c), (c, a), (a, b)))
        centre[lost] = (side_a * a + side_b * b + side_c * c) / (side_a + side_b + side_c)
        margin = shapely.get_exterior_ring(outlines[tri.shell[lost]])
        radius[lost] = shapely.distance(shapely.points(centre[lost]), margin)
    return centre, radius


def _edge_lengths(nodes, nbr):
    """Length (T, 3) of the tree edge to each neighbour (0: none), used by
    pruning and the sweeps."""
    flat = np.flatnonzero(nbr.ravel() >= 0)
    own, other = flat // 3, nbr.ravel().take(flat)
    x, y = nodes[:, 0].copy(), nodes[:, 1].copy()
    edge = np.zeros(nbr.size)
    edge[flat] = np.hypot(x.take(other) - x.take(own), y.take(other) - y.take(own))
    return edge.reshape(nbr.shape)


def _in_triangle(px, py, a, b, c):
    """Whether points (px, py) lie in the triangles with corners a, b, c,
    each an (x, y) pair of arrays, boundary included."""
    def side(u, v):
        return (v[0] - u[0]) * (py - u[1]) - (v[1] - u[1]) * (px - u[0])

    s1, s2, s3 = side(a, b), side(b, c), side(c, a)
    return ((s1 >= 0) & (s2 >= 0) & (s3 >= 0)) | ((s1 <= 0) & (s2 <= 0) & (s3 <= 0))


def _prune_spurs(tree, p: Params):
    """Mark the Voronoi vertices kept after pruning insignificant side branches.

    A branch runs from a leaf to the first junction (a vertex with three
    neighbours). It only traces a wiggle of the outline when it is shorter
    than ``p.prune_ratio`` inscribed radii at that junction and the leaf's
    inscribed disc lies within the junction's, grown by ``p.prune_overhang``
    of its radius: the wiggle adds next to nothing to the shell's extent.
    The end of the shell's axis at a broad hinge or a rounded distal margin
    is as short, but its disc reaches far beyond the junction's, so it is
    kept. Each of the ``p.prune_passes`` rounds prunes the branches left
    bare by the one before; shells left with fewer than three vertices keep
    their whole tree.

    Returns
    -------
    keep : ndarray of bool, shape (T,)
    """
    nodes, radius = tree.nodes, tree.radius
    keep = np.ones(len(radius), dtype=bool)
    if p.prune_ratio <= 0 or not len(radius):
        return keep
    nbr, shell = tree.neighbors, tree.shell
    n_shells = int(shell.max()) + 1
    widest = np.maximum.reduceat(radius, tree.start).take(tree.group)
    live, degree = nbr, tree.degree  # all kept in the first round
    for round_ in range(p.prune_passes):
        if round_:
            live = _live(nbr, keep)
            degree = _degree(live)
        leaves = np.flatnonzero(keep & (degree == 1))
        visited, owner, length, junction = _branches(leaves, live, degree, tree.edge,
                                                     p.prune_ratio * widest)
        at = np.clip(junction, 0, None)
        r_junction = radius[at]
        # how far the leaf's disc reaches from the junction's centre
        reach = np.hypot(*(nodes[leaves] - nodes[at]).T) + radius[leaves]
        short = ((junction >= 0) & (length < p.prune_ratio * r_junction)
                 & (reach < (1 + p.prune_overhang) * r_junction))
        keep[visited[short[owner]]] = False
    counts = np.bincount(shell[keep], minlength=n_shells)
    keep |= counts[shell] < 3
    return keep


def _degree(nbr):
    """Neighbours of each vertex, from its (T, 3) slots (-1: none); the sum of
    the three columns is much cheaper than a row sum."""
    slot = (nbr >= 0).view(np.uint8)
    return (slot[:, 0] + slot[:, 1] + slot[:, 2]).astype(np.int64)


def _live(nbr, keep):
    """Neighbours (T, 3) restricted to kept vertices (-1: none)."""
    # an extra False slot takes the -1 of missing neighbours
    return np.where(np.append(keep, False)[nbr] & keep[:, None], nbr, -1)


def _branches(leaves, nbr, degree, edge, limit):
    """Walk from every leaf towards its junction, all leaves at once.

    A walk stops at a junction, at another leaf, or once its length reaches
    ``limit`` (it can then no longer be pruned). Returns the visited vertices
    with the index of their walk, each walk's length, and its junction (-1
    where it met none).
    """
    length = np.zeros(len(leaves))
    junction = np.full(len(leaves), -1)
    walk, cur = np.arange(len(leaves)), leaves
    prev, lim = np.full(len(leaves), -1), limit[leaves]
    flat_nbr, flat_edge = nbr.ravel(), edge.ravel()
    visited, owner = [], []
    while len(walk):
        visited.append(cur)
        owner.append(walk)
        slots = _slots(cur)
        options = flat_nbr.take(slots)
        options[options == prev[:, None]] = -1
        rows = np.arange(len(cur))
        slot = options.argmax(axis=1)
        nxt = options[rows, slot]
        has = nxt >= 0
        length[walk] += np.where(has, flat_edge.take(slots[rows, slot]), 0.0)
        at_junction = has & (degree.take(np.where(has, nxt, 0)) >= 3)
        junction[walk[at_junction]] = nxt[at_junction]
        go = np.flatnonzero(has & ~at_junction & (length[walk] < lim))
        walk, prev, cur, lim = walk.take(go), cur.take(go), nxt.take(go), lim.take(go)
    return np.concatenate(visited), np.concatenate(owner), length, junction


def _longest_paths(tree, keep=None):
    """Longest path of each shell's Voronoi tree, by two sweeps.

    On a tree the vertex farthest from any start is one end of the longest
    path, and the vertex farthest from that end is the other; this equals the
    paper's Dijkstra between all pairs of leaves at the cost of two sweeps,
    each a breadth-first walk of every shell's tree at once. "Farthest"
    counts the inscribed radius at the vertex too, the stretch still to go
    to the outline, so that a path ends where a straight extension will
    reach farthest.

    Returns
    -------
    path : ndarray, shape (S, K)
        Vertex indices along each path, -1 padded.
    n_nodes : ndarray, shape (S,)
    """
    radius = tree.radius
    keep = np.ones(len(radius), dtype=bool) if keep is None else keep
    live = _live(tree.neighbors, keep)
    shell = tree.shell
    n_shells = int(shell.max()) + 1 if len(shell) else 0
    # the widest vertex, near the middle of the shell, starts a shallow first sweep
    starts = _farthest(radius, tree, keep) if len(shell) else np.zeros(0, dtype=np.int64)
    present = np.zeros(n_shells, dtype=bool)
    present[shell[starts]] = True
    dist, _ = _sweep(live, tree.edge, starts)
    far = _farthest(dist + radius, tree, keep)
    dist, parent = _sweep(live, tree.edge, far)
    end = np.full(n_shells, -1)
    end[present] = _farthest(dist + radius, tree, keep)
    path = _walk(end, parent, present)
    return path, (path >= 0).sum(axis=1)


def _reroute_lobes(tree, paths, p: Params):
    """Re-route paths that end in a lobe of the outline instead of the axis.

    Where the longest path turns into a corner (opening angle under
    ``p.max_opening_angle``) at a junction of the unpruned tree that lies
    farther than ``p.junction_share`` of its length from the nearer end, and
    the junction's side branch runs on straighter (the angle between its
    farthest disc and the other end, seen from the junction, is wider) and
    reaches within ``p.lobe_tolerance`` as far as that end (each measured as
    the distance from the junction's centre to the far edge of the disc),
    the side branch replaces the path's end part. Reach is measured in a
    straight line, as the pruning's disc test does: the tree distance that
    picks the longest path favours a branch that curves into a lobe.
    The paper's continuity rule, which cuts a path back to such a junction
    and extends it by a straight line, only applies within 30% of the ends;
    beyond that the straight line would stand in for too much of the shell.

    Returns
    -------
    changed : ndarray of int
        The re-routed rows.
    path, n_nodes
        As from :func:`_longest_paths`, with those rows replaced.
    """
    nodes, radius = tree.nodes, tree.radius
    path, n_nodes = paths.index, paths.n_nodes
    P, R, D, cum = paths.points, paths.radius, paths.degree, paths.cum
    none = np.zeros(0, dtype=np.int64)
    if p.lobe_tolerance <= 0 or not len(path):
        return none, path, n_nodes
    S, K = path.shape
    total = cum[:, -1]
    k = np.arange(K)[None, :]
    rows, cols = np.nonzero((D == 3) & (k > 0) & (k < n_nodes[:, None] - 1))
    junction = path[rows, cols]
    centre = nodes[junction]

    def reach(v):
        return np.hypot(*(nodes[v] - centre).T) + radius[v]

    # the side branch competes with the end part that reaches less far, and
    # only where that part is longer than the continuity rule's share
    first, last = path[rows, 0], path[rows, n_nodes[rows] - 1]
    tail = reach(last) < reach(first)
    part = np.where(tail, total[rows] - cum[rows, cols], cum[rows, cols])
    far = part >= p.junction_share * total[rows]
    rows, cols, junction, centre, tail = rows[far], cols[far], junction[far], centre[far], tail[far]
    if not len(rows):
        return none, path, n_nodes
    # opening angles on the few paths concerned only
    sub, at = np.unique(rows, return_inverse=True)
    corner = _opening_angle(P[sub], R[sub], cum[sub], at, cols) < p.max_opening_angle
    nbr = tree.neighbors[junction]
    on_path = (nbr == path[rows, cols - 1][:, None]) | (nbr == path[rows, cols + 1][:, None])
    side = np.where(on_path | (nbr < 0), -1, nbr).max(axis=1)
    ok = corner & (side >= 0)
    if not ok.any():
        return none, path, n_nodes
    rows, cols, junction, centre, tail, side = (a[ok] for a in (rows, cols, junction, centre,
                                                                 tail, side))

    def angle(u, v):
        a, b = nodes[u] - centre, nodes[v] - centre
        cos = np.einsum("nd,nd->n", a, b) / np.maximum(
            np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        return np.degrees(np.arccos(np.clip(cos, -1, 1)))

    first, last = path[rows, 0], path[rows, n_nodes[rows] - 1]
    end, other = np.where(tail, last, first), np.where(tail, first, last)
    leaf, side_reach, parent = _side_branches(tree.neighbors, nodes, radius, path, junction,
                                              side)
    gain = angle(leaf, other) - angle(end, other)
    swap = (side_reach >= (1 - p.lobe_tolerance) * reach(end)) & (gain > 0)
    if not swap.any():
        return none, path, n_nodes
    # one re-routing per path: the straightest
    order = np.lexsort((-gain[swap], rows[swap]))
    pick = np.flatnonzero(swap)[order]
    pick = pick[np.r_[True, rows[pick][1:] != rows[pick][:-1]]]
    new = []
    for i in pick:
        branch = [leaf[i]]
        while branch[-1] != side[i]:
            branch.append(parent[branch[-1]])
        keep = path[rows[i], : cols[i] + 1] if tail[i] else path[rows[i], cols[i]:n_nodes[rows[i]]]
        new.append(np.r_[keep, branch[::-1]] if tail[i] else np.r_[branch, keep])
    width = max(K, max(len(x) for x in new))
    path = np.pad(path, ((0, 0), (0, width - K)), constant_values=-1)
    n_nodes = n_nodes.copy()
    for i, x in zip(pick, new, strict=True):
        path[rows[i]] = -1
        path[rows[i], : len(x)] = x
        n_nodes[rows[i]] = len(x)
    return rows[pick], path, n_nodes


def _side_branches(nbr, nodes, radius, path, junction, side):
    """Walk each junction's side branch (from its neighbour ``side``, not
    crossing any path), all at once. Returns, per branch, the vertex whose
    disc reaches farthest from the junction's centre, that reach, and the
    parents of the walk (towards ``side``)."""
    seen = np.zeros(len(nbr) + 1, dtype=bool)  # the extra slot takes the -1s
    seen[-1] = True
    seen[path[path >= 0]] = True
    seen[side] = True
    label = np.full(len(nbr), -1)
    label[side] = np.arange(len(side))
    parent = np.full(len(nbr), -1)
    frontier, reached = side, [side]
    while len(frontier):
        dst = nbr[frontier].ravel()
        new = ~seen[dst]
        src = np.repeat(frontier, nbr.shape[1])[new]
        dst = dst[new]
        seen[dst] = True
        parent[dst] = src
        label[dst] = label[src]
        frontier = dst
        reached.append(dst)
    reached = np.concatenate(reached)
    owner = label[reached]
    score = np.hypot(*(nodes[reached] - nodes[junction[owner]]).T) + radius[reached]
    order = np.lexsort((score, owner))
    top = order[np.r_[owner[order][1:] != owner[order][:-1], True]]
    return reached[top], score[top], parent


def _sweep(live, length, sources):
    """Distances and parents from each tree's source, all trees at once.

    ``live`` (T, 3) holds each vertex's neighbours (-1: none) and ``length``
    the matching edge lengths.
    """
    # one extra slot, counted as visited, takes the -1 of missing neighbours
    dist = np.full(len(live) + 1, -1.0)
    dist[-1] = 0.0
    parent = np.full(len(live), -1)
    dist[sources] = 0.0
    flat_live, flat_length = live.ravel(), length.ravel()
    frontier = sources
    while len(frontier):
        slots = _slots(frontier).ravel()
        dst = flat_live.take(slots)
        new = np.flatnonzero(dist.take(dst) < 0)
        slots, dst = slots.take(new), dst.take(new)
        src = slots // 3
        dist[dst] = dist.take(src) + flat_length.take(slots)
        parent[dst] = src
        frontier = dst
    return dist[:-1], parent


def _slots(vertices):
    """Indices (n, 3) of the vertices' neighbour slots in a flattened (T, 3)
    table: np.take on them is much cheaper than indexing rows of the table."""
    return vertices[:, None] * 3 + np.arange(3)


def _farthest(score, tree, keep):
    """Index of the highest score of each shell that has kept vertices."""
    score = np.where(keep & (score >= 0), score, -np.inf)
    top = np.flatnonzero(score == np.maximum.reduceat(score, tree.start).take(tree.group))
    shell = tree.shell
    first = top[np.r_[True, shell[top][1:] != shell[top][:-1]]]
    return first[np.isfinite(score[first])]


def _walk(end, pred, present):
    """Vertices (S, K) from each end back to its sweep's source, -1 padded."""
    pred = np.append(pred, -1)  # the extra slot takes the -1s
    steps = [np.where(present, end, -1)]
    while (nxt := pred.take(steps[-1])).max(initial=-1) >= 0:
        steps.append(nxt)
    return np.stack(steps, axis=1)


def _path_values(path, n_nodes, tree):
    """The values along padded paths (S, K) of the tree."""
    P, R, D = _gather(path, n_nodes, tree.nodes, tree.radius, tree.degree)
    return _Paths(path, n_nodes, P, R, D, _arclength(P))


def _set_paths(paths, rows, values, index, n_nodes):
    """``paths`` with ``rows`` replaced by ``values`` (:func:`_set_rows`), and
    the new ``index`` and ``n_nodes`` of all paths."""
    P, R, D, cum = (_set_rows(a, rows, b) for a, b in zip(
        (paths.points, paths.radius, paths.degree, paths.cum),
        (values.points, values.radius, values.degree, values.cum), strict=True))
    return _Paths(index, n_nodes, P, R, D, cum)


def _set_rows(a, rows, values):
    """``a`` with ``rows`` replaced by ``values``, both padded (by repeating
    their last column) to the wider of the two."""
    width = max(a.shape[1], values.shape[1])
    pad = [(0, 0)] * a.ndim
    if a.shape[1] < width:
        a = np.pad(a, [(0, 0), (0, width - a.shape[1])] + pad[2:], mode="edge")
    if values.shape[1] < width:
        values = np.pad(values, [(0, 0), (0, width - values.shape[1])] + pad[2:], mode="edge")
    a[rows] = values
    return a


def _gather(path, n_nodes, *values):
    """Per-path float arrays (S, K, ...) of each of ``values``; padding
    repeats each path's last node."""
    last = np.take_along_axis(path, np.clip(n_nodes - 1, 0, None)[:, None], axis=1)
    safe = np.clip(np.where(path >= 0, path, last), 0, None)
    out = []
    for v in values:
        out.append(v.take(safe, axis=0).astype(float, copy=False))
        out[-1][n_nodes == 0] = np.nan
    return out


def _reverse(n_nodes, *paths):
    """Paths (S, K, ...) in reverse order; padding repeats the new last node."""
    S, K = paths[0].shape[:2]
    k = np.arange(K)[None, :]
    flat = np.where(k < n_nodes[:, None], n_nodes[:, None] - 1 - k, 0) + K * np.arange(S)[:, None]
    return [a.reshape((S * K,) + a.shape[2:]).take(flat, axis=0) for a in paths]


def _arclength(P):
    step = np.hypot(*np.moveaxis(np.diff(P, axis=1), -1, 0))
    return np.concatenate([np.zeros((len(P), 1)), np.cumsum(np.nan_to_num(step), axis=1)], axis=1)


def _interp_along(cum, values, at, rows=None):
    """Values at arc lengths ``at`` along padded paths (S, K, d).

    ``at`` is (S, m), one row of queries per path, or, with ``rows``, a flat
    array of queries on the paths ``rows``. Each query is interpolated from
    its own path's arc lengths only, so that a path's values do not depend
    on the paths batched with it: the segment is found on all paths laid end
    to end, then checked against the path's own arc lengths.
    """
    if cum.shape[1] < 2:  # paths of one node: their one value
        cum = np.pad(cum, ((0, 0), (0, 1)), mode="edge")
        values = np.pad(values, ((0, 0), (0, 1)) + ((0, 0),) * (values.ndim - 2), mode="edge")
    S, K = cum.shape
    total = cum[:, -1]
    rows = np.repeat(np.arange(S), np.shape(at)[1]) if rows is None else rows
    q = np.clip(np.ravel(at), 0, total[rows])
    offset = np.cumsum(np.r_[0.0, total[:-1] + 1.0])
    axis = (cum + offset[:, None]).ravel()
    k = np.clip(axis.searchsorted(q + offset[rows], side="right") - 1 - K * rows, 0, K - 2)
    flat = cum.ravel()
    base = K * rows
    # rounding in the laid-out axis can put a query one segment off
    k = np.where(q < flat.take(base + k), np.maximum(k - 1, 0), k)
    k = np.where(q >= flat.take(base + k + 1), np.minimum(k + 1, K - 2), k)
    lo, hi = flat.take(base + k), flat.take(base + k + 1)
    step = hi - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(step > 0, (q - lo) / step, 0.0)
    v = values.reshape(S * K, -1)
    out = v[base + k] + frac[:, None] * (v[base + k + 1] - v[base + k])
    return out.reshape(np.shape(at) + (v.shape[1],))


def _extend_end(paths, margin, source, p: Params):
    """Apply the continuity rules at the first end of each path (step 4).

    ``margin`` holds the segments of the resampled outlines
    (:func:`_segments`), ``source`` the input outlines
    (:func:`_resample_outlines`).

    Returns
    -------
    _End
    """
    P, R, D, cum, n_nodes = paths.points, paths.radius, paths.degree, paths.cum, paths.n_nodes
    S, K = cum.shape
    total = cum[:, -1]
    k = np.arange(K)[None, :]
    near = (D == 3) & (cum < p.junction_share * total[:, None]) & (k > 0) & (
        k < n_nodes[:, None] - 1)
    angle = np.full((S, K), np.inf)
    rows, cols = np.nonzero(near)
    angle[rows, cols] = _corner_angle(P, R, cum, rows, cols)
    sharpest = angle.argmin(axis=1)
    sharp = angle[np.arange(S), sharpest] < p.max_opening_angle
    cut = np.maximum(np.where(sharp, sharpest, 0), _covered_end(P, R, cum, n_nodes, p))
    rule = np.where(sharp, 1, 0)
    hit, length = _extension(P, cum, cut, margin, source, p.fit_share)
    radius = R[np.arange(S), cut]
    failed = length > p.max_extension * radius
    if failed.any():
        has_junction = np.isfinite(angle[np.arange(S), sharpest])
        fallback = np.where(has_junction, sharpest, 0)
        hit_f, _ = _extension(P, cum, fallback, margin, source, 2 * p.fit_share)
        cut = np.where(failed, fallback, cut)
        hit = np.where(failed[:, None], hit_f, hit)
        rule = np.where(failed, 2, rule)
    return _End(cut, rule, hit)


def _covered_end(P, R, cum, n_nodes, p: Params):
    """Number of end nodes whose inscribed disc lies inside the disc of a node
    further in (``p.cover_tolerance``): at a rounded margin the path runs on
    from the centre of the margin's circle in an arbitrary direction, and
    those nodes add nothing. The first ``p.cover_depth`` nodes are inspected."""
    m = min(cum.shape[1], p.cover_depth)
    x, y, r = P[:, :m, 0], P[:, :m, 1], np.nan_to_num(R[:, :m])
    grown = r * (1 + p.cover_tolerance)
    in_end = cum[:, :m] < p.junction_share * cum[:, -1:]
    run = np.zeros(len(cum), dtype=np.int64)
    rows = np.arange(len(cum))
    # node k counts only if all before it do: only the rows still running go on
    for k in range(m - 1):
        dx, dy = x[rows, k + 1:] - x[rows, k, None], y[rows, k + 1:] - y[rows, k, None]
        covered = ((np.sqrt(dx * dx + dy * dy) + r[rows, k, None] <= grown[rows, k + 1:])
                   & in_end[rows, k + 1:])
        rows = rows[covered.any(axis=1)]
        run[rows] += 1
    return np.minimum(run, np.maximum(n_nodes - 2, 0))


def _opening_angle(P, R, cum, rows, cols):
    """Opening angle at path nodes (``rows``, ``cols``), degrees (180 =
    straight on).

    The neighbours are taken one inscribed radius before and after the node
    along the path, so that clusters of nearly coincident Voronoi vertices do
    not decide the angle.
    """
    step = np.maximum(np.nan_to_num(R[rows, cols]), 1e-12)
    at = cum[rows, cols]
    node = P[rows, cols]
    u = _interp_along(cum, P, at - step, rows) - node
    v = _interp_along(cum, P, at + step, rows) - node
    cos = np.einsum("nd,nd->n", u, v) / np.maximum(
        np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1), 1e-300)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def _corner_angle(P, R, cum, rows, cols):
    """Opening angle at path nodes (``rows``, ``cols``) net of the path's
    own curvature, degrees (180: the path runs on as it curved before).

    As :func:`_opening_angle`, with the neighbours one inscribed radius
    before and after the node; the turn there is compared with the turn of
    the path over the next radius inwards. On a wide shell whose spine
    curves, a radius is a long stretch of the path, and the curve alone
    turns it by 30-50 degrees across the junction: without this, junctions
    where a lamella or the margin branches off look like corners, and the
    end is cut back by a quarter of the shell.
    """
    step = np.maximum(np.nan_to_num(R[rows, cols]), 1e-12)
    at = cum[rows, cols]
    node = P[rows, cols]
    outer = _interp_along(cum, P, at - step, rows)
    inner = _interp_along(cum, P, at + step, rows)
    deeper = _interp_along(cum, P, at + 2 * step, rows)

    def heading(a, b):
        return np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])

    turn = heading(node, outer) - heading(inner, node)
    curve = heading(inner, node) - heading(deeper, inner)
    bend = (turn - curve + np.pi) % (2 * np.pi) - np.pi
    return 180.0 - np.degrees(np.abs(bend))


def _extension(P, cum, cut, margin, source, share, n_fit=8):
    """Extend from node ``cut`` by a line fitted to the next ``share`` of the path."""
    S = len(P)
    total = cum[:, -1]
    c0 = cum[np.arange(S), cut]
    at = c0[:, None] + np.linspace(0, 1, n_fit)[None, :] * (share * total)[:, None]
    pts = _interp_along(cum, P, at)
    centred = pts - pts.mean(axis=1, keepdims=True)
    sxx, syy = (centred[..., 0] ** 2).sum(1), (centred[..., 1] ** 2).sum(1)
    sxy = (centred[..., 0] * centred[..., 1]).sum(1)
    theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    direction = np.c_[np.cos(theta), np.sin(theta)]
    outward = pts[:, 0] - pts[:, -1]
    direction *= np.where(np.einsum("sd,sd->s", direction, outward) < 0, -1.0, 1.0)[:, None]
    origin = P[np.arange(S), cut]
    t, k = _ray_hits(origin, direction, margin)
    t = _refine_hits(origin, direction, t, k, source)
    return origin + t[:, None] * direction, t


_VERTEX_SLACK = 1e-9  # share of a segment's length beyond its ends that still counts as a hit


def _segments(a, b):
    """The segments a-b (S, m, 2) as the x and y (S, m) of their starts and
    of their steps: :func:`_ray_hits` runs on contiguous components."""
    e = b - a
    return a[..., 0].copy(), a[..., 1].copy(), e[..., 0].copy(), e[..., 1].copy()


def _ray_hits(origin, direction, segments):
    """Distance along each ray to its first crossing of the ``segments``
    (:func:`_segments`), and the index of that segment (padding segments
    allowed as NaN)."""
    ax, ay, ex, ey = segments
    dx, dy = direction[:, :1], direction[:, 1:]
    wx, wy = ax - origin[:, :1], ay - origin[:, 1:]
    denom = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wx * ey - wy * ex) / denom
        u = (wx * dy - wy * dx) / denom
    # a ray through a vertex must not slip between its two segments on rounding
    t = np.where((t > 0) & (u >= -_VERTEX_SLACK) & (u <= 1 + _VERTEX_SLACK), t, np.inf)
    k = t.argmin(axis=1)
    t = t[np.arange(len(t)), k]
    return np.where(np.isfinite(t), t, 0.0), k


def _refine_hits(origin, direction, t, k, source):
    """Move each hit from the resampled ring onto the input outline: the ray
    is cast again against the input segments between the two resampled
    points around the hit."""
    S, n = source.segment.shape
    lo = source.segment[np.arange(S), k]
    hi = source.segment[np.arange(S), (k + 1) % n]
    count, first = source.count, source.first
    span = (hi - lo) % count + 1
    j = np.arange(span.max())[None, :]
    seg = first[:, None] + (lo[:, None] - first[:, None] + j) % count[:, None]
    pad = j >= span[:, None]
    a, b = [], []
    for axis in (0, 1):
        vertex, shift = source.vertices[axis], source.origin[:, axis, None]
        a.append(np.where(pad, np.nan, vertex.take(seg) - shift))
        b.append(vertex.take(seg + 1) - shift)
    t_input, _ = _ray_hits(origin, direction, (a[0], a[1], b[0] - a[0], b[1] - a[1]))
    missed = np.flatnonzero(t_input <= 0)
    if len(missed):
        # the input runs beyond those two points (a thin tip the resampled
        # ring cuts across): the ray is cast against the whole input ring
        j = np.arange(count[missed].max())[None, :]
        seg = first[missed, None] + np.minimum(j, count[missed, None] - 1)
        pad = j >= count[missed, None]
        a, b = [], []
        for axis in (0, 1):
            vertex, shift = source.vertices[axis], source.origin[missed, axis, None]
            a.append(np.where(pad, np.nan, vertex.take(seg) - shift))
            b.append(vertex.take(seg + 1) - shift)
        t_input[missed], _ = _ray_hits(origin[missed], direction[missed],
                                       (a[0], a[1], b[0] - a[0], b[1] - a[1]))
    return np.where(t_input > 0, t_input, t)


def _extended_path(P, n_nodes, ext_a, ext_b):
    """[hit_a, nodes cut_a .. last-cut_b, hit_b], padded by repeating hit_b."""
    S, K = P.shape[:2]
    m = n_nodes - ext_a.cut - ext_b.cut
    j = np.arange(K + 2)[None, :]
    src = np.clip(ext_a.cut[:, None] + j - 1, 0, K - 1) + K * np.arange(S)[:, None]
    out = P.reshape(S * K, 2).take(src, axis=0)
    out[:, 0] = ext_a.hit
    tail = j >= (m[:, None] + 1)
    return np.where(tail[..., None], ext_b.hit[:, None, :], out)


def _resample_path(path, n):
    cum = _arclength(path)
    at = np.linspace(0, 1, n)[None, :] * cum[:, -1:]
    return _interp_along(cum, path, at)


@functools.cache
def _bezier_operator(n_in, n_out):
    """Linear map from ``n_in`` path samples to ``n_out`` samples of the
    least-squares cubic Bézier curve whose end points are the path's ends."""
    u_in, u_out = np.linspace(0, 1, n_in), np.linspace(0, 1, n_out)

    def bernstein(u):
        return np.stack([(1 - u) ** 3, 3 * u * (1 - u) ** 2, 3 * u**2 * (1 - u), u**3], axis=1)

    B, E = bernstein(u_in), bernstein(u_out)
    pinned = np.zeros((n_in, n_in))
    pinned[:, 0], pinned[:, -1] = -B[:, 0], -B[:, -1]
    control = np.zeros((4, n_in))
    control[0, 0] = control[3, -1] = 1.0
    control[1:3] = np.linalg.pinv(B[:, 1:3]) @ (np.eye(n_in) + pinned)
    return E @ control


def _smooth(path, p: Params, n_in=64):
    """Fit a cubic Bézier curve to the extended path (step 5); its two ends
    stay exactly where the path meets the outline."""
    samples = _resample_path(path, n_in)
    return _bezier_operator(n_in, p.n_out) @ samples


def _exteriors(polygons):
    """The polygons without their holes: the method reads the exterior ring only."""
    if shapely.get_num_interior_rings(polygons).any():
        polygons = shapely.polygons(shapely.get_exterior_ring(polygons))
    return polygons


_END_TRIM = 1e-6  # share of an end segment left out of the containment test


def _contained(world, outlines):
    """Whether each line (S, m, 2) lies inside its outline. The ends lie on
    the outline, where rounding puts them either side of it: the test leaves
    out the last millionth of each end segment."""
    trimmed = world.copy()
    trimmed[:, 0] += _END_TRIM * (world[:, 1] - world[:, 0])
    trimmed[:, -1] += _END_TRIM * (world[:, -2] - world[:, -1])
    S, m = world.shape[:2]
    lines = shapely.linestrings(trimmed.reshape(-1, 2), indices=np.repeat(np.arange(S), m))
    return shapely.contains(outlines, lines)


def _outside_vertices(world, outlines):
    """Vertices (S, m) outside their outline or at an end of a segment that
    leaves it."""
    S, m = world.shape[:2]
    a, b = world[:, :-1], world[:, 1:]
    segments = np.stack([a + _END_TRIM * (b - a), b + _END_TRIM * (a - b)], axis=2)
    pieces = shapely.linestrings(segments.reshape(-1, 2),
                                 indices=np.repeat(np.arange(S * (m - 1)), 2))
    leaves = ~shapely.contains(np.repeat(outlines, m - 1), pieces).reshape(S, m - 1)
    bad = np.zeros((S, m), dtype=bool)
    bad[:, :-1] |= leaves
    bad[:, 1:] |= leaves
    return bad


def _keep_inside(line, raw, origin, outlines, ok, p: Params, reaches=(2, 5, 12, None)):
    """Make each smoothed line lie inside its outline, ends on it.

    The least-squares Bézier curve of a path that runs close to a straight
    edge of the outline (a D shape whose straight edge meets a rounded tip at
    a shallow angle) can cross that edge. Where it leaves the outline, the
    curve is blended into the extended path it smooths over ``reach``
    output vertices around each vertex that leaves (weight 1 there, falling
    to 0 over as many again), with a wider reach each round and the whole
    path last. The path's ends are the curve's, so the ends stay on the
    outline.

    Returns
    -------
    line : ndarray, shape (S, n_out, 2)
        Local coordinates, the corrected rows replaced.
    corrected : ndarray of bool, shape (S,)
        Rows whose smoothed curve left its outline.
    left : ndarray of int
        Rows whose line still leaves the outline (the path itself does, where
        the resampled outline cuts across a tip thinner than its chords): for
        :func:`_clip_inside`.
    """
    none = np.zeros(0, dtype=np.int64)
    rows = np.flatnonzero(ok)
    if len(rows):
        shapely.prepare(outlines[rows])
        rows = rows[~_contained(line[rows] + origin[rows, None], outlines[rows])]
    corrected = np.zeros(len(line), dtype=bool)
    corrected[rows] = True
    if not len(rows):
        return line, corrected, none
    curve, path = line[rows], _resample_path(raw[rows], p.n_out)
    bad = np.zeros(curve.shape[:2], dtype=bool)
    line = line.copy()
    todo = np.arange(len(rows))
    k = np.arange(curve.shape[1])
    for reach in reaches:
        world = line[rows[todo]] + origin[rows[todo], None]
        bad[todo] |= _outside_vertices(world, outlines[rows[todo]])
        if reach is None:
            weight = np.ones((len(todo), len(k)))
        else:
            gap = np.where(bad[todo][:, None, :], np.abs(k[:, None] - k[None, :]), len(k)).min(2)
            weight = np.clip(2 - gap / reach, 0, 1)
        line[rows[todo]] = curve[todo] + weight[..., None] * (path[todo] - curve[todo])
        world = line[rows[todo]] + origin[rows[todo], None]
        todo = todo[~_contained(world, outlines[rows[todo]])]
        if not len(todo):
            break
    return line, corrected, rows[todo]


def _clip_inside(line, outline):
    """``line`` with each stretch outside ``outline`` replaced by the shorter
    way along the outline between where it leaves and where it comes back,
    and cut where it leaves for good: the line then lies on or inside the
    outline, its ends on it."""
    from shapely.ops import substring

    ring = outline.exterior
    outside = shapely.get_parts(shapely.difference(line, outline))
    spans = sorted(sorted((line.project(shapely.get_point(g, 0)),
                           line.project(shapely.get_point(g, -1)))) for g in outside)
    total, perimeter = line.length, ring.length
    pieces, at = [], 0.0
    for lo, hi in spans:
        if lo <= at:  # leaves from the start (or overlaps the last stretch)
            at = max(at, hi)
            continue
        pieces.append(substring(line, at, lo))
        if hi >= total:
            at = None
            break
        a, b = ring.project(line.interpolate(lo)), ring.project(line.interpolate(hi))
        forward = substring(ring, a, b) if a <= b else shapely.LineString(np.r_[
            shapely.get_coordinates(substring(ring, a, perimeter)),
            shapely.get_coordinates(substring(ring, 0, b))])
        backward = substring(ring, b, a) if b <= a else shapely.LineString(np.r_[
            shapely.get_coordinates(substring(ring, b, perimeter)),
            shapely.get_coordinates(substring(ring, 0, a))])
        way = forward if forward.length <= backward.length else shapely.reverse(backward)
        pieces.append(way)
        at = hi
    if at is not None:
        pieces.append(substring(line, at, total))
    xy = np.concatenate([shapely.get_coordinates(g) for g in pieces])
    keep = np.r_[True, np.any(np.diff(xy, axis=0) != 0, axis=1)]
    return shapely.LineString(xy[keep])


def _orient(paths, p: Params):
    """Mean inscribed diameters at both ends; the narrower end is the hinge."""
    cum, R, n_nodes = paths.cum, paths.radius, paths.n_nodes
    total = cum[:, -1:]
    valid = np.arange(cum.shape[1])[None, :] < n_nodes[:, None]
    r = np.nan_to_num(R)
    head_mask = valid & (cum <= p.end_share * total)
    tail_mask = valid & (cum >= (1 - p.end_share) * total)
    with np.errstate(invalid="ignore"):
        head = 2 * (r * head_mask).sum(1) / head_mask.sum(1)
        tail = 2 * (r * tail_mask).sum(1) / tail_mask.sum(1)
    return head, tail, head <= tail
