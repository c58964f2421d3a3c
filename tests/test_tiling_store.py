import numpy as np
import pytest
from conftest import plane_points, write_las
from hypothesis import given, settings
from hypothesis import strategies as st

from oysterflow import pointcloud, tiling
from oysterflow.errors import OysterflowError
from oysterflow.tiling import store


def sorted_rows(xyz):
    return xyz[np.lexsort(xyz.T[::-1])]


def las_points(paths, bounds, crs=None, mode="check"):
    return sorted_rows(tiling.load_tile_points([str(p) for p in paths], bounds, crs, mode))


@pytest.fixture(scope="module")
def cloud(tmp_path_factory):
    """Two LAZ files (several LAZ chunks each) of a 3 m x 2 m patch, and their store
    in 2 + 1 parts at 0.4 m cells."""
    d = tmp_path_factory.mktemp("cloud")
    a = plane_points(130_000, seed=1, size=2.0)
    b = plane_points(60_000, seed=2, size=2.0)
    b[:, 0] += 1.0
    # points exactly on cell edges, in laspy's coordinates
    a[:5, 0], a[:5, 1] = 500000.4, 5300000.8
    files = [write_las(d / "a.laz", a, crs="EPSG:25833"),
             write_las(d / "b.laz", b, crs="EPSG:25833")]
    parts = []
    for path, n in zip(files, (2, 1), strict=True):
        for k in range(n):
            out = d / "store" / f"{path.stem}-{k}.cells"
            store.partition(path, out, k, n, cell_size=0.4, chunk_size=40_000)
            parts.append(out)
    return files, parts


def test_parts_hold_every_point_once_cut_at_laz_chunks(cloud):
    files, parts = cloud
    heads = [store.read_part_table(p)[0] for p in parts]
    a = pointcloud.check_file(files[0])
    assert [(h["start"], h["stop"]) for h in heads[:2]] == [(0, heads[0]["stop"]),
                                                           (heads[0]["stop"], a.point_count)]
    assert heads[0]["stop"] % 50_000 == 0  # laspy's LAZ chunks hold 50,000 points
    assert sum(h["points"] for h in heads) == 190_000
    everything = store.read_bounds(parts, (-1e9, -1e9, 1e9, 1e9), "EPSG:25833")
    assert np.array_equal(sorted_rows(everything),
                          las_points(files, (-1e9, -1e9, 1e9, 1e9), "EPSG:25833"))


@settings(max_examples=25, deadline=None)
@given(x0=st.floats(-0.2, 3.0), y0=st.floats(-0.2, 2.0), w=st.floats(0.0, 2.5),
       h=st.floats(0.0, 2.5))
def test_bounds_read_from_the_store_equal_the_cloud_bit_for_bit(cloud, x0, y0, w, h):
    files, parts = cloud
    bounds = (500000 + x0, 5300000 + y0, 500000 + x0 + w, 5300000 + y0 + h)
    got = store.read_bounds(parts, bounds, "EPSG:25833")
    assert got.shape[1] == 3
    assert np.array_equal(sorted_rows(got), las_points(files, bounds, "EPSG:25833"))


def test_points_on_cell_edges_are_found_from_both_sides(cloud):
    files, parts = cloud
    for bounds in [(500000.4, 5300000.8, 500000.5, 5300000.9),
                   (500000.3, 5300000.7, 500000.4, 5300000.8)]:
        assert np.array_equal(sorted_rows(store.read_bounds(parts, bounds, "EPSG:25833")),
                              las_points(files, bounds, "EPSG:25833"))
    inside = store.read_bounds(parts, (500000.4, 5300000.8, 500000.5, 5300000.9), "EPSG:25833")
    assert ((inside[:, 0] == 500000.4) & (inside[:, 1] == 5300000.8)).sum() == 5


