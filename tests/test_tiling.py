import numpy as np
import pytest
import shapely
from conftest import write_las

from oysterflow import pointcloud, tiling
from oysterflow.errors import OysterflowError
from oysterflow.outlines import Outlines


def outlines_of(polygons, ids=None):
    n = len(polygons)
    ids = np.arange(1, n + 1) if ids is None else np.asarray(ids)
    status = np.array(["ok" if p is not None else "failed:empty_geometry" for p in polygons],
                      dtype=object)
    return Outlines(ids, np.array(polygons, dtype=object), status,
                    np.full(n, "", dtype=object), crs="EPSG:25833")


@pytest.fixture
def scattered():
    rng = np.random.default_rng(4)
    centres = rng.uniform(0, 6, (60, 2))
    polys = [shapely.Point(c).buffer(r) for c, r in zip(centres, rng.uniform(0.03, 0.3, 60),
                                                          strict=True)]
    return outlines_of(polys)


def test_each_outline_in_exactly_one_tile_holding_its_representative_point(scattered):
    t = tiling.tile_index(scattered, tile_size=1.5)
    members = np.concatenate([np.asarray(s) for s in t["shell_ids"]])
    assert sorted(members.tolist()) == list(range(1, 61))
    rep = shapely.point_on_surface(scattered.polygons)
    for row, ids in enumerate(t["shell_ids"]):
        for i in ids:
            x, y = rep[i - 1].x, rep[i - 1].y
            assert t["xmin"][row] <= x < t["xmax"][row] and t["ymin"][row] <= y < t["ymax"][row]
            assert t["assignment"][i - 1] == t["tile"][row]
    assert t["n_outlines"].sum() == 60


def test_halo_holds_every_outline_of_its_tile_and_never_exceeds_the_largest_extent(scattered):
    t = tiling.tile_index(scattered, tile_size=1.5, margin=0.05)
    extent = max(max(b[2] - b[0], b[3] - b[1]) for b in shapely.bounds(scattered.polygons))
    for row, ids in enumerate(t["shell_ids"]):
        halo = shapely.box(*tiling.halo_bounds(t, row))
        assert all(halo.contains(scattered.polygons[i - 1]) for i in ids)
        assert t["xmin"][row] - t["halo_xmin"][row] <= extent + 0.05 + 1e-9
        assert t["halo_xmax"][row] - t["xmax"][row] <= extent + 0.05 + 1e-9


def test_digest_changes_only_for_the_tile_of_a_changed_outline(scattered):
    before = tiling.tile_index(scattered, tile_size=1.5)
    polys = scattered.polygons.copy()
    polys[10] = shapely.affinity.translate(polys[10], 0.001, 0)   # a 1 mm edit
    after = tiling.tile_index(outlines_of(polys), tile_size=1.5)
    assert before["tile"].tolist() == after["tile"].tolist()
    changed = before["tile"][before["digest"] != after["digest"]].tolist()
    assert changed == [before["assignment"][10]]


def test_failed_outlines_still_belong_to_one_tile(scattered):
    polys = list(scattered.polygons) + [None]
    t = tiling.tile_index(outlines_of(polys), tile_size=1.5)
    assert 61 in t["shell_ids"][0]
    assert sum(len(s) for s in t["shell_ids"]) == 61


def test_no_usable_outline_is_an_error():
    with pytest.raises(OysterflowError, match="no outline"):
        tiling.tile_index(outlines_of([None]), tile_size=1.0)


@pytest.mark.parametrize("size", [0.5, 1.5, 4.0])
def test_router_sends_each_point_to_exactly_the_tiles_whose_halo_holds_it(scattered, size):
    t = tiling.tile_index(scattered, tile_size=size)
    rng = np.random.default_rng(1)
    xyz = np.c_[rng.uniform(-1, 7, (50000, 2)), np.zeros(50000)]
    idx, rows = tiling.TileRouter(t).route(xyz[:, 0], xyz[:, 1])
    got = set(zip(idx.tolist(), rows.tolist(), strict=True))
    want = set()
    for row in range(len(t["tile"])):
        x0, y0, x1, y1 = tiling.halo_bounds(t, row)
        hit = np.flatnonzero((xyz[:, 0] >= x0) & (xyz[:, 0] < x1)
                             & (xyz[:, 1] >= y0) & (xyz[:, 1] < y1))
        want |= {(int(i), row) for i in hit}
    assert got == want


