"""Orientation to the bed: exact geometry, then generated reefs on a tilted bed."""

import laspy
import numpy as np
import pytest
import shapely
from conftest import REALDATA
from hypothesis import given, settings
from hypothesis import strategies as st

from oysterflow import orientation, synth
from oysterflow.centerline import centerlines
from oysterflow.clip import CellIndex
from oysterflow.lift import lift_shells
from oysterflow.metrics import plunge
from oysterflow.synth_cloud import Bed, ReefScene, write_cloud


def plane_normal(dip, direction):
    """Upward normal of a plane dipping ``dip`` degrees towards azimuth ``direction``."""
    d, a = np.radians(dip), np.radians(direction)
    return np.array([np.sin(d) * np.sin(a), np.sin(d) * np.cos(a), np.cos(d)])


def test_fit_bed_finds_a_known_dip_despite_debris():
    rng = np.random.default_rng(2)
    xy = rng.uniform(0, 0.4, (3000, 2))
    n = plane_normal(17.0, 230.0)
    z = -(n[0] * xy[:, 0] + n[1] * xy[:, 1]) / n[2] + rng.normal(0, 5e-4, len(xy))
    z[:150] += rng.uniform(0.02, 0.08, 150)                 # a pebble field and flying points
    dip, direction = orientation.bed_attitude(orientation.fit_bed(np.c_[xy, z]))
    assert dip[0] == pytest.approx(17.0, abs=0.2)
    assert direction[0] == pytest.approx(230.0, abs=1.0)
    assert np.isnan(orientation.fit_bed(np.zeros((5, 3)))).all()


@settings(max_examples=60, deadline=None)
@given(dip=st.floats(0.5, 60), direction=st.floats(0, 360), yaw=st.floats(0, 360),
       pitch=st.floats(-40, 40))
def test_chord_to_bed_inverts_a_chord_built_in_the_bed_frame(dip, direction, yaw, pitch):
    n = plane_normal(dip, direction)
    d, a, y, p = np.radians([dip, direction, yaw, pitch])
    down = np.array([np.sin(a) * np.cos(d), np.cos(a) * np.cos(d), -np.sin(d)])  # down the dip
    strike = np.cross(n, down)                              # level, at azimuth direction - 90
    # levelled about the strike, down points at azimuth a and strike at a - 90
    in_bed = np.cos(y - a) * down + np.sin(a - y) * strike
    chord = 0.3 * (np.cos(p) * in_bed - np.sin(p) * n)
    got_pitch, got_yaw = orientation.chord_to_bed([chord], [n])
    assert got_pitch[0] == pytest.approx(pitch, abs=1e-6)
    assert (got_yaw[0] - yaw + 180) % 360 - 180 == pytest.approx(0, abs=1e-6)
    # the generator's own construction (scipy's align_vectors) agrees
    bed = Bed(0, 0, slope_x=-n[0] / n[2], slope_y=-n[1] / n[2])
    assert (bed.azimuth_at_yaw(yaw)[0] - np.degrees(np.arctan2(*in_bed[:2])) + 180) % 360 \
        - 180 == pytest.approx(0, abs=1e-6)


def test_yaw_differs_from_the_azimuth_on_a_steep_bed():
    n = plane_normal(40.0, 270.0)                           # rises to the east
    bed = Bed(0, 0, slope_x=np.tan(np.radians(40)), slope_y=0.0)
    az = bed.azimuth_at_yaw(45.0)[0]
    chord = np.array([np.sin(np.radians(az)), np.cos(np.radians(az)), 0.0])
    chord[2] = np.tan(np.radians(40)) * chord[0]            # on the bed
    pitch, yaw = orientation.chord_to_bed([chord], [n])
    assert az == pytest.approx(37.45, abs=0.01)
    assert yaw[0] == pytest.approx(45.0, abs=1e-6) and pitch[0] == pytest.approx(0, abs=1e-9)


def test_roll_of_a_slab_turned_about_its_chord():
    rng = np.random.default_rng(3)
    u = rng.uniform(-1, 1, (2000, 2)) * [0.15, 0.05]
    n = plane_normal(15.0, 90.0)
    chord_dir = np.array([0.0, 1.0, 0.0])                   # along the strike
    side = np.cross(n, chord_dir)                           # in the bed, to the chord's left
    for roll in (-25.0, 0.0, 8.0):
        r = np.radians(roll)
        tilted = np.cos(r) * side + np.sin(r) * n           # left side up for roll > 0
        pts = u[:, :1] * chord_dir + u[:, 1:] * tilted + rng.normal(0, 3e-4, (len(u), 1)) * n
        got = orientation.shell_roll(pts, 0.3 * chord_dir, n)
        assert got == pytest.approx(roll, abs=0.3)


