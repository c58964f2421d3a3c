"""Length -> mass -> age -> carbonate production, and the reef tables."""

import numpy as np
import pyarrow.csv
import pytest
import shapely

from oysterflow import carbonate, geoparquet
from oysterflow.cli import main
from oysterflow.errors import OysterflowError

C = carbonate.Coefficients(mass_a=20000.0, mass_b=2.5, l_inf=0.8, k=0.12, t0=-0.2)


def test_mass_follows_the_allometry_with_length_in_metres():
    assert carbonate.shell_mass(0.30, C) == pytest.approx(20000 * 0.3**2.5)
    volume = carbonate.Coefficients(mass_a=1e5, mass_b=3.0, l_inf=0.8, k=0.1,
                                    relation="volume", density=2.5)
    assert carbonate.shell_mass(0.20, volume) == pytest.approx(1e5 * 0.2**3 * 2.5)


def test_age_inverts_the_von_bertalanffy_curve():
    t = np.array([0.5, 2.0, 7.0, 20.0])
    length = C.l_inf * (1 - np.exp(-C.k * (t - C.t0)))
    np.testing.assert_allclose(carbonate.age_from_length(length, C), t)
    assert np.isnan(carbonate.age_from_length([0.8, 0.9], C)).all()


def test_example_coefficients_give_about_150_g_per_shell_and_year():
    # Harzhauser et al. 2016: ~150 g carbonate per shell per year on the Stetten reef.
    rng = np.random.default_rng(0)
    length = np.clip(rng.normal(0.268, 0.085, 1121), 0.084, 0.577)  # paper, Table 2
    production = carbonate.per_shell(length)["carbonate_g_per_yr"]
    assert carbonate.EXAMPLE.example
    assert np.isfinite(production).all()
    assert np.mean(production) == pytest.approx(150, rel=0.05)


def test_reef_tables_add_up():
    rng = np.random.default_rng(3)
    length = rng.uniform(0.08, 0.58, 300)
    length[:5] = np.nan
    tile = np.where(rng.random(300) < 0.5, "t0", "t1")
    t = carbonate.reef_tables(length, tile, C, reef_area_m2=50.0, size_class=0.1,
                              age_class=2.0)
    shells = carbonate.per_shell(length, C)
    total = t["table"] == "total"
    assert t["n_shells"][total][0] == 295 and t["n_not_measured"][total][0] == 5
    assert t["mass_kg"][total][0] == pytest.approx(np.nansum(shells["mass_g"]) / 1000)
    kg_per_yr = np.nansum(shells["carbonate_g_per_yr"]) / 1000
    assert t["carbonate_kg_per_yr"][total][0] == pytest.approx(kg_per_yr)
    assert t["carbonate_g_per_yr_per_m2"][total][0] == pytest.approx(kg_per_yr * 1000 / 50)
    for table in ("tile", "size_class", "age_class"):
        rows = t["table"] == table
        assert t["n_shells"][rows].sum() == 295, table
        assert t["carbonate_kg_per_yr"][rows].sum() == pytest.approx(kg_per_yr), table
    sizes = t["table"] == "size_class"
    assert t["class"][sizes].tolist() == ["0-0.1 m", "0.1-0.2 m", "0.2-0.3 m", "0.3-0.4 m",
                                          "0.4-0.5 m", "0.5-0.6 m"]
    in_class = (length >= 0.2) & (length < 0.3)
    assert t["n_shells"][sizes][2] == in_class.sum()
    ages = t["table"] == "age_class"
    assert (np.diff(t["class_min"][ages]) > 0).all()
    assert (t["class_max"][ages] - t["class_min"][ages] == pytest.approx(2.0))


def test_bad_coefficients_are_clear_errors():
    with pytest.raises(OysterflowError, match="unknown carbonate key"):
        carbonate.coefficients_from_mapping({"alpha": 1})
    with pytest.raises(OysterflowError, match="positive"):
        carbonate.coefficients_from_mapping({"mass_b": -1})
    with pytest.raises(OysterflowError, match="relation"):
        carbonate.coefficients_from_mapping({"relation": "weight"})


@pytest.fixture
def shells(tmp_path):
    rng = np.random.default_rng(1)
    n = 40
    length = rng.uniform(0.1, 0.5, n)
    lines = np.array([shapely.LineString([(i, 0, 0), (i, v, 0.01)]) for i, v in
                      enumerate(length)], dtype=object)
    status = np.array(["ok"] * (n - 2) + ["failed:no_points"] * 2, dtype=object)
    lines[status != "ok"] = None
    columns = {"shell_id": np.arange(1, n + 1), "tile": np.where(np.arange(n) < 20, "a", "b"),
               "status": status, "length_2d": length, "length_3d": length * 1.02}
    path = tmp_path / "shells.parquet"
    geoparquet.write(path, columns, lines, "EPSG:25833")
    return path, length


def test_cli_writes_the_tables_labelled_example(shells, tmp_path, capsys):
    path, length = shells
    out = tmp_path / "carbonate.csv"
    assert main(["carbonate", str(path), "-o", str(out), "--reef-area-m2", "459",
                 "--per-shell", str(tmp_path / "per_shell.parquet")]) == 0
    t = pyarrow.csv.read_csv(out).to_pydict()
    assert set(t["table"]) == {"total", "tile", "size_class", "age_class"}
    assert all(label.startswith("EXAMPLE") for label in t["coefficients"])
    total = t["table"].index("total")
    assert t["n_shells"][total] == 38 and t["n_not_measured"][total] == 2
    expected = np.sum(carbonate.per_shell(length[:38] * 1.02)["carbonate_g_per_yr"])
    assert t["carbonate_kg_per_yr"][total] == pytest.approx(expected / 1000)
    assert t["area_m2"][total] == 459
    assert "EXAMPLE" in capsys.readouterr().out
    assert (tmp_path / "per_shell.parquet").exists()


