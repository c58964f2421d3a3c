"""The 2D central line against shells whose true central line is known."""

import numpy as np
import pytest
import shapely
from hypothesis import example, given, settings
from hypothesis import strategies as st

from oysterflow import synth
from oysterflow.centerline import Params, centerlines


def share_within(lines, truths, tolerance):
    """Share of the extracted lines' length lying within ``tolerance`` of the truth."""
    inside = total = 0.0
    for line, truth in zip(lines, truths, strict=True):
        xy = shapely.get_coordinates(shapely.segmentize(line, 0.001))
        mid, seg = (xy[1:] + xy[:-1]) / 2, np.hypot(*np.diff(xy, axis=0).T)
        near = shapely.distance(shapely.points(mid), truth) <= tolerance
        inside += seg[near].sum()
        total += seg.sum()
    return inside / total


@pytest.fixture(scope="module")
def reef():
    shells = synth.reef(600, seed=11)
    return shells, centerlines(shells["outline"])


def test_every_shell_gets_a_line(reef):
    _, out = reef
    assert (out["status"] == "ok").all()
    assert set(out["hinge_rule"]) | set(out["distal_rule"]) <= {"end", "junction", "fit"}


def test_sum_of_lengths_within_half_a_percent(reef):
    shells, out = reef
    assert out["length_2d"].sum() / shells["length"].sum() == pytest.approx(1.0, abs=0.005)


def test_line_lies_near_the_true_line(reef):
    shells, out = reef
    assert share_within(out["geometry"], shells["true_line"], 0.01) >= 0.995
    assert share_within(out["geometry"], shells["true_line"], 0.03) == 1.0


@pytest.fixture(scope="module")
def broad():
    """Short, wide shells with broad hinges and lamellae, where the tip is
    ill-defined and the Voronoi tree has its shortest axis ends."""
    rng = np.random.default_rng(0)
    n = 1000
    length = rng.uniform(0.1, 0.4, n)
    width = length / rng.uniform(1.4, 1.8, n)
    freehand = rng.random(n) < 0.4
    shells = [synth.shell(length[i], width[i], hinge_width=width[i] * rng.uniform(0.25, 0.4),
                          bend=rng.uniform(-10, 10), bumps=rng.poisson(0.8),
                          n_vertices=int(rng.integers(500, 2001) if freehand[i]
                                         else rng.integers(25, 76)),
                          jitter=0.0007 if freehand[i] else 0.0, azimuth=rng.uniform(0, 360),
                          rng=rng) for i in range(n)]
    return shells, centerlines([s.outline for s in shells])


def test_broad_shells_keep_their_axis_ends(broad):
    # Before the disc-overhang test of pruning, the axis end of a broad hinge or
    # rounded margin was pruned as a wiggle: sum 0.9965, 97.4% within 1 cm and
    # 99.87% within 3 cm here; now 0.9997, 99.8% and 100%.
    shells, out = broad
    truths = [s.true_line for s in shells]
    assert out["length_2d"].sum() / sum(s.length for s in shells) == pytest.approx(1.0, abs=0.002)
    assert share_within(out["geometry"], truths, 0.01) >= 0.995
    assert share_within(out["geometry"], truths, 0.03) >= 0.999


