"""Synthetic oyster shells and reefs with a known true central line.

The generator draws *Crassostrea*-like outlines: a narrow hinge, a broad
rounded distal margin, a straight or curved body, optional lateral growth
lamellae, and outlines digitised either point by point (25-75 vertices) or
freehand (500-2000 vertices with a wobble), the two ways the paper's
Discussion describes. The shell is swept along a *spine*, a curve of exact
length ``length``; the spine from hinge tip to distal tip is the true central
line. Lengths are metres, azimuths degrees clockwise from grid north.

Examples
--------
>>> s = shell(length=0.30, width=0.12, azimuth=45.0)
>>> round(s.true_line.length, 6)
0.3
>>> s.outline.is_valid
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.ndimage import gaussian_filter1d

# Table 2 of the paper: reference lengths 0.084-0.577 m, mean 0.264, std 0.084.
LENGTH_MEAN, LENGTH_STD, LENGTH_RANGE = 0.268, 0.085, (0.08, 0.58)
SPINE_SAMPLES = 201


@dataclass
class Shell:
    """One generated shell: its outline and its true central line."""

    outline: shapely.Polygon
    true_line: shapely.LineString
    length: float
    width: float
    azimuth: float


def half_widths(s, body, r_h, r_d):
    """Half-width of the shell along its spine and its slope.

    The shell widens from the hinge radius ``r_h`` to the distal radius
    ``r_d`` over the spine length ``body``, quickly at first and then levelling
    off, as oysters do; the slope stays below 0.9 so that the outline, the
    envelope of the discs, keeps the spine as its medial axis.
    """
    grow = r_d - r_h
    power = float(np.clip(0.9 * body / max(grow, 1e-12), 1.0, 2.0))
    u = s / body
    w = r_h + grow * (1 - (1 - u) ** power)
    dw = grow * power * (1 - u) ** (power - 1) / body
    return w, dw


def spine(s, length, bend):
    """Points, unit tangents and unit normals of a circular-arc spine turning
    ``bend`` degrees; its chord lies on the +x axis."""
    phi = np.radians(bend) * (s / length - 0.5)
    ds = np.diff(s, prepend=s[0])
    # midpoint-rule integration of the unit tangent keeps the arc length exact
    mid = np.concatenate([[phi[0]], (phi[1:] + phi[:-1]) / 2])
    xy = np.cumsum(np.c_[np.cos(mid) * ds, np.sin(mid) * ds], axis=0)
    return xy - xy[0], np.c_[np.cos(phi), np.sin(phi)], np.c_[-np.sin(phi), np.cos(phi)]


def shell(
    length=0.30,
    width=None,
    *,
    hinge_width=None,
    bend=0.0,
    bumps=0,
    n_vertices=60,
    jitter=0.0,
    azimuth=0.0,
    center=(0.0, 0.0),
    rng=None,
) -> Shell:
    """Generate one shell outline and its true central line.

    The outline is the envelope of discs centred on a spine (circular caps
    close the hinge and the distal margin), so the true central line, the
    spine continued straight to both tips, is the outline's medial axis:
    equidistant from both lateral margins, as the paper defines it.

    Parameters
    ----------
    length : float
        True central-line length, hinge tip to distal tip, m (0.08-0.58 m).
    width : float, optional
        Maximum width, m; ``length / 2.5`` by default.
    hinge_width : float, optional
        Width of the hinge (beak), m; a quarter of ``width`` by default.
    bend : float
        Total turning of the spine in the plane, degrees (0 = straight);
        limited so that the inner margin cannot fold over.
    bumps : int
        Number of lateral growth-lamella bumps on the margins.
    n_vertices : int
        Outline vertices: 25-75 for point-by-point picking, 500-2000 freehand.
    jitter : float
        Standard deviation of the freehand wobble of the outline, m.
    azimuth : float
        Direction hinge -> distal tip, degrees clockwise from grid north.
    center : (float, float)
        Midpoint between the hinge and the distal tip, m.
    rng : numpy.random.Generator, optional
        Source of randomness for bumps and jitter.

    Returns
    -------
    Shell
    """
    rng = np.random.default_rng(0) if rng is None else rng
    width = min(length / 2.5 if width is None else width, 0.85 * length)
    r_d = width / 2
    r_h = min(width / 8 if hinge_width is None else hinge_width / 2, 0.6 * r_d)
    body = length - r_h - r_d
    bend = float(np.clip(bend, -1, 1) * min(abs(bend), np.degrees(0.7 * body / r_d)))
    s = body * (1 - np.cos(np.linspace(0, np.pi, SPINE_SAMPLES))) / 2
    xy, tangent, normal = spine(s, body, bend)
    w, dw = half_widths(s, body, r_h, r_d)
    lateral = np.sqrt(1 - dw**2)
    left = xy + w[:, None] * (-dw[:, None] * tangent + lateral[:, None] * normal)
    right = xy + w[:, None] * (-dw[:, None] * tangent - lateral[:, None] * normal)
    for _ in range(bumps):
        sign = 1.0 if rng.random() < 0.5 else -1.0
        at = rng.uniform(0.3, 0.85) * body
        bump = 0.12 * r_d * np.exp(-0.5 * ((s - at) / (0.05 * length)) ** 2)
        side = left if sign > 0 else right
        side += sign * bump[:, None] * normal
    hinge_tip, distal_tip = xy[0] - r_h * tangent[0], xy[-1] + r_d * tangent[-1]
    margin_a = np.vstack([hinge_tip, _arc(xy[0], hinge_tip, left[0], r_h)[1:-1], left,
                          _arc(xy[-1], left[-1], distal_tip, r_d)[1:-1], distal_tip])
    margin_b = np.vstack([distal_tip, _arc(xy[-1], distal_tip, right[-1], r_d)[1:-1],
                          right[::-1], _arc(xy[0], right[0], hinge_tip, r_h)[1:-1], hinge_tip])
    # Each margin is resampled on its own so that both tips stay outline vertices.
    half = max(n_vertices // 2, 2)
    ring = np.vstack([_resample(margin_a, half + 1)[:-1],
                      _resample(margin_b, n_vertices - half + 1)[:-1]])
    line = np.vstack([hinge_tip, xy, distal_tip])
    world = _placement(azimuth, center, line[0], line[-1])
    outline = shapely.Polygon(world(ring))
    for _ in range(10 if jitter > 0 else 0):
        # a hand does not cross its own line: draw the wobble again until valid
        wobbly = shapely.Polygon(world(_wobble(ring, jitter, rng)))
        if wobbly.is_valid:
            outline = wobbly
            break
    return Shell(outline, shapely.LineString(world(line)), float(length), float(width),
                 float(azimuth) % 360)


def _arc(centre, start, stop, radius, n=24):
    """Points on the shorter circular arc from ``start`` to ``stop``."""
    a0 = np.arctan2(*(start - centre)[::-1])
    a1 = np.arctan2(*(stop - centre)[::-1])
    turn = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
    a = a0 + turn * np.linspace(0, 1, n)
    return centre + radius * np.c_[np.cos(a), np.sin(a)]


def _resample(line, n):
    """``n`` points at even spacing along an open polyline, ends included."""
    cum = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])
    at = np.linspace(0, cum[-1], n)
    return np.c_[np.interp(at, cum, line[:, 0]), np.interp(at, cum, line[:, 1])]


def _wobble(ring, jitter, rng, correlation=0.004):
    """A hand's wobble: noise of std ``jitter`` correlated over ``correlation`` m."""
    spacing = np.mean(np.hypot(*np.diff(ring, axis=0).T))
    noise = gaussian_filter1d(rng.normal(size=ring.shape), sigma=max(correlation / spacing, 1.0),
                              axis=0, mode="wrap")
    return ring + noise / noise.std() * jitter


