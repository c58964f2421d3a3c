"""Figures: they draw what the data say, and the CLI writes every PNG."""

import numpy as np
import pytest
import shapely

from oysterflow import evaluate, geoparquet, metrics, plots, synth
from oysterflow.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


def bar_heights(ax):
    return np.array([p.get_height() for p in ax.patches])


def test_size_frequency_counts_the_shells():
    length = np.random.default_rng(0).uniform(0.08, 0.58, 400)
    fig = plots.size_frequency(length, bin_width=0.05)
    ax = fig.axes[0]
    expected, _ = np.histogram(length * 100, bins=np.arange(0, 60.1, 5))
    np.testing.assert_array_equal(bar_heights(ax), expected)
    assert ax.get_xlabel() == "Central line length (cm)"
    assert "n=400" in ax.get_legend().get_texts()[0].get_text()


def test_rose_counts_and_rayleigh_text():
    rng = np.random.default_rng(1)
    azimuth = rng.normal(120, 20, 250) % 360
    fig = plots.azimuth_rose(azimuth, bin_width=30)
    ax = fig.axes[0]
    expected, _ = np.histogram(azimuth, bins=np.arange(0, 361, 30))
    np.testing.assert_array_equal(bar_heights(ax), expected)
    text = " ".join(t.get_text() for t in fig.texts)
    mean, r, _ = metrics.rayleigh(azimuth)
    assert f"mean {mean:.0f}°" in text and f"R = {r:.2f}" in text and "p < 0.001" in text


def test_buffer_bars_show_the_ring_shares():
    ref = [shapely.LineString([(0, i), (0.3, i)]) for i in range(3)]
    ext = [shapely.offset_curve(r, d) for r, d in zip(ref, [0.002, 0.007, 0.012], strict=True)]
    table = evaluate.buffer_table(evaluate.compare([1, 2, 3], ext, ref, ["up", "up", "down"]))
    fig = plots.buffer_accuracy(table)
    heights = bar_heights(fig.axes[0])
    # groups all, down, up; 7 bars each (6 rings + beyond)
    assert len(heights) == 21
    np.testing.assert_allclose(heights[:3], [100 / 3] * 3, atol=0.2)
    np.testing.assert_allclose(heights[7:14], [0, 0, 100, 0, 0, 0, 0], atol=0.2)


def shells_table(n=40, seed=0):
    reef = synth.reef(n, seed=seed)
    rng = np.random.default_rng(seed)
    l2 = shapely.length(reef["true_line"])
    rel = np.where(np.arange(n) < 3, 0.3, rng.uniform(0, 0.08, n))
    status = np.full(n, "ok", dtype=object)
    status[5] = "failed:no_points"
    lines = reef["true_line"].copy()
    lines[5] = None
    hinge = np.full(n, "end", dtype=object)
    hinge[7] = "fit"
    shells = {"shell_id": reef["shell_id"], "status": status, "length_2d": l2,
              "length_3d": l2 * (1 + rel), "area": shapely.area(reef["outline"]),
              "max_width": reef["width"], "hinge_rule": hinge,
              "distal_rule": np.full(n, "junction", dtype=object),
              "overlap": reef["overlap"].astype(float)}
    shells.update(metrics.shell_metrics(l2, shells["length_3d"], reef["width"], lines,
                                        shells["overlap"]))
    shells["geometry"] = lines
    shells["feret_length"] = metrics.feret_length(reef["outline"])
    shells["yaw_to_bed"] = (shells["azimuth"] + rng.normal(0, 5, n)) % 360
    for key in ("length_3d", "residual", "rel_residual"):
        shells[key][5] = np.nan
    return shells, reef


def test_suspicious_puts_flagged_then_fit_ends_then_failed_first():
    shells, _ = shells_table()
    order, reasons = plots.suspicious(shells, 6)
    assert sorted(order[:3].tolist()) == [0, 1, 2]
    assert order[3] == 7 and reasons[3] == "hinge end by fit"
    assert order[4] == 5 and reasons[4] == "failed:no_points"
    assert reasons[0] == "rel. residual 30%"


def test_gallery_has_24_panels_with_numbers():
    shells, reef = shells_table()
    fig = plots.qa_gallery(shells, reef["outline"])
    assert len(fig.axes) == 24
    assert fig.axes[0].get_xlabel().startswith("2D ")
    assert "cm" in fig.axes[0].get_xlabel()


