"""The point-cloud commands end to end on generated reefs with a known 3D truth."""

import numpy as np
import pytest
import shapely

from oysterflow import geoparquet, tiling, uncertainty
from oysterflow.cli import main
from oysterflow.outlines import write_vector


def run_ok(*argv):
    assert main([str(a) for a in argv]) == 0, argv


def run_reef(d, tile_size, origin=(0.0, 0.0), cleaning="outlier", name="run", near=False):
    """tiles -> tile-points -> tile for every tile; returns the merged columns by shell id.

    ``near``: tile-points writes only the points near outlines (--outlines).
    """
    out = d / name
    run_ok("tiles", d / "outlines.gpkg", "--tile-size", tile_size, "--origin", *origin,
           "-o", out / "tiles.parquet")
    run_ok("tile-points", *sorted(d.glob("cloud*.laz")), "--tiles", out / "tiles.parquet",
           "--out-dir", out / "points", *(["--outlines", d / "outlines.gpkg"] if near else []))
    tiles, _ = tiling.read_index(out / "tiles.parquet")
    rows = {}
    for t in tiles["tile"]:
        run_ok("tile", t, "--tiles", out / "tiles.parquet", "--outlines", d / "outlines.gpkg",
               "--points", out / "points" / f"{t}.xyz", "--method", cleaning,
               "-o", out / "tables" / f"{t}.parquet")
        table, geometry, crs = geoparquet.read(out / "tables" / f"{t}.parquet")
        assert crs.to_epsg() == 25833
        for i, shell_id in enumerate(table.column("shell_id").to_pylist()):
            assert shell_id not in rows, "a shell appears in two tiles"
            rows[shell_id] = {c: table.column(c)[i].as_py() for c in table.column_names}
            rows[shell_id]["geometry"] = geometry[i]
    return tiles, rows


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    d = tmp_path_factory.mktemp("demo")
    run_ok("demo", "--out-dir", d, "--n-shells", 60, "--seed", 3, "--density", 20,
           "--n-files", 2)
    truth, _, _ = geoparquet.read(d / "truth.parquet")
    return d, {c: truth.column(c).to_numpy(zero_copy_only=False) for c in truth.column_names}


@pytest.mark.slow
def test_length_3d_within_one_percent_and_independent_of_the_grid(demo):
    d, truth = demo
    tiles_a, a = run_reef(d, 1.0, name="a")
    tiles_b, b = run_reef(d, 1.0, origin=(0.37, 0.61), name="b", near=True)
    ids = truth["shell_id"].tolist()
    assert sorted(a) == sorted(b) == ids                      # every shell exactly once
    assert all(r["status"] == "ok" and r["geometry"].has_z for r in a.values())
    l3 = np.array([a[i]["length_3d"] for i in ids])
    rel = np.abs(l3 - truth["length_3d_true"]) / truth["length_3d_true"]
    clean = ~truth["encrusted"]
    assert np.median(rel[clean]) <= 0.01
    # Some shells cross a tile border in one grid: their result must not change.
    outlines = {i: g for i, g in zip(ids, _outlines(d), strict=True)}
    cut = [i for i in ids if _crosses_border(outlines[i], tiles_a)
           or _crosses_border(outlines[i], tiles_b)]
    assert len(cut) >= 5
    lb = np.array([b[i]["length_3d"] for i in ids])
    np.testing.assert_allclose(lb, l3, rtol=1e-12)
    assert [a[i]["n_points"] for i in ids] == [b[i]["n_points"] for i in ids]
    # each outline's redrawing is seeded by the outline, not its tile or row: the spread
    # is the one of the whole reef's outlines redrawn at once
    spread = uncertainty.length_spread(list(outlines.values()))["spread"]
    assert [a[i]["length_spread"] for i in ids] == [b[i]["length_spread"] for i in ids] \
        == spread.tolist()
    assert 0 < np.median(spread) < 0.005  # m, for a 0.5 mm digitising error
    # the tile jobs give each outline's Feret length: its largest vertex-pair distance
    brute = [np.linalg.norm(xy[:, None] - xy[None, :], axis=2).max()
             for xy in map(shapely.get_coordinates, outlines.values())]
    np.testing.assert_allclose([a[i]["feret_length"] for i in ids], brute, rtol=1e-12)