# Outlines (0.1 mm, relative to their first vertex) and true central lines of
# two generated shells whose longest path ran into a lobe beside a broad hinge:
# the lobe reached about as far from a junction at 46-54% of the length as the
# hinge tip did, beyond the 30% the continuity rule inspects, and the line
# missed the hinge tip by 5.6 and 11.5 cm.
LOBED = [
    ([0, 0, -65, 150, -79, 316, -82, 483, -88, 649, -31, 802, 79, 928, 173, 1065, 271, 1200, 381,
      1325, 504, 1437, 650, 1517, 810, 1562, 976, 1566, 1139, 1531, 1288, 1459, 1417, 1353, 1512,
      1226, 1577, 1080, 1606, 924, 1599, 765, 1556, 611, 1480, 472, 1374, 353, 1252, 250, 1121,
      159, 983, 79, 841, 6, 722, -99, 602, -193, 446, -161, 295, -110, 141, -70],
     [0, 0, 1417, 1353]),
    ([0, 0, -83, 126, -125, 272, -147, 423, -153, 576, -144, 728, -124, 880, -93, 1029, -52, 1176,
      -1, 1320, 58, 1460, 126, 1597, 201, 1730, 283, 1859, 373, 1982, 469, 2101, 571, 2214, 680,
      2321, 801, 2415, 933, 2491, 1074, 2548, 1222, 2584, 1374, 2600, 1526, 2595, 1676, 2568, 1821,
      2521, 1958, 2454, 2085, 2368, 2198, 2266, 2298, 2145, 2380, 2011, 2442, 1867, 2482, 1716,
      2501, 1560, 2497, 1403, 2471, 1249, 2423, 1100, 2354, 959, 2265, 829, 2159, 714, 2043, 608,
      1921, 509, 1796, 415, 1667, 325, 1544, 227, 1456, 99, 1419, -53, 1368, -200, 1221, -235,
      1068, -201, 917, -157, 765, -118, 610, -93, 453, -89, 296, -85, 141, -65],
     [0, 0, 258, 299, 520, 594, 789, 883, 1064, 1167, 1344, 1445, 1629, 1719, 1913, 1992, 2198,
      2266]),
]


@pytest.mark.parametrize("ring, true_line", LOBED)
def test_path_leaves_a_lobe_beside_the_hinge_for_the_axis(ring, true_line):
    outline = shapely.Polygon(np.reshape(ring, (-1, 2)) / 1e4)
    truth = shapely.LineString(np.reshape(true_line, (-1, 2)) / 1e4)
    out = centerlines([outline, outline], lobe_tolerance=0.15)
    off = centerlines([outline], lobe_tolerance=0.0)
    assert shapely.hausdorff_distance(off["geometry"][0], truth) > 0.05
    assert shapely.hausdorff_distance(out["geometry"][0], truth) < 0.003
    assert out["length_2d"][0] == pytest.approx(truth.length, rel=0.003)
    assert shapely.equals_exact(out["geometry"][0], out["geometry"][1], 1e-9)  # two rows re-routed


def test_hinge_end_is_found(reef):
    shells, out = reef
    start = shapely.get_point(out["geometry"], 0)
    hinge, distal = shapely.get_point(shells["true_line"], 0), shapely.get_point(
        shells["true_line"], -1)
    assert np.mean(shapely.distance(start, hinge) < shapely.distance(start, distal)) >= 0.95
    assert (out["hinge_width"] <= out["distal_width"]).all()


def test_straight_shell_has_its_exact_length_and_width():
    s = synth.shell(length=0.40, width=0.10, n_vertices=1000)
    out = centerlines([s.outline])
    assert out["length_2d"][0] == pytest.approx(0.40, rel=0.003)
    assert out["max_width"][0] == pytest.approx(0.10, rel=0.03)
    assert out["area"][0] == pytest.approx(s.outline.area)


def test_curved_shell_follows_the_curve():
    s = synth.shell(length=0.45, width=0.09, bend=50, n_vertices=1500, jitter=0.0005)
    out = centerlines([s.outline])
    assert out["length_2d"][0] == pytest.approx(0.45, rel=0.01)
    assert shapely.hausdorff_distance(out["geometry"][0], s.true_line) < 0.01


def test_failed_rows_are_kept():
    s = synth.shell()
    out = centerlines(np.array([None, s.outline, None], dtype=object))
    assert list(out["status"]) == ["failed:no_outline", "ok", "failed:no_outline"]
    assert out["geometry"][0] is None and np.isnan(out["length_2d"][2])