def _placement(azimuth, center, hinge, distal):
    """Map shell coordinates to world ones: the chord hinge -> distal tip
    points at ``azimuth`` and its midpoint lands on ``center``."""
    chord = distal - hinge
    a = np.radians(90.0 - azimuth) - np.arctan2(chord[1], chord[0])
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    offset = np.asarray(center) - rot @ ((hinge + distal) / 2)
    return lambda xy: xy @ rot.T + offset


def random_shell_params(rng, n, wide_share=0.0):
    """Draw shell shapes like the Stetten reef's (Table 2 length statistics).

    Mixes long-and-thin, short-and-wide and long-and-wide shells, straight
    and curved, point-picked and freehand outlines. A share ``wide_share``
    of them are then redrawn as wide curved shells
    (:func:`wide_shell_params`); with the default 0 the draws are those of
    earlier versions, shell for shell.
    """
    length = np.clip(rng.normal(LENGTH_MEAN, LENGTH_STD, n), *LENGTH_RANGE)
    elongation = rng.uniform(1.4, 4.0, n)
    width = np.minimum(length / elongation, 0.22)
    freehand = rng.random(n) < 0.4
    params = {
        "length": length,
        "width": width,
        "hinge_width": width * rng.uniform(0.15, 0.4, n),
        # banana-shaped curvature is a trait of elongated shells
        "bend": np.clip(np.abs(rng.normal(0, 18, n)), 0, 60) * rng.choice([-1, 1], n)
        * np.clip((elongation - 1.3) / 1.5, 0.2, 1.0),
        "bumps": rng.poisson(0.8, n),
        "n_vertices": np.where(freehand, rng.integers(500, 2001, n), rng.integers(25, 76, n)),
        "jitter": np.where(freehand, 0.0007, 0.0),
    }
    if wide_share > 0:
        wide = np.flatnonzero(rng.random(n) < wide_share)
        for key, values in wide_shell_params(rng, len(wide)).items():
            params[key] = params[key].astype(values.dtype)
            params[key][wide] = values
    return params


