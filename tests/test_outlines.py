"""Reading and validating outlines: every hostile input gets a row or a clear error."""

import json
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
import shapely

from oysterflow import geoparquet, synth
from oysterflow.errors import OysterflowError
from oysterflow.outlines import (
    polygons_from_wkb,
    read_features,
    read_outlines,
    validate,
    write_vector,
)

CRS = "EPSG:25833"


def oysterflow(*args):
    return subprocess.run([sys.executable, "-m", "oysterflow", *map(str, args)],
                          capture_output=True, text=True)


@pytest.fixture
def hostile(tmp_path):
    good = synth.shell(center=(500000, 5300000)).outline
    nan = shapely.Polygon([(0, 0), (1, 0), (1, np.nan), (0, 1)])
    geoms = [
        good,
        shapely.Polygon([(0, 0), (1, 1), (1, 0), (0, 1)]),  # bow-tie
        shapely.Polygon(),
        nan,
        shapely.MultiPolygon([good, shapely.box(0, 0, 0.01, 0.01)]),
        shapely.Polygon(good.exterior, [good.centroid.buffer(0.01).exterior]),
        shapely.Polygon([(0, 0), (0.3, 0), (0, 0.001)]),  # 3-point sliver
        shapely.box(0, 0, 10, 0.001),  # sliver
        None,
    ]
    path = tmp_path / "hostile.gpkg"
    write_vector(path, np.array(geoms, dtype=object),
                 {"shell_id": np.arange(1, len(geoms) + 1)}, crs=CRS)
    return path


def test_each_hostile_outline_gets_its_documented_row(hostile):
    o = read_outlines(hostile)
    assert list(o.status) == [
        "ok", "failed:self_intersection", "failed:empty_geometry", "failed:nan_coordinates",
        "ok", "ok", "failed:too_few_vertices", "failed:sliver", "failed:empty_geometry",
    ]
    assert o.flags[4] == "multipart" and o.flags[5] == "holes"
    assert o.polygons[4].area == pytest.approx(o.polygons[0].area)
    assert len(o.polygons[5].interiors) == 0


def test_cli_writes_one_row_per_feature(hostile, tmp_path):
    out = tmp_path / "lines.parquet"
    res = oysterflow("centerlines", hostile, "-o", out)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    # the summary line is flushed before the process ends at once (QUICK_EXIT)
    assert "3/9 shells ok" in res.stderr and str(out) in res.stderr
    table, geometry, crs = geoparquet.read(out)
    assert table.column("shell_id").to_pylist() == list(range(1, 10))
    status = table.column("status").to_pylist()
    assert status[0] == status[4] == status[5] == "ok"
    assert status[1] == "failed:self_intersection"
    assert geometry[1] is None and geometry[0].geom_type == "LineString"
    assert crs.to_epsg() == 25833


def test_repaired_ring_is_flagged():
    # a ring with a small loop on its margin, touching itself at (0.2, 0.1)
    ring = [(0, 0), (0.3, 0), (0.3, 0.1), (0.2, 0.1), (0.21, 0.11), (0.19, 0.11), (0.2, 0.1),
            (0, 0.1)]
    polygons, status, flags = validate(np.array([shapely.Polygon(ring)]))
    assert status[0] == "ok" and flags[0] == "repaired"
    assert polygons[0].is_valid


@pytest.mark.parametrize("fmt", ["gpkg", "shp", "geojson", "fgb"])
def test_reads_common_formats(tmp_path, fmt):
    s = synth.reef(5, seed=1)
    path = tmp_path / f"outlines.{fmt}"
    write_vector(path, s["outline"], {"shell_id": s["shell_id"]}, crs=CRS)
    o = read_outlines(path)
    assert sorted(o.ids) == [1, 2, 3, 4, 5] and o.ok.all()  # FlatGeobuf reorders
    assert o.crs.to_epsg() == 25833


def test_reads_geoparquet(tmp_path):
    s = synth.reef(3, seed=1)
    path = tmp_path / "outlines.parquet"
    geoparquet.write(path, {"id": np.array(["a", "b", "c"])}, s["outline"], crs=CRS)
    o = read_outlines(path)
    assert list(o.ids) == ["a", "b", "c"] and o.id_field == "id"


def test_duplicate_ids_are_named_before_any_work(tmp_path):
    s = synth.reef(4, seed=2)
    path = tmp_path / "dup.gpkg"
    write_vector(path, s["outline"], {"shell_id": np.array([7, 8, 7, 9])}, crs=CRS)
    with pytest.raises(OysterflowError, match=r"duplicate 'shell_id'.*: 7"):
        read_outlines(path)
    out = tmp_path / "out.parquet"
    res = oysterflow("centerlines", path, "-o", out)
    assert res.returncode == 2 and "duplicate" in res.stderr and "Traceback" not in res.stderr
    assert not out.exists()


