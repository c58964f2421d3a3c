"""Residuals, orientation and flags on shells with known geometry."""

import numpy as np
import pytest
import shapely
from conftest import length_3d

from oysterflow import metrics, synth


def arched(line_2d, arch, tilt_deg=0.0, n=200):
    """A 3D line over ``line_2d``: a sine arch of height ``arch`` x length plus a tilt."""
    length = line_2d.length
    s = np.linspace(0, length, n)
    xy = shapely.get_coordinates(shapely.line_interpolate_point(line_2d, s))
    z = arch * length * np.sin(np.pi * s / length) - np.tan(np.radians(tilt_deg)) * s
    return shapely.LineString(np.c_[xy, z])


@pytest.mark.parametrize("bearing", [0.0, 30.0, 90.0, 135.0, 180.0, 255.0, 359.0])
def test_azimuth_of_built_lines(bearing):
    a = np.radians(bearing)
    line = shapely.LineString([(10, 20), (10 + 0.3 * np.sin(a), 20 + 0.3 * np.cos(a))])
    assert metrics.azimuth([line])[0] == pytest.approx(bearing % 360, abs=1e-9)


def test_azimuth_of_generated_true_lines_is_the_generated_bearing():
    rng = np.random.default_rng(4)
    bearings = rng.uniform(0, 360, 50)
    lines = [synth.shell(0.3, azimuth=b, bend=0.0).true_line for b in bearings]
    got = metrics.azimuth(lines)
    diff = (got - bearings + 180) % 360 - 180
    assert np.abs(diff).max() < 1e-6


def test_plunge_sign_and_value():
    down = shapely.LineString([(0, 0, 0.0), (0.3, 0, -0.3 * np.tan(np.radians(12)))])
    up = shapely.LineString([(0, 0, 0.0), (0.3, 0, 0.1)])
    got = metrics.plunge([down, up, shapely.LineString([(0, 0), (1, 0)]), None])
    assert got[0] == pytest.approx(12.0)
    assert got[1] == pytest.approx(-np.degrees(np.arctan2(0.1, 0.3)))
    assert np.isnan(got[2]) and np.isnan(got[3])


def test_failed_shells_get_nan_and_false_flags():
    m = metrics.shell_metrics([np.nan, 0.3], [np.nan, 0.4], [np.nan, 0.1],
                              [None, shapely.LineString([(0, 0, 0), (0.3, 0, 0.2)])],
                              overlap=[0, 0])
    for name in ("residual", "rel_residual", "elongation", "azimuth", "plunge"):
        assert np.isnan(m[name][0]), name
    assert not m["flag_curved"][0] and not m["flag_residual"][0]
    assert m["flag_curved"][1] and m["rel_residual"][1] == pytest.approx(1 / 3)
    assert m["elongation"][1] == pytest.approx(3.0)


def test_flags_find_the_strongly_curved_shells_and_not_the_flat_ones():
    reef = synth.reef(200, seed=3)
    rng = np.random.default_rng(3)
    # Flat shells get an arch of at most 5% of the length, curved ones 32-45%.
    curved = rng.random(200) < 0.2
    arch = np.where(curved, rng.uniform(0.32, 0.45, 200), rng.uniform(0.0, 0.05, 200))
    tilt = rng.uniform(-8, 8, 200)
    lines = [arched(t, a, tilt_deg=g) for t, a, g in zip(reef["true_line"], arch, tilt,
                                                        strict=True)]
    l2 = shapely.length(reef["true_line"])
    l3 = np.array([length_3d(line) for line in lines])
    true_rel = l3 / l2 - 1
    assert (true_rel[curved] > 0.2).all() and (true_rel[~curved] < 0.02).all()
    m = metrics.shell_metrics(l2, l3, reef["width"], lines, overlap=reef["overlap"])
    level0 = reef["overlap"] == 0
    np.testing.assert_array_equal(m["flag_residual"], curved)
    np.testing.assert_array_equal(m["flag_curved"], curved & level0)
    np.testing.assert_array_equal(m["flag_encrusted"], curved & ~level0)
    assert m["flag_curved"].sum() > 10


def test_threshold_is_strict_and_configurable():
    f = metrics.flags([0.2, 0.21, 0.11], overlap=[0, 0, 0])
    assert f["flag_curved"].tolist() == [False, True, False]
    f = metrics.flags([0.2, 0.21, 0.11], overlap=[0, 0, 0], threshold=0.1)
    assert f["flag_curved"].tolist() == [True, True, True]


def test_unknown_overlap_flags_only_the_residual():
    f = metrics.flags([0.3, 0.3], overlap=None)
    assert f["flag_residual"].all()
    assert not f["flag_curved"].any() and not f["flag_encrusted"].any()


def test_rayleigh_detects_alignment_and_not_uniformity():
    rng = np.random.default_rng(0)
    mean, r, p = metrics.rayleigh(rng.normal(40, 15, 300) % 360)
    assert mean == pytest.approx(40, abs=3) and r > 0.9 and p < 1e-10
    _, r, p = metrics.rayleigh(np.linspace(0, 360, 400, endpoint=False))
    assert r < 1e-9 and p > 0.99
    # Bimodal (axial) alignment: no preferred direction, a strong preferred axis.
    axes = np.concatenate([rng.normal(60, 10, 200), rng.normal(240, 10, 200)]) % 360
    assert metrics.rayleigh(axes)[2] > 0.01
    mean, r, p = metrics.rayleigh(axes, axial=True)
    assert mean == pytest.approx(60, abs=3) and p < 1e-10


