import numpy as np
import pytest
from scipy.spatial import cKDTree

from oysterflow.clean import Cleaning, clean, poisson_depth, poisson_heights, remove_outliers
from oysterflow.errors import OysterflowError


def wavy_strip(n=6000, noise=0.0005, seed=0):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, 0.3, n), rng.uniform(0, 0.03, n)
    truth = 0.03 * np.sin(10 * x)
    return np.c_[x + 500000, y + 5300000, truth + 180 + rng.normal(0, noise, n)], truth + 180


def test_outlier_removal_drops_flying_points_and_keeps_the_surface():
    xyz, _ = wavy_strip()
    rng = np.random.default_rng(1)
    flying = rng.choice(len(xyz), 30, replace=False)
    xyz[flying, 2] += rng.choice([-1, 1], 30) * rng.uniform(0.02, 0.1, 30)
    mask = remove_outliers(xyz)
    assert not mask[flying].any()
    assert mask.sum() > 0.9 * len(xyz)


@pytest.mark.slow
def test_poisson_cleaning_filters_noise_and_keeps_points_on_the_surface():
    xyz, truth = wavy_strip(noise=0.001)
    out = clean(xyz, Cleaning("poisson", poisson_depth=7))
    z_true = 0.03 * np.sin(10 * (out[:, 0] - 500000)) + 180
    before = np.sqrt(np.mean((xyz[:, 2] - truth) ** 2))
    after = np.sqrt(np.mean((out[:, 2] - z_true) ** 2))
    assert len(out) > 0.8 * len(xyz)
    assert after < 0.5 * before   # the implicit averaging of Kazhdan et al. (2006)


def test_none_keeps_everything_and_bad_mode_is_refused():
    xyz, _ = wavy_strip(200)
    assert clean(xyz, Cleaning("none")) is xyz
    with pytest.raises(OysterflowError, match="cleaning must be one of"):
        Cleaning("median")


@pytest.mark.slow
def test_poisson_heights_at_nodes_average_the_noise():
    xyz, _ = wavy_strip(noise=0.001)
    nodes = np.c_[np.linspace(0.02, 0.28, 27) + 500000, np.full(27, 0.015) + 5300000]
    start = xyz[cKDTree(xyz[:, :2]).query(nodes)[1], 2]     # the nearest point's height
    z = poisson_heights([(nodes, xyz, start)], Cleaning("poisson"))[0]
    truth = 0.03 * np.sin(10 * (nodes[:, 0] - 500000)) + 180
    assert np.isfinite(z).all()
    assert np.sqrt(np.mean((z - truth) ** 2)) < 0.5 * 0.001
    # Strips reconstructed together, one of them turned and moved, read as when alone.
    turn = np.array([[0.6, -0.8], [0.8, 0.6]])
    other = np.c_[(xyz[:, :2] - xyz[0, :2]) @ turn + [3, 4], xyz[:, 2] - 1]
    other_nodes = (nodes - xyz[0, :2]) @ turn + [3, 4]
    both = poisson_heights([(nodes, xyz, start), (other_nodes, other, start - 1)],
                           Cleaning("poisson"))
    assert np.nanmax(np.abs(both[0] - z)) < 2e-4
    assert np.nanmax(np.abs(both[1] + 1 - z)) < 2e-4


def test_poisson_depth_follows_the_cell_and_the_strip():
    assert poisson_depth(0.15, 0.005, 8) == 6       # 33 cells of 5 mm: 2**6 hold them
    assert poisson_depth(0.30, 0.005, 8) == 7       # twice as long: one level more
    assert poisson_depth(0.29, 0.005, 8) == 6       # 2**6 cells of 5 mm span 0.291 m / 1.1
    assert poisson_depth(0.30, 0.0005, 8) == 8      # capped
    with pytest.raises(OysterflowError, match="fit_degree"):
        Cleaning("surface", fit_degree=3)


def test_strips_are_packed_into_the_smallest_square_that_holds_them():
    from oysterflow.clean import GAP_CELLS, MARGIN, _pack

    cleaning = Cleaning("poisson")
    gap = GAP_CELLS * cleaning.poisson_cell
    sizes = [(0.3, 0.02)] * 10                      # 10 rows of 2 + 2 cm: 0.38 m
    depth, offsets, left = _pack(sizes, list(range(10)), cleaning)
    side = 2**depth * cleaning.poisson_cell / MARGIN
    assert depth == 7 and not left and side >= 0.38 > side / 2
    assert sorted(y for _, y in offsets.values()) == pytest.approx(
        [i * (0.02 + gap) for i in range(10)])
    # More than the largest square holds: the rest goes to the next call.
    depth, offsets, left = _pack([(0.25, 0.02)] * 10, list(range(10)),
                                 Cleaning("poisson", poisson_depth=6))   # 0.291 m: 7 rows
    assert depth == 6 and len(offsets) == 7 and left == [7, 8, 9]