def test_missing_id_field(tmp_path):
    s = synth.reef(2, seed=2)
    path = tmp_path / "noid.geojson"
    write_vector(path, s["outline"], {"name": np.array(["x", "y"])}, crs=CRS)
    with pytest.raises(OysterflowError, match="none of the id fields"):
        read_outlines(path)
    with pytest.raises(OysterflowError, match="no id field 'specimen'"):
        read_outlines(path, id_field="specimen")
    assert list(read_outlines(path, id_field="name").ids) == ["x", "y"]


def test_point_layer_is_refused(tmp_path):
    path = tmp_path / "points.gpkg"
    write_vector(path, shapely.points([(0, 0), (1, 1)]), {"shell_id": np.array([1, 2])}, crs=CRS)
    with pytest.raises(OysterflowError, match="not polygons"):
        read_outlines(path)


@pytest.mark.parametrize("crs, match", [("EPSG:4326", "geographic"),
                                        ("EPSG:2227", "units")])  # California, US feet
def test_non_metric_crs_is_refused(tmp_path, crs, match):
    path = tmp_path / "lonlat.gpkg"
    write_vector(path, [shapely.box(0, 0, 0.001, 0.0005)], {"shell_id": np.array([1])}, crs=crs)
    with pytest.raises(OysterflowError, match=match):
        read_outlines(path)
    for threads in (1, 2):  # on two, the CRS is checked while the batches run
        res = oysterflow("centerlines", path, "-o", tmp_path / "x.parquet", "--threads", threads)
        assert res.returncode == 2 and "Traceback" not in res.stderr
        assert match in res.stderr  # flushed before the command's quick exit
        assert [p.name for p in tmp_path.iterdir()] == ["lonlat.gpkg"]  # nothing written


def test_many_outlines_in_a_feet_crs_are_refused_with_nothing_written(tmp_path):
    path = tmp_path / "feet.gpkg"
    shells = synth.reef(30, seed=2)["outline"]
    write_vector(path, np.repeat(shells, 100), {"shell_id": np.arange(3000)}, crs="EPSG:2227")
    res = oysterflow("centerlines", path, "-o", tmp_path / "x.parquet", "--threads", 2)
    assert res.returncode == 2 and "units" in res.stderr and "Traceback" not in res.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["feet.gpkg"]


def test_missing_file_and_layer(tmp_path):
    with pytest.raises(OysterflowError, match="not found"):
        read_outlines(tmp_path / "nope.gpkg")
    s = synth.reef(2, seed=2)
    path = tmp_path / "o.gpkg"
    write_vector(path, s["outline"], {"shell_id": s["shell_id"]}, crs=CRS)
    with pytest.raises(OysterflowError, match="layer"):
        read_outlines(path, layer="shells")


def test_geoparquet_metadata_is_1_1(tmp_path):
    s = synth.reef(3, seed=1)
    path = tmp_path / "g.parquet"
    geoparquet.write(path, {"shell_id": s["shell_id"]}, s["true_line"], crs=CRS)
    geo = json.loads(pq.read_schema(path).metadata[b"geo"])
    column = geo["columns"]["geometry"]
    assert geo["version"] == "1.1.0" and column["encoding"] == "WKB"
    assert column["geometry_types"] == ["LineString"]
    assert column["crs"]["id"] == {"authority": "EPSG", "code": 25833}
    import geopandas

    frame = geopandas.read_parquet(path)
    assert frame.crs.to_epsg() == 25833
    assert frame.geometry.length.to_numpy() == pytest.approx(shapely.length(s["true_line"]))


@pytest.mark.parametrize("fmt", ["gpkg", "parquet"])
def test_bbox_reads_only_the_outlines_it_meets(tmp_path, fmt):
    s = synth.reef(30, seed=4)
    path = tmp_path / f"outlines.{fmt}"
    if fmt == "parquet":
        geoparquet.write(path, {"shell_id": s["shell_id"]}, s["outline"], crs=CRS)
    else:
        write_vector(path, s["outline"], {"shell_id": s["shell_id"]}, crs=CRS)
    x0, y0, x1, y1 = shapely.total_bounds(s["outline"])
    box = (x0, y0, (x0 + x1) / 2, (y0 + y1) / 2)
    expected = s["shell_id"][shapely.intersects(shapely.envelope(s["outline"]),
                                                shapely.box(*box))]
    o = read_outlines(path, bbox=box)
    assert 0 < len(o) < 30
    assert sorted(o.ids) == sorted(expected)


