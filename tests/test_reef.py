"""``oysterflow merge``: tile tables -> shells.parquet and reef_summary.csv."""

import numpy as np
import pyarrow.csv
import pyogrio.raw
import pytest
import shapely
from conftest import length_3d

from oysterflow import geoparquet, metrics, synth, tilejob, uncertainty
from oysterflow.cli import main
from oysterflow.errors import OysterflowError

CRS = "EPSG:25833"


def arched(line_2d, arch, n=60):
    s = np.linspace(0, line_2d.length, n)
    xy = shapely.get_coordinates(shapely.line_interpolate_point(line_2d, s))
    z = 100 + arch * line_2d.length * np.sin(np.pi * s / line_2d.length)
    return shapely.LineString(np.c_[xy, z])


@pytest.fixture
def reef_tiles(tmp_path):
    reef = synth.reef(60, seed=11)
    n = len(reef["shell_id"])
    rng = np.random.default_rng(11)
    arch = np.where(np.arange(n) % 10 == 0, 0.4, rng.uniform(0, 0.05, n))
    lines = np.array([arched(t, a) for t, a in zip(reef["true_line"], arch, strict=True)],
                     dtype=object)
    status = np.full(n, "ok", dtype=object)
    status[[5, 17]] = "failed:no_points"
    lines[[5, 17]] = None
    l3 = np.array([np.nan if g is None else length_3d(g) for g in lines])
    columns = {
        "shell_id": reef["shell_id"],
        "status": status,
        "length_2d": shapely.length(reef["true_line"]),
        "length_3d": l3,
        "area": shapely.area(reef["outline"]),
        "max_width": reef["width"],
        "hinge_rule": np.where(np.arange(n) == 3, "fit", "end").astype(object),
        "distal_rule": np.full(n, "junction", dtype=object),
    }
    tile = np.array(["0_0", "0_1", "1_0"], dtype=object)[np.arange(n) % 3]
    columns["tile"] = tile
    paths = []
    for t in np.unique(tile):
        rows = np.flatnonzero(tile == t)[::-1]  # unsorted on purpose
        path = tmp_path / f"tile_{t}.parquet"
        of_tile = {k: v[rows] for k, v in columns.items()}
        # each tile job redraws its own ok outlines (oysterflow.tilejob)
        of_tile.update(tilejob.length_spread(reef["outline"][rows], status[rows]))
        of_tile["feret_length"] = metrics.feret_length(reef["outline"][rows])  # so do they
        geoparquet.write(path, of_tile, lines[rows], CRS)
        paths.append(str(path))
    outlines = tmp_path / "outlines.gpkg"
    pyogrio.raw.write(outlines, shapely.to_wkb(reef["outline"]),
                      [reef["shell_id"], reef["overlap"], reef["convexity"]],
                      ["shell_id", "overlap", "valve"], geometry_type="Polygon", crs=CRS)
    return tmp_path, paths, reef, arch, l3


def run_merge(tmp, paths, *extra):
    return main(["merge", *paths, "-o", str(tmp / "shells.parquet"), "--summary",
                 str(tmp / "reef_summary.csv"), *extra])


def test_merge_sorts_adds_metrics_and_attributes(reef_tiles, capsys):
    tmp, paths, reef, arch, l3 = reef_tiles
    assert run_merge(tmp, paths, "--outlines", str(tmp / "outlines.gpkg"),
                     "--overlap-field", "overlap", "--convexity-field", "valve") == 0
    table, geometry, crs = geoparquet.read(tmp / "shells.parquet")
    assert crs.to_epsg() == 25833
    t = table.to_pydict()
    assert t["shell_id"] == sorted(reef["shell_id"].tolist())
    assert t["convexity"] == reef["convexity"].tolist()
    assert t["overlap"] == reef["overlap"].astype(float).tolist()
    assert shapely.has_z(geometry[0])
    np.testing.assert_allclose(t["residual"], l3 - shapely.length(reef["true_line"]))
    np.testing.assert_allclose(t["azimuth"][:5], reef["azimuth"][:5], atol=1.0)
    curved = (arch > 0.2) & np.isfinite(l3)
    assert np.array(t["flag_residual"]).tolist() == curved.tolist()
    assert np.array(t["flag_curved"]).tolist() == (curved & (reef["overlap"] == 0)).tolist()
    assert np.array(t["flag_encrusted"]).tolist() == (curved & (reef["overlap"] > 0)).tolist()
    for name in ("elongation", "plunge", "rel_residual", "tile", "length_2d"):
        assert name in t
    summary = pyarrow.csv.read_csv(tmp / "reef_summary.csv").to_pydict()
    s = dict(zip(summary["quantity"], summary["value"], strict=True))
    assert s["n_outlines"] == 60 and s["n_ok"] == 58 and s["n_failed:no_points"] == 2
    assert s["n_tiles"] == 3 and s["n_hinge_rule_fit"] == 1
    assert s["sum_length_3d"] == pytest.approx(np.nansum(l3))
    assert s["n_flag_curved"] == (curved & (reef["overlap"] == 0)).sum()
    assert "58 ok" in capsys.readouterr().out