def test_wide_cells_and_tall_columns_fall_back_to_32_bits(tmp_path):
    xyz = plane_points(5000, seed=3, size=9.0)
    xyz[::7, 2] += 50.0  # a z span of 50 m: 500,000 steps of 0.1 mm
    path = write_las(tmp_path / "wide.las", xyz)
    out = tmp_path / "wide.cells"
    store.partition(path, out, cell_size=8.0)
    _, table = store.read_part_table(out)
    assert (table["width"] == 4).any()
    bounds = (500001.0, 5300001.0, 500008.5, 5300007.0)
    assert np.array_equal(sorted_rows(store.read_bounds([out], bounds)),
                          las_points([path], bounds))


def test_reprojected_reads_equal_the_reprojected_cloud(tmp_path):
    xyz = plane_points(20_000, seed=4, size=3.0)
    path = write_las(tmp_path / "utm32.las", xyz, crs="EPSG:25832")
    out = tmp_path / "utm32.cells"
    store.partition(path, out, cell_size=0.5)
    whole = las_points([path], (-1e9, -1e9, 1e9, 1e9), "EPSG:25833", "transform")
    x0, y0 = whole[:, :2].min(axis=0)
    bounds = (x0 + 0.7, y0 + 0.9, x0 + 2.1, y0 + 2.4)
    got = sorted_rows(store.read_bounds([out], bounds, "EPSG:25833", "transform"))
    assert len(got) > 1000
    assert np.array_equal(got, las_points([path], bounds, "EPSG:25833", "transform"))
    with pytest.raises(OysterflowError, match="CRS mismatch"):
        store.read_bounds([out], bounds, "EPSG:25833")
    # a tile's router applies after the reprojection
    import shapely
    from test_tiling import outlines_of

    outlines = outlines_of([shapely.Point(x0 + 1.4, y0 + 1.5).buffer(0.3)])
    tiles = tiling.tile_index(outlines, tile_size=3.0)
    router = tiling.router_of(tiles, 0, outlines)
    halo = tiling.halo_bounds(tiles, 0)
    near = sorted_rows(store.read_bounds([out], halo, "EPSG:25833", "transform", router))
    assert 0 < len(near) < len(las_points([path], halo, "EPSG:25833", "transform"))
    assert np.array_equal(near, sorted_rows(tiling.load_tile_points(
        [str(path)], halo, "EPSG:25833", "transform", router=router)))


def test_damaged_or_foreign_parts_are_refused(cloud, tmp_path):
    _, parts = cloud
    raw = parts[0].read_bytes()
    cut = tmp_path / "cut.cells"
    cut.write_bytes(raw[:-100])
    with pytest.raises(OysterflowError, match="truncated"):
        store.read_bounds([cut], (-1e9, -1e9, 1e9, 1e9), "EPSG:25833")
    flipped = tmp_path / "flipped.cells"
    data = bytearray(raw)
    data[-50:] = bytes(50)
    flipped.write_bytes(bytes(data))
    with pytest.raises(OysterflowError, match="damaged"):
        store.read_bounds([flipped], (-1e9, -1e9, 1e9, 1e9), "EPSG:25833")
    foreign = tmp_path / "foreign.cells"
    foreign.write_bytes(b"not a store part at all")
    with pytest.raises(OysterflowError, match="not an oysterflow point-store part"):
        store.read_part_table(foreign)


def test_part_names_split_large_files_and_refuse_twins():
    from types import SimpleNamespace as F

    names = store.part_names([F(path="x/scan.laz", point_count=45), F(path="y.las",
                                                                      point_count=3)], 20)
    assert list(names) == ["scan-0", "scan-1", "scan-2", "y-0"]
    assert names["scan-2"][1:] == (2, 3)
    with pytest.raises(OysterflowError, match="named scan"):
        store.part_names([F(path="a/scan.laz", point_count=1), F(path="b/scan.laz",
                                                                 point_count=1)])