def test_ring_points_lie_outside_every_outline_and_within_the_width():
    rng = np.random.default_rng(5)
    xyz = np.c_[rng.uniform(-0.2, 0.8, (40000, 2)), rng.normal(0, 1e-3, 40000)]
    a, b = shapely.box(0, 0, 0.3, 0.1), shapely.box(0.32, 0, 0.6, 0.1)
    concave = shapely.Polygon([(0, 0), (0.3, 0), (0.3, 0.1), (0.15, 0.02), (0, 0.1)])
    a = a.intersection(concave)                             # a V-notched shell
    ring, own = orientation.ring_and_shell_points(
        CellIndex(xyz), a, orientation.bed_ring([a], 0.05)[0], near=[b])
    assert shapely.contains_xy(a, *own[:, :2].T).all()
    assert len(own) == shapely.contains_xy(a, *xyz[:, :2].T).sum()
    d = shapely.distance(shapely.points(ring[:, :2]), a.convex_hull)
    assert (d <= 0.05 + 1e-9).all() and not shapely.contains_xy(a, *ring[:, :2].T).any()
    assert not shapely.contains_xy(b, *ring[:, :2].T).any()
    assert shapely.contains_xy(a.convex_hull, *ring[:, :2].T).sum() > 50   # the notch is bed
    expected = (shapely.contains_xy(a.convex_hull.buffer(0.05, quad_segs=2).difference(
        a.union(b)), *xyz[:, :2].T)).sum()
    assert len(ring) == expected


def test_thin_keeps_the_same_points_whatever_their_order():
    rng = np.random.default_rng(6)
    xyz = np.c_[rng.uniform(0, 0.5, (200000, 2)), rng.normal(180, 0.01, 200000)]  # 80/cm²
    kept = orientation.thin(xyz, 4.0)
    assert 0.04 < len(kept) / len(xyz) < 0.06
    again = orientation.thin(xyz[rng.permutation(len(xyz))], 4.0)
    assert sorted(map(tuple, kept)) == sorted(map(tuple, again))


@pytest.fixture(scope="module")
def tilted_reef(tmp_path_factory):
    """24 shells at known yaws on a bed dipping 16.4° towards 212°."""
    tmp = tmp_path_factory.mktemp("bed")
    rng = np.random.default_rng(8)
    yaw = rng.uniform(0, 360, 24)
    probe = synth.reef(24, seed=8)
    x0, y0 = shapely.total_bounds(probe["outline"])[:2]
    bed = Bed(x0=x0, y0=y0, slope_x=0.15, slope_y=0.25, amplitude=0.01, wavelength_x=3.0,
              wavelength_y=4.0)
    reef = synth.reef(24, seed=8, azimuth=bed.azimuth_at_yaw(yaw))
    scene = ReefScene(reef, seed=8, bed=bed)
    write_cloud(scene, [tmp / "cloud.las"], density=20.0, seed=8)
    las = laspy.read(tmp / "cloud.las")
    xyz = np.c_[las.x, las.y, las.z]
    outlines = reef["outline"]
    lines2d = centerlines(outlines)
    lifted = lift_shells(xyz, outlines, lines2d["geometry"])
    got = orientation.bed_columns(xyz, outlines, lifted["geometry"])
    return reef, bed, yaw, lifted, got


def test_shells_on_a_tilted_bed_lie_in_it(tilted_reef):
    reef, bed, yaw, lifted, got = tilted_reef
    dip = np.degrees(np.arctan(np.hypot(bed.slope_x, bed.slope_y)))
    direction = np.degrees(np.arctan2(-bed.slope_x, -bed.slope_y)) % 360
    assert 10 <= dip <= 20
    clean = reef["overlap"] == 0
    assert clean.sum() >= 15 and (lifted["status"] == "ok").all()
    assert np.median(np.abs(got["bed_dip"] - dip)) < 0.5
    assert np.median(np.abs((got["bed_dip_direction"] - direction + 180) % 360 - 180)) < 2
    assert np.median(np.abs(got["pitch_to_bed"][clean])) < 2.0
    # the plunge follows the bed: the bed's apparent dip along each shell's azimuth
    apparent = np.degrees(np.arctan(np.tan(np.radians(dip))
                                    * np.cos(np.radians(reef["azimuth"] - direction))))
    p = plunge(lifted["geometry"])
    assert np.median(np.abs(p - apparent)[clean]) < 2.0
    assert np.ptp(p[clean]) > 15                            # the plunges do vary
    assert np.median(np.abs(got["roll_to_bed"][clean])) < 3.0