def test_merge_is_deterministic_whatever_the_tile_order(reef_tiles):
    tmp, paths, *_ = reef_tiles
    assert run_merge(tmp, paths) == 0
    first = [(tmp / name).read_bytes() for name in ("shells.parquet", "reef_summary.csv")]
    assert run_merge(tmp, paths[::-1]) == 0
    second = [(tmp / name).read_bytes() for name in ("shells.parquet", "reef_summary.csv")]
    assert first == second


def test_a_missing_tile_is_an_error_naming_the_outlines(reef_tiles, capsys):
    tmp, paths, *_ = reef_tiles
    assert run_merge(tmp, paths[:2], "--outlines", str(tmp / "outlines.gpkg")) == 2
    err = capsys.readouterr().err
    assert "20 outline(s) have no row" in err and "3, 6, 9" in err
    assert not (tmp / "shells.parquet").exists()


def test_a_shell_in_two_tiles_is_an_error(reef_tiles, capsys):
    tmp, paths, *_ = reef_tiles
    assert run_merge(tmp, [*paths, paths[0]]) == 2
    assert "more than one tile row" in capsys.readouterr().err


def test_unknown_ids_and_crs_mismatch(reef_tiles, capsys):
    tmp, paths, reef, *_ = reef_tiles
    table, geometry, _ = geoparquet.read(paths[0])
    other = tmp / "other.parquet"
    columns = {n: table.column(n).to_numpy(zero_copy_only=False) for n in table.column_names}
    columns["shell_id"] = columns["shell_id"] + 1000
    geoparquet.write(other, columns, geometry, "EPSG:32633")
    assert run_merge(tmp, [*paths, str(other)]) == 2
    assert "CRS" in capsys.readouterr().err
    geoparquet.write(other, columns, geometry, CRS)
    assert run_merge(tmp, [*paths, str(other)], "--outlines", str(tmp / "outlines.gpkg")) == 2
    assert "not in the outline file" in capsys.readouterr().err


def test_merge_adds_length_intervals_and_qa_score(reef_tiles, capsys):
    tmp, paths, reef, arch, l3 = reef_tiles
    assert run_merge(tmp, paths, "--outlines", str(tmp / "outlines.gpkg")) == 0
    t = geoparquet.read(tmp / "shells.parquet")[0].to_pydict()
    l2, ok = np.array(t["length_2d"]), np.isfinite(l3)
    for dim, length in (("2d", l2), ("3d", np.array(t["length_3d"], dtype=float))):
        lo, hi = (np.array(t[f"length_{dim}_{s}"], dtype=float) for s in ("lo", "hi"))
        assert (lo[ok] < length[ok]).all() and (length[ok] < hi[ok]).all()
        assert np.isnan(lo[~ok]).all() and np.isnan(hi[~ok]).all()  # failed: no interval
    qa = np.array(t["qa_score"], dtype=float)
    assert (qa[ok] > 0).all() and (qa[ok] < 0.2).all()
    # strongly arched shells (the relief term) are less certain than flat ones
    assert np.median(qa[ok & (arch > 0.2)]) > np.median(qa[ok & (arch < 0.1)])
    # the tiles' spreads give the intervals the whole reef's outlines redrawn at once gave
    order = np.argsort(reef["shell_id"])
    ok_sorted = np.isfinite(l3[order])
    spread = np.full(len(order), np.nan)
    spread[ok_sorted] = uncertainty.length_spread(reef["outline"][order][ok_sorted])["spread"]
    np.testing.assert_array_equal(np.array(t["length_spread"], dtype=float), spread)
    want = uncertainty.intervals(np.where(ok_sorted, l2, np.nan), t["length_3d"], spread)
    for name, values in want.items():
        np.testing.assert_array_equal(np.array(t[name], dtype=float), values)
    assert np.nanmin(spread) > 0 and np.nanmax(spread) < 0.01  # m: sub-cm for 0.5 mm
    # tables of tiles run without intervals and with them do not mix
    table, geometry, _ = geoparquet.read(paths[0])
    geoparquet.write(paths[0], {k: table.column(k) for k in table.column_names
                                if k != "length_spread"}, geometry, CRS)
    assert run_merge(tmp, paths, "--outlines", str(tmp / "outlines.gpkg")) == 2
    assert "uncertainty_draws" in capsys.readouterr().err


def _summary_values(columns):
    from oysterflow import reef

    rows = reef.summary(columns)
    return dict(zip(rows["quantity"], rows["value"], strict=True))


