"""Arrow columns from numpy without pandas (geoparquet.arrow_column)."""

import json
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import shapely

from oysterflow import geoparquet, synth
from oysterflow.geoparquet import arrow_column, arrow_table

COLUMNS = {
    "float": np.array([1.5, np.nan, -2.0]), "int": np.array([3, 1, 2]),
    "flag": np.array([True, False, True]), "text": np.array(["a", None, "c"], dtype=object),
    "unicode": np.array(["x", "yy", ""]), "mixed": np.array([1.0, None, 2.0], dtype=object),
    "none": np.array([None, None, None], dtype=object), "empty_text": np.array([], dtype=str),
    "empty": np.array([], dtype=object), "all_nan": np.full(3, np.nan),
}


@pytest.mark.parametrize("name", sorted(COLUMNS))
def test_nan_as_null_gives_the_columns_pa_array_from_pandas_gives(name):
    values = COLUMNS[name]
    expected = (pa.array(values.tolist()) if values.dtype == object
                else pa.array(values, from_pandas=True))
    got = arrow_column(values, nan_as_null=True)
    assert got.type == expected.type
    assert got.null_count == expected.null_count
    assert got.to_pylist() == expected.to_pylist() or name == "mixed"  # NaN != NaN
    if name == "float":
        assert got.to_pylist() == [1.5, None, -2.0]


def test_without_nan_as_null_nan_stays_and_empty_text_is_text():
    assert arrow_column(np.array([np.nan])).null_count == 0
    assert arrow_column(np.array([], dtype=object)).type == pa.string()
    assert arrow_table({"a": np.arange(3)}).column("a").to_pylist() == [0, 1, 2]


def test_numbers_flags_and_text_load_no_pandas():
    code = ("import sys, numpy as np; from oysterflow.geoparquet import arrow_table; "
            "arrow_table({'f': np.array([1.0, np.nan]), 'i': np.arange(2), "
            "'b': np.array([True, False]), 's': np.array(['a', None], dtype=object)}, "
            "nan_as_null=True); print('pandas' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_writer_in_parts_writes_the_table_and_metadata_of_write(tmp_path):
    s = synth.reef(7, seed=5)
    columns = {"shell_id": s["shell_id"], "note": np.array(["a", None] * 3 + ["b"], dtype=object),
               "x": np.linspace(0, 1, 7)}
    geometry = np.array(list(s["true_line"][:5]) + [None, shapely.Point(1, 2)], dtype=object)
    geoparquet.write(tmp_path / "whole.parquet", columns, geometry, crs="EPSG:25833")
    with geoparquet.Writer(tmp_path / "parts.parquet", crs="EPSG:25833") as out:
        for rows in (slice(0, 2), slice(2, 2), slice(2, 6), slice(6, 7)):
            out.write({k: v[rows] for k, v in columns.items()}, geometry[rows])
    whole, parts = (pq.read_table(tmp_path / f"{name}.parquet") for name in ("whole", "parts"))
    assert parts.equals(whole) and parts.schema.metadata == whole.schema.metadata
    geo = json.loads(parts.schema.metadata[b"geo"])["columns"]["geometry"]
    assert geo["geometry_types"] == ["LineString", "Point"]
    assert geo["bbox"] == list(shapely.total_bounds(geometry[~shapely.is_missing(geometry)]))
    assert pq.ParquetFile(tmp_path / "parts.parquet").metadata.num_row_groups == 4


def test_writer_leaves_nothing_when_its_block_fails(tmp_path):
    with pytest.raises(RuntimeError), geoparquet.Writer(tmp_path / "t.parquet") as out:
        out.write({"n": np.array([1])}, np.array([shapely.Point(0, 0)]))
        raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []


def test_a_read_without_geometry_or_crs_gives_the_same_columns(tmp_path):
    path = tmp_path / "t.parquet"
    lines = np.array([shapely.LineString([(0, 0), (1, 2)]), None], dtype=object)
    geoparquet.write(path, {"n": np.array([1, 2]), "w": np.array([0.5, -1.5])}, lines,
                     crs="EPSG:25833")
    table, geometry, crs = geoparquet.read(path)
    bare, no_geometry, no_crs = geoparquet.read(path, read_geometry=False, read_crs=False)
    assert bare.equals(table) and bare.column_names == ["n", "w"]
    assert no_geometry is None and no_crs is None
    assert crs.to_epsg() == 25833 and shapely.equals(geometry[0], lines[0]) and geometry[1] is None
    plain = tmp_path / "plain.parquet"
    pq.write_table(pa.table({"n": [1]}), plain)
    with pytest.raises(geoparquet.OysterflowError, match="not GeoParquet"):
        geoparquet.read(plain, read_geometry=False)
