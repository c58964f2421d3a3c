import shutil

import numpy as np
import pytest
from conftest import REALDATA, patch_header, plane_points, write_las

from oysterflow import pointcloud
from oysterflow.errors import OysterflowError

CRS = "EPSG:25833"


@pytest.fixture(scope="module")
def clouds(tmp_path_factory):
    d = tmp_path_factory.mktemp("clouds")
    xyz = plane_points(30000)
    return xyz, write_las(d / "a.las", xyz, CRS), write_las(d / "a.laz", xyz, CRS)


def test_chunks_return_the_written_coordinates(clouds):
    xyz, las, laz = clouds
    for path in (las, laz):
        got = np.concatenate(list(pointcloud.iter_chunks(path, chunk_size=7000)))
        assert got.shape == xyz.shape
        np.testing.assert_allclose(got, xyz, atol=5.1e-5)  # the 0.1 mm LAS scale


def test_header_check_reads_count_version_and_compression(clouds):
    _, las, laz = clouds
    a, b = pointcloud.check_file(las), pointcloud.check_file(laz)
    assert (a.point_count, a.compressed, a.version) == (30000, False, "1.2")
    assert (b.point_count, b.compressed) == (30000, True)
    assert a.mins[0] == pytest.approx(500000, abs=1e-3)


def test_las14_and_format_7(tmp_path):
    path = write_las(tmp_path / "b.laz", plane_points(500), CRS, version="1.4", point_format=7)
    assert pointcloud.check_file(path).point_count == 500
    assert len(np.concatenate(list(pointcloud.iter_chunks(path)))) == 500


@pytest.mark.parametrize(("version", "point_format"), [("1.2", 0), ("1.4", 7)])
def test_laz_records_of_any_range_equal_laspys(tmp_path, version, point_format):
    # 120,000 points are three LAZ chunks; formats 6-10 decode only X, Y and Z.
    path = write_las(tmp_path / "c.laz", plane_points(120_000), CRS, version, point_format)
    import laspy

    full = laspy.read(path).points.array
    for start, stop in [(0, None), (49_999, 50_001), (1, 119_999), (70_000, 70_000)]:
        got = list(pointcloud.iter_records(path, 7000, start, stop))
        records = np.concatenate([r for r, _, _ in got]) if got else full[:0]
        for name in "XYZ":
            np.testing.assert_array_equal(records[name], full[name][start:stop])


def test_empty_file(tmp_path):
    (tmp_path / "e.laz").write_bytes(b"")
    with pytest.raises(OysterflowError, match="empty file"):
        pointcloud.check_file(tmp_path / "e.laz")


def test_not_a_las_file(tmp_path):
    (tmp_path / "x.las").write_text("hello, this is not a point cloud" * 20)
    with pytest.raises(OysterflowError, match="not a LAS/LAZ file"):
        pointcloud.check_file(tmp_path / "x.las")


