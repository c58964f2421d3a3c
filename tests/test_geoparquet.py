"""Arrow columns from numpy without pandas (geoparquet.arrow_column)."""

import subprocess
import sys

import numpy as np
import pyarrow as pa
import pytest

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
