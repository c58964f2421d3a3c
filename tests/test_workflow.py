"""The Snakemake workflow end to end on the small demo reef of .test/config.yaml.

Each workflow run happens once per session in its own working directory
(:func:`workflow_run`) and is shared by the tests that read it: a clean run,
a second clean run (determinism), a run killed with SIGKILL and resumed, and
(in test_workflow_slurm.py) a run through the SLURM profile.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

ROOT = Path(__file__).resolve().parents[1]
SNAKEFILE = ROOT / "Snakefile"
TEST_CONFIG = ROOT / ".test" / "config.yaml"
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
# Tables every run must reproduce exactly.
TABLES = ["shells.parquet", "reef_summary.csv", "carbonate.csv", "evaluation/table2.csv",
          "evaluation/buffers.csv", "evaluation/per_shell.parquet"]
EXPECTED_RULES = {"demo", "tiles", "partition", "tile", "merge", "evaluate", "carbonate",
                  "plots", "all"}
N_FIGURES = 10  # one plots job each (9 figures + the buffer accuracy of the evaluation)

_RUNS: dict[str, Path] = {}


def snakemake(workdir, *args, config=TEST_CONFIG, timeout=900, check=True):
    """Run Snakemake on the project's Snakefile in ``workdir``; return the CompletedProcess."""
    cmd = [SNAKEMAKE, "-s", str(SNAKEFILE), "--directory", str(workdir)]
    if config is not None:
        cmd += ["--configfile", str(config)]
    proc = subprocess.run(cmd + list(args), capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd + list(args))} failed ({proc.returncode}):\n"
                             f"{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}")
    return proc


def workflow_run(name, tmp_path_factory, *args) -> Path:
    """A complete workflow run in a fresh directory, made once per session."""
    if name not in _RUNS:
        workdir = tmp_path_factory.mktemp(name)
        snakemake(workdir, "--cores", "2", *args)
        _RUNS[name] = workdir
    return _RUNS[name]


def job_counts(output: str) -> dict[str, int]:
    """Rule -> number of jobs, from the 'Job stats' table Snakemake prints."""
    block = output.split("Job stats:", 1)[1]
    counts = {}
    for line in block.splitlines()[3:]:
        m = re.fullmatch(r"(\S+)\s+(\d+)", line.strip())
        if not m:
            break
        counts[m[1]] = int(m[2])
    counts.pop("total", None)
    return counts


def assert_same_tables(a: Path, b: Path):
    for name in TABLES:
        fa, fb = a / "results" / name, b / "results" / name
        if name.endswith(".parquet"):
            ta, tb = pq.read_table(fa), pq.read_table(fb)
            assert ta.schema.equals(tb.schema, check_metadata=True), name
            assert ta.equals(tb), f"{name} differs between {a} and {b}"
        else:
            assert fa.read_text() == fb.read_text(), f"{name} differs between {a} and {b}"


def outline_ids(workdir) -> np.ndarray:
    import pyogrio

    table = pyogrio.read_dataframe(workdir / "demo" / "outlines.gpkg", read_geometry=False)
    return table["shell_id"].to_numpy()


@pytest.fixture(scope="session")
def clean_run(tmp_path_factory):
    return workflow_run("clean", tmp_path_factory)


@pytest.mark.slow
def test_demo_dry_run_lists_the_workflow_rules(tmp_path, clean_run):
    fresh = snakemake(tmp_path, "-n")
    # The tile jobs are known once the demo outlines exist (a checkpoint).
    assert set(job_counts(fresh.stdout)) == EXPECTED_RULES - {"tile", "partition"}
    assert not (tmp_path / "demo").exists() and not (tmp_path / "results").exists()

    n_tiles = pq.read_metadata(clean_run / "results" / "tiles.parquet").num_rows
    assert n_tiles >= 4
    copy = tmp_path / "done"
    shutil.copytree(clean_run, copy, symlinks=True)
    forced = job_counts(snakemake(copy, "-n", "--forcerun", "tile").stdout)
    assert forced == {"tile": n_tiles, "merge": 1, "evaluate": 1, "carbonate": 1,
                      "plots": N_FIGURES, "all": 1}


