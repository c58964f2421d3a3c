"""Fragments kept apart: a reef with a known mix of complete shells and fragments
through merge, carbonate and evaluate."""

import numpy as np
import pyarrow.csv
import pyogrio.raw
import pytest
import shapely

from oysterflow import carbonate, geoparquet, metrics, synth
from oysterflow.cli import main

CRS = "EPSG:25833"


def draped(line_2d, n=40):
    s = np.linspace(0, line_2d.length, n)
    xy = shapely.get_coordinates(shapely.line_interpolate_point(line_2d, s))
    return shapely.LineString(np.c_[xy, 100 + 0.02 * np.sin(np.pi * s / line_2d.length)])


@pytest.fixture(scope="module")
def mixed_reef(tmp_path_factory):
    """40 objects, a third of them fragments; two complete shells failed to lift."""
    tmp = tmp_path_factory.mktemp("fragments")
    reef = synth.reef(40, seed=5, fragment_share=0.35)
    complete = reef["complete"]
    n = len(complete)
    assert 8 <= (~complete).sum() <= 20  # the mix the test relies on
    lines = np.array([draped(t) for t in reef["true_line"]], dtype=object)
    status = np.full(n, "ok", dtype=object)
    failed = np.flatnonzero(complete)[[2, 7]]
    status[failed] = "failed:no_points"
    lines[failed] = None
    l3 = np.array([np.nan if g is None else shapely.length(shapely.force_2d(g)) * 1.01
                   for g in lines])
    columns = {"shell_id": reef["shell_id"], "status": status,
               "length_2d": shapely.length(reef["true_line"]), "length_3d": l3,
               "area": shapely.area(reef["outline"]), "max_width": reef["width"],
               "tile": np.full(n, "0_0", dtype=object),
               "feret_length": metrics.feret_length(reef["outline"])}  # as a tile job
    geoparquet.write(tmp / "tile.parquet", columns, lines, CRS)
    label = np.where(complete, "complete", "Fragment").astype(object)
    pyogrio.raw.write(tmp / "outlines.gpkg", shapely.to_wkb(reef["outline"]),
                      [reef["shell_id"], label], ["shell_id", "kind"],
                      geometry_type="Polygon", crs=CRS)
    pyogrio.raw.write(tmp / "reference.gpkg", shapely.to_wkb(reef["true_line"]),
                      [reef["shell_id"]], ["shell_id"], geometry_type="LineString", crs=CRS)
    assert main(["merge", str(tmp / "tile.parquet"), "-o", str(tmp / "shells.parquet"),
                 "--summary", str(tmp / "summary.csv"), "--outlines",
                 str(tmp / "outlines.gpkg"), "--complete-field", "kind"]) == 0
    return tmp, reef, columns, failed


def _summary(path):
    s = pyarrow.csv.read_csv(path).to_pydict()
    return dict(zip(s["quantity"], s["value"], strict=True))


def test_merge_keeps_every_row_and_counts_fragments_apart(mixed_reef):
    tmp, reef, columns, failed = mixed_reef
    complete = reef["complete"]
    table, _, _ = geoparquet.read(tmp / "shells.parquet")
    t = table.to_pydict()
    assert t["shell_id"] == reef["shell_id"].tolist()        # every object, once
    assert t["complete"] == complete.tolist()
    assert np.isfinite(np.array(t["length_2d"])[~complete]).all()  # fragments measured
    feret = np.array(t["feret_length"])
    brute = [np.linalg.norm(xy[:, None] - xy[None, :], axis=2).max()   # every vertex pair
             for xy in map(shapely.get_coordinates, reef["outline"])]
    np.testing.assert_allclose(feret, brute)
    s = _summary(tmp / "summary.csv")
    assert s["n_outlines"] == 40 and s["n_complete"] == complete.sum()
    assert s["n_fragments"] == (~complete).sum()
    l2 = columns["length_2d"]
    assert s["n_length_2d"] == complete.sum()
    assert s["mean_length_2d"] == pytest.approx(l2[complete].mean())
    measured = complete & np.isfinite(columns["length_3d"])
    assert s["n_length_3d"] == measured.sum() == complete.sum() - 2
    assert s["median_length_3d"] == pytest.approx(np.median(columns["length_3d"][measured]))
    assert s["sum_area_fragments"] == pytest.approx(columns["area"][~complete].sum())
    assert s["mean_length_2d"] != pytest.approx(l2.mean())   # fragments would shift it
    assert s["mean_feret_length"] == pytest.approx(feret[complete].mean())


