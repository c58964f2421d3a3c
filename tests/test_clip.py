import numpy as np
import shapely

from oysterflow.clip import CellIndex, clip


def test_clip_equals_brute_force_point_in_polygon():
    rng = np.random.default_rng(0)
    xyz = np.c_[rng.uniform(0, 3, (200000, 2)), rng.normal(size=200000)]
    polys = [shapely.Point(rng.uniform(0.2, 2.8, 2)).buffer(rng.uniform(0.01, 0.3))
             for _ in range(30)]
    polys.append(shapely.Polygon([(2.5, 2.5), (3.5, 2.6), (3.4, 3.5)]))  # partly outside
    got = clip(xyz, polys, cell=0.005)
    for poly, idx in zip(polys, got, strict=True):
        want = np.flatnonzero(shapely.contains_xy(poly, xyz[:, 0], xyz[:, 1]))
        np.testing.assert_array_equal(idx, want)


def test_many_cells_are_capped_and_bounds_queries_stay_exact():
    rng = np.random.default_rng(1)
    xyz = np.c_[rng.uniform(0, 40, (50000, 2)), np.zeros(50000)]
    index = CellIndex(xyz, cell=0.001)  # 40 m / 1 mm would be 1.6e9 cells
    assert index.nx * index.ny <= 65535
    b = (3.3, 7.1, 9.9, 8.0)
    want = np.flatnonzero((xyz[:, 0] >= b[0]) & (xyz[:, 0] <= b[2])
                          & (xyz[:, 1] >= b[1]) & (xyz[:, 1] <= b[3]))
    np.testing.assert_array_equal(np.sort(index.in_bounds(b)), want)


def test_empty_tile_and_outline_outside_the_points():
    empty = clip(np.zeros((0, 3)), [shapely.box(0, 0, 1, 1)])
    assert [len(i) for i in empty] == [0]
    pts = np.array([[0.5, 0.5, 0.0]])
    assert [len(i) for i in clip(pts, [shapely.box(5, 5, 6, 6)])] == [0]


def test_outlines_with_holes_slivers_and_edges_on_the_cell_lines_clip_exactly():
    rng = np.random.default_rng(7)
    lattice = rng.integers(0, 3000, (300000, 2)) * 0.001       # many points on cell sides
    xyz = np.c_[lattice, np.zeros(len(lattice))]
    index = CellIndex(xyz, cell=0.01)
    a = np.linspace(0, 2 * np.pi, 600, endpoint=False)
    jagged = np.c_[np.cos(a), 0.4 * np.sin(a)] * (0.3 + 0.05 * np.sin(9 * a))[:, None]
    polys = [
        shapely.Polygon(jagged + 1.5, [shapely.Point(1.5, 1.5).buffer(0.05).exterior.coords]),
        shapely.box(index.x0 + 0.25 * index.cell, 0.5, 2.0, 0.5 + 7.75 * index.cell),
        shapely.Polygon([(0.2, 2.0), (2.8, 2.001), (2.8, 2.0015), (0.2, 2.0005)]),  # a sliver
        shapely.MultiPolygon([shapely.box(0.1, 0.1, 0.3, 0.3), shapely.box(0.31, 0.1, 0.5, 0.3)]),
    ]
    for poly in polys:
        want = np.flatnonzero(shapely.contains_xy(poly, xyz[:, 0], xyz[:, 1]))
        assert len(want)
        np.testing.assert_array_equal(np.sort(index.within(poly)), want)
        assert index.count_within(poly) == len(want)


def test_cell_keys_computed_by_blocks_equal_the_whole_computation():
    from oysterflow.clip import KEY_BLOCK, SUBDIVIDE, CellIndex

    rng = np.random.default_rng(11)
    xyz = rng.uniform(0, 3.0, (2 * KEY_BLOCK + 123, 3))
    index = CellIndex(xyz)
    keys, sub = index._keys(xyz)
    q = (xyz[:, :2] - [index.x0, index.y0]) / index.cell
    whole = np.floor(q).astype(np.int64)
    part = np.floor((q - whole) * SUBDIVIDE).astype(np.int64)
    assert np.array_equal(keys, whole[:, 0] * index.ny + whole[:, 1])
    assert np.array_equal(sub, part[:, 0] * SUBDIVIDE + part[:, 1])


def test_the_points_inside_do_not_depend_on_the_subdivision(monkeypatch):
    import oysterflow.clip

    rng = np.random.default_rng(11)
    lattice = rng.integers(0, 2000, (200000, 2)) * 0.001  # many points on sub-cell sides
    xyz = np.c_[lattice, np.zeros(len(lattice))]
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    wavy = np.c_[np.cos(a), 0.5 * np.sin(a)] * (0.4 + 0.04 * np.sin(7 * a))[:, None] + 1.0
    polys = [shapely.Polygon(wavy), shapely.box(0.3, 0.3, 0.9, 0.6125)]
    for subdivide in (1, 4, 8, 16):
        monkeypatch.setattr(oysterflow.clip, "SUBDIVIDE", subdivide)
        index = CellIndex(xyz, cell=0.02)
        for poly in polys:
            want = np.flatnonzero(shapely.contains_xy(poly, xyz[:, 0], xyz[:, 1]))
            np.testing.assert_array_equal(np.sort(index.within(poly)), want)
            assert index.count_within(poly) == len(want)