def _outlines(d):
    from oysterflow.outlines import read_outlines

    return read_outlines(d / "outlines.gpkg").polygons


def _crosses_border(polygon, tiles):
    size = float(tiles["tile_size"][0])
    ox, oy = float(tiles["origin_x"][0]), float(tiles["origin_y"][0])
    x0, y0, x1, y1 = polygon.bounds
    return (np.floor((x0 - ox) / size) != np.floor((x1 - ox) / size)
            or np.floor((y0 - oy) / size) != np.floor((y1 - oy) / size))


@pytest.mark.slow
def test_clip_then_lift_equals_tile_and_poisson_runs(demo, tmp_path):
    d, _ = demo
    run_ok("tiles", d / "outlines.gpkg", "--tile-size", 1.0, "-o", tmp_path / "tiles.parquet")
    tiles, _ = tiling.read_index(tmp_path / "tiles.parquet")
    t = tiles["tile"][int(np.argmin(tiles["n_outlines"]))]
    common = ["--tiles", tmp_path / "tiles.parquet", "--outlines", d / "outlines.gpkg"]
    points = ["--points", *sorted(d.glob("cloud*.laz"))]        # read straight from the LAZ
    run_ok("centerlines", d / "outlines.gpkg", "-o", tmp_path / "cl.parquet")
    run_ok("clip", t, *common, *points, "--centerlines", tmp_path / "cl.parquet",
           "-o", tmp_path / "clip.parquet")
    run_ok("lift", t, *common, "--clipped", tmp_path / "clip.parquet", "--centerlines",
           tmp_path / "cl.parquet", "-o", tmp_path / "lift.parquet")
    run_ok("tile", t, *common, *points, "-o", tmp_path / "tile.parquet")
    split, g_split, _ = geoparquet.read(tmp_path / "lift.parquet")
    whole, g_whole, _ = geoparquet.read(tmp_path / "tile.parquet")
    for c in ("shell_id", "status", "n_points", "n_nodes", "n_jumps", "length_3d",
              "length_spread", "feret_length"):
        assert split.column(c).equals(whole.column(c)), c
    assert all(a.equals_exact(b, 1e-12) for a, b in zip(g_split, g_whole, strict=True))
    # the redrawing's settings are the tile job's: a larger error, a larger spread; none
    run_ok("tile", t, *common, *points, "--digitising-error", 0.003, "--uncertainty-draws", 3,
           "-o", tmp_path / "rough.parquet")
    rough = geoparquet.read(tmp_path / "rough.parquet")[0].column("length_spread").to_numpy()
    assert np.median(rough) > 2 * np.median(whole.column("length_spread").to_numpy())
    run_ok("lift", t, *common, "--clipped", tmp_path / "clip.parquet", "--centerlines",
           tmp_path / "cl.parquet", "--uncertainty-draws", 0, "-o", tmp_path / "none.parquet")
    assert "length_spread" not in geoparquet.read(tmp_path / "none.parquet")[0].column_names
    # The Poisson path, on the same tile.
    run_ok("tile", t, *common, *points, "--method", "poisson", "--poisson-depth", 7,
           "-o", tmp_path / "poisson.parquet")
    poisson, _, _ = geoparquet.read(tmp_path / "poisson.parquet")
    assert poisson.column("status").to_pylist() == ["ok"] * poisson.num_rows
    l_out = np.array(whole.column("length_3d").to_pylist())
    l_poi = np.array(poisson.column("length_3d").to_pylist())
    np.testing.assert_allclose(l_poi, l_out, rtol=0.02)


