"""Per-shell 95 % intervals of the 2D and 3D central-line lengths, and a QA score.

The paper gives one length per shell. How far to trust it depends on the
shell: an outline whose end rules nearly tie (a broad hinge, a corner of the
distal margin) can give a central line a few centimetres longer or shorter
for a digitising error of one orthophoto pixel (0.5 mm in the paper). Here
each outline is perturbed ``uncertainty_draws`` times, as a hand could have drawn it
(each vertex moved by a smooth wobble of ``digitising_error`` m, the ring
started at another vertex, so that the resampling to ``max_points`` takes
another phase), and the 2D central line recomputed with the public
:func:`oysterflow.centerline.centerlines`. The spread of those lengths, and
(the end rules changing between draws among them) is each shell's own share
of the uncertainty. What redrawing cannot see is added in quadrature, with
constants calibrated on generated reefs with a known truth:

* 2D: ``sd_2d² = (K_SPREAD · spread)² + (REL_2D · length_2d)²``, the second
  term the method's error against the true line;
* 3D: ``sd_3d² = (sd_2d · length_3d / length_2d)² + (REL_3D · length_3d)²
  + (RESIDUAL_3D · (length_3d - length_2d))²``: the 2D error carried along,
  the lift's error on a flat shell (the scan noise, the nodes without a
  point of their own, the tips), and a share of the relief, since the
  lift errs more on strongly curved and arched shells.

The redrawing runs in the tile jobs (:func:`length_spread`, each ok shell's
``length_spread`` column of the tile table), the combination in the merge
(:func:`intervals`). Each outline's redrawings are seeded by the draw and
the outline's own coordinates, never by its row in a table, so a shell's
spread is the same in any tile and in any reef.

The interval is ``length ± 1.96 sd``. The constants were fitted on one
generated reef (300 shells at 20 points/cm², 0.5 mm scan noise, seed 42)
for 95 % coverage at the narrowest median width;
``benchmarks/uncertainty_calibration.py`` prints the coverage on reefs of
other seeds. They hold for such clouds: a noisier or sparser scan needs
them fitted again. ``qa_score`` is the 3D
interval's relative half-width (the 2D one where there is no 3D length): the
shells most worth a look by hand come first when sorted by it.

Lengths are metres.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
import shapely

from oysterflow.errors import OysterflowError

DIGITISING_ERROR = 0.0005  # m: one pixel of the paper's orthophoto
DRAWS = 4  # perturbed outlines per shell
Z95 = 1.959964
# Fitted on a generated reef (seed 42, see the module docstring).
K_SPREAD = 1.0
REL_2D = 0.002
REL_3D = 0.0005
RESIDUAL_3D = 0.06
WOBBLE = 0.004  # m, correlation length of a hand's wobble along the outline


@dataclass(frozen=True)
class Redrawing:
    """How the tile jobs redraw the outlines for the length intervals: the keys
    ``digitising_error`` and ``uncertainty_draws`` of the workflow config's
    ``metrics:`` section, and the options of ``oysterflow tile`` and
    ``oysterflow lift`` of the same names.

    Attributes
    ----------
    digitising_error : float
        Std of the outlines' digitising error, m (one 0.5 mm orthophoto pixel).
    uncertainty_draws : int
        Redrawn outlines per shell for the length intervals (0: none).

    Examples
    --------
    >>> Redrawing(uncertainty_draws=0).uncertainty_draws
    0
    """

    digitising_error: float = DIGITISING_ERROR
    uncertainty_draws: int = DRAWS

    def __post_init__(self):
        if self.uncertainty_draws == 1 or self.uncertainty_draws < 0 or not (
                self.digitising_error >= 0):
            raise OysterflowError("uncertainty_draws must be 0 (no intervals) or at least 2, "
                                  "digitising_error >= 0")


def perturb(polygons, digitising_error: float = DIGITISING_ERROR, seed: int = 0):
    """One redrawing of each outline: a smooth wobble of std ``digitising_error``
    normal to the ring, and the ring started at a random vertex.

    Each outline's draw is seeded by ``seed`` and the outline's own
    coordinates, so it does not depend on the other outlines or their order.
    Redrawings that come out invalid (a wobble across a narrow neck) keep the
    outline as it was but for the new start. Only the random draws go outline
    by outline; the rings are moved and rebuilt for all outlines at once.

    Examples
    --------
    >>> box = shapely.box(0, 0, 0.3, 0.1).segmentize(0.01)
    >>> moved = perturb([box], 0.0005)[0]
    >>> moved.is_valid, abs(moved.area - box.area) < 0.0003
    (True, True)
    """
    return _Outlines(polygons).redraw(digitising_error, seed)


class _Outlines:
    """The outlines' rings, flat, with what every redrawing of them shares: each
    vertex's unit normal and each outline's seed key."""

    def __init__(self, polygons):
        polygons = np.asarray(polygons, dtype=object)
        self.size = len(polygons)
        self.present = np.flatnonzero(np.not_equal(polygons, None))
        exterior = shapely.get_exterior_ring(polygons[self.present])
        coords, ring_of = shapely.get_coordinates(exterior, return_index=True)
        closed = np.bincount(ring_of, minlength=len(self.present))
        self.n = closed - 1  # the closing vertex repeats the first
        self.first = np.r_[0, np.cumsum(closed)[:-1]]
        self.spacing = shapely.length(exterior) / np.maximum(self.n, 1)
        self.keys = [zlib.crc32(w) for w in shapely.to_wkb(polygons[self.present])]
        self.coords = coords
        self.ring = np.repeat(np.arange(len(self.n)), self.n)
        self.local = np.arange(len(self.ring)) - np.repeat(np.cumsum(self.n) - self.n, self.n)
        # vertex i's normal: its neighbours' chord turned left, as a unit vector
        size, base = self.n[self.ring], self.first[self.ring]
        tangent = (coords[base + (self.local + 1) % size]
                   - coords[base + (self.local - 1) % size])
        normal = np.c_[-tangent[:, 1], tangent[:, 0]]
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        self.normal = np.zeros_like(coords)
        self.normal[base + self.local] = normal

    def redraw(self, digitising_error, seed):
        out = np.full(self.size, None, dtype=object)
        if len(self.present) == 0:
            return out
        start, noise = _draws(self.keys, self.n, self.spacing, digitising_error, seed)
        # vertex j of the redrawn ring i is vertex (j + start_i) mod n_i of the outline
        ring = self.ring
        at = self.first[ring] + (self.local + start[ring]) % self.n[ring]
        xy = self.coords[at]
        moved = shapely.polygons(shapely.linearrings(xy + noise[:, None] * self.normal[at],
                                                     indices=ring))
        valid = shapely.is_valid(moved)
        if not valid.all():
            kept = shapely.polygons(shapely.linearrings(xy, indices=ring))
            moved = np.where(valid, moved, kept)
        out[self.present] = moved
        return out


def _draws(keys, n, spacing, digitising_error, seed):
    """Each outline's start vertex and its wobble (m, one value per vertex of the
    ring from that start), from a generator seeded by ``seed`` and the outline."""
    start = np.empty(len(n), dtype=np.int64)
    noise = []
    for i, (key, size) in enumerate(zip(keys, n, strict=True)):
        rng = np.random.default_rng([*np.atleast_1d(seed), key])
        start[i] = rng.integers(size)
        wobble = wrapped_gaussian(rng.normal(size=size), max(WOBBLE / spacing[i], 0.5))
        noise.append(wobble * (digitising_error / max(wobble.std(), 1e-12)))
    return start, np.concatenate(noise)


def wrapped_gaussian(values: np.ndarray, sigma: float, truncate: float = 4.0) -> np.ndarray:
    """Gaussian smoothing of a closed ring of values (std ``sigma``, in vertices).

    Bit for bit ``scipy.ndimage.gaussian_filter1d(values, sigma, mode="wrap")``
    (the same weights, summed in the same order), without importing
    ``scipy.ndimage``, which costs a tile job more than all its redraws.

    Examples
    --------
    >>> wrapped_gaussian(np.array([0.0, 0.0, 3.0, 0.0]), 0.5).round(3).tolist()
    [0.002, 0.319, 2.36, 0.319]
    """
    radius = int(truncate * float(sigma) + 0.5)
    weights = np.exp(-0.5 / (sigma * sigma) * np.arange(-radius, radius + 1) ** 2)
    weights /= weights.sum()
    n = len(values)
    windows = np.lib.stride_tricks.sliding_window_view(
        values[np.arange(-radius, n + radius) % n], n)
    # row 0 the centre, then the pairs j = radius .. 1 apart: scipy's order, the farthest
    # first, kept by a reduction over rows (summed one row after the other)
    terms = np.empty((radius + 1, n))
    terms[0] = values * weights[radius]
    np.add(windows[:radius], windows[2 * radius:radius:-1], out=terms[1:])
    terms[1:] *= weights[:radius, None]
    return np.add.reduce(terms, axis=0)


def length_spread(polygons, params=None, draws: int = DRAWS,
                  digitising_error: float = DIGITISING_ERROR, seed: int = 0) -> dict:
    """How the 2D length moves when each outline is redrawn ``draws`` times.

    Parameters
    ----------
    polygons : sequence of shapely.Polygon or None
    params : oysterflow.centerline.Params, optional
        The central line's settings, as for the extracted lines.
    draws : int
    digitising_error : float
        Std of a hand's error across the outline, m.
    seed : int

    Returns
    -------
    dict of str -> ndarray
        ``spread``: std of the redrawn lengths around their mean (m, NaN with
        fewer than two redrawn lines); ``rule_change``: share of the draws
        whose hinge or distal rule differs from the first draw's.
    """
    from oysterflow.centerline import centerlines

    polygons = np.asarray(polygons, dtype=object)
    n = len(polygons)
    if n == 0 or draws < 2:
        return {"spread": np.full(n, np.nan), "rule_change": np.zeros(n)}
    # one call for all draws: the lines are then those of the same batches
    outlines = _Outlines(polygons)
    redrawn = np.concatenate([outlines.redraw(digitising_error, [seed, k])
                              for k in range(draws)])
    lines = centerlines(redrawn, params)
    length = lines["length_2d"].reshape(draws, n)
    rules = (lines["hinge_rule"].astype(str) + "/" + lines["distal_rule"].astype(str)
             ).reshape(draws, n)
    good = np.isfinite(length).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        spread = np.where(good >= 2, np.nanstd(length, axis=0, ddof=1), np.nan)
    change = (rules[1:] != rules[0]).mean(axis=0)
    return {"spread": spread, "rule_change": change}


def intervals(length_2d, length_3d, spread) -> dict:
    """95 % intervals of the lengths and the QA score (see the module docstring).

    Parameters
    ----------
    length_2d, length_3d : array of float, m
    spread : array of float
        :func:`length_spread`'s ``spread`` (the tile table's ``length_spread``),
        m (NaN counts as 0).

    Returns
    -------
    dict of str -> ndarray
        ``length_2d_lo``, ``length_2d_hi``, ``length_3d_lo``, ``length_3d_hi``
        (m) and ``qa_score`` (relative half-width, larger = less certain).

    Examples
    --------
    >>> out = intervals([0.30], [0.31], [0.0])
    >>> round(float(out["length_2d_hi"][0] - 0.30), 4) == round(Z95 * REL_2D * 0.30, 4)
    True
    """
    l2 = np.asarray(length_2d, dtype=float)
    l3 = np.asarray(length_3d, dtype=float)
    s = np.nan_to_num(np.asarray(spread, dtype=float), nan=0.0)
    sd2 = np.hypot(K_SPREAD * s, REL_2D * l2)
    with np.errstate(invalid="ignore", divide="ignore"):
        sd3 = np.sqrt((sd2 * l3 / l2) ** 2 + (REL_3D * l3) ** 2
                      + (RESIDUAL_3D * (l3 - l2)) ** 2)
        half2, half3 = Z95 * sd2, Z95 * sd3
        qa = np.where(np.isfinite(l3), half3 / l3, half2 / l2)
    return {"length_2d_lo": l2 - half2, "length_2d_hi": l2 + half2,
            "length_3d_lo": l3 - half3, "length_3d_hi": l3 + half3, "qa_score": qa}