def wide_shell_params(rng, n):
    """Draw large, wide shells whose spine curves: 15-25 cm wide, 35-50 cm
    long, a broad rounded distal margin, drawn freehand (1400-2000 vertices)
    or point by point (30-55 vertices). Their distal end is where a
    straight extension along the last chord misses the curving spine."""
    width = rng.uniform(0.15, 0.25, n)
    length = np.maximum(rng.uniform(0.35, 0.50, n), 1.6 * width)
    freehand = rng.random(n) < 0.5
    return {
        "length": length,
        "width": width,
        "hinge_width": width * rng.uniform(0.15, 0.35, n),
        "bend": rng.uniform(20, 60, n) * rng.choice([-1, 1], n),
        "bumps": rng.poisson(0.8, n),
        "n_vertices": np.where(freehand, rng.integers(1400, 2001, n), rng.integers(30, 56, n)),
        "jitter": np.where(freehand, 0.0007, 0.0),
    }


def reef(n_shells=200, *, seed=0, extent=None, fragment_share=0.0, azimuth=None,
         wide_share=0.0):
    """Generate a reef of non-overlapping shells.

    Parameters
    ----------
    n_shells : int
    seed : int
    extent : (xmin, ymin, xmax, ymax), optional
        Area to fill, m; by default a square holding the shells at about a
        fifth cover, anchored at (500000, 5300000) like a UTM grid.
    fragment_share : float
        Share of the objects broken into fragments (:func:`fragment`); with
        a share > 0 the result has a ``complete`` column. The shells are the
        same whatever the share.
    azimuth : array of float, optional
        The shells' azimuths, degrees (e.g. from
        :meth:`oysterflow.synth_cloud.Bed.azimuth_at_yaw`, for shells at a
        known yaw to the bed); drawn at random by default.
    wide_share : float
        Share of wide curved shells (:func:`wide_shell_params`); 0 gives the
        reefs of earlier versions, shell for shell.

    Returns
    -------
    dict of str -> ndarray
        ``shell_id``, ``outline``, ``true_line``, ``reference_line``,
        ``length``, ``width``, ``azimuth``, ``bend``, ``convexity``,
        ``overlap``, ``arch``, ``center_x``, ``center_y`` (and ``complete``).
    """
    rng = np.random.default_rng(seed)
    params = random_shell_params(rng, n_shells, wide_share)
    # A storm-aligned population plus a random one gives the rose diagram a shape.
    aligned = rng.random(n_shells) < 0.6
    drawn = np.where(aligned, rng.normal(40, 20, n_shells), rng.uniform(0, 360, n_shells)) % 360
    azimuth = drawn if azimuth is None else np.asarray(azimuth, dtype=float) % 360
    if extent is None:
        side = max(np.sqrt(np.sum(params["length"] * params["width"]) * 0.8 / 0.2),
                   4 * LENGTH_RANGE[1])
        extent = (500000.0, 5300000.0, 500000.0 + side, 5300000.0 + side)
    shells = _place(params, azimuth, extent, rng)
    strongly_curved = rng.random(n_shells) < 0.08
    overlap = np.where(rng.random(n_shells) < 0.15, rng.integers(1, 4, n_shells), 0)
    columns = {
        "shell_id": np.arange(1, n_shells + 1, dtype=np.int64),
        "outline": np.array([s.outline for s in shells], dtype=object),
        "true_line": np.array([s.true_line for s in shells], dtype=object),
        "length": params["length"],
        "width": params["width"],
        "azimuth": azimuth,
        "bend": params["bend"],
        "convexity": np.where(rng.random(n_shells) < 0.5, "up", "down").astype(object),
        "overlap": overlap.astype(np.int64),
        "arch": np.where(strongly_curved, rng.uniform(0.15, 0.3, n_shells),
                         rng.uniform(0.0, 0.05, n_shells)),
    }
    columns["reference_line"] = reference_lines(columns["true_line"], rng)
    if fragment_share > 0:
        # a stream of its own, so that the shells stay those of fragment_share=0
        frng = np.random.default_rng([seed, 3])
        broken = frng.random(n_shells) < fragment_share
        columns["complete"] = ~broken
        for i in np.flatnonzero(broken):
            columns["outline"][i], columns["true_line"][i] = fragment(
                columns["outline"][i], columns["true_line"][i], frng.uniform(0.35, 0.65),
                hinge_side=bool(frng.random() < 0.5))
        columns["length"] = np.where(broken, shapely.length(columns["true_line"]),
                                     columns["length"])
    centroid = shapely.centroid(columns["true_line"])
    columns["center_x"], columns["center_y"] = shapely.get_x(centroid), shapely.get_y(centroid)
    return columns


