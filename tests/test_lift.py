import numpy as np
import pytest
import shapely
from conftest import REALDATA

from oysterflow.clean import Cleaning, OutlierTest
from oysterflow.lift import Lifting, densify, height_jumps, lift_line, lift_shells


def grid(x1=0.3, y0=-0.02, y1=0.02, step=0.002):
    g = np.mgrid[0:x1 + 1e-9:step, y0:y1 + 1e-9:step].reshape(2, -1).T
    return g


def test_densify_keeps_the_ends_and_the_step():
    nodes = densify(shapely.LineString([(0, 0), (0.3, 0.4)]), 0.01)
    assert len(nodes) == 51
    np.testing.assert_allclose(nodes[[0, -1]], [[0, 0], [0.3, 0.4]])


def test_lift_on_an_arch_gives_the_arc_length():
    g = grid()
    z = 0.05 * np.sin(np.pi * g[:, 0] / 0.3)       # an arch 5 cm high over 30 cm
    line3d, n, jumps, length = lift_line(shapely.LineString([(0, 0), (0.3, 0)]),
                                         np.c_[g, z], Lifting(step=0.005))
    s = np.linspace(0, 0.3, 20001)
    true = np.sum(np.hypot(np.diff(s), np.diff(0.05 * np.sin(np.pi * s / 0.3))))
    assert jumps == 0 and line3d.has_z
    assert abs(length - true) / true < 0.002


def test_a_height_jump_is_dropped_and_counted():
    g = grid()
    z = 0.1 * g[:, 0]
    spike = (np.abs(g[:, 0] - 0.15) < 0.003)        # an overhang: points 4 cm too high
    z[spike] += 0.04
    _, n, jumps, length = lift_line(shapely.LineString([(0, 0), (0.3, 0)]), np.c_[g, z])
    assert jumps == 1 and n == 30
    assert abs(length - 0.3 * np.hypot(1, 0.1)) < 1e-6
    assert height_jumps(np.linspace(0, 0.1, 20)).sum() == 0   # steady slopes are no jumps


def test_no_points_and_missing_lines_keep_their_row():
    outline = shapely.box(0, -0.05, 0.3, 0.05)
    line = shapely.LineString([(0, 0), (0.3, 0)])
    far = np.c_[grid() + 10, np.zeros(len(grid()))]
    out = lift_shells(far, [outline, outline], [line, None], Cleaning("outlier"))
    assert out["status"].tolist() == ["failed:no_points", ""]
    assert out["n_points"].tolist() == [0, 0] and np.isnan(out["length_3d"]).all()
    empty = lift_shells(np.zeros((0, 3)), [outline], [line])
    assert empty["status"].tolist() == ["failed:no_points"]


def test_a_scan_hole_is_bridged():
    g = grid()
    keep = np.abs(g[:, 0] - 0.1) > 0.035                # no points over 7 cm
    _, n, jumps, length = lift_line(shapely.LineString([(0, 0), (0.3, 0)]),
                                    np.c_[g[keep], 0.2 * g[keep, 0]])
    assert n == 26 and jumps == 0   # nodes 0.08-0.12 have no point within 1 cm
    assert abs(length - 0.3 * np.hypot(1, 0.2)) < 5e-4   # edge nodes take a point 6 mm off


def test_testing_only_candidates_equals_removing_outliers_first():
    from oysterflow.clean import OutlierTest, remove_outliers

    rng = np.random.default_rng(7)
    n = 20000
    pts = np.c_[rng.uniform(0, 0.3, n), rng.uniform(-0.01, 0.01, n), np.zeros(n)]
    pts[:, 2] = 0.05 * np.sin(np.pi * pts[:, 0] / 0.3) + rng.normal(0, 0.0003, n)
    on_line = np.flatnonzero(np.abs(pts[:, 1]) < 0.001)[:300]
    pts[on_line, 2] += 0.03                            # flying points right on the line
    line = shapely.LineString([(0, 0), (0.3, 0)])
    lazy = lift_line(line, pts, Lifting(step=0.002), OutlierTest(pts))
    full = lift_line(line, pts[remove_outliers(pts)], Lifting(step=0.002))
    raw = lift_line(line, pts, Lifting(step=0.002))
    assert lazy[0].equals_exact(full[0], 0) and lazy[1:] == full[1:]
    assert raw[2] > 0 and lazy[2] == 0       # the uncleaned lift hits the flying points


def test_ends_without_points_keep_the_line_on_the_outline():
    # a flat shell scanned only between x = 0.03 and 0.07: the line still spans 0..0.1
    g = np.mgrid[30:71, 0:3].reshape(2, -1).T * [0.001, 0.005]
    pts = np.c_[g, np.full(len(g), 0.2)]
    line3d, n_nodes, n_jumps, length = lift_line(shapely.LineString([(0, 0.005), (0.1, 0.005)]),
                                                 pts)
    assert length == pytest.approx(0.1)
    xyz = shapely.get_coordinates(line3d, include_z=True)
    assert xyz[0].tolist() == pytest.approx([0.0, 0.005, 0.2])
    assert xyz[-1].tolist() == pytest.approx([0.1, 0.005, 0.2])
    assert n_nodes == 7 and n_jumps == 0  # nodes 0.02 ... 0.08 have a point within 1 cm