def test_tile_points_pass_writes_each_tiles_halo_points(scattered, tmp_path):
    t = tiling.tile_index(scattered, tile_size=2.0)
    rng = np.random.default_rng(2)
    xyz = np.c_[rng.uniform(-0.5, 6.5, (40000, 2)), rng.uniform(0, 1, 40000)]
    path = write_las(tmp_path / "c.laz", xyz, "EPSG:25833")
    files, tr = pointcloud.check_cloud([path], "EPSG:25833")
    xyz = np.concatenate(list(pointcloud.iter_chunks(path)))   # as quantised in the file
    counts = tiling.write_tile_points(files, tr, t, tmp_path / "tiles", chunk_size=9000)
    for row, name in enumerate(t["tile"]):
        got = tiling.read_points(tmp_path / "tiles" / f"{name}.xyz")
        x0, y0, x1, y1 = tiling.halo_bounds(t, row)
        want = xyz[(xyz[:, 0] >= x0) & (xyz[:, 0] < x1) & (xyz[:, 1] >= y0) & (xyz[:, 1] < y1)]
        assert counts[name] == len(got) == len(want)
        np.testing.assert_array_equal(np.sort(got[:, 0]), np.sort(want[:, 0]))
    assert not list((tmp_path / "tiles").glob(".*"))


def test_tile_files_hold_the_same_points_whatever_the_workers_and_threads(scattered, tmp_path):
    t = tiling.tile_index(scattered, tile_size=2.0)
    rng = np.random.default_rng(5)
    paths = [write_las(tmp_path / f"c{k}.laz", np.c_[rng.uniform(-0.5, 6.5, (n, 2)),
                                                      rng.uniform(0, 1, n)], "EPSG:25833")
             for k, n in enumerate((30000, 11000))]
    files, tr = pointcloud.check_cloud(paths, "EPSG:25833")
    written = {}
    for workers, threads in ((1, 1), (3, 1), (1, 3)):
        out = tmp_path / f"w{workers}t{threads}"
        counts = tiling.write_tile_points(files, tr, t, out, chunk_size=7000, workers=workers,
                                          threads=threads, outlines=scattered)
        written[workers, threads] = {
            name: sorted(map(tuple, tiling.read_points(out / f"{name}.xyz"))) for name in t["tile"]}
        assert sum(counts.values()) > 0
        assert not list(out.glob(".*"))
    assert written[1, 1] == written[3, 1] == written[1, 3]


def test_reprojected_cloud_is_routed_in_the_outlines_crs(scattered, tmp_path):
    t = tiling.tile_index(scattered, tile_size=2.0)
    rng = np.random.default_rng(6)
    # the same place in WGS 84 / UTM 33N; the outlines are in ETRS89 / UTM 33N
    xyz = np.c_[rng.uniform(-0.5, 6.5, (20000, 2)) + [500000, 5300000], rng.uniform(0, 1, 20000)]
    path = write_las(tmp_path / "c.laz", xyz, "EPSG:32633")
    files, tr = pointcloud.check_cloud([path], "EPSG:25833", points_crs="transform")
    assert tr[0] is not None
    moved = tr[0](np.concatenate(list(pointcloud.iter_chunks(path))))
    shifted = tiling.tile_index(outlines_of([shapely.affinity.translate(p, 500000, 5300000)
                                             for p in scattered.polygons]), tile_size=2.0)
    counts = tiling.write_tile_points(files, tr, shifted, tmp_path / "tiles", workers=2)
    for row, name in enumerate(shifted["tile"]):
        got = tiling.read_points(tmp_path / "tiles" / f"{name}.xyz")
        x0, y0, x1, y1 = tiling.halo_bounds(shifted, row)
        want = moved[(moved[:, 0] >= x0) & (moved[:, 0] < x1)
                     & (moved[:, 1] >= y0) & (moved[:, 1] < y1)]
        assert counts[name] == len(got) == len(want)
        np.testing.assert_array_equal(np.sort(got[:, 1]), np.sort(want[:, 1]))
    assert t["tile"].size  # the unshifted index is only the fixture's


def test_failed_pass_leaves_no_tile_files(scattered, tmp_path):
    t = tiling.tile_index(scattered, tile_size=2.0)
    good = write_las(tmp_path / "a.laz", np.c_[np.ones((100, 2)), np.zeros(100)], "EPSG:25833")
    bad = tmp_path / "b.laz"
    bad.write_bytes(good.read_bytes()[:400])
    files, tr = pointcloud.check_cloud([good], "EPSG:25833")
    files.append(pointcloud.CloudFile(bad, "1.2", 0, 100, True, False, (0, 0, 0), (1, 1, 1)))
    for workers in (1, 2):
        with pytest.raises(OysterflowError, match="b.laz"):
            tiling.write_tile_points(files, tr + [None], t, tmp_path / "out", workers=workers)
        assert list((tmp_path / "out").iterdir()) == []