def test_results_are_deterministic(reef):
    shells, out = reef
    again = centerlines(shells["outline"][:50])
    assert np.array_equal(again["length_2d"], out["length_2d"][:50])


def test_params_default_to_the_paper():
    p = Params()
    assert (p.max_points, p.junction_share, p.max_opening_angle) == (100, 0.30, 155.0)


shell_shapes = st.fixed_dictionaries({
    "length": st.floats(0.08, 0.58),
    "elongation": st.floats(1.5, 4.0),
    "bend": st.floats(-35, 35),
    "bumps": st.integers(0, 2),
    "n_vertices": st.sampled_from([25, 40, 75, 600, 1500]),
    "azimuth": st.floats(0, 360),
    "seed": st.integers(0, 2**16),
})


def make(shape):
    return synth.shell(shape["length"], shape["length"] / shape["elongation"],
                       bend=shape["bend"], bumps=shape["bumps"],
                       n_vertices=shape["n_vertices"], azimuth=shape["azimuth"],
                       rng=np.random.default_rng(shape["seed"]))


@settings(max_examples=60, deadline=None)
@given(shell_shapes)
# a ray through an outline vertex once slipped between its two segments
@example({"length": 0.08, "elongation": 1.5, "bend": 25.604570889159312, "bumps": 0,
          "n_vertices": 25, "azimuth": 25.604570889159312, "seed": 0})
def test_line_inside_outline_with_ends_on_boundary(shape):
    s = make(shape)
    line = centerlines([s.outline])["geometry"][0]
    tolerance = 1e-6 * shape["length"]
    assert s.outline.buffer(tolerance).contains(line)
    for end in (0, -1):
        assert s.outline.exterior.distance(shapely.get_point(line, end)) < tolerance


@settings(max_examples=40, deadline=None)
@given(shell_shapes, st.floats(0, 360), st.floats(-1e5, 1e5), st.floats(0.2, 5.0))
def test_invariant_to_rotation_translation_and_covariant_with_scale(shape, turn, shift, scale):
    outline = make(shape).outline
    moved = shapely.affinity.rotate(outline, turn, origin=(0, 0))
    moved = shapely.affinity.translate(shapely.affinity.scale(moved, scale, scale, origin=(0, 0)),
                                       shift, -shift)
    base, other = centerlines([outline, moved])["length_2d"]
    assert other == pytest.approx(scale * base, rel=1e-6)


@pytest.mark.parametrize("outline, length, width", [
    (shapely.box(0, 0, 0.4, 0.1), 0.4, 0.1),                       # rectangle: the long axis
    (shapely.box(0, 0, 1.0, 0.005), 1.0, 0.005),                    # a 200:1 strip
    (shapely.affinity.translate(shapely.affinity.scale(             # ellipse in UTM coordinates
        shapely.Point(0, 0).buffer(1, quad_segs=64), 0.15, 0.05), 5e5, 5.3e6), 0.3, 0.1),
])
def test_simple_figures_give_their_axis(outline, length, width):
    out = centerlines([outline])
    assert out["length_2d"][0] == pytest.approx(length, rel=0.005)
    assert out["max_width"][0] == pytest.approx(width, rel=0.1)


def test_a_shells_line_does_not_depend_on_the_shells_batched_with_it():
    # hypothesis found this one: summed over the batch, the resampling rounded
    # differently for the second copy, and a pruning threshold flipped
    shape = {"length": 0.5403433009545946, "elongation": 1.5, "bend": 0.0, "bumps": 0,
             "n_vertices": 25, "azimuth": 97.10395919274366, "seed": 0}
    others = synth.reef(30, seed=4)["outline"]
    outline = make(shape).outline
    alone = centerlines([outline])["geometry"][0]
    after = centerlines(np.r_[others, [outline]])["geometry"][-1]
    assert shapely.equals_exact(alone, after, tolerance=1e-12)  # rounding only
    assert alone.length == pytest.approx(shape["length"], rel=0.01)