def test_the_lift_does_not_depend_on_the_order_of_the_points():
    rng = np.random.default_rng(2)
    g = rng.uniform([0, -0.02], [0.3, 0.02], (6000, 2)).round(4)   # a 0.1 mm lattice: ties
    z = 0.05 * np.sin(np.pi * g[:, 0] / 0.3) + rng.normal(0, 0.0005, len(g))
    xyz = np.c_[g, z]
    flying = rng.choice(len(g), 600, replace=False)                # some near the threshold
    xyz[flying, 2] += rng.uniform(0, 0.01, len(flying))
    outline, line = shapely.box(0, -0.02, 0.3, 0.02), shapely.LineString([(0, 0), (0.3, 0)])
    orders = (np.arange(len(xyz)), rng.permutation(len(xyz)), np.arange(len(xyz))[::-1])
    runs = [lift_shells(xyz[order], [outline], [line], Cleaning("outlier"), Lifting(step=0.002))
            for order in orders]
    assert runs[0]["status"][0] == "ok" and runs[0]["n_jumps"][0] == 0
    lengths = [r["length_3d"][0] for r in runs]
    assert lengths[0] == lengths[1] == lengths[2]
    assert runs[0]["geometry"][0].equals_exact(runs[1]["geometry"][0], 0)


def lens(length=0.2, half_width=0.03, n=200):
    """An elliptic outline along x whose tips are the ends of its central line."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return shapely.Polygon(np.c_[length / 2 * (1 + np.cos(t)), half_width * np.sin(t)])


def ridge_points(outline, density=20, noise=0.0, seed=0, relief=0.005):
    """A convex-up shell on a 1:5 slope, profiled as :class:`oysterflow.synth_cloud.ShellSurface`:
    the crest (y = 0) stands ``relief`` above the rim up to the tips, where the outline
    closes in on it from both sides."""
    rng = np.random.default_rng(seed)
    xmin, ymin, xmax, ymax = outline.bounds
    n = int(density * 1e4 * (xmax - xmin) * (ymax - ymin))
    xy = rng.uniform([xmin, ymin], [xmax, ymax], (n, 2))
    xy = xy[shapely.contains_xy(outline, xy[:, 0], xy[:, 1])]
    edge = shapely.distance(outline.boundary, shapely.points(xy))
    u = np.abs(xy[:, 1]) / (np.abs(xy[:, 1]) + edge)
    z = 0.2 * xy[:, 0] + relief * (1 - u**2)
    return np.c_[xy, z + rng.normal(0, noise, len(xy))]


def test_the_tips_on_the_outline_are_extrapolated_not_dipped():
    outline, line = lens(), shapely.LineString([(0, 0), (0.2, 0)])
    true = 0.2 * np.hypot(1, 0.2)
    error = np.array([[lift_line(line, ridge_points(outline, seed=seed), Lifting(rim=rim),
                                 outline=outline)[3] - true for rim in (0.0, 0.002)]
                      for seed in range(12)])
    # The end nodes take points beside the crest: the line dips at its tips.
    assert error[:, 0].mean() > 2e-4 and np.abs(error[:, 0]).max() > 8e-4
    assert abs(error[:, 1].mean()) < 0.4 * error[:, 0].mean()
    assert np.abs(error[:, 1]).max() < 0.4 * np.abs(error[:, 0]).max()


def test_the_surface_fit_removes_the_noise_bias_of_the_nearest_point():
    outline, line = lens(half_width=0.04), shapely.LineString([(0, 0), (0.2, 0)])
    true = 0.2 * np.hypot(1, 0.2)
    nearest, fitted = [], []
    for seed in range(4):
        pts = ridge_points(outline, noise=0.0005, seed=seed)
        pts[seed::97, 2] += 0.05                         # flying points
        outliers = OutlierTest(pts)
        nearest.append(lift_line(line, pts, Lifting(), outliers, outline=outline)[3] - true)
        fitted.append(lift_line(line, pts, Lifting(), outliers, Cleaning("surface"),
                                outline=outline)[3] - true)
    # Noise lengthens a line of nearest points; the fit's heights are much less noisy.
    assert np.mean(nearest) > 2e-4
    assert abs(np.mean(fitted)) < 0.3 * np.mean(nearest)


def test_fit_heights_on_a_noisy_plane_and_with_too_few_points():
    from scipy.spatial import cKDTree

    from oysterflow.surface import fit_heights

    rng = np.random.default_rng(5)
    xy = rng.uniform(0, 0.1, (2000, 2))
    pts = np.c_[xy, 0.3 * xy[:, 0] - 0.1 * xy[:, 1] + rng.normal(0, 0.0005, 2000)]
    nodes = rng.uniform(0.02, 0.08, (50, 2))
    for degree in (1, 2):
        z, n = fit_heights(nodes, pts, cKDTree(pts[:, :2]), 0.005, degree)
        error = z - (0.3 * nodes[:, 0] - 0.1 * nodes[:, 1])
        assert np.sqrt(np.mean(error**2)) < 0.3 * 0.0005 * (1 + degree) and (n > 6).all()
    z, n = fit_heights(np.array([[0.5, 0.5]]), pts, cKDTree(pts[:, :2]), 0.005)
    assert np.isnan(z[0]) and n[0] == 0


@pytest.mark.skipif(not (REALDATA / "pdal-noise-dirty.las").exists(), reason="no real data")
def test_every_cleaning_lifts_a_real_scan_shrunk_to_a_shell():
    import laspy

    las = laspy.read(REALDATA / "pdal-noise-dirty.las")        # PDAL's airborne sample
    xyz = np.c_[las.x, las.y, las.z]
    xyz = (xyz - xyz.min(axis=0)) * 0.1 / np.ptp(xyz[:, :2], axis=0).max()   # 10 cm across
    c = np.median(xyz[:, :2], axis=0)
    outline = shapely.box(c[0] - 0.04, c[1] - 0.02, c[0] + 0.04, c[1] + 0.02)
    line = shapely.LineString([c - [0.04, 0], c + [0.04, 0]])
    length = {mode: lift_shells(xyz, [outline], [line], Cleaning(mode))["length_3d"][0]
              for mode in ("none", "surface", "poisson")}
    # The surfaces smooth the terrain's roughness away, never below the 2D length.
    assert 0.08 <= length["surface"] < length["none"]
    assert 0.08 <= length["poisson"] < length["none"]
    assert abs(length["surface"] - length["poisson"]) < 1e-4


def test_lifting_clipped_points_equals_lifting_the_tile():
    from oysterflow.clip import CellIndex
    from oysterflow.lift import lift_clipped, shell_points

    outline, line = lens(half_width=0.04), shapely.LineString([(0, 0), (0.2, 0)])
    pts = ridge_points(outline, noise=0.0005, seed=3)
    outlines, lines = [outline, outline, outline], [line, None, line]
    whole = lift_shells(pts, outlines, lines)  # the default: surface fit
    n_points, strip = shell_points(CellIndex(pts), outline, line, Lifting())
    from_strips = lift_clipped([strip, pts, strip], [n_points, n_points, 3], outlines, lines,
                               Cleaning())
    from_outlines = lift_clipped([pts, pts, pts], [n_points] * 3, outlines, lines, Cleaning(),
                                 whole_outlines=True)
    true = 0.2 * np.hypot(1, 0.2)
    assert abs(whole["length_3d"][0] - true) < 1e-3
    for out in (from_strips, from_outlines):
        assert out["length_3d"][0] == whole["length_3d"][0]
        assert out["status"][1] == ""  # no 2D line: nothing to lift
    assert from_strips["status"][2] == "failed:no_points"
    assert from_outlines["status"][2] == "ok"


def test_the_surface_lift_tests_outliers_only_where_the_fit_leaves_a_node():
    from scipy.spatial import cKDTree

    from oysterflow.lift import _edge_distance, _nearest_inliers, line_3d
    from oysterflow.surface import fit_heights

    outline, line = lens(half_width=0.04), shapely.LineString([(0, 0), (0.2, 0)])
    pts = ridge_points(outline, noise=0.0005, seed=3)
    pts[3::97, 2] += 0.05                                # flying points
    fit, lifting = Cleaning("surface"), Lifting()
    clean = OutlierTest(pts)
    lifted = lift_line(line, pts, lifting, clean, fit, outline=outline)
    assert "tree" not in vars(clean)                     # every measured node was fitted
    # a scan hole across the line: its nodes take their nearest inlier, as before
    hole = pts[np.abs(pts[:, 0] - 0.1) > 0.012]
    holed = OutlierTest(hole)
    got = lift_line(line, hole, lifting, holed, fit, outline=outline)
    assert "tree" in vars(holed)
    nodes = densify(line, lifting.step)
    plan = cKDTree(hole[:, :2])
    d, i = _nearest_inliers(plan, nodes, OutlierTest(hole), lifting.corridor)
    edge = _edge_distance(nodes, outline)
    radius = np.clip(0.7 * edge, fit.fit_radius / 8, fit.fit_radius)
    fitted, _ = fit_heights(nodes, hole, plan, radius, fit.fit_degree)
    z = np.where(np.isnan(fitted), hole[i, 2], fitted)
    want = line_3d(nodes, z, (d <= lifting.corridor) | ~np.isnan(fitted), outline, lifting)
    assert np.isnan(fitted[(edge >= lifting.rim)]).any()
    assert got[1:] == want[1:] and got[0].equals_exact(want[0], 0)
    assert lifted[0] is not None


def test_the_running_median_is_scipys_median_filter():
    from scipy.ndimage import median_filter

    from oysterflow.lift import running_median

    rng = np.random.default_rng(5)
    for n in range(1, 30):
        z = rng.normal(size=n) if n % 2 else rng.integers(0, 3, n).astype(float)
        for size in range(1, min(n, 8) + 1):  # odd and even windows, ties
            assert np.array_equal(running_median(z, size),
                                  median_filter(z, size=size, mode="nearest"))