@pytest.mark.parametrize("suffix", ["las", "laz"])
def test_truncated_file(clouds, tmp_path, suffix):
    src = clouds[1 if suffix == "las" else 2]
    path = tmp_path / f"t.{suffix}"
    path.write_bytes(src.read_bytes()[: src.stat().st_size * 2 // 3])
    with pytest.raises(OysterflowError, match=rf"t\.{suffix}: truncated"):
        pointcloud.check_file(path)


@pytest.mark.parametrize("suffix", ["las", "laz"])
def test_garbage_point_count_fails_fast(clouds, tmp_path, suffix):
    src = clouds[1 if suffix == "las" else 2]
    path = tmp_path / f"g.{suffix}"
    shutil.copy(src, path)
    patch_header(path, "<I", 107, 4_000_000_000)  # legacy point count
    with pytest.raises(OysterflowError, match="garbage point count"):
        pointcloud.check_file(path)


def test_garbage_vlr_count_fails_fast(clouds, tmp_path):
    path = tmp_path / "v.laz"
    shutil.copy(clouds[2], path)
    patch_header(path, "<I", 100, 4_000_000_000)  # number of VLRs
    with pytest.raises(OysterflowError, match="declares 4000000000 VLRs"):
        pointcloud.check_file(path)


def test_decoding_errors_name_the_file(clouds, tmp_path):
    # Without the header check, laspy/lazrs fail inside the point data.
    path = tmp_path / "d.laz"
    path.write_bytes(clouds[2].read_bytes()[:5000])
    with pytest.raises(OysterflowError, match="d.laz: cannot decode points"):
        for _ in pointcloud.iter_chunks(path):
            pass


def test_damaged_laz_chunk_names_the_file(tmp_path):
    # The chunk table is intact; 2 kB inside the second chunk are garbage.
    path = write_las(tmp_path / "e.laz", plane_points(120_000), CRS)
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 2000] = np.random.default_rng(0).bytes(2000)
    path.write_bytes(bytes(data))
    with pytest.raises(OysterflowError, match="e.laz: cannot decode points"):
        for _ in pointcloud.iter_records(path):
            pass


def test_crs_rules(tmp_path):
    assert pointcloud.crs_transform(CRS, CRS) is None
    with pytest.raises(OysterflowError, match="CRS mismatch"):
        pointcloud.crs_transform("EPSG:32633", CRS)
    with pytest.raises(OysterflowError, match="geographic"):
        pointcloud.crs_transform("EPSG:4326", CRS)
    with pytest.raises(OysterflowError, match="outlines declare no CRS"):
        pointcloud.crs_transform(CRS, None)
    assert pointcloud.crs_transform(None, CRS, "ignore") is None


def test_a_cloud_without_crs_takes_the_outlines_crs_and_says_so_once(tmp_path):
    xyz = plane_points(2000)
    paths = [write_las(tmp_path / f"{k}.laz", xyz + [k, 0, 0]) for k in range(3)]
    told = []
    files, transforms = pointcloud.check_cloud(paths, CRS, "check", report=told.append)
    assert transforms == [None, None, None] and len(files) == 3
    assert len(told) == 1 and "declares no CRS" in told[0] and "ETRS89 / UTM zone 33N" in told[0]
    for mode in ("transform", "ignore"):
        told.clear()
        assert pointcloud.check_cloud(paths, CRS, mode, report=told.append)[1] == [None] * 3
        assert len(told) == (mode == "transform")


def test_the_files_of_a_cloud_must_agree_on_their_crs(tmp_path):
    xyz = plane_points(2000)
    same = write_las(tmp_path / "a.laz", xyz, CRS)
    other = write_las(tmp_path / "b.laz", xyz, "EPSG:32633")
    bare = write_las(tmp_path / "c.laz", xyz)
    for pair in ([same, other], [same, bare]):
        for mode in ("check", "transform"):
            with pytest.raises(OysterflowError, match="disagree on their CRS") as err:
                pointcloud.check_cloud(pair, CRS, mode)
            assert str(pair[0]) in str(err.value) and str(pair[1]) in str(err.value)
        assert pointcloud.check_cloud(pair, CRS, "ignore")[1] == [None, None]
    # A declared CRS that differs from the outlines' still goes by the mode.
    with pytest.raises(OysterflowError, match="CRS mismatch"):
        pointcloud.check_cloud([other], CRS, "check")
    moved = pointcloud.check_cloud([other], CRS, "transform")[1][0]
    assert moved is not None


def test_header_crs_equals_laspys(tmp_path):
    import laspy

    for crs in (CRS, "EPSG:2992", None):
        path = write_las(tmp_path / "h.laz", plane_points(100), crs)
        with laspy.open(path) as f:
            want = f.header.parse_crs()
        got = pointcloud.read_crs(pointcloud.check_file(path))
        assert got == want


def test_feet_are_refused_or_converted_explicitly():
    # NAD83 / Oregon GIC Lambert in international feet -> the same grid in metres.
    with pytest.raises(OysterflowError, match="foot"):
        pointcloud.crs_transform("EPSG:2992", "EPSG:2991")
    to_metres = pointcloud.crs_transform("EPSG:2992", "EPSG:2991", "transform")
    xyz_ft = np.array([[1_300_000.0, 500_000.0, 1000.0]])
    got = to_metres(xyz_ft)
    # Same projection, only the unit differs: metres = feet * 0.3048.
    np.testing.assert_allclose(got[0], [1_300_000 * 0.3048, 500_000 * 0.3048, 304.8],
                               atol=1e-3)


def test_globs_and_missing_files(clouds, tmp_path):
    _, las, _ = clouds
    assert pointcloud.expand_paths(str(las.parent / "a.la?")) == sorted(
        [las, las.with_suffix(".laz")])
    with pytest.raises(OysterflowError, match="not found"):
        pointcloud.expand_paths([str(tmp_path / "nope.laz")])


@pytest.mark.skipif(not (REALDATA / "laspy-simple_with_page.copc.laz").exists(),
                    reason=f"{REALDATA} (real LAS/COPC files) is not on this machine")
def test_copc_by_bounds_equals_filtered_full_read():
    path = REALDATA / "laspy-simple_with_page.copc.laz"
    import laspy

    las = laspy.read(path)
    full = np.c_[las.x, las.y, las.z]
    bounds = (636500.0, 849500.0, 638000.0, 851500.0)
    got = pointcloud.read_copc_bounds(path, bounds)
    inside = ((full[:, 0] >= bounds[0]) & (full[:, 0] < bounds[2])
              & (full[:, 1] >= bounds[1]) & (full[:, 1] < bounds[3]))
    assert 0 < len(got) < len(full)
    np.testing.assert_allclose(np.sort(got[:, 0]), np.sort(full[inside, 0]))


def test_garbage_chunk_count_fails_fast(clouds, tmp_path):
    path = tmp_path / "c.laz"
    shutil.copy(clouds[2], path)
    raw = path.read_bytes()
    offset = int.from_bytes(raw[96:100], "little")
    table_at = int.from_bytes(raw[offset:offset + 8], "little")
    patch_header(path, "<I", table_at + 4, 3_000_000_000)   # number of chunks
    with pytest.raises(OysterflowError, match="corrupt LAZ chunk table"):
        pointcloud.check_file(path)