def test_orientation_statistics_count_complete_shells_only():
    # Complete shells point north-east (45°) and plunge 10°; the fragments point
    # south-east and plunge 60°: they must leave the mean direction and plunge alone.
    from oysterflow import metrics

    rng = np.random.default_rng(3)
    n, fragments = 30, 10
    azimuth = np.r_[45 + rng.normal(0, 5, n - fragments), np.full(fragments, 135.0)]
    plunge = np.r_[np.full(n - fragments, 10.0), np.full(fragments, 60.0)]
    complete = np.arange(n) < n - fragments
    columns = {"status": np.full(n, "ok"), "complete": complete, "azimuth": azimuth,
               "plunge": plunge, "length_2d": np.full(n, 0.3), "length_3d": np.full(n, 0.31)}
    shown = _summary_values(columns)
    mean, r, p = metrics.rayleigh(azimuth[complete])
    assert shown["azimuth_mean"] == pytest.approx(mean)
    assert shown["azimuth_resultant_length"] == pytest.approx(r)
    assert abs(shown["azimuth_mean"] - 45) < 5
    assert shown["mean_plunge"] == pytest.approx(10.0)
    # without the complete column every object counts
    del columns["complete"]
    shown = _summary_values(columns)
    assert shown["mean_plunge"] == pytest.approx((20 * 10 + 10 * 60) / 30)
    assert shown["azimuth_mean"] > 50


def test_the_library_merges_without_the_command(reef_tiles):
    from oysterflow import reef
    from oysterflow.outlines import read_features

    tmp, paths, reef_, arch, l3 = reef_tiles
    table, geometry, _ = reef.read_tiles(paths)
    settings = reef.Settings(overlap_field="overlap")
    # the ids and fields of the outline file, no geometry
    features = read_features(tmp / "outlines.gpkg", keep_fields=settings.fields,
                             geometry=False)
    assert features["geometry"] is None
    outline = (features["ids"], features["attributes"])
    # tiles run with uncertainty_draws 0 have no length_spread: no intervals
    table = table.drop_columns(["length_spread"])
    columns, lines = reef.shells_table(table, geometry, settings, *outline)
    order = np.argsort(reef_["shell_id"])
    assert np.asarray(columns["shell_id"]).tolist() == reef_["shell_id"][order].tolist()
    np.testing.assert_array_equal(columns["overlap"], reef_["overlap"][order])
    np.testing.assert_allclose(columns["feret_length"],
                               reef_["length"][order], rtol=0.1)
    assert "length_2d_lo" not in columns
    with pytest.raises(OysterflowError, match="no row"):
        reef.shells_table(table.slice(0, 50), geometry[:50], settings, *outline)
    with pytest.raises(OysterflowError, match="need the outlines"):
        reef.shells_table(table, geometry, settings)


def test_settings_refuse_a_single_draw():
    with pytest.raises(OysterflowError, match="uncertainty_draws"):
        uncertainty.Redrawing(uncertainty_draws=1)
    assert tilejob.length_spread([None], ["ok"], redrawing=uncertainty.Redrawing(
        uncertainty_draws=0)) == {}


def test_a_reef_where_every_shell_failed_runs_to_the_end(reef_tiles, capsys):
    tmp, _, reef_, _, _ = reef_tiles
    n = len(reef_["shell_id"])
    columns = {"shell_id": reef_["shell_id"], "status": np.full(n, "failed:no_points",
                                                                dtype=object),
               "length_2d": np.full(n, np.nan), "length_3d": np.full(n, np.nan),
               "area": shapely.area(reef_["outline"]), "max_width": np.full(n, np.nan),
               "tile": np.full(n, "0_0", dtype=object)}
    tile = tmp / "failed.parquet"
    geoparquet.write(tile, columns, np.full(n, None, dtype=object), CRS)
    reference = tmp / "reference.gpkg"
    pyogrio.raw.write(reference, shapely.to_wkb(reef_["reference_line"]), [reef_["shell_id"]],
                      ["shell_id"], geometry_type="LineString", crs=CRS)
    outlines = str(tmp / "outlines.gpkg")
    shells = str(tmp / "shells.parquet")
    assert run_merge(tmp, [str(tile)], "--outlines", outlines, "--overlap-field",
                     "overlap") == 0
    shown = dict(zip(*_read_csv(tmp / "reef_summary.csv"), strict=True))
    assert shown["n_ok"] == 0 and shown["n_failed:no_points"] == n
    assert shown["mean_length_3d"] is None and shown["azimuth_mean"] is None  # empty: NaN
    assert main(["evaluate", shells, "--reference", str(reference),
                 "--out-dir", str(tmp / "evaluation")]) == 0
    unmatched = pyarrow.csv.read_csv(tmp / "evaluation" / "unmatched.csv").to_pydict()
    assert unmatched["reason"] == ["no_extracted_line"] * n
    assert main(["carbonate", shells, "-o", str(tmp / "carbonate.csv")]) == 0
    carbonate = pyarrow.csv.read_csv(tmp / "carbonate.csv").to_pydict()
    assert carbonate["table"] == ["total"]  # no tile or class row without a measured shell
    assert carbonate["n_shells"][0] == 0 and carbonate["n_not_measured"][0] == n
    assert main(["plots", shells, "--out-dir", str(tmp / "plots"), "--outlines", outlines,
                 "--evaluation", str(tmp / "evaluation")]) == 0
    assert len(list((tmp / "plots").glob("*.png"))) == 10
    assert "Traceback" not in capsys.readouterr().err


def _read_csv(path):
    t = pyarrow.csv.read_csv(path).to_pydict()
    return t["quantity"], t["value"]