@pytest.mark.slow
def test_cli_writes_every_png(tmp_path, capsys):
    shells, reef = shells_table()
    columns = {k: v for k, v in shells.items() if k != "geometry"}
    columns["tile"] = np.where(np.arange(40) < 20, "a", "b")
    geoparquet.write(tmp_path / "shells.parquet", columns, shells["geometry"], "EPSG:25833")
    import pyogrio.raw

    pyogrio.raw.write(tmp_path / "outlines.gpkg", shapely.to_wkb(reef["outline"]),
                      [reef["shell_id"]], ["shell_id"], geometry_type="Polygon",
                      crs="EPSG:25833")
    per_shell = evaluate.compare(reef["shell_id"], reef["true_line"], reef["reference_line"])
    evaluate.write_tables(tmp_path / "evaluation" / "buffers", evaluate.buffer_table(per_shell))
    out = tmp_path / "plots"
    assert main(["plots", str(tmp_path / "shells.parquet"), "--out-dir", str(out),
                 "--outlines", str(tmp_path / "outlines.gpkg"),
                 "--evaluation", str(tmp_path / "evaluation")]) == 0
    names = {p.stem for p in out.glob("*.png")}
    assert names == {"size_frequency", "length_2d_3d", "residual_histogram", "residual_vs_area",
                     "azimuth_rose", "reef_map", "qa_gallery", "buffer_accuracy", "feret_length",
                     "yaw_rose"}
    for path in out.glob("*.png"):
        data = path.read_bytes()
        assert data.startswith(PNG) and len(data) > 20_000, path.name
    assert not list(out.glob(".*tmp*"))


def test_cli_without_3d_lengths_still_draws(tmp_path):
    shells, _ = shells_table(20, seed=2)
    columns = {"shell_id": shells["shell_id"], "status": shells["status"],
               "length_2d": shells["length_2d"]}
    geoparquet.write(tmp_path / "lines.parquet", columns, shells["geometry"], "EPSG:25833")
    assert main(["plots", str(tmp_path / "lines.parquet"), "--out-dir",
                 str(tmp_path / "p")]) == 0
    assert (tmp_path / "p" / "length_2d_3d.png").exists()


def test_cli_missing_evaluation_is_a_clear_error(tmp_path, capsys):
    shells, _ = shells_table(20, seed=2)
    columns = {k: v for k, v in shells.items() if k != "geometry"}
    geoparquet.write(tmp_path / "s.parquet", columns, shells["geometry"], "EPSG:25833")
    assert main(["plots", str(tmp_path / "s.parquet"), "--out-dir", str(tmp_path / "p"),
                 "--evaluation", str(tmp_path / "nowhere")]) == 2
    assert "oysterflow evaluate" in capsys.readouterr().err


@pytest.mark.parametrize("empty", [np.array([]), np.array([np.nan, np.nan])])
def test_empty_inputs_draw_a_message_not_a_traceback(empty):
    for fig in (plots.size_frequency(empty), plots.azimuth_rose(empty),
                plots.residual_histogram(empty)):
        assert fig.axes


def test_feret_figure_plots_complete_shells_against_their_caliper_length():
    shells = {"feret_length": np.array([0.20, 0.30, 0.25, 0.10]),
              "length_2d": np.array([0.21, 0.36, 0.25, 0.30]),
              "length_3d": np.array([0.22, 0.39, np.nan, 0.31]),
              "complete": np.array([True, True, True, False])}
    fig = plots.feret_length(shells)
    ax = fig.axes[0]
    offsets = [c.get_offsets() for c in ax.collections]
    np.testing.assert_allclose(offsets[0], [[20, 21], [30, 36], [25, 25]])  # 2D, fragment out
    np.testing.assert_allclose(offsets[1], [[20, 22], [30, 39]])
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "n=3, median ratio 1.050" in labels[1] and "n=2" in labels[2]


def test_yaw_rose_counts_both_roses():
    rng = np.random.default_rng(4)
    azimuth = rng.normal(60, 15, 200) % 360
    yaw = (azimuth + rng.normal(8, 3, 200)) % 360
    yaw[:10] = np.nan
    fig = plots.yaw_rose(azimuth, yaw, bin_width=30)
    left, right = fig.axes
    for ax, angles in ((left, azimuth), (right, yaw[10:])):
        expected, _ = np.histogram(angles, bins=np.arange(0, 361, 30))
        np.testing.assert_array_equal(bar_heights(ax), expected)
        mean, r, _ = metrics.rayleigh(angles)
        assert f"n = {len(angles)}" in ax.get_title() and f"mean {mean:.0f}°" in ax.get_title()


