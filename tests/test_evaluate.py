"""Comparison with reference lines: Table 2, buffer rings, matching, the CLI."""

import numpy as np
import pyarrow.csv
import pyarrow.parquet as pq
import pyogrio.raw
import pytest
import shapely

from oysterflow import evaluate, geoparquet, synth
from oysterflow.cli import main

CRS = "EPSG:25833"


def write_lines(path, ids, lines, geometry_type="LineString", **fields):
    names = ["shell_id", *fields]
    data = [np.asarray(ids), *(np.asarray(v) for v in fields.values())]
    pyogrio.raw.write(path, shapely.to_wkb(np.asarray(lines, dtype=object)), data, names,
                      geometry_type=geometry_type, crs=CRS)


@pytest.mark.parametrize(("offset", "ring"), [(0.0, 1), (0.002, 1), (0.007, 2), (0.012, 3),
                                              (0.0174, 4), (0.0226, 5), (0.029, 6)])
def test_a_line_offset_by_a_known_distance_lands_in_its_ring(offset, ring):
    reference = synth.shell(0.3, bend=30.0, azimuth=70.0).true_line
    extracted = shapely.offset_curve(reference, offset) if offset else reference
    got = evaluate.compare([1], [extracted], [reference])
    shares = [float(got[f"ring_{k}"][0]) for k in range(1, 7)]
    expected = [0.0] * 6
    expected[ring - 1] = 1.0
    np.testing.assert_allclose(shares, expected, atol=2e-3)
    assert got["beyond"][0] == pytest.approx(0.0, abs=1e-9)


def test_beyond_the_last_ring():
    reference = shapely.LineString([(0, 0), (0.3, 0)])
    got = evaluate.compare([1], [shapely.offset_curve(reference, 0.04)], [reference])
    assert got["within_6"][0] == pytest.approx(0.0) and got["beyond"][0] == pytest.approx(1.0)


def test_buffer_table_is_length_weighted_and_split_by_convexity():
    refs = [shapely.LineString([(0, y), (length, y)]) for y, length in
            [(0, 0.1), (1, 0.3), (2, 0.2)]]
    offsets = [0.002, 0.007, 0.012]
    ext = [shapely.offset_curve(r, d) for r, d in zip(refs, offsets, strict=True)]
    per_shell = evaluate.compare([1, 2, 3], ext, refs, ["up", "down", "up"])
    table = evaluate.buffer_table(per_shell)
    share = {(g, r): s for g, r, s in zip(table["group"], table["ring"], table["share"],
                                           strict=True)}
    assert share["all", "1"] == pytest.approx(0.1 / 0.6, abs=1e-3)
    assert share["all", "2"] == pytest.approx(0.3 / 0.6, abs=1e-3)
    assert share["all", "3"] == pytest.approx(0.2 / 0.6, abs=1e-3)
    assert share["up", "1"] == pytest.approx(1 / 3, abs=1e-3)
    assert share["up", "3"] == pytest.approx(2 / 3, abs=1e-3)
    assert share["down", "2"] == pytest.approx(1.0, abs=1e-3)
    cumulative = table["cumulative"][(table["group"] == "all")]
    assert cumulative[2] == pytest.approx(1.0, abs=1e-3) and cumulative[-1] == 1.0


def test_table2_statistics():
    rng = np.random.default_rng(1)
    ref_len = rng.uniform(0.08, 0.58, 40)
    ext_len = ref_len * rng.normal(1.015, 0.02, 40)
    refs = [shapely.LineString([(0, i), (v, i)]) for i, v in enumerate(ref_len)]
    exts = [shapely.LineString([(0, i), (v, i)]) for i, v in enumerate(ext_len)]
    convexity = np.where(np.arange(40) % 2, "up", "down")
    t = evaluate.length_table(evaluate.compare(np.arange(40), exts, refs, convexity))
    assert t["group"].tolist() == ["all", "all", "down", "down", "up", "up"]
    row = (t["group"] == "all") & (t["line"] == "extracted")
    assert t["min"][row][0] == pytest.approx(ext_len.min())
    assert t["max"][row][0] == pytest.approx(ext_len.max())
    assert t["sum"][row][0] == pytest.approx(ext_len.sum())
    assert t["mean"][row][0] == pytest.approx(ext_len.mean())
    assert t["std"][row][0] == pytest.approx(ext_len.std(ddof=1))
    assert t["ratio_of_sums"][row][0] == pytest.approx(ext_len.sum() / ref_len.sum())
    up = (t["group"] == "up") & (t["line"] == "reference")
    assert t["sum"][up][0] == pytest.approx(ref_len[1::2].sum())
    assert t["n"][up][0] == 20


