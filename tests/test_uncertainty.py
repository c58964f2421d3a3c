"""Per-shell length intervals: the redrawn outlines, the formula, the coverage."""

import laspy
import numpy as np
import pytest
import shapely

from oysterflow import synth, uncertainty
from oysterflow.centerline import centerlines
from oysterflow.lift import lift_shells
from oysterflow.synth_cloud import ReefScene, write_cloud


def test_a_redrawn_outline_moves_by_the_digitising_error_and_starts_elsewhere():
    s = synth.shell(length=0.3, width=0.12, n_vertices=600, azimuth=30.0)
    starts, moves = set(), []
    for k in range(20):
        moved = uncertainty.perturb([s.outline], 0.0005, seed=k)[0]
        assert moved.is_valid and len(moved.exterior.coords) == len(s.outline.exterior.coords)
        xy = np.asarray(moved.exterior.coords)[:-1]
        starts.add(tuple(np.round(xy[0], 3)))
        moves.append(shapely.distance(shapely.points(xy), s.outline.exterior))
    assert len(starts) > 10                                  # the resampling phase changes
    assert np.sqrt(np.mean(np.concatenate(moves) ** 2)) == pytest.approx(0.0005, rel=0.2)
    assert uncertainty.perturb([None])[0] is None
    other = synth.shell(length=0.2, azimuth=100.0, center=(1.0, 0.0)).outline
    alone = uncertainty.perturb([s.outline], seed=3)[0]
    assert uncertainty.perturb([other, s.outline], seed=3)[1].equals_exact(alone, 0)


def test_the_spread_grows_with_the_digitising_error():
    reef = synth.reef(30, seed=9)
    small = uncertainty.length_spread(reef["outline"], draws=4, digitising_error=0.0002)
    large = uncertainty.length_spread(reef["outline"], draws=4, digitising_error=0.003)
    assert np.median(large["spread"]) > 2 * np.median(small["spread"])
    assert np.median(small["spread"]) < 0.002                # a 0.2 mm error: sub-mm lengths
    assert ((large["rule_change"] >= 0) & (large["rule_change"] <= 1)).all()


def test_intervals_follow_the_formula():
    l2, l3, spread = np.array([0.30, 0.20, np.nan]), np.array([0.33, np.nan, np.nan]), \
        np.array([0.001, 0.0, np.nan])
    got = uncertainty.intervals(l2, l3, spread)
    sd2 = np.hypot(uncertainty.K_SPREAD * 0.001, uncertainty.REL_2D * 0.30)
    sd3 = np.sqrt((sd2 * 0.33 / 0.30) ** 2 + (uncertainty.REL_3D * 0.33) ** 2
                  + (uncertainty.RESIDUAL_3D * 0.03) ** 2)
    z = 1.959964
    np.testing.assert_allclose([got["length_2d_lo"][0], got["length_2d_hi"][0]],
                               [0.30 - z * sd2, 0.30 + z * sd2])
    np.testing.assert_allclose([got["length_3d_lo"][0], got["length_3d_hi"][0]],
                               [0.33 - z * sd3, 0.33 + z * sd3])
    assert got["qa_score"][0] == pytest.approx(z * sd3 / 0.33)
    assert got["qa_score"][1] == pytest.approx(z * uncertainty.REL_2D)  # no 3D: the 2D one
    assert np.isnan(got["qa_score"][2]) and np.isnan(got["length_3d_hi"][1])


@pytest.mark.slow
def test_intervals_cover_the_truth_on_a_reef_not_used_for_the_fit(tmp_path):
    reef = synth.reef(90, seed=57)
    scene = ReefScene(reef, seed=57)
    write_cloud(scene, [tmp_path / "cloud.las"], density=20.0, seed=57)
    las = laspy.read(tmp_path / "cloud.las")
    xyz = np.c_[las.x, las.y, las.z]
    lines = centerlines(reef["outline"])
    lifted = lift_shells(xyz, reef["outline"], lines["geometry"])
    spread = uncertainty.length_spread(reef["outline"], seed=57)["spread"]
    got = uncertainty.intervals(lines["length_2d"], lifted["length_3d"], spread)
    truth = scene.truth()
    clean = ~truth["encrusted"] & np.isfinite(lifted["length_3d"])
    assert clean.sum() > 60
    for dim, length in (("2d", lines["length_2d"]), ("3d", lifted["length_3d"])):
        true = truth[f"length_{dim}_true"]
        inside = (got[f"length_{dim}_lo"] <= true) & (true <= got[f"length_{dim}_hi"])
        half = (got[f"length_{dim}_hi"] - got[f"length_{dim}_lo"]) / 2 / length
        # 90-98 % is the target; with ~70 shells a 2-sigma band around it
        assert 0.86 <= inside[clean].mean() <= 1.0, (dim, inside[clean].mean())
        assert np.median(half[clean]) <= 0.02, dim


def test_the_redrawing_of_a_reef_is_each_outline_redrawn_alone():
    reef = synth.reef(25, seed=4, fragment_share=0.3)
    outlines = np.asarray(reef["outline"], dtype=object)
    outlines[[2, 11]] = None
    together = uncertainty.perturb(outlines, 0.0005, seed=[6, 1])
    for outline, moved in zip(outlines, together, strict=True):
        alone = None if outline is None else uncertainty.perturb([outline], 0.0005, [6, 1])[0]
        assert (moved is None) == (outline is None)
        assert moved is None or moved.equals_exact(alone, 0)


def test_a_redrawing_across_a_narrow_neck_keeps_the_outline():
    # two lobes joined by a 0.2 mm neck: a 2 mm wobble crosses it
    lobes = shapely.union(shapely.box(0, 0, 0.1, 0.1), shapely.box(0.1, 0.0499, 0.2, 0.0501))
    outline = shapely.union(lobes, shapely.box(0.2, 0, 0.3, 0.1)).segmentize(0.002)
    moved = uncertainty.perturb([outline], 0.002, seed=1)[0]
    assert moved.is_valid
    assert {tuple(c) for c in moved.exterior.coords} == {tuple(c) for c in
                                                         outline.exterior.coords}


def test_the_wrapped_gaussian_is_scipys_bit_for_bit():
    from scipy.ndimage import gaussian_filter1d

    rng = np.random.default_rng(8)
    for n, sigma in [(3, 0.5), (40, 2.7), (600, 11.3), (25, 30.0)]:  # sigma past the ring too
        values = rng.normal(size=n)
        assert np.array_equal(uncertainty.wrapped_gaussian(values, sigma),
                              gaussian_filter1d(values, sigma=sigma, mode="wrap"))