def test_triangulation_fills_each_ring_with_its_segments_as_edges():
    from oysterflow.centerline import _resample_outlines, _triangulate

    outlines = synth.reef(200, seed=5)["outline"]
    rings, _, _ = _resample_outlines(outlines, 100)
    tri = _triangulate(rings)
    corners = tri.points[tri.triangles]
    u, v = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    area = np.bincount(tri.shell, 0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]))
    assert area == pytest.approx(shapely.area(shapely.polygons(rings)), rel=1e-12)
    # the constraint edges are exact: the sides that belong to one triangle
    # only are the ring's segments, and they have no neighbour
    sides = np.sort(np.stack([tri.triangles, np.roll(tri.triangles, -1, axis=1)], -1), -1)
    edges, count = np.unique(sides.reshape(-1, 2), axis=0, return_counts=True)
    first = np.arange(len(rings)) * 100  # each ring's points, no vertex added
    ring_edges = np.sort(np.stack([first[:, None] + np.arange(100),
                                   first[:, None] + (np.arange(100) + 1) % 100], -1), -1)
    assert len(tri.points) == rings.shape[0] * 100
    assert np.array_equal(edges[count == 1], np.unique(ring_edges.reshape(-1, 2), axis=0))
    assert (tri.neighbors < 0).sum() == (count == 1).sum()


@pytest.mark.parametrize("ring, n_triangles", [
    ([(0, 0), (1, 0), (1, 0), (1, 1), (0, 1)], 2),           # a point repeated
    ([(0, 0), (1, 1), (2, 0), (2, 2), (1, 1), (0, 2)], 2),   # a ring touching itself
    ([(0, 0), (1, 1), (1, 0), (0, 1)], 2),                   # a ring crossing itself
    ([(0, 0), (1, 0), (2, 0)], 0),                           # no area
    ([(1, 1)] * 5, 0),                                       # a single point
    ([(0, 0), (1, 0), (np.nan, 1)], 0),                      # not a number
    ([(0, 0), (1e200, 0), (0, 1e200)], 0),                   # beyond CDT's range
])
def test_degenerate_rings_are_triangulated_or_skipped(ring, n_triangles):
    from oysterflow.centerline import _triangulate

    tri = _triangulate(np.array(ring, dtype=float)[None])
    assert len(tri.triangles) == n_triangles


def test_results_do_not_depend_on_the_thread_count(reef):
    shells, out = reef
    for threads in (2, 3):
        again = centerlines(shells["outline"], batch_size=150, threads=threads)
        one = centerlines(shells["outline"], batch_size=150, threads=1)
        for key in ("length_2d", "max_width", "hinge_width", "distal_width"):
            assert np.array_equal(again[key], one[key])
        assert all(shapely.equals_exact(a, b, 0) for a, b in zip(again["geometry"], one["geometry"],
                                                                 strict=True))
    # and batches of 150 give the lines of one batch of 600, to rounding
    assert np.allclose(one["length_2d"], out["length_2d"], rtol=1e-12, atol=0)


def test_the_command_runs_on_threads_and_refuses_zero(tmp_path):
    from oysterflow.cli import main
    from oysterflow.outlines import write_vector

    shells = synth.reef(40, seed=2)
    write_vector(tmp_path / "o.gpkg", shells["outline"], {"shell_id": shells["shell_id"]},
                 crs="EPSG:25833")
    assert main(["centerlines", str(tmp_path / "o.gpkg"), "-o", str(tmp_path / "a.parquet"),
                 "--threads", "2", "-q"]) == 0
    assert main(["centerlines", str(tmp_path / "o.gpkg"), "-o", str(tmp_path / "b.parquet"),
                 "--threads", "0", "-q"]) != 0