def test_cli_takes_the_calibrate_yaml_and_options(shells, tmp_path):
    path, length = shells
    yaml_file = tmp_path / "coef.yaml"
    yaml_file.write_text("carbonate:\n  relation: mass\n  mass_a: 30000\n  mass_b: 2.2\n"
                         "  size_class: 0.1\n")
    out = tmp_path / "carbonate.csv"
    assert main(["carbonate", str(path), "-o", str(out), "--coefficients", str(yaml_file),
                 "--k", "0.2", "--length-column", "length_2d"]) == 0
    t = pyarrow.csv.read_csv(out).to_pydict()
    c = carbonate.Coefficients(mass_a=30000, mass_b=2.2, l_inf=carbonate.EXAMPLE.l_inf, k=0.2)
    total = t["table"].index("total")
    expected = np.sum(carbonate.per_shell(length[:38], c)["carbonate_g_per_yr"])
    assert t["carbonate_kg_per_yr"][total] == pytest.approx(expected / 1000)
    assert not t["coefficients"][0].startswith("EXAMPLE")
    assert "0.1-0.2 m" in t["class"]


@pytest.mark.parametrize(("text", "message"), [("carbonate: [1, 2]\n", "mapping"),
                                                ("carbonate:\n  c: 1\n", "unknown"),
                                                ("carbonate: {a: [1\n", "YAML")])
def test_cli_bad_coefficient_file(shells, tmp_path, capsys, text, message):
    path, _ = shells
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    code = main(["carbonate", str(path), "-o", str(tmp_path / "c.csv"), "--coefficients",
                 str(bad)])
    assert code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "c.csv").exists()


def test_example_values_passed_explicitly_stay_labelled(shells, tmp_path):
    path, _ = shells
    out = tmp_path / "c.csv"
    assert main(["carbonate", str(path), "-o", str(out), "--mass-a", "18000", "--mass-b", "2.5",
                 "--l-inf", "0.75", "--k", "0.1", "--t0", "0"]) == 0
    assert pyarrow.csv.read_csv(out).column("coefficients")[0].as_py().startswith("EXAMPLE")
    assert main(["carbonate", str(path), "-o", str(out), "--k", "0.11"]) == 0
    assert not pyarrow.csv.read_csv(out).column("coefficients")[0].as_py().startswith("EXAMPLE")


def test_a_reef_of_fragments_only_gives_an_empty_total_and_the_fragments_row():
    t = carbonate.reef_tables([0.2, 0.3], complete=[False, False], outline_area=[0.01, 0.02],
                              reef_area_m2=5.0)
    assert t["table"].tolist() == ["total", "fragments"]
    assert t["n_shells"].tolist() == [0, 2] and t["n_not_measured"][0] == 0
    assert t["mass_kg"][0] == 0 and t["area_m2"][1] == pytest.approx(0.03)


def test_the_workflow_config_with_null_keys_is_a_coefficient_file(shells, tmp_path):
    # config.yaml's carbonate: section leaves the coefficients null (the EXAMPLE values)
    path, length = shells
    config = tmp_path / "config.yaml"
    config.write_text("carbonate:\n  mass_a: null\n  k: null\n  size_class: 0.1\n"
                      "  reef_area_m2: null\n  length_column: length_2d\n")
    out = tmp_path / "carbonate.csv"
    assert main(["carbonate", str(path), "-o", str(out), "--coefficients", str(config)]) == 0
    t = pyarrow.csv.read_csv(out).to_pydict()
    assert all(label.startswith("EXAMPLE") for label in t["coefficients"])
    assert set(t["length_column"]) == {"length_2d"}
    sizes = [c for c, table in zip(t["class"], t["table"], strict=True) if table == "size_class"]
    assert sizes == ["0.1-0.2 m", "0.2-0.3 m", "0.3-0.4 m", "0.4-0.5 m"]
    total = t["table"].index("total")
    # the convex hull of the central lines: shells side by side, 1 m apart
    lines_hull = carbonate.reef_area(geoparquet.read(path)[1])
    assert t["area_m2"][total] == pytest.approx(lines_hull)
    assert lines_hull > 10


def test_the_library_gives_the_tables_without_the_command(shells):
    path, length = shells
    table, lines, _ = geoparquet.read(path)
    coefficients, tables = carbonate.settings_from_mapping({"mass_a": 20000, "age_class": 2})
    assert tables == carbonate.Tables(age_class=2)
    columns = carbonate.shell_columns(table, tables.length_column)
    assert np.isnan(columns["length"][-2:]).all() and columns["complete"] is None
    result = carbonate.shells_tables(columns, coefficients, tables, reef_area_m2=10.0)
    total = result["table"] == "total"
    expected = carbonate.per_shell(length[:38] * 1.02, coefficients)["mass_g"].sum() / 1000
    assert result["mass_kg"][total][0] == pytest.approx(expected)
    with pytest.raises(OysterflowError, match="size_class"):
        carbonate.Tables(size_class=0)