def test_generated_references_against_the_true_lines():
    reef = synth.reef(100, seed=2)
    per_shell = evaluate.compare(reef["shell_id"], reef["true_line"], reef["reference_line"])
    t = evaluate.length_table(per_shell)
    true_sum, ref_sum = (shapely.length(reef[k]).sum() for k in ("true_line", "reference_line"))
    assert t["ratio_of_sums"][0] == pytest.approx(true_sum / ref_sum, rel=1e-12)
    np.testing.assert_allclose(per_shell["ratio"], shapely.length(reef["true_line"])
                               / shapely.length(reef["reference_line"]))
    # Cross-check the buffer intersections against distances of dense samples.
    for i in range(0, 100, 7):
        line, ref = reef["true_line"][i], reef["reference_line"][i]
        at = shapely.line_interpolate_point(line, np.linspace(0, 1, 4001), normalized=True)
        d = shapely.distance(at, ref)
        sampled = [(d <= 0.005 * k).mean() for k in range(1, 7)]
        got = [per_shell[f"within_{k}"][i] for k in range(1, 7)]
        np.testing.assert_allclose(got, sampled, atol=2e-3)


def test_match_by_value_across_types():
    assert evaluate.match(np.array([7.0, 8.0, 1.0]), np.array([1, 7])).tolist() == [1, -1, 0]
    assert evaluate.match(np.array(["a", "b"]), np.array([], dtype=str)).tolist() == [-1, -1]


@pytest.fixture
def evaluation_inputs(tmp_path):
    reef = synth.reef(30, seed=5)
    ids = reef["shell_id"]
    lines = reef["true_line"].copy()
    lines[3] = None  # a failed shell
    status = np.where(shapely.is_missing(lines), "failed:test", "ok")
    geoparquet.write(tmp_path / "lines.parquet", {"shell_id": ids, "status": status}, lines, CRS)
    keep = np.arange(30) != 7  # shell 8 has no reference
    ref_ids = np.concatenate([ids[keep], [999]])
    ref_lines = np.concatenate([reef["reference_line"][keep], [reef["reference_line"][0]]])
    convexity = np.concatenate([reef["convexity"][keep], ["up"]])
    write_lines(tmp_path / "ref.gpkg", ref_ids, ref_lines, convexity=convexity)
    return tmp_path, reef


def test_cli_writes_every_table(evaluation_inputs, capsys):
    tmp, reef = evaluation_inputs
    out = tmp / "evaluation"
    assert main(["evaluate", str(tmp / "lines.parquet"), "--reference", str(tmp / "ref.gpkg"),
                 "--out-dir", str(out)]) == 0
    for name in ("table2", "buffers", "per_shell", "unmatched"):
        assert (out / f"{name}.csv").exists() and (out / f"{name}.parquet").exists()
    unmatched = pq.read_table(out / "unmatched.parquet").to_pydict()
    assert dict(zip(unmatched["shell_id"], unmatched["reason"], strict=True)) == {
        8: "no_reference", 4: "no_extracted_line", 999: "reference_without_shell"}
    per_shell = pyarrow.csv.read_csv(out / "per_shell.csv").to_pydict()
    assert len(per_shell["shell_id"]) == 28
    expected = dict(zip(reef["shell_id"], reef["convexity"], strict=True))
    assert all(expected[i] == c for i, c in zip(per_shell["shell_id"], per_shell["convexity"],
                                                strict=True))
    groups = set(pq.read_table(out / "table2.parquet").column("group").to_pylist())
    assert groups == {"all", "up", "down"}
    assert "all: 28 shells" in capsys.readouterr().out