def fragment(outline, true_line, at: float, hinge_side: bool = False):
    """A shell broken across its central line: the piece on one side of the cut.

    The cut is perpendicular to the central line at the fraction ``at`` of its
    length; the hinge piece is kept with ``hinge_side``, else the distal one.
    Returns the piece's outline and its part of the central line.

    Examples
    --------
    >>> s = shell(length=0.30, azimuth=90.0)
    >>> piece, line = fragment(s.outline, s.true_line, 0.5)
    >>> round(line.length, 3), piece.area < s.outline.area
    (0.15, True)
    """
    cut = true_line.line_interpolate_point(at * true_line.length)
    ahead = true_line.line_interpolate_point(min(at * true_line.length + 1e-3,
                                                 true_line.length))
    t = np.array(ahead.coords[0]) - np.array(cut.coords[0])
    t /= np.linalg.norm(t)
    t = -t if hinge_side else t
    n = np.array([-t[1], t[0]])
    c = np.array(cut.coords[0])
    big = 2.0 * true_line.length
    half = shapely.Polygon([c + big * n, c + big * n + big * t, c - big * n + big * t,
                            c - big * n])
    piece = max(shapely.get_parts(shapely.intersection(outline, half)), key=lambda g: g.area)
    line = shapely.line_merge(shapely.intersection(true_line, half))
    if line.geom_type != "LineString":
        line = max(shapely.get_parts(line), key=lambda g: g.length)
    return shapely.Polygon(piece.exterior), line


def _place(params, azimuth, extent, rng, tries=200):
    """Drop shells at random positions, refusing overlaps (grid-hashed)."""
    xmin, ymin, xmax, ymax = extent
    cell = 2 * LENGTH_RANGE[1]
    grid: dict[tuple[int, int], list] = {}
    shells = []
    for i in range(len(azimuth)):
        length = params["length"][i]
        margin = length / 2 + params["width"][i]
        for _ in range(tries):
            center = (rng.uniform(xmin + margin, xmax - margin),
                      rng.uniform(ymin + margin, ymax - margin))
            s = shell(length, params["width"][i], hinge_width=params["hinge_width"][i],
                      bend=params["bend"][i], bumps=params["bumps"][i],
                      n_vertices=int(params["n_vertices"][i]), jitter=params["jitter"][i],
                      azimuth=azimuth[i], center=center, rng=rng)
            key = (int(center[0] // cell), int(center[1] // cell))
            near = [p for dx in (-1, 0, 1) for dy in (-1, 0, 1)
                    for p in grid.get((key[0] + dx, key[1] + dy), [])]
            if not near or not shapely.intersects(s.outline, np.array(near)).any():
                grid.setdefault(key, []).append(s.outline)
                shells.append(s)
                break
        else:
            raise ValueError(f"could not place shell {i + 1}: enlarge the extent")
    return shells


def reference_lines(true_lines, rng, lateral=0.002, end_error=0.003):
    """Hand-drawn-like references: the true line with a smooth lateral wobble
    (std ``lateral`` m) and ends off by up to ``end_error`` m along the line."""
    refs = np.empty(len(true_lines), dtype=object)
    for i, line in enumerate(true_lines):
        xy = shapely.get_coordinates(line)
        xy = xy[np.unique(np.r_[np.arange(0, len(xy), 10), len(xy) - 1])]
        tangent = np.gradient(xy, axis=0)
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        normal = np.c_[-tangent[:, 1], tangent[:, 0]]
        wobble = gaussian_filter1d(rng.normal(size=len(xy)), sigma=2)
        wobble *= lateral / max(wobble.std(), 1e-12)
        wobble[[0, -1]] = 0
        xy = xy + wobble[:, None] * normal
        xy[0] -= tangent[0] * rng.uniform(-end_error, end_error)
        xy[-1] += tangent[-1] * rng.uniform(-end_error, end_error)
        refs[i] = shapely.LineString(xy)
    return refs