def test_rayleigh_mean_direction_and_length_agree_with_scipy():
    from scipy.stats import directional_stats

    rng = np.random.default_rng(4)
    for angles in (rng.uniform(0, 360, 50), rng.normal(300, 40, 80) % 360, [350.0, 20.0]):
        theta = np.radians(angles)
        ds = directional_stats(np.column_stack([np.sin(theta), np.cos(theta)]))
        mean, r, _ = metrics.rayleigh(angles)
        assert r == pytest.approx(ds.mean_resultant_length, rel=1e-12)
        east, north = ds.mean_direction
        assert mean == pytest.approx(np.degrees(np.arctan2(east, north)) % 360, abs=1e-9)


def test_azimuth_and_hinge_of_extracted_central_lines():
    """Generated shells at known bearings, through the 2D central line engine."""
    from oysterflow import centerline

    rng = np.random.default_rng(0)
    n = 300
    p = synth.random_shell_params(rng, n)
    bearing = rng.uniform(0, 360, n)
    shells = [synth.shell(p["length"][i], p["width"][i], hinge_width=p["hinge_width"][i],
                          bend=p["bend"][i], bumps=p["bumps"][i],
                          n_vertices=int(p["n_vertices"][i]), jitter=p["jitter"][i],
                          azimuth=bearing[i], rng=rng) for i in range(n)]
    lines = centerline.centerlines(np.array([s.outline for s in shells], dtype=object))
    error = np.abs((metrics.azimuth(lines["geometry"]) - bearing + 180) % 360 - 180)
    hinge_right = error < 90
    assert hinge_right.mean() >= 0.95
    # Issue 5: within 2 degrees in >= 95% of the shells (96% measured; the
    # misses are short-and-wide shells whose rounded ends leave the tip open).
    assert (error < 2.0).mean() >= 0.95


def test_flags_through_the_point_cloud_and_lift():
    """Shells bent by a known arch on a synthetic scan: outline -> 2D -> cloud -> 3D -> flags."""
    from oysterflow import centerline
    from oysterflow.clean import Cleaning
    from oysterflow.lift import lift_shells
    from oysterflow.synth_cloud import ReefScene

    n = 80
    reef = synth.reef(n, seed=4)
    rng = np.random.default_rng(4)
    curved = np.arange(n) % 5 == 0
    reef["arch"] = np.where(curved, 0.45, rng.uniform(0, 0.03, n))
    scene = ReefScene(reef, seed=4)
    truth = scene.truth()
    true_rel = truth["length_3d_true"] / truth["length_2d_true"] - 1
    assert (true_rel[curved] > 0.3).all() and (true_rel[~curved] < 0.05).all()
    xmin, ymin, xmax, ymax = shapely.total_bounds(reef["outline"])
    xy = rng.uniform([xmin, ymin], [xmax, ymax], size=(int((xmax - xmin) * (ymax - ymin) * 4e4),
                                                       2))
    lines = centerline.centerlines(reef["outline"])
    lifted = lift_shells(np.c_[xy, scene.z(xy)], reef["outline"], lines["geometry"],
                         Cleaning(method="none"))
    m = metrics.shell_metrics(lines["length_2d"], lifted["length_3d"], lines["max_width"],
                              lifted["geometry"], reef["overlap"])
    free = reef["overlap"] == 0
    assert (curved & free).sum() >= 10
    np.testing.assert_array_equal(m["flag_curved"], curved & free)
    np.testing.assert_array_equal(m["flag_encrusted"] & ~curved, np.zeros(n, dtype=bool))


def test_feret_length_of_known_shapes():
    rect = shapely.box(0, 0, 0.30, 0.40)                    # diagonal 0.5
    rotated = shapely.affinity.rotate(rect, 33, origin=(0.1, 0.1))
    circle = shapely.Point(5, 5).buffer(0.1, quad_segs=64)
    concave = shapely.Polygon([(0, 0), (0.4, 0), (0.4, 0.1), (0.05, 0.1), (0.05, 0.3), (0, 0.3)])
    got = metrics.feret_length(np.array([rect, rotated, circle, concave, None], dtype=object))
    np.testing.assert_allclose(got[:4], [0.5, 0.5, 0.2, np.hypot(0.4, 0.3)], rtol=1e-6)
    assert np.isnan(got[4])
    s = synth.shell(length=0.3, width=0.1, azimuth=17.0)     # straight: tip to tip
    assert metrics.feret_length([s.outline])[0] == pytest.approx(0.3, rel=2e-3)


def test_complete_mask_reads_the_usual_spellings():
    values = np.array(["Complete", " fragment", "1", "0", True, False, 1.0, 0, "yes", "NO"],
                      dtype=object)
    assert metrics.complete_mask(values).tolist() == [True, False] * 5
    with pytest.raises(ValueError, match="broken"):
        metrics.complete_mask(["complete", "broken", None])