def test_the_gallery_ranks_unflagged_shells_by_qa_score():
    s = {"status": np.array(["ok"] * 4), "rel_residual": np.array([0.01, 0.09, 0.02, 0.3]),
         "flag_residual": np.array([False, False, False, True]),
         "qa_score": np.array([0.05, 0.01, 0.02, 0.01])}
    order, reasons = plots.suspicious(s, 4)
    assert order.tolist() == [3, 0, 2, 1]           # flagged first, then by qa_score
    assert reasons[1] == "length ±5.0%"
    del s["qa_score"]
    assert plots.suspicious(s, 4)[0].tolist() == [3, 1, 2, 0]


def test_the_threshold_line_and_legends_follow_the_settings():
    shells, _ = shells_table()
    ax = plots.length_2d_3d(shells, threshold=0.15).axes[0]
    line = next(ln for ln in ax.get_lines() if "flag threshold" in ln.get_label())
    assert line.get_label() == "+15% (flag threshold)"
    x, y = line.get_data()
    np.testing.assert_allclose(y[1] / x[1], 1.15)
    shells["overlap"][:] = np.nan  # overlap unknown: the flagged shells are "residual"
    shells.update(metrics.flags(shells["rel_residual"], shells["overlap"], 0.15))
    labels = plots.residual_vs_area(shells, threshold=0.15).axes[0].get_legend_handles_labels()[1]
    assert any(label.startswith("rel. residual > 15%") for label in labels)
    assert not any("20%" in label for label in labels)


def _shells_and_outlines(tmp_path, n=40):
    shells, reef = shells_table(n)
    columns = {k: v for k, v in shells.items() if k != "geometry"}
    geoparquet.write(tmp_path / "shells.parquet", columns, shells["geometry"], "EPSG:25833")
    import pyogrio.raw

    pyogrio.raw.write(tmp_path / "outlines.gpkg", shapely.to_wkb(reef["outline"]),
                      [reef["shell_id"]], ["shell_id"], geometry_type="Polygon",
                      crs="EPSG:25833")
    return shells, reef


def test_the_gallery_job_reads_its_shells_outlines_and_draws_what_the_whole_read_does(
        tmp_path):
    from PIL import Image

    from oysterflow.cli.plots import read_shells
    from oysterflow.outlines import read_outlines

    _shells_and_outlines(tmp_path)
    out = tmp_path / "plots"
    assert main(["plots", str(tmp_path / "shells.parquet"), "--out-dir", str(out),
                 "--outlines", str(tmp_path / "outlines.gpkg"), "--figure", "qa_gallery"]) == 0
    # the same gallery drawn with every outline read
    shells = read_shells(tmp_path / "shells.parquet")
    every = read_outlines(tmp_path / "outlines.gpkg")
    assert every.ids.tolist() == shells["shell_id"].tolist()
    plots.save(plots.qa_gallery(shells, every.polygons), tmp_path / "whole.png")
    job, whole = (np.asarray(Image.open(p)) for p in (out / "qa_gallery.png",
                                                       tmp_path / "whole.png"))
    np.testing.assert_array_equal(job, whole)
    # and not a picture without the outlines
    plots.save(plots.qa_gallery(shells, None), tmp_path / "bare.png")
    assert not np.array_equal(np.asarray(Image.open(tmp_path / "bare.png")), whole)


def test_a_figure_job_reads_neither_outlines_nor_crs(tmp_path):
    _shells_and_outlines(tmp_path, 20)
    argv = ["oysterflow", "plots", str(tmp_path / "shells.parquet"), "--out-dir",
            str(tmp_path / "p"), "--outlines", str(tmp_path / "outlines.gpkg"),
            "--figure", "size_frequency"]
    script = ("import sys\n"
              "from oysterflow.cli import entry_point, plots\n"
              "plots.QUICK_EXIT = False  # return, to print what was imported\n"
              f"sys.argv = {argv!r}\n"
              "code = entry_point()\n"
              "print(code, sorted({m.split('.')[0] for m in sys.modules} & "
              "{'pyproj', 'pyogrio', 'pandas'}))\n")
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.stdout.split("\n")[-2] == "0 []", proc.stdout + proc.stderr
    assert (tmp_path / "p" / "size_frequency.png").read_bytes().startswith(PNG)
