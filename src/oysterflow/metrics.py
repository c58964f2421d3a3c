"""Per-shell measurements derived from the central lines: residuals, orientation, flags.

The residual between the 3D and the 2D central line length is the paper's
quality estimator and its detector of strongly curved and encrusted shells
(Djuricic et al. 2016, section 3): residuals above 20% of the length point at
a strongly curved shell when the outline has no overlap (hypothesis 1), and at
encrustation (Ostrea, barnacles, fragments) when it has overlap levels > 0.

An optional outline attribute marks complete shells; only they inform the
length statistics, the size and age classes and the Table 2 comparison (the
paper's 1121 complete shells among 10,284 outlined objects, section 3).
Fragments keep their rows and their measurements.

All functions work on whole columns at once (numpy arrays, arrays of shapely
geometries). Lengths are metres, angles degrees. A shell whose line is missing
(``failed:<reason>``) gets NaN measurements and False flags.
"""

from __future__ import annotations

import numpy as np
import shapely

# Paper, section 3, hypothesis 1: residuals over 20% of the length.
CURVED_THRESHOLD = 0.20


def residuals(length_2d, length_3d):
    """Residual (3D - 2D length, m) and relative residual (residual / 2D length).

    Examples
    --------
    >>> residuals([0.388], [0.445])[1].round(3)
    array([0.147])
    """
    length_2d = np.asarray(length_2d, dtype=float)
    length_3d = np.asarray(length_3d, dtype=float)
    residual = length_3d - length_2d
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(length_2d > 0, residual / length_2d, np.nan)
    return residual, rel


