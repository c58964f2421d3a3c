"""GeoParquet written by oysterflow is read as geometry by geopandas and DuckDB."""

import glob
import os

import numpy as np
import pytest
import shapely

from oysterflow import geoparquet, synth


@pytest.fixture(scope="module", params=["write", "Writer"])
def lines(tmp_path_factory, request):
    s = synth.reef(4, seed=3)
    z = [shapely.force_3d(line, 1.5) for line in s["true_line"]]
    z[2] = None  # a failed shell keeps its row without a geometry
    path = tmp_path_factory.mktemp("gp") / "shells.parquet"
    columns = {"shell_id": s["shell_id"],
               "status": np.array(["ok", "ok", "failed:no_points", "ok"])}
    geometry = np.array(z, dtype=object)
    if request.param == "write":
        geoparquet.write(path, columns, geometry, crs="EPSG:25833")
    else:  # in parts, as oysterflow centerlines writes
        with geoparquet.Writer(path, crs="EPSG:25833") as out:
            for rows in (slice(0, 3), slice(3, 4)):
                out.write({k: v[rows] for k, v in columns.items()}, geometry[rows])
    return path, s


def test_geopandas_reads_linestring_z_with_crs(lines):
    geopandas = pytest.importorskip("geopandas")
    path, s = lines
    frame = geopandas.read_parquet(path)
    assert frame.crs.to_epsg() == 25833
    assert frame.geometry.iloc[0].has_z and frame.geometry.iloc[2] is None
    assert frame.geometry.iloc[0].length == pytest.approx(s["true_line"][0].length)


def test_duckdb_spatial_reads_geometry(lines):
    duckdb = pytest.importorskip("duckdb")
    spatial = pytest.importorskip("duckdb_extension_spatial")
    path, s = lines
    ext = glob.glob(os.path.join(os.path.dirname(spatial.__file__), "extensions", "*",
                                 "spatial.duckdb_extension"))
    if not ext:
        pytest.skip("duckdb_extension_spatial ships no extension binary")
    con = duckdb.connect(config={"allow_unsigned_extensions": "true"})
    con.execute(f"LOAD '{ext[0]}'")
    rows = con.execute(f"SELECT typeof(geometry), ST_GeometryType(geometry), "
                       f"ST_Length(geometry) FROM '{path}' ORDER BY shell_id").fetchall()
    assert rows[0][0] == "GEOMETRY('EPSG:25833')"
    assert rows[0][1] == "LINESTRING"
    assert rows[0][2] == pytest.approx(s["true_line"][0].length)
    assert rows[2][1] is None


def test_columns_round_trip_with_their_types_and_nulls(tmp_path):
    columns = {
        "n": np.array([3, -1, 7], dtype=np.int64),
        "x": np.array([0.5, np.nan, 2.25]),
        "ok": np.array([True, False, True]),
        "note": np.array(["a", None, "ünï"], dtype=object),
        "raw": np.array([b"\x00\x01", b"", None], dtype=object),
    }
    geometry = np.array([shapely.Point(0, 0), None, shapely.LineString([(0, 0), (1, 1)])])
    geoparquet.write(tmp_path / "t.parquet", columns, geometry, crs="EPSG:25833")
    table, back, crs = geoparquet.read(tmp_path / "t.parquet")
    got = table.to_pydict()
    assert got["n"] == [3, -1, 7] and got["ok"] == [True, False, True]
    assert got["x"][0] == 0.5 and np.isnan(got["x"][1]) and got["x"][2] == 2.25
    assert got["note"] == ["a", None, "ünï"] and got["raw"] == [b"\x00\x01", b"", None]
    assert back[1] is None and back[2].equals(geometry[2]) and crs.to_epsg() == 25833