def test_at_the_cloud_density_a_point_is_kept_whatever_else_the_tile_holds():
    rng = np.random.default_rng(3)
    shell = np.c_[rng.uniform(0, 0.5, (100_000, 2)), rng.normal(0, 1e-3, 100_000)]  # 40/cm²
    busy = np.c_[rng.uniform(0.5, 1.0, (400_000, 2)), np.zeros(400_000)]           # 160/cm²

    def kept_of_shell(xyz, **kw):
        out = orientation.thin(xyz, 4.0, **kw)
        return out[out[:, 0] < 0.5]

    alone, beside = shell, np.r_[shell, busy]
    # Each tile's own estimate differs (the busy half doubles the median): so does the sample.
    assert len(kept_of_shell(beside)) < 0.8 * len(kept_of_shell(alone))
    a = kept_of_shell(alone, cloud_density=40e4)
    b = kept_of_shell(beside, cloud_density=40e4)
    assert np.array_equal(a[np.lexsort(a.T)], b[np.lexsort(b.T)])
    assert 0.08 < len(a) / len(shell) < 0.12


def test_a_shell_at_a_known_yaw_comes_back_within_3_degrees(tilted_reef):
    reef, bed, yaw, lifted, got = tilted_reef
    clean = reef["overlap"] == 0
    error = np.abs((got["yaw_to_bed"] - yaw + 180) % 360 - 180)
    assert np.median(error[clean]) < 1.5 and error[clean].max() < 3.0


@pytest.mark.skipif(not (REALDATA / "pdal-noise-dirty.las").exists(),
                    reason="real point-cloud files absent")
def test_the_bed_fit_on_a_real_scan_ignores_its_noise_points():
    def points(name):
        las = laspy.read(REALDATA / name)
        return np.c_[las.x, las.y, las.z]

    clean, dirty = points("laspy-simple_with_page.copc.laz"), points("pdal-noise-dirty.las")
    n_clean, n_dirty = orientation.fit_bed(clean), orientation.fit_bed(dirty)
    angle = np.degrees(np.arccos(np.clip(n_clean @ n_dirty, -1, 1)))
    plain = np.linalg.lstsq(np.c_[np.ones(len(dirty)), dirty[:, :2] - dirty[:, :2].mean(0)],
                            dirty[:, 2], rcond=None)[0]
    n_plain = np.array([-plain[1], -plain[2], 1.0]) / np.linalg.norm([plain[1], plain[2], 1])
    plain_angle = np.degrees(np.arccos(np.clip(n_clean @ n_plain, -1, 1)))
    assert angle < 1e-3 < 0.01 < plain_angle          # untrimmed least squares is pulled off
    strike = np.cross(n_dirty, [0.0, 0.0, 1.0])          # a chord along the fitted plane
    pitch, yaw = orientation.chord_to_bed([strike], [n_dirty])
    assert abs(pitch[0]) < 1e-6
    assert yaw[0] == pytest.approx(np.degrees(np.arctan2(strike[0], strike[1])) % 360, abs=1e-6)


def test_thinning_by_blocks_keeps_the_points_of_the_whole_hash():
    from oysterflow.orientation import _MIX, HASH_BLOCK, thin

    rng = np.random.default_rng(12)
    xyz = rng.uniform(0, 1.0, (2 * HASH_BLOCK + 77, 3))
    bits = xyz.view(np.uint64)
    key = (bits[:, 0] * _MIX[0]) ^ (bits[:, 1] * _MIX[1]) ^ (bits[:, 2] * _MIX[2])
    kept = thin(xyz, 3.0, cloud_density=150e4)           # 150 points/cm²: every 50th
    assert np.array_equal(kept, xyz[key < np.uint64(2**64 // 50)])
    assert 0.015 < len(kept) / len(xyz) < 0.025