def test_partition_command_writes_a_part_and_the_tile_reads_it(cloud, tmp_path):
    from oysterflow.cli import main

    files, _ = cloud
    out = tmp_path / "b-0.cells"
    assert main(["partition", str(files[1]), "-o", str(out), "--cell-size", "0.3"]) == 0
    bounds = (500001.2, 5300000.3, 500002.0, 5300001.1)
    assert np.array_equal(sorted_rows(tiling.load_tile_points([out], bounds, "EPSG:25833")),
                          las_points([files[1]], bounds, "EPSG:25833"))
    assert main(["partition", str(files[1]), "-o", str(out), "--part", "3",
                 "--parts", "2"]) == 2


def test_a_tile_reads_only_its_points_near_outlines_the_same_from_store_and_cloud(cloud):
    import shapely
    from test_tiling import outlines_of

    files, parts = cloud
    discs = [shapely.Point(500000.0 + x, 5300000.0 + y).buffer(r)
             for x, y, r in [(0.5, 0.5, 0.2), (1.3, 1.1, 0.35), (2.4, 0.6, 0.15)]]
    outlines = outlines_of(discs)
    tiles = tiling.tile_index(outlines, tile_size=1.5)
    for row in range(len(tiles["tile"])):
        router = tiling.router_of(tiles, row, outlines)
        halo = tiling.halo_bounds(tiles, row)
        got = sorted_rows(store.read_bounds(parts, halo, "EPSG:25833", router=router))
        assert np.array_equal(got, sorted_rows(tiling.load_tile_points(
            [str(p) for p in files], halo, "EPSG:25833", router=router)))
        whole = las_points(files, halo, "EPSG:25833")
        assert 0 < len(got) < len(whole)
        for i in tiles["shell_ids"][row]:  # every point inside an outline of the tile is kept
            disc = discs[i - 1]
            inside = whole[shapely.contains_xy(disc, whole[:, 0], whole[:, 1])]
            assert len(inside) and len(np.intersect1d(
                inside.view([("", float)] * 3), got.view([("", float)] * 3))) == len(inside)


def test_a_tile_keeps_the_bed_ring_of_its_outlines_when_given_its_width(cloud):
    import shapely
    from test_tiling import outlines_of

    from oysterflow.orientation import bed_ring

    files, parts = cloud
    # a crescent: its concavity is bed too, far from the outline's boundary
    disc = shapely.Point(500001.3, 5300001.1).buffer(0.4)
    crescent = disc.difference(shapely.Point(500001.5, 5300001.1).buffer(0.35))
    outlines = outlines_of([crescent])
    tiles = tiling.tile_index(outlines, tile_size=3.0)
    halo = tiling.halo_bounds(tiles, 0)
    whole = las_points(files, halo, "EPSG:25833")
    ring = shapely.difference(bed_ring([crescent], 0.05)[0], crescent)
    in_ring = np.ascontiguousarray(whole[shapely.contains_xy(ring, whole[:, 0], whole[:, 1])])
    assert len(in_ring) > 100

    def kept(margin):
        router = tiling.router_of(tiles, 0, outlines, margin)
        got = np.ascontiguousarray(store.read_bounds(parts, halo, "EPSG:25833", router=router))
        both = np.intersect1d(in_ring.view([("", float)] * 3), got.view([("", float)] * 3))
        return len(both) / len(in_ring)

    assert kept(0.05) == 1.0
    assert kept(0.0) < 0.5  # the cells near the outline alone miss most of the ring


def test_the_cloud_density_is_the_same_from_the_store_and_from_the_cloud(cloud, tmp_path):
    files, parts = cloud
    from_files = tiling.cloud_density([str(p) for p in files], "EPSG:25833")
    # file a: 130,000 points over its header's 2 m x 2 m extent, the densest
    assert from_files == pytest.approx(130_000 / 4.0, rel=1e-3)
    assert tiling.cloud_density([str(p) for p in parts], "EPSG:25833") == from_files
    assert tiling.cloud_density([str(p) for p in parts[2:]], "EPSG:25833") == pytest.approx(
        60_000 / 4.0, rel=1e-3)  # the parts of b name only b
    assert tiling.cloud_density([str(files[0])], "EPSG:4326", "transform") is None