def test_cli_partial_does_not_list_other_references(evaluation_inputs):
    tmp, _ = evaluation_inputs
    out = tmp / "tile"
    assert main(["evaluate", str(tmp / "lines.parquet"), "--reference", str(tmp / "ref.gpkg"),
                 "--partial", "--out-dir", str(out)]) == 0
    reasons = pq.read_table(out / "unmatched.parquet").column("reason").to_pylist()
    assert "reference_without_shell" not in reasons


@pytest.mark.parametrize("case", ["missing", "points", "duplicates", "no_id", "convexity",
                                  "crs"])
def test_cli_bad_reference_is_a_clear_error(evaluation_inputs, capsys, case):
    tmp, reef = evaluation_inputs
    ref = tmp / f"{case}.gpkg"
    extra = []
    if case == "points":
        write_lines(ref, [1, 2], shapely.points([(0, 0), (1, 1)]), geometry_type="Point")
    elif case == "duplicates":
        write_lines(ref, [1, 1, 2], reef["reference_line"][:3])
    elif case == "no_id":
        pyogrio.raw.write(ref, shapely.to_wkb(reef["reference_line"][:2]), [np.array([1, 2])],
                          ["name"], geometry_type="LineString", crs=CRS)
        extra = ["--ref-id-field", "label"]
    elif case == "crs":
        pyogrio.raw.write(ref, shapely.to_wkb(reef["reference_line"][:2]), [np.array([1, 2])],
                          ["shell_id"], geometry_type="LineString", crs="EPSG:32633")
    elif case == "convexity":
        write_lines(ref, [1, 2], reef["reference_line"][:2])
        extra = ["--convexity-field", "valve"]
    code = main(["evaluate", str(tmp / "lines.parquet"), "--reference", str(ref),
                 "--out-dir", str(tmp / "out"), *extra])
    err = capsys.readouterr().err
    assert code == 2 and "error:" in err and "Traceback" not in err
    expected = {"missing": "not found", "points": "not lines", "duplicates": "duplicate",
                "no_id": "label", "convexity": "valve", "crs": "reproject"}[case]
    assert expected in err
    assert not (tmp / "out").exists()


def test_more_rings_of_the_settings_reach_a_farther_line():
    # a line 4.2 cm off its reference: beyond 6 rings of 0.5 cm, inside the 9th
    reference = shapely.LineString([(0, 0), (0.3, 0)])
    offset = shapely.LineString([(0, 0.042), (0.3, 0.042)])
    six = evaluate.Settings()
    assert (six.ring_width, six.rings) == (0.005, 6)
    nine = evaluate.Settings(rings=9)
    per_shell = evaluate.compare([1], [offset], [reference], rings=nine.rings)
    assert [per_shell[f"ring_{k}"][0] for k in range(1, 10)] == pytest.approx(
        [0] * 8 + [1.0])
    assert evaluate.compare([1], [offset], [reference], rings=six.rings)["beyond"][0] == 1.0
    with pytest.raises(evaluate.OysterflowError, match="rings"):
        evaluate.Settings(rings=0)


def test_the_convexity_comes_from_the_first_source_that_has_it():
    ids = np.array([1, 2, 3])
    reference = {"ids": np.array([3, 1]), "attributes": {"valve": np.array(["down", "up"])}}
    lines = {"shell_id": ids}
    got = evaluate.convexity_of(ids, "valve", lines, reference)
    assert got.tolist() == ["up", "", "down"]
    own = {"shell_id": ids, "valve": np.array(["down", "down", "up"], dtype=object)}
    assert evaluate.convexity_of(ids, "valve", own, reference).tolist() == ["down", "down", "up"]
    assert evaluate.convexity_of(ids, "side", lines, reference).tolist() == ["", "", ""]
    with pytest.raises(evaluate.OysterflowError, match="'side'"):
        evaluate.convexity_of(ids, "side", lines, reference, required=True)