@pytest.mark.slow
def test_complete_run_has_every_output_and_nothing_left_to_do(clean_run):
    results = clean_run / "results"
    for name in TABLES + ["plots/reef_map.png", "plots/buffer_accuracy.png"]:
        assert (results / name).stat().st_size > 0, name
    assert "Nothing to be done" in snakemake(clean_run, "-n").stdout
    for log in ["demo", "tiles", "merge", "evaluate", "carbonate"]:
        assert (clean_run / "logs" / f"{log}.log").exists(), log
    assert list((clean_run / "logs" / "tile").glob("*/*.log"))
    assert list((clean_run / "logs" / "partition").glob("*.log"))
    assert len(list((clean_run / "logs" / "plots").glob("*.log"))) == N_FIGURES


@pytest.mark.slow
def test_report_holds_every_figure_and_table(clean_run):
    snakemake(clean_run, "--report", "report.html")
    html = (clean_run / "report.html").read_text()
    figures = sorted(p.name for p in (clean_run / "results" / "plots").glob("*.png"))
    assert len(figures) == 10
    for name in figures + ["shells.parquet", "reef_summary.csv", "carbonate.csv", "table2.csv",
                           "buffers.csv"]:
        assert name in html, name
    assert "Djuricic" in html  # a caption made it in
    # The landing page: what the workflow does, its inputs, key settings and counts.
    for text in ["oysterflow measures every outlined fossil oyster shell", "demo/outlines.gpkg",
                 "points_crs: check", "cleaning: <tt", "<td>n_ok</td>", "<td>n_tiles</td>"]:
        assert text in html, text


@pytest.mark.slow
def test_every_outline_once_with_3d_lengths_near_the_truth(clean_run):
    shells = pq.read_table(clean_run / "results" / "shells.parquet").to_pydict()
    ids = np.asarray(shells["shell_id"])
    expected = outline_ids(clean_run)
    assert len(ids) == len(np.unique(ids)) == len(expected)
    assert np.array_equal(np.sort(ids), np.sort(expected))
    for column in ["shell_id", "tile", "status", "length_2d", "length_3d", "residual",
                   "rel_residual", "area", "geometry"]:
        assert column in shells, column
    status = np.asarray(shells["status"])
    assert (status == "ok").mean() >= 0.95
    # The demo's known truth: the workflow wiring must not spoil the 3D lengths.
    truth = pq.read_table(clean_run / "demo" / "truth.parquet").to_pydict()
    true_3d = dict(zip(truth["shell_id"], truth["length_3d_true"], strict=True))
    ok = status == "ok"
    got = np.asarray(shells["length_3d"], dtype=float)[ok]
    want = np.array([true_3d[i] for i in ids[ok]])
    assert np.median(np.abs(got - want) / want) < 0.03
    residual = np.asarray(shells["residual"], dtype=float)[ok]
    lengths = np.asarray(shells["length_3d"], dtype=float) - np.asarray(shells["length_2d"])
    np.testing.assert_allclose(residual, lengths[ok])


@pytest.mark.slow
def test_two_clean_runs_give_equal_tables(clean_run, tmp_path_factory):
    second = workflow_run("second", tmp_path_factory)
    assert_same_tables(clean_run, second)