@settings(max_examples=40, deadline=None)
@given(base_x=st.integers(-3_000_000, 3_000_000), base_y=st.integers(-3_000_000, 3_000_000),
       span=st.one_of(st.integers(1, 20_000), st.integers(65_536, 3_000_000)),
       seed=st.integers(0, 2**16))
def test_routing_a_cell_by_its_offsets_equals_routing_every_point(base_x, base_y, span, seed):
    import shapely
    from test_tiling import outlines_of

    rng = np.random.default_rng(seed)
    scales, offsets = (1e-4, 1e-4), (500000.0, 5300000.0)
    columns = [rng.integers(0, span + 1, 5000).astype(np.uint16 if span < 65536 else np.uint32)
               for _ in range(2)]
    x = columns[0] + float(base_x)
    y = columns[1] + float(base_y)
    cx, cy = 500000.0 + base_x * 1e-4, 5300000.0 + base_y * 1e-4
    outlines = outlines_of([shapely.Point(cx + 0.3, cy + 0.2).buffer(0.25),
                            shapely.Point(cx + 1.5, cy + 1.1).buffer(0.4)])
    router = tiling.router_of(tiling.tile_index(outlines, tile_size=1.0), 0, outlines)
    want = router.kept(x, y, scales, offsets)
    got = router.kept_offsets(columns, (float(base_x), float(base_y)),
                              [int(c.max()) for c in columns], scales, offsets)
    assert np.array_equal(np.arange(len(x)) if got is None else got, want)


def test_a_part_of_the_old_format_asks_for_a_new_partition(cloud, tmp_path):
    _, parts = cloud
    old = tmp_path / "old.cells"
    old.write_bytes(b"OYSTCEL1" + parts[0].read_bytes()[8:])
    with pytest.raises(OysterflowError, match="another format.*partition again"):
        store.read_bounds([old], (-1e9, -1e9, 1e9, 1e9), "EPSG:25833")


def test_a_changed_byte_inside_a_block_is_found(cloud, tmp_path):
    _, parts = cloud
    _, table = store.read_part_table(parts[0])
    data = bytearray(parts[0].read_bytes())
    at = int(table["offset"][len(table) // 2]) + 3
    data[at] ^= 0x10  # one coordinate off by a few steps: only the checksum tells
    changed = tmp_path / "changed.cells"
    changed.write_bytes(bytes(data))
    with pytest.raises(OysterflowError, match="damaged point-store block"):
        store.read_bounds([changed], (-1e9, -1e9, 1e9, 1e9), "EPSG:25833")
    # a table whose largest x offset is too small for its block
    import shapely
    from test_tiling import outlines_of

    head = 16 + int(np.frombuffer(bytes(data[8:16]), dtype="<u8")[0])  # magic, size, header
    table = np.frombuffer(bytes(data[head:head + table.nbytes]), dtype=store.CELL_TABLE).copy()
    table["top"][:, 0] = 0
    data = bytearray(parts[0].read_bytes())
    data[head:head + table.nbytes] = table.tobytes()
    changed.write_bytes(bytes(data))
    outlines = outlines_of([shapely.Point(500001.0, 5300001.0).buffer(0.4)])
    tiles = tiling.tile_index(outlines, tile_size=3.0)
    router = tiling.router_of(tiles, 0, outlines)
    with pytest.raises(OysterflowError, match="damaged point-store cell table"):
        store.read_bounds([changed], tiling.halo_bounds(tiles, 0), "EPSG:25833", router=router)


def test_the_workflow_reruns_the_partition_when_the_store_format_changes():
    # the partition rule's params carry the format, so a new one re-runs it
    from pathlib import Path

    common = (Path(__file__).parents[1] / "workflow/rules/common.smk").read_text()
    assert f'STORE_FORMAT = "{store.MAGIC.decode()}"' in common
