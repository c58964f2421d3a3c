"""Properties of the 2D central line on general simple outlines, not only on
generated shells: D shapes whose straight edge meets a rounded tip at a shallow
angle, near-rectangles, crescents, lenses and outlines with slight
concavities along a side, as researchers digitise olive stones, seeds,
trilobites or fish."""

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from oysterflow.centerline import centerlines

TOLERANCE = 1e-6  # 1 µm


def d_shape(length, width, tip_a, tip_b, dent, n):
    """A straight edge from tip to tip and a rounded side: ``tip_a`` and
    ``tip_b`` (0-1) set how steeply the rounded side leaves each tip (small:
    a shallow angle), ``dent`` a slight concavity of the rounded side."""
    t = np.linspace(0, 1, n)[1:-1]
    y = width * (np.sin(np.pi * t) ** (tip_a * (1 - t) + tip_b * t))
    y *= 1 - dent * np.exp(-0.5 * ((t - 0.5) / 0.12) ** 2)
    x = length * (t - 0.5)
    edge = np.linspace(-0.5, 0.5, max(n // 4, 2)) * length
    return np.r_[np.c_[edge, np.zeros_like(edge)], np.c_[x, y][::-1]]


def near_rectangle(length, width, corner, wobble, n, seed):
    """A rectangle with rounded corners of radius ``corner`` (share of the
    width) and a slight wobble of its sides."""
    r = corner * width / 2
    rounded = shapely.box(r - length / 2, r - width / 2, length / 2 - r, width / 2 - r)
    if r > 1e-6 * width:  # GEOS returns an empty buffer for a subnormal distance
        rounded = rounded.buffer(r, quad_segs=8)
    ring = shapely.get_coordinates(shapely.segmentize(rounded.exterior,
                                                      rounded.length / n))[:-1]
    rng = np.random.default_rng(seed)
    return ring + rng.normal(0, wobble * width, ring.shape)


def crescent(length, thickness, offset, n):
    """The part of a disc outside a second, shifted disc."""
    outer = shapely.Point(0, 0).buffer(length / 2, quad_segs=max(n // 4, 4))
    inner = shapely.Point(0, -offset * length).buffer(length / 2 - thickness,
                                                      quad_segs=max(n // 4, 4))
    shape = outer.difference(inner)
    if shape.geom_type != "Polygon":
        shape = max(shape.geoms, key=lambda g: g.area)
    return shapely.get_coordinates(shape.exterior)[:-1]


def lens(length, width, sharpness, dent, n):
    """Two arcs meeting at two tips, one side with a slight concavity."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x = 0.5 * length * np.cos(t)
    y = 0.5 * width * np.sign(np.sin(t)) * np.abs(np.sin(t)) ** sharpness
    y -= dent * width * np.exp(-0.5 * ((t - np.pi / 2) / 0.3) ** 2)
    return np.c_[x, y]


vertices = st.integers(30, 400)


def rings_of(sizes):
    """General simple rings; ``sizes`` draws (length m, elongation)."""
    return st.one_of(
        st.builds(lambda s, a, b, d, n: d_shape(s[0], s[0] / s[1], a, b, d, n),
                  sizes, st.floats(0.15, 1.0), st.floats(0.15, 1.0), st.floats(0, 0.25),
                  vertices),
        st.builds(lambda s, c, w, n, seed: near_rectangle(s[0], s[0] / s[1], c, w, n, seed),
                  sizes, st.floats(0, 0.95), st.floats(0, 0.004), vertices,
                  st.integers(0, 2**16)),
        st.builds(lambda s, t, o, n: crescent(s[0], t * s[0] / 2, o, n),
                  sizes, st.floats(0.15, 0.6), st.floats(0.05, 0.4), vertices),
        st.builds(lambda s, k, d, n: lens(s[0], s[0] / s[1], k, d, n),
                  sizes, st.floats(0.3, 2.0), st.floats(0, 0.15), vertices),
    )


rings = rings_of(st.tuples(st.floats(0.05, 0.6), st.floats(1.3, 6.0)))
# A near-round outline has two near-equal diameters, and which one the longest
# path takes flips with rounding: lenses of elongation 1.3 differ by up to 0.9 %
# when turned, 3e-5 at 1.5. The invariance is a property of elongated outlines.
elongated_rings = rings_of(st.tuples(st.floats(0.05, 0.6), st.floats(1.5, 6.0)))


def outline_of(ring, turn=0.0, at=(0.0, 0.0)):
    """The outline of ``ring`` as digitised: each vertex off by about 10 µm, so
    that no four lie exactly on a circle (the Delaunay triangulation of
    cocircular points is not unique, and the choice flips with rounding)."""
    rng = np.random.default_rng(len(ring))
    poly = shapely.Polygon(ring + rng.normal(0, 1e-5, np.shape(ring)))
    poly = shapely.affinity.rotate(poly, turn, origin=(0, 0))
    return shapely.affinity.translate(poly, *at)


@settings(max_examples=300, deadline=None)
@given(rings, st.floats(0, 360), st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)))
def test_line_stays_inside_with_ends_on_the_outline(ring, turn, at):
    outline = outline_of(ring, turn, at)
    if not outline.is_valid:
        return  # the strategies draw valid rings but for rare slivers
    out = centerlines([outline])
    assert out["status"][0] == "ok"
    line = out["geometry"][0]
    assert outline.buffer(TOLERANCE).contains(line)
    for end in (0, -1):
        assert outline.exterior.distance(shapely.get_point(line, end)) < TOLERANCE


@settings(max_examples=100, deadline=None)
@given(elongated_rings, st.floats(0, 360), st.floats(-1e5, 1e5), st.floats(0.2, 5.0))
def test_length_is_invariant_to_rotation_translation_and_scales(ring, turn, shift, scale):
    outline = outline_of(ring)
    if not outline.is_valid:
        return
    moved = shapely.affinity.scale(outline_of(ring, turn), scale, scale, origin=(0, 0))
    moved = shapely.affinity.translate(moved, shift, -shift)
    base, other = centerlines([outline, moved])["length_2d"]
    # a symmetric outline (a lens, an ellipse) offers mirror-image choices that
    # rounding decides; their lengths agree to a few µm
    assert other == pytest.approx(scale * base, rel=1e-4)


@pytest.mark.parametrize("length, thickness, offset, n", [
    (0.3, 0.06, 0.2, 200),  # the Bézier curve cuts across the inner margin
    (0.4, 0.04, 0.3, 200),  # the path itself runs out of a horn thinner than its chords
])
def test_a_line_that_leaves_its_crescent_is_corrected(length, thickness, offset, n):
    outline = outline_of(crescent(length, thickness, offset, n))
    out = centerlines([outline])
    line = out["geometry"][0]
    assert out["line_corrected"][0]
    assert outline.buffer(TOLERANCE).contains(line)
    for end in (0, -1):
        assert outline.exterior.distance(shapely.get_point(line, end)) < TOLERANCE
    assert line.length > 0.9 * length  # the line still runs from horn to horn


def test_lines_inside_their_outline_are_not_corrected():
    rings_ = [d_shape(0.3, 0.1, 0.5, 0.5, 0.0, 120), lens(0.3, 0.1, 1.0, 0.0, 120),
              near_rectangle(0.3, 0.1, 0.5, 0.0, 120, 0)]
    out = centerlines([outline_of(r) for r in rings_])
    assert not out["line_corrected"].any()