def _kill_mid_run(workdir: Path):
    """Start the workflow, SIGKILL the main Snakemake process once some tiles are done."""
    cmd = [SNAKEMAKE, "-s", str(SNAKEFILE), "--directory", str(workdir), "--configfile",
           str(TEST_CONFIG), "--cores", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 300
    while len(list(workdir.glob("results/tiles/*/*.parquet"))) < 2:
        assert proc.poll() is None, "the workflow ended before it could be killed"
        assert time.monotonic() < deadline, "no tile finished in 300 s"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    # Jobs already started finish on their own (their outputs are written atomically);
    # wait for them so that the resumed run does not race them.
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        os.killpg(proc.pid, signal.SIGKILL)


@pytest.mark.slow
def test_killed_then_resumed_run_gives_equal_tables(clean_run, tmp_path):
    _kill_mid_run(tmp_path)
    assert not (tmp_path / "results" / "shells.parquet").exists(), "killed too late"
    n_done = len(list(tmp_path.glob("results/tiles/*/*.parquet")))
    n_tiles = pq.read_metadata(clean_run / "results" / "tiles.parquet").num_rows
    assert n_done < n_tiles, "killed too late"
    snakemake(tmp_path, "--unlock")
    resumed = snakemake(tmp_path, "--cores", "2", "--rerun-incomplete")
    assert "results in" in resumed.stdout + resumed.stderr
    assert_same_tables(clean_run, tmp_path)


def _edit_one_area(outlines: Path, tile_size: float):
    """Move one outline lying well inside its tile by a few mm and add a smaller copy.

    Returns the tile id (ix_iy) both belong to.
    """
    import pyogrio.raw
    import shapely

    meta, _, wkb, fields = pyogrio.raw.read(outlines)
    polygons = shapely.from_wkb(wkb)
    bounds = shapely.bounds(polygons)
    cell = np.floor(bounds[:, :2] / tile_size)
    margin = 0.05
    inside = ((bounds[:, :2] - cell * tile_size > margin).all(axis=1)
              & ((cell + 1) * tile_size - bounds[:, 2:] > margin).all(axis=1))
    i = int(np.flatnonzero(inside)[0])
    polygons[i] = shapely.affinity.translate(polygons[i], 0.003, 0.002)
    polygons = np.append(polygons, shapely.affinity.scale(polygons[i], 0.5, 0.5))
    names = list(meta["fields"])
    id_column = names.index("shell_id")
    fields = [np.append(f, f.max() + 1 if k == id_column else f[i])
              for k, f in enumerate(fields)]
    tmp = outlines.with_name(".edited.gpkg")
    pyogrio.raw.write(tmp, shapely.to_wkb(polygons), fields, names, layer="outlines",
                      driver="GPKG", geometry_type="Polygon", crs=meta["crs"])
    os.replace(tmp, outlines)
    ix, iy = cell[i].astype(int)
    return f"{ix}_{iy}"


@pytest.mark.slow
def test_edited_outlines_rerun_only_their_tile(clean_run, tmp_path):
    workdir = tmp_path / "edited"
    shutil.copytree(clean_run, workdir, symlinks=True)
    tile = _edit_one_area(workdir / "demo" / "outlines.gpkg", tile_size=1.0)
    dry = snakemake(workdir, "-n")
    counts = job_counts(dry.stdout)
    # The index and the merges, plus one tile of many; the cloud is not read again.
    assert counts == {"tiles": 1, "tile": 1, "merge": 1, "evaluate": 1,
                      "carbonate": 1, "plots": N_FIGURES, "all": 1}
    assert f"output: results/tiles/{tile}/" in dry.stdout
    n_tiles = pq.read_metadata(clean_run / "results" / "tiles.parquet").num_rows
    assert n_tiles >= 4

    run = snakemake(workdir, "--cores", "2")
    assert len(re.findall(r"^localrule tile:", run.stdout + run.stderr, re.M)) == 1
    assert "Nothing to be done" in snakemake(workdir, "-n").stdout
    shells = pq.read_table(workdir / "results" / "shells.parquet").to_pydict()
    assert len(shells["shell_id"]) == len(outline_ids(workdir)) == len(outline_ids(clean_run)) + 1


@pytest.mark.slow
def test_the_redrawing_settings_rerun_every_tile_and_the_merge_redraws_nothing(clean_run,
                                                                               tmp_path):
    workdir = tmp_path / "redrawn"
    shutil.copytree(clean_run, workdir, symlinks=True)
    n_tiles = pq.read_metadata(clean_run / "results" / "tiles.parquet").num_rows
    config = tmp_path / "config.yaml"
    for key, value in (("uncertainty_draws", 3), ("digitising_error", 0.001)):
        config.write_text(TEST_CONFIG.read_text() + f"metrics:\n  {key}: {value}\n")
        dry = snakemake(workdir, "-n", "-p", config=config).stdout
        counts = job_counts(dry)
        assert counts["tile"] == n_tiles and counts["merge"] == 1
        assert "partition" not in counts and "tiles" not in counts
        flag = f"--{key.replace('_', '-')} {value}"
        tile_cmds = re.findall(r"^Shell command: OMP_NUM_THREADS=\S+ oysterflow tile .*$", dry,
                               re.M)
        merge_cmd = re.search(r"^Shell command: OMP_NUM_THREADS=\S+ oysterflow merge .*$", dry,
                              re.M)[0]
        assert len(tile_cmds) == n_tiles and all(flag in c for c in tile_cmds)
        assert "--uncertainty-draws" not in merge_cmd and "--digitising-error" not in merge_cmd
    # a merge setting runs the merge and what follows, no tile
    config.write_text(TEST_CONFIG.read_text() + "metrics:\n  curved_threshold: 0.3\n")
    counts = job_counts(snakemake(workdir, "-n", config=config).stdout)
    assert "tile" not in counts and counts["merge"] == 1


@pytest.mark.slow
def test_own_data_dry_run_knows_every_tile_before_any_job(clean_run, tmp_path):
    # No demo: the tiles come from the outlines at parse time, no checkpoint needed.
    shutil.copytree(clean_run / "demo", tmp_path / "data")
    config = tmp_path / "reef.yaml"
    config.write_text("outlines: data/outlines.gpkg\npoints: [data/*.laz]\n"
                      "reference: data/reference.gpkg\ntile_size: 1.0\ndemo:\n  dir: unused\n")
    dry = snakemake(tmp_path, "-n", config=config).stdout
    counts = job_counts(dry)
    index = pq.read_table(clean_run / "results" / "tiles.parquet", columns=["tile", "n_outlines"])
    assert counts == {"tiles": 1, "partition": 1, "tile": index.num_rows, "merge": 1,
                      "evaluate": 1, "carbonate": 1, "plots": N_FIGURES, "all": 1}
    # Each tile job's priority is its number of outlines: the largest tiles start first.
    priority = dict(re.findall(r"wildcards: tile=(\w+), digest=\w+\n\s+priority: (\d+)", dry))
    index = index.to_pydict()
    assert priority == {t: str(n) for t, n in zip(index["tile"], index["n_outlines"], strict=True)}
    assert len(set(priority.values())) > 1


@pytest.mark.slow
def test_auto_tile_size_is_chosen_logged_and_kept_by_the_index(clean_run, tmp_path):
    from oysterflow import tiling

    workdir = tmp_path / "auto"
    shutil.copytree(clean_run, workdir, symlinks=True)
    snakemake(workdir, "--cores", "1", "--config", "tile_size=auto", "--",
              "results/tiles.parquet")
    _, outlines = tiling.index_of_file(workdir / "demo" / "outlines.gpkg", 1.0)
    expected = tiling.auto_tile_size(tiling.points_density([workdir / "demo" / "cloud.laz"]),
                                     tiling.largest_outline(outlines))
    assert expected["message"] in (workdir / "logs" / "tiles.log").read_text()
    index = pq.read_table(workdir / "results" / "tiles.parquet").to_pydict()
    assert set(index["tile_size"]) == {expected["tile_size"]} != {1.0}
    # the parse reads that index: its tiles are the ones to run, and only they
    counts = job_counts(snakemake(workdir, "-n", "--config", "tile_size=auto").stdout)
    assert counts["tile"] == len(index["tile"]) < pq.read_metadata(
        clean_run / "results" / "tiles.parquet").num_rows
    assert "tiles" not in counts and "partition" not in counts


@pytest.mark.slow
def test_lint_is_clean():
    proc = snakemake(ROOT, "--lint", config=None, check=False, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Congratulations" in proc.stdout + proc.stderr


BAD_CONFIGS = {
    "tile_sise: 2.0\n": "tile_sise",
    "tile_size: big\n": "tile_size",
    "cleaning:\n  methd: poisson\n": "methd",
    "cleaning:\n  method: fast\n": "method",
    "demo:\n  n_shells: -3\n": "n_shells",
    "outlines: no/such/outlines.gpkg\n": "config key 'outlines'",
    "points: [demo/cloud.laz, scans/*.laz]\n": "config key 'points'",
    "reference: no/such/reference.gpkg\n": "config key 'reference'",
}


@pytest.mark.parametrize("text, named", list(BAD_CONFIGS.items()), ids=list(BAD_CONFIGS.values()))
def test_bad_config_is_refused_naming_the_key_before_any_job(tmp_path, text, named):
    config = tmp_path / "bad.yaml"
    config.write_text(text)
    proc = snakemake(tmp_path, "--cores", "1", config=config, check=False, timeout=120)
    assert proc.returncode != 0
    assert named in proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert not (tmp_path / "demo").exists() and not (tmp_path / "results").exists()
    assert not (tmp_path / "logs").exists()