def test_index_round_trip(scattered, tmp_path):
    t = tiling.tile_index(scattered, tile_size=1.5)
    tiling.write_index(tmp_path / "tiles.parquet", t, "EPSG:25833")
    back, crs = tiling.read_index(tmp_path / "tiles.parquet")
    assert back["tile"].tolist() == t["tile"].tolist()
    assert [list(s) for s in back["shell_ids"]] == [list(s) for s in t["shell_ids"]]
    assert crs.to_epsg() == 25833
    with pytest.raises(OysterflowError, match="not in the tile index"):
        tiling.tile_row(back, "nope")


def test_with_outlines_every_point_inside_an_outline_reaches_its_tile_and_few_others(scattered,
                                                                                     tmp_path):
    t = tiling.tile_index(scattered, tile_size=2.0)
    rng = np.random.default_rng(3)
    xyz = np.c_[rng.uniform(-0.5, 6.5, (300000, 2)), np.zeros(300000)]
    whole, _ = tiling.TileRouter(t).route(xyz[:, 0], xyz[:, 1])
    idx, rows = tiling.TileRouter(t, scattered).route(xyz[:, 0], xyz[:, 1])
    got = set(zip(idx.tolist(), rows.tolist(), strict=True))
    row_of = {name: r for r, name in enumerate(t["tile"])}
    for i, polygon in enumerate(scattered.polygons):
        inside = np.flatnonzero(shapely.contains_xy(polygon, xyz[:, 0], xyz[:, 1]))
        row = row_of[t["assignment"][i]]
        assert {(int(p), row) for p in inside} <= got
    assert len(idx) < 0.8 * len(whole)      # the bare reef between shells is not written
    router = tiling.TileRouter(t, scattered)  # the points sent to any tile, once each
    assert np.array_equal(router.kept(xyz[:, 0], xyz[:, 1]), np.unique(idx))


def test_freehand_outlines_with_holes_and_slivers_keep_every_inside_point():
    rng = np.random.default_rng(8)
    polys = []
    for k in range(12):                      # jagged rings of 600 vertices, as drawn in a GIS
        a = np.linspace(0, 2 * np.pi, 600, endpoint=False)
        r = 0.1 + 0.03 * np.sin(7 * a) + rng.uniform(-0.004, 0.004, 600)
        ring = np.c_[r * np.cos(a), 0.4 * r * np.sin(a)] + (0.5 + (k % 4) * 1.3, 0.5 + k // 4)
        hole = shapely.Point(ring.mean(axis=0)).buffer(0.02).exterior.coords
        polys.append(shapely.Polygon(ring, [hole] if k % 2 else None))
    polys.append(shapely.Polygon([(3.0, 3.0), (4.0, 3.003), (4.0, 3.004), (3.0, 3.001)]))
    outlines = outlines_of(polys)
    t = tiling.tile_index(outlines, tile_size=1.0)
    xy = rng.uniform(0, 4.5, (400000, 2))
    idx, rows = tiling.TileRouter(t, outlines).route(xy[:, 0], xy[:, 1])
    got = set(zip(idx.tolist(), rows.tolist(), strict=True))
    row_of = {name: r for r, name in enumerate(t["tile"])}
    for i, polygon in enumerate(polys):
        inside = np.flatnonzero(shapely.intersects_xy(polygon, xy[:, 0], xy[:, 1]))
        assert len(inside)
        assert {(int(p), row_of[t["assignment"][i]]) for p in inside} <= got


def test_tile_points_cli_refuses_outlines_of_another_index(scattered, tmp_path, capsys):
    from oysterflow.cli import main
    from oysterflow.outlines import write_vector

    t = tiling.tile_index(scattered, tile_size=2.0)
    tiling.write_index(tmp_path / "tiles.parquet", t, "EPSG:25833")
    write_vector(tmp_path / "o.gpkg", scattered.polygons[:5], {"shell_id": scattered.ids[:5]},
                 crs="EPSG:25833")
    cloud = write_las(tmp_path / "c.laz", np.c_[np.ones((10, 2)), np.zeros(10)], "EPSG:25833")
    assert main(["tile-points", str(cloud), "--tiles", str(tmp_path / "tiles.parquet"),
                 "--outlines", str(tmp_path / "o.gpkg"), "--out-dir", str(tmp_path / "p")]) == 2
    assert "re-run `oysterflow tiles`" in capsys.readouterr().err


def test_a_routing_table_too_large_is_a_clear_error():
    far = outlines_of([shapely.Point(0, 0).buffer(0.1), shapely.Point(20000, 20000).buffer(0.1)])
    with pytest.raises(OysterflowError, match="too large for one routing table"):
        tiling.TileRouter(tiling.tile_index(far, tile_size=1.0))