def elongation(length_2d, max_width):
    """Length over maximum width (dimensionless; a 30 x 10 cm shell gives 3).

    Examples
    --------
    >>> elongation([0.30], [0.10])
    array([3.])
    """
    length_2d = np.asarray(length_2d, dtype=float)
    max_width = np.asarray(max_width, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(max_width > 0, length_2d / max_width, np.nan)


def feret_length(polygons):
    """Maximum caliper (Feret) length of each outline, m; NaN for missing outlines.

    The largest distance between two vertices of the outline's convex hull:
    the traditional length of older collections and of tools such as Momocs,
    reported beside the central-line length.

    Examples
    --------
    >>> import shapely
    >>> feret_length([shapely.box(0, 0, 0.3, 0.4), None])
    array([0.5, nan])
    """
    from scipy.spatial.distance import pdist

    polygons = np.asarray(polygons, dtype=object)
    out = np.full(len(polygons), np.nan)
    present = ~shapely.is_missing(polygons) & ~shapely.is_empty(polygons)
    hulls = shapely.convex_hull(polygons[present])
    coords, index = shapely.get_coordinates(hulls, return_index=True)
    starts = np.searchsorted(index, np.arange(len(hulls) + 1))
    out[present] = [pdist(coords[a:b]).max() if b - a > 1 else 0.0
                    for a, b in zip(starts[:-1], starts[1:], strict=True)]
    return out


#: Outline field values read as "complete shell" and as "fragment" (case-insensitive).
COMPLETE_VALUES = ("1", "true", "yes", "y", "t", "complete", "shell")
FRAGMENT_VALUES = ("0", "false", "no", "n", "f", "fragment")


def complete_mask(values, what: str = "complete field"):
    """Which objects are complete shells, from an outline attribute.

    Parameters
    ----------
    values : array
        Booleans, 0/1, or text: ``complete``/``shell``/``yes``/``true``/``1``
        for a complete shell, ``fragment``/``no``/``false``/``0`` for a
        fragment (case-insensitive).
    what : str
        Named in the error.

    Returns
    -------
    ndarray of bool

    Raises
    ------
    ValueError
        On any other value (an empty field included), naming the values.

    Examples
    --------
    >>> complete_mask(["complete", "fragment", 1, 0.0, True]).tolist()
    [True, False, True, False, True]
    """
    text = np.array([str(int(v)) if isinstance(v, (bool, np.bool_)) or (
        isinstance(v, (int, float, np.number)) and np.isfinite(v) and float(v) == int(v))
        else str(v) for v in np.asarray(values, dtype=object)], dtype=object)
    text = np.char.lower(np.char.strip(text.astype(str)))
    complete = np.isin(text, COMPLETE_VALUES)
    bad = ~complete & ~np.isin(text, FRAGMENT_VALUES)
    if bad.any():
        shown = sorted(set(np.asarray(values, dtype=object)[bad].astype(str).tolist()))
        raise ValueError(f"{what}: {bad.sum()} value(s) are neither complete "
                         f"({'/'.join(COMPLETE_VALUES)}) nor fragment "
                         f"({'/'.join(FRAGMENT_VALUES)}): {shown[:10]}")
    return complete


def _end_coordinates(lines):
    """(start, end) coordinates, shape (n, 3), NaN for missing or empty lines."""
    lines = np.asarray(lines, dtype=object)
    start = np.full((len(lines), 3), np.nan)
    end = np.full((len(lines), 3), np.nan)
    present = ~shapely.is_missing(lines) & ~shapely.is_empty(lines)
    if present.any():
        first = shapely.get_point(lines[present], 0)
        last = shapely.get_point(lines[present], -1)
        start[present] = shapely.get_coordinates(first, include_z=True)
        end[present] = shapely.get_coordinates(last, include_z=True)
    return start, end


def azimuth(lines):
    """Azimuth of the hinge -> distal chord, degrees clockwise from grid north, 0-360.

    The central lines are oriented hinge -> distal (paper, step 6), so the
    azimuth says which way the shell points, not only its axis.

    Examples
    --------
    >>> import shapely
    >>> azimuth([shapely.LineString([(0, 0), (1, 1)]), None])
    array([45., nan])
    """
    start, end = _end_coordinates(lines)
    dx, dy = (end - start)[:, 0], (end - start)[:, 1]
    return np.mod(np.degrees(np.arctan2(dx, dy)), 360.0)


def plunge(lines):
    """Dip of the hinge -> distal chord of a 3D central line, degrees.

    Positive when the distal end lies lower than the hinge (the line plunges
    towards its azimuth), negative when it rises. NaN for 2D or missing lines.

    Examples
    --------
    >>> import shapely
    >>> plunge([shapely.LineString([(0, 0, 1), (1, 0, 0)])])
    array([45.])
    """
    start, end = _end_coordinates(lines)
    horizontal = np.hypot(*(end - start)[:, :2].T)
    return np.degrees(np.arctan2(start[:, 2] - end[:, 2], horizontal))


def flags(rel_residual, overlap=None, threshold: float = CURVED_THRESHOLD):
    """The paper's residual flags.

    Parameters
    ----------
    rel_residual : array of float
        (3D - 2D) / 2D length; NaN for failed shells.
    overlap : array of int or float, optional
        Overlap level of each outline (0 = none, 1-3 = levels of overlap with
        other shells, barnacles or fragments; paper Fig. 7). NaN or None when
        unknown.
    threshold : float
        Relative residual above which a shell is suspicious (paper: 0.20).

    Returns
    -------
    dict of str -> bool array
        ``flag_residual``: rel_residual > threshold, whatever the overlap;
        ``flag_curved``: that and overlap level 0 (hypothesis 1);
        ``flag_encrusted``: that and overlap level > 0.
        Without a known overlap level only ``flag_residual`` can be True.

    Examples
    --------
    >>> f = flags([0.25, 0.25, 0.05, np.nan], overlap=[0, 2, 0, 0])
    >>> f["flag_curved"], f["flag_encrusted"]
    (array([ True, False, False, False]), array([False,  True, False, False]))
    """
    rel_residual = np.asarray(rel_residual, dtype=float)
    large = np.nan_to_num(rel_residual, nan=-np.inf) > threshold
    if overlap is None:
        overlap = np.full(len(rel_residual), np.nan)
    overlap = np.asarray(overlap, dtype=float)
    return {
        "flag_residual": large,
        "flag_curved": large & (overlap == 0),
        "flag_encrusted": large & (overlap > 0),
    }


def shell_metrics(length_2d, length_3d, max_width, lines, overlap=None,
                  threshold: float = CURVED_THRESHOLD) -> dict:
    """All per-shell columns the merge adds to the tile tables.

    Parameters
    ----------
    length_2d, length_3d, max_width : array of float, m
    lines : array of shapely LineString (Z), hinge -> distal; None when failed
    overlap : array, optional
        Overlap levels (see :func:`flags`).
    threshold : float
        Relative residual threshold of the flags.

    Returns
    -------
    dict of str -> ndarray
        ``residual``, ``rel_residual``, ``elongation``, ``azimuth``,
        ``plunge``, ``flag_residual``, ``flag_curved``, ``flag_encrusted``.

    Examples
    --------
    >>> import shapely
    >>> line = shapely.LineString([(0, 0, 0), (0, 0.3, 0.1)])
    >>> m = shell_metrics([0.3], [0.316], [0.1], [line])
    >>> round(float(m["rel_residual"][0]), 3), float(m["azimuth"][0])
    (0.053, 0.0)
    """
    residual, rel = residuals(length_2d, length_3d)
    out = {
        "residual": residual,
        "rel_residual": rel,
        "elongation": elongation(length_2d, max_width),
        "azimuth": azimuth(lines),
        "plunge": plunge(lines),
    }
    out.update(flags(rel, overlap, threshold))
    return out


def rayleigh(angles_deg, axial: bool = False):
    """Rayleigh test of uniformity for directions (or axes), after Zar (1999).

    Parameters
    ----------
    angles_deg : array of float
        Azimuths in degrees; NaN ignored.
    axial : bool
        Treat the angles as undirected axes (angles doubled), as for shells
        aligned by a current without a preferred pointing direction.

    Returns
    -------
    mean : float
        Mean direction, degrees clockwise from north (0-360; 0-180 if axial).
    r : float
        Mean resultant length, 0 (uniform) to 1 (all the same direction).
    p : float
        Probability of a resultant this long under uniformity.

    Examples
    --------
    >>> mean, r, p = rayleigh([10, 20, 30, 20])
    >>> round(mean), p < 0.05
    (20, True)
    """
    theta = np.radians(np.asarray(angles_deg, dtype=float))
    theta = theta[np.isfinite(theta)]
    n = len(theta)
    if n == 0:
        return np.nan, np.nan, np.nan
    if axial:
        theta = 2 * theta
    # The mean of the unit vectors in (east, north), azimuths clockwise from north
    # (as scipy.stats.directional_stats, whose import costs a figure job 1 CPU-s).
    east, north = np.mean(np.sin(theta)), np.mean(np.cos(theta))
    r = float(np.hypot(east, north))
    mean = np.mod(np.degrees(np.arctan2(east, north)), 360.0)
    if axial:
        mean /= 2
    rn = r * n
    p = float(np.exp(np.sqrt(1 + 4 * n + 4 * (n**2 - rn**2)) - (1 + 2 * n)))
    return float(mean), r, min(max(p, 0.0), 1.0)