def test_carbonate_tables_count_fragments_apart_with_their_area(mixed_reef):
    tmp, reef, columns, failed = mixed_reef
    complete = reef["complete"]
    assert main(["carbonate", str(tmp / "shells.parquet"), "-o", str(tmp / "carbonate.csv"),
                 "--reef-area-m2", "10", "--per-shell", str(tmp / "per_shell.csv")]) == 0
    c = pyarrow.csv.read_csv(tmp / "carbonate.csv").to_pydict()
    table, n = np.array(c["table"]), np.array(c["n_shells"])
    ok = complete & (columns["status"] == "ok")
    assert n[table == "total"][0] == ok.sum()
    assert c["n_not_measured"][c["table"].index("total")] == 2
    assert n[table == "size_class"].sum() == n[table == "age_class"].sum() == ok.sum()
    frag = c["table"].index("fragments")
    assert n[frag] == (~complete).sum()
    assert c["area_m2"][frag] == pytest.approx(columns["area"][~complete].sum())
    assert "counted apart" in c["note"][frag]
    expected = carbonate.per_shell(columns["length_3d"][ok])["carbonate_g_per_yr"].sum() / 1e3
    assert c["carbonate_kg_per_yr"][c["table"].index("total")] == pytest.approx(expected)
    per = pyarrow.csv.read_csv(tmp / "per_shell.csv").to_pydict()
    assert len(per["shell_id"]) == 40
    assert all(m is None for m, k in zip(per["mass_g"], complete, strict=True) if not k)


def test_table2_leaves_fragments_out(mixed_reef):
    tmp, reef, columns, failed = mixed_reef
    complete = reef["complete"]
    assert main(["evaluate", str(tmp / "shells.parquet"), "--reference",
                 str(tmp / "reference.gpkg"), "--out-dir", str(tmp / "evaluation")]) == 0
    t2 = pyarrow.csv.read_csv(tmp / "evaluation" / "table2.csv").to_pydict()
    assert t2["n"][0] == complete.sum() - 2
    un = pyarrow.csv.read_csv(tmp / "evaluation" / "unmatched.csv").to_pydict()
    reasons = dict(zip(*np.unique(un["reason"], return_counts=True), strict=True))
    assert reasons == {"fragment": (~complete).sum(), "no_extracted_line": 2}
    listed = sorted(i for i, r in zip(un["shell_id"], un["reason"], strict=True)
                    if r == "fragment")
    assert listed == reef["shell_id"][~complete].tolist()


def test_a_bad_complete_value_is_an_error(tmp_path, capsys):
    reef = synth.reef(4, seed=1)
    pyogrio.raw.write(tmp_path / "o.gpkg", shapely.to_wkb(reef["outline"]),
                      [reef["shell_id"], np.array(["yes", "no", "maybe", "yes"], dtype=object)],
                      ["shell_id", "kind"], geometry_type="Polygon", crs=CRS)
    columns = {"shell_id": reef["shell_id"], "status": np.full(4, "ok", dtype=object),
               "length_2d": shapely.length(reef["true_line"])}
    geoparquet.write(tmp_path / "t.parquet", columns, reef["true_line"], CRS)
    assert main(["merge", str(tmp_path / "t.parquet"), "-o", str(tmp_path / "s.parquet"),
                 "--summary", str(tmp_path / "s.csv"), "--outlines", str(tmp_path / "o.gpkg"),
                 "--complete-field", "kind"]) == 2
    assert "maybe" in capsys.readouterr().err
    assert not (tmp_path / "s.parquet").exists()