@pytest.fixture(scope="module")
def wide():
    """Large, wide shells whose spine curves, the kind whose distal end was
    cut back to a junction by the spine's own curvature."""
    rng = np.random.default_rng(8)
    p = synth.wide_shell_params(rng, 300)
    shells = [synth.shell(p["length"][i], p["width"][i], hinge_width=p["hinge_width"][i],
                          bend=p["bend"][i], bumps=p["bumps"][i],
                          n_vertices=int(p["n_vertices"][i]), jitter=p["jitter"][i],
                          azimuth=rng.uniform(0, 360), rng=rng) for i in range(300)]
    return shells, centerlines([s.outline for s in shells])


def test_wide_curved_shells_are_generated_as_asked(wide):
    shells, _ = wide
    widths = np.array([s.width for s in shells])
    assert widths.min() >= 0.15 and widths.max() <= 0.25
    assert all(s.outline.is_valid for s in shells)
    assert np.allclose([s.true_line.length for s in shells], [s.length for s in shells],
                       rtol=1e-3)
    vertices = np.array([len(s.outline.exterior.coords) - 1 for s in shells])
    assert ((vertices >= 1400) | (vertices <= 55)).all() and (vertices <= 55).any()


def test_wide_curved_shells_keep_their_distal_end(wide):
    # With the opening angle taken gross of the spine's curvature, junctions
    # 15-30% from the distal end looked like corners: 2 of 600 such lines ran
    # 6-8 cm off the true line and 99.67% of the length lay within 1 cm.
    shells, out = wide
    truths = [s.true_line for s in shells]
    assert out["length_2d"].sum() / sum(s.length for s in shells) == pytest.approx(1.0, abs=0.003)
    assert share_within(out["geometry"], truths, 0.01) >= 0.99
    assert share_within(out["geometry"], truths, 0.03) == 1.0


# A wide point-picked shell (0.1 mm, relative to its first vertex) whose curving
# spine made a junction 15-30% from the distal end look like a corner: the line
# was cut back there and ran 6.1 cm off the true line.
WIDE_RING = [0, 0, -165, 225, -162, 522, -117, 816, -39, 1103, 35, 1392, 106, 1680, 275, 1921,
             500, 2114, 685, 2348, 942, 2487, 1235, 2538, 1520, 2622, 1806, 2704, 2102, 2717,
             2379, 2615, 2596, 2415, 2719, 2146, 2736, 1927, 2690, 1714, 2585, 1522, 2428, 1369,
             2234, 1268, 2022, 1211, 1813, 1146, 1608, 1067, 1408, 976, 1214, 873, 1027, 757,
             848, 631, 677, 493, 514, 346, 360, 189, 210, 30]
WIDE_LINE = [0, 0, 94, 284, 162, 457, 207, 554, 255, 648, 304, 735, 359, 826, 422, 920, 480,
             999, 555, 1094, 623, 1172, 710, 1264, 786, 1338, 866, 1408, 947, 1476, 1031, 1539,
             1115, 1598, 1283, 1701, 1461, 1793, 1650, 1873, 1795, 1923, 1935, 1963, 2719, 2146]


def test_a_curving_spine_is_not_taken_for_a_corner():
    outline = shapely.Polygon(np.reshape(WIDE_RING, (-1, 2)) / 1e4)
    truth = shapely.LineString(np.reshape(WIDE_LINE, (-1, 2)) / 1e4)
    out = centerlines([outline])
    assert out["distal_rule"][0] == "end"
    assert shapely.hausdorff_distance(out["geometry"][0], truth) < 0.01
    assert out["length_2d"][0] == pytest.approx(truth.length, rel=0.01)


def test_reef_without_wide_shells_is_drawn_as_before():
    a, b = synth.reef(30, seed=9), synth.reef(30, seed=9, wide_share=0.0)
    assert all(shapely.equals_exact(x, y, 0) for x, y in zip(a["outline"], b["outline"],
                                                             strict=True))
    c = synth.reef(200, seed=9, wide_share=0.3)
    share = np.mean((c["width"] >= 0.15) & (c["length"] >= 0.35))
    assert 0.2 < share < 0.45