def test_bad_inputs_get_clear_messages_and_no_output(demo, tmp_path, capsys):
    d, _ = demo
    run_ok("tiles", d / "outlines.gpkg", "--tile-size", 2.0, "-o", tmp_path / "tiles.parquet")
    bad = tmp_path / "bad.laz"
    bad.write_bytes((d / "cloud_1.laz").read_bytes()[:100000])
    assert main(["tile-points", str(bad), "--tiles", str(tmp_path / "tiles.parquet"),
                 "--out-dir", str(tmp_path / "pts")]) == 2
    assert "bad.laz: truncated" in capsys.readouterr().err
    assert not (tmp_path / "pts").exists() or not list((tmp_path / "pts").iterdir())
    (tmp_path / "empty.laz").write_bytes(b"")
    assert main(["tile-points", str(tmp_path / "empty.laz"), "--tiles",
                 str(tmp_path / "tiles.parquet"), "--out-dir", str(tmp_path / "pts")]) == 2
    assert "empty file" in capsys.readouterr().err
    assert main(["tile-points", str(d / "cloud_1.laz"), "--tiles", str(tmp_path / "tiles.parquet"),
                 "--out-dir", str(tmp_path / "pts"), "--threads", "0"]) == 2
    assert "--threads must be at least 1" in capsys.readouterr().err


def test_crs_mismatch_is_refused(demo, tmp_path, capsys):
    d, _ = demo
    from oysterflow.outlines import read_outlines

    o = read_outlines(d / "outlines.gpkg")
    write_vector(tmp_path / "utm32.gpkg", o.polygons, {"shell_id": o.ids}, crs="EPSG:25832")
    run_ok("tiles", tmp_path / "utm32.gpkg", "-o", tmp_path / "tiles.parquet", "--tile-size", 1.0)
    assert main(["tile-points", str(d / "cloud_1.laz"), "--tiles", str(tmp_path / "tiles.parquet"),
                 "--out-dir", str(tmp_path / "pts")]) == 2
    assert "CRS mismatch" in capsys.readouterr().err


def test_outline_outside_the_cloud_and_a_tile_without_points(demo, tmp_path):
    d, _ = demo
    from oysterflow.outlines import read_outlines

    o = read_outlines(d / "outlines.gpkg")
    far = shapely.affinity.translate(o.polygons[0], 50.0, 0.0)   # 50 m east of the scan
    polys = np.r_[o.polygons[:5], [far]]
    write_vector(tmp_path / "o.gpkg", polys, {"shell_id": np.r_[o.ids[:5], [999]]},
                 crs="EPSG:25833")
    run_ok("tiles", tmp_path / "o.gpkg", "--tile-size", 2.0, "-o", tmp_path / "tiles.parquet")
    run_ok("tile-points", *sorted(d.glob("cloud*.laz")), "--tiles", tmp_path / "tiles.parquet",
           "--out-dir", tmp_path / "pts")
    tiles, _ = tiling.read_index(tmp_path / "tiles.parquet")
    far_tile = tiles["tile"][[999 in s for s in tiles["shell_ids"]].index(True)]
    assert tiling.read_points(tmp_path / "pts" / f"{far_tile}.xyz").shape == (0, 3)
    run_ok("tile", far_tile, "--tiles", tmp_path / "tiles.parquet", "--outlines",
           tmp_path / "o.gpkg", "--points", tmp_path / "pts" / f"{far_tile}.xyz",
           "-o", tmp_path / "far.parquet")
    table, geometry, _ = geoparquet.read(tmp_path / "far.parquet")
    assert table.column("shell_id").to_pylist() == [999]
    assert table.column("status").to_pylist() == ["failed:no_points"]
    assert table.column("n_points").to_pylist() == [0] and geometry[0] is None
    assert table.column("length_2d").to_pylist()[0] > 0     # the 2D line is still reported