def test_the_command_reads_and_writes_without_pandas(tmp_path):
    # pandas costs 0.3-0.5 s of each job's start-up, and the command has no use for it.
    path = tmp_path / "o.gpkg"
    outline = synth.shell(center=(500000, 5300000)).outline
    write_vector(path, np.array([outline], dtype=object), {"shell_id": np.array([1])}, crs=CRS)
    argv = ["oysterflow", "tiles", str(path), "-o", str(tmp_path / "t.parquet"), "--tile-size", "1"]
    script = ("import sys\n"
              "from oysterflow.cli import entry_point, tiles\n"
              "tiles.QUICK_EXIT = False  # return, to print what was imported\n"
              f"sys.argv = {argv!r}\n"
              "code = entry_point()\n"
              "names = {m.split('.')[0] for m in sys.modules}\n"
              "print(code, sorted(names & {'pandas', 'geopandas'}))\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.stdout.split() == ["0", "[]"], proc.stderr
    assert pq.read_metadata(tmp_path / "t.parquet").num_rows == 1


def test_the_command_table_does_not_depend_on_threads_or_batches(hostile, tmp_path):
    from oysterflow.centerline import Params, centerlines
    from oysterflow.cli.centerlines import centerline_table
    from oysterflow.outlines import read_outline_features

    shells = synth.reef(40, seed=4)
    hostile_ones = read_outlines(hostile)
    geoms = np.r_[shells["outline"], hostile_ones.polygons[:1],
                  [shapely.Polygon([(0, 0), (1, 1), (1, 0), (0, 1)]), None]]
    path = tmp_path / "mixed.gpkg"
    write_vector(path, geoms, {"shell_id": np.arange(len(geoms)),
                               "level": np.arange(len(geoms)) % 3}, crs=CRS)
    features = read_outline_features(path, keep_fields=["level"])
    assert features["wkb"]  # parsed in the batches
    one, lines, wkb = centerline_table(features, Params(), threads=1)
    assert list(wkb) == list(shapely.to_wkb(lines, flavor="iso"))
    # read and measured at once, as before the batches parsed their own features
    o = read_outlines(path, keep_fields=["level"])
    ref = centerlines(np.where(o.ok, o.polygons, None))
    assert list(one["status"][:40]) == ["ok"] * 40
    assert list(one["status"][-2:]) == ["failed:self_intersection", "failed:empty_geometry"]
    assert np.array_equal(one["length_2d"], ref["length_2d"], equal_nan=True)
    assert np.array_equal(one["level"], np.arange(len(geoms)) % 3)
    # batches of 7 give the rows of one batch, to rounding (a path's padding
    # depends on its batch), and the same rows on any number of threads
    small, small_lines, _ = centerline_table(features, Params(), threads=1, batch_size=7)
    for key in one:
        if one[key].dtype.kind == "f":
            assert np.allclose(small[key], one[key], rtol=1e-12, atol=0, equal_nan=True), key
        else:
            assert np.array_equal(small[key], one[key]), key
    for threads in (2, 3):
        parts, calls = [], []
        other, other_lines, _ = centerline_table(
            features, Params(), threads=threads, batch_size=7,
            part=lambda *rows, parts=parts: parts.append(rows),
            meanwhile=lambda calls=calls, parts=parts: calls.append(len(parts)))
        assert calls == [0]  # once, before the first part is handed over
        # the parts come in order, one per batch of 7
        assert [len(p[1]) for p in parts] == [7] * (len(geoms) // 7) + [len(geoms) % 7]
        assert np.array_equal(np.concatenate([p[0]["shell_id"] for p in parts]),
                              other["shell_id"])
        assert list(np.concatenate([p[2] for p in parts])) == list(
            shapely.to_wkb(other_lines, flavor="iso"))
        assert other.keys() == one.keys()
        for key in one:
            assert np.array_equal(other[key], small[key], equal_nan=one[key].dtype.kind == "f"), key
        assert all(a is b is None or shapely.equals_exact(a, b, 0)
                   for a, b in zip(other_lines, small_lines, strict=True))


def _wkb_cases():
    good = synth.shell(center=(500000, 5300000), n_vertices=120).outline
    ring = [(0, 0), (0.3, 0), (0.3, 0.1), (0, 0.1), (0, 0)]
    return [
        good,
        good.reverse(),
        shapely.Polygon(ring, [[(0.1, 0.02), (0.2, 0.02), (0.2, 0.05)]]),  # a hole
        shapely.MultiPolygon([good, shapely.box(0, 0, 0.01, 0.01)]),
        shapely.Polygon([(x, y, 1.0) for x, y in ring]),  # 3D
        shapely.Polygon(),
        shapely.Polygon([(0, 0), (1, 0), (1, np.nan), (0, 1)]),
        shapely.Polygon([(0, 0), (1, 0), (0, 0)]),  # 3 points: from_wkb takes it
        shapely.Point(1, 2),
        None,
    ]


@pytest.mark.parametrize("byte_order", ["little", "big"])
def test_polygons_from_wkb_equals_shapely_from_wkb(byte_order):
    cases = _wkb_cases()
    wkb = shapely.to_wkb(np.array(cases * 2, dtype=object), flavor="iso",
                         byte_order=1 if byte_order == "little" else 0)
    ours, theirs = polygons_from_wkb(wkb), shapely.from_wkb(wkb)
    assert [g is None for g in ours] == [g is None for g in theirs]
    present = ~shapely.is_missing(theirs)
    assert (shapely.get_type_id(ours[present]) == shapely.get_type_id(theirs[present])).all()
    assert (shapely.has_z(ours[present]) == shapely.has_z(theirs[present])).all()
    for a, b in zip(ours[present], theirs[present], strict=True):
        assert np.array_equal(shapely.get_coordinates(a, include_z=True),
                              shapely.get_coordinates(b, include_z=True), equal_nan=True)
        assert shapely.get_num_interior_rings(a) == shapely.get_num_interior_rings(b)


def test_an_open_ring_is_closed_as_gdal_reads_it():
    open_ring = bytes.fromhex("01" "03000000" "01000000" "03000000") + np.array(
        [0, 0, 1, 0, 1, 1], dtype="<f8").tobytes()
    polygon = polygons_from_wkb(np.array([open_ring], dtype=object))[0]
    assert polygon.equals(shapely.Polygon([(0, 0), (1, 0), (1, 1)]))
    assert polygon.area == 0.5


def test_the_command_measures_an_outline_drawn_with_an_open_ring(tmp_path):
    ring = np.asarray(synth.shell(center=(500000, 5300000)).outline.exterior.coords)
    features = [{"type": "Feature", "properties": {"shell_id": i + 1},
                 "geometry": {"type": "Polygon", "coordinates": [coords.tolist()]}}
                for i, coords in enumerate([ring, ring[:-1] + [1, 0]])]
    path = tmp_path / "open.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features,
                                "crs": {"type": "name", "properties": {
                                    "name": "urn:ogc:def:crs:EPSG::25833"}}}))
    out = tmp_path / "lines.parquet"
    result = oysterflow("centerlines", path, "--output", out)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    table = pq.read_table(out)
    assert table.column("status").to_pylist() == ["ok", "ok"]
    closed, opened = table.column("length_2d").to_pylist()
    assert opened == pytest.approx(closed, abs=1e-9)


@pytest.mark.parametrize("fmt", ["gpkg", "parquet"])
def test_reading_some_ids_gives_their_outlines_as_the_whole_read_does(hostile, tmp_path, fmt):
    # hostile outlines among good ones: each read alone is validated as in the whole file
    shells = synth.reef(12, seed=5)
    geoms = np.r_[shells["outline"], read_features(hostile)["geometry"]]
    ids = np.arange(100, 100 + len(geoms))
    path = tmp_path / f"mixed.{fmt}"
    if fmt == "parquet":
        geoparquet.write(path, {"shell_id": ids, "level": ids % 4}, geoms, crs=CRS)
    else:
        write_vector(path, geoms, {"shell_id": ids, "level": ids % 4}, crs=CRS)
    every = read_outlines(path, keep_fields=["level"])
    wanted = [every.ids[k] for k in (15, 2, 13, 18, 14)] + [999]  # 999: no such outline
    some = read_outlines(path, keep_fields=["level"], ids=np.array(wanted, dtype=float))
    rows = [k for k, v in enumerate(every.ids) if v in wanted]  # the file's order
    assert some.ids.tolist() == every.ids[rows].tolist()
    assert some.status.tolist() == every.status[rows].tolist()
    assert "failed:self_intersection" in some.status and "failed:empty_geometry" in some.status
    assert some.flags.tolist() == every.flags[rows].tolist()
    assert some.attributes["level"].tolist() == every.attributes["level"][rows].tolist()
    for a, b in zip(some.polygons, every.polygons[rows], strict=True):
        assert (a is None and b is None) or shapely.equals_exact(a, b, 0)
    assert len(read_outlines(path, ids=[])) == 0
    # the whole file's ids are checked all the same
    write_vector(tmp_path / "dup.gpkg", geoms[:3], {"shell_id": np.array([1, 2, 1])}, crs=CRS)
    with pytest.raises(OysterflowError, match="duplicate"):
        read_outlines(tmp_path / "dup.gpkg", ids=[2])


def test_ids_and_fields_without_the_geometry(hostile):
    features = read_features(hostile, keep_fields="all", geometry=False)
    assert features["geometry"] is None
    assert features["ids"].tolist() == read_outlines(hostile).ids.tolist()
    assert features["crs"].to_epsg() == 25833
