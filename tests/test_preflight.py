"""A user's own reef on the first try: demo defaults, unset keys, missing CRS, preflight.

The dry runs start from a folder holding the shipped ``config/config.yaml``
and a copy of a small generated reef under ``data/`` (not the demo folder),
as a user running ``snakemake --config outlines=... points=...`` would.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import laspy
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oysterflow import preflight
from oysterflow.cli import main
from oysterflow.errors import OysterflowError

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
OWN = ["outlines=data/outlines.gpkg", "points=data/cloud.laz", "tile_size=1.0"]


@pytest.fixture(scope="module")
def reef(tmp_path_factory):
    """A small reef (30 shells, 2 points/cm²) written by `oysterflow demo`."""
    out = tmp_path_factory.mktemp("reef")
    assert main(["demo", "--out-dir", str(out), "--n-shells", "30", "--seed", "5",
                 "--density", "2"]) == 0
    return out


@pytest.fixture
def user_dir(reef, tmp_path):
    (tmp_path / "config").mkdir()
    shutil.copy(ROOT / "config" / "config.yaml", tmp_path / "config" / "config.yaml")
    shutil.copytree(reef, tmp_path / "data")
    return tmp_path


def dry_run(workdir, *config, check=True):
    """``snakemake -n`` in ``workdir`` with ``--config`` entries; stdout + stderr."""
    cmd = [SNAKEMAKE, "-s", str(ROOT / "Snakefile"), "--directory", str(workdir), "-n",
           "--config", *config]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert (proc.returncode == 0) == check, out[-4000:]
    assert "Traceback" not in out, out[-4000:]
    return out


def jobs(out: str) -> set[str]:
    """The rules of the 'Job stats' table."""
    block = out.split("Job stats:", 1)[1].split("\n\n", 1)[0]
    return {line.split()[0] for line in block.splitlines()[3:] if line.strip()} - {"total"}


def rewrite_cloud(src, dst, shift=(0.0, 0.0), crs="keep"):
    """Copy a LAS/LAZ file moved by ``shift`` m, with its CRS kept, dropped (None) or another."""
    las = laspy.read(src)
    header = laspy.LasHeader(point_format=las.header.point_format.id,
                             version=str(las.header.version))
    header.scales = las.header.scales
    header.offsets = las.header.offsets + [shift[0], shift[1], 0.0]
    if crs == "keep":
        crs = las.header.parse_crs()
    if crs is not None:
        from pyproj import CRS

        header.add_crs(CRS.from_user_input(crs))
    out = laspy.LasData(header)
    out.points = las.points.copy()
    out.write(str(dst))
    return Path(dst)


def assert_refused_before_any_job(workdir, out, *words):
    for word in words:
        assert word in out, out[-3000:]
    for folder in ("results", "logs", "demo"):
        assert not (workdir / folder).exists(), folder


# -- 1. the demo's defaults stay with the demo -------------------------------------------

def test_own_outlines_skip_the_demos_reference_and_generate_no_demo(user_dir):
    out = dry_run(user_dir, *OWN)
    assert "evaluate" not in jobs(out) and "demo" not in jobs(out)
    assert {"tiles", "partition", "tile", "merge", "plots"} <= jobs(out)
    assert out.count("no evaluation") == 1
    assert "demo/" not in out.replace("demo/reference.gpkg", "")
    assert not (user_dir / "demo").exists()


def test_own_outlines_with_the_demos_cloud_are_refused(user_dir):
    out = dry_run(user_dir, "outlines=data/outlines.gpkg", check=False)
    assert_refused_before_any_job(user_dir, out, "config key 'points'", "demo's cloud")


def test_own_reference_is_evaluated(user_dir):
    out = dry_run(user_dir, *OWN, "reference=data/reference.gpkg")
    assert "evaluate" in jobs(out) and "demo" not in jobs(out)
    assert "no evaluation" not in out


# -- 2. optional keys unset from the command line -----------------------------------------

@pytest.mark.parametrize("word", ["null", "none", "None", ""])
def test_optional_keys_are_unset_from_the_command_line(user_dir, word):
    out = dry_run(user_dir, *OWN, f"reference={word}", f"layer={word}", f"id_field={word}",
                  f"metrics={{overlap_field: {word or 'null'}}}", "--printshellcmds")
    assert "evaluate" not in jobs(out)
    assert "--overlap-field" not in out and "--layer" not in out and "--id-field" not in out
    assert "--convexity-field convexity" in out   # the other keys of the section stay


def test_unset_optional_follows_the_schema():
    import yaml

    schema = yaml.safe_load((ROOT / "workflow" / "schemas" / "config.schema.yaml").read_text())
    config = {"reference": "NULL", "outlines": "null", "layer": " none ", "results": "",
              "carbonate": {"relation": "none", "length_column": "none", "k": ""},
              "points_crs": "none"}
    preflight.unset_optional(config, schema)
    assert config == {"reference": None, "outlines": "null", "layer": None, "results": "",
                      "carbonate": {"relation": None, "length_column": "none", "k": None},
                      "points_crs": "none"}


# -- 3. a missing CRS ------------------------------------------------------------------------

def test_a_cloud_without_crs_takes_the_outlines_and_says_so_once(user_dir):
    rewrite_cloud(user_dir / "data" / "cloud.laz", user_dir / "bare.laz", crs=None)
    out = dry_run(user_dir, *OWN[::2], "points=bare.laz")
    assert out.count("declares no CRS") == 1
    assert "ETRS89 / UTM zone 33N" in out
    assert "tile" in jobs(out)


def test_a_cloud_1_km_away_is_refused_naming_both_extents(user_dir):
    rewrite_cloud(user_dir / "data" / "cloud.laz", user_dir / "far.laz", shift=(1000.0, 0.0))
    out = dry_run(user_dir, *OWN[::2], "points=far.laz", check=False)
    assert_refused_before_any_job(user_dir, out, "far.laz", "no outline lies within")
    assert out.count(" to ") >= 4   # both extents, x and y


def test_a_cloud_whose_files_disagree_on_the_crs_is_refused(user_dir):
    rewrite_cloud(user_dir / "data" / "cloud.laz", user_dir / "bare.laz", crs=None)
    out = dry_run(user_dir, *OWN[::2], "points=[data/cloud.laz, bare.laz]", check=False)
    assert_refused_before_any_job(user_dir, out, "disagree on their CRS", "bare.laz")


def test_a_declared_crs_other_than_the_outlines_goes_by_points_crs(user_dir):
    # The same points declared in UTM 32N: a mismatch in `check`, reprojected (and then
    # kilometres away from the outlines) in `transform`, trusted in `ignore`.
    rewrite_cloud(user_dir / "data" / "cloud.laz", user_dir / "utm32.laz", crs="EPSG:25832")
    base = [*OWN[::2], "points=utm32.laz"]
    assert "CRS mismatch" in dry_run(user_dir, *base, check=False)
    assert "no outline lies within" in dry_run(user_dir, *base, "points_crs=transform",
                                               check=False)
    assert "tile" in jobs(dry_run(user_dir, *base, "points_crs=ignore"))


# -- 4. preflight: what a run would fail on, refused by the dry run ----------------------

def test_a_corrupt_cloud_file_is_refused_by_the_dry_run(user_dir):
    raw = (user_dir / "data" / "cloud.laz").read_bytes()
    (user_dir / "cut.laz").write_bytes(raw[: len(raw) // 2])
    out = dry_run(user_dir, *OWN[::2], "points=[data/cloud.laz, cut.laz]", check=False)
    assert_refused_before_any_job(user_dir, out, "cut.laz", "truncated")


def test_duplicate_ids_are_refused_by_the_dry_run(user_dir):
    import pyogrio.raw

    path = user_dir / "data" / "outlines.gpkg"
    meta, _, wkb, fields = pyogrio.raw.read(path)
    names = list(meta["fields"])
    fields[names.index("shell_id")][3] = fields[names.index("shell_id")][7]
    pyogrio.raw.write(user_dir / "dup.gpkg", wkb, fields, names, layer="outlines",
                      driver="GPKG", geometry_type="Polygon", crs=meta["crs"])
    out = dry_run(user_dir, "outlines=dup.gpkg", *OWN[1:], check=False)
    assert_refused_before_any_job(user_dir, out, "dup.gpkg", "duplicate 'shell_id'")


def test_preflight_library_and_command(reef, tmp_path, capsys):
    report = preflight.check(reef / "outlines.gpkg", [str(reef / "cloud.laz")])
    assert (report.n_outlines, report.n_files, report.notes) == (30, 1, [])
    assert report.n_points == laspy.open(reef / "cloud.laz").header.point_count
    assert main(["preflight", str(reef / "outlines.gpkg"), "--points",
                 str(reef / "cloud.laz")]) == 0
    assert "30 outlines, 1 cloud file(s)" in capsys.readouterr().out
    far = rewrite_cloud(reef / "cloud.laz", tmp_path / "far.laz", shift=(0.0, -1000.0))
    with pytest.raises(OysterflowError, match="no outline lies within"):
        preflight.check(reef / "outlines.gpkg", [far])
    assert main(["preflight", str(reef / "outlines.gpkg"), "--points", str(far)]) == 2
    assert "far.laz: no outline lies within" in capsys.readouterr().err


def test_extent_check_follows_the_transform(reef, tmp_path):
    # Declared in UTM 32N (6° west): reprojected into 33N, the cloud lies hundreds of
    # km away; its header bounds go through the same transform as the points.
    moved = rewrite_cloud(reef / "cloud.laz", tmp_path / "32.laz", crs="EPSG:25832")
    with pytest.raises(OysterflowError, match="no outline lies within") as err:
        preflight.check(reef / "outlines.gpkg", [moved], points_crs="transform")
    xs = [float(v) for v in str(err.value).split("cover x ")[1].split(",")[0].split(" to ")]
    assert np.ptp(xs) > 0 and abs(xs[0] - laspy.open(moved).header.mins[0]) > 1e5


def test_a_passed_check_is_not_repeated_while_the_inputs_stay(reef, tmp_path, monkeypatch):
    stamp = tmp_path / "stamp.json"
    cloud = shutil.copy(reef / "cloud.laz", tmp_path / "cloud.laz")
    first = preflight.check_once(stamp, reef / "outlines.gpkg", [cloud])
    calls = []
    monkeypatch.setattr(preflight, "check", lambda *a: calls.append(a) or first)
    assert preflight.check_once(stamp, reef / "outlines.gpkg", [cloud]) == first
    assert calls == []
    assert preflight.check_once(stamp, reef / "outlines.gpkg", [cloud], points_crs="ignore")
    assert len(calls) == 1
    Path(cloud).write_bytes(Path(cloud).read_bytes()[:1000])   # the cloud changed
    monkeypatch.undo()
    with pytest.raises(OysterflowError, match="truncated"):
        preflight.check_once(stamp, reef / "outlines.gpkg", [cloud])


@given(st.lists(st.tuples(st.integers(-50, 50), st.integers(-50, 50), st.integers(0, 20),
                          st.integers(0, 20)), min_size=1, max_size=30),
       st.tuples(st.integers(-80, 80), st.integers(-80, 80), st.integers(0, 40),
                 st.integers(0, 40)))
@settings(max_examples=200, deadline=None)
def test_overlap_check_agrees_with_shapely(envelopes, cloud):
    import shapely

    boxes = np.array([(x, y, x + w, y + h) for x, y, w, h in envelopes], dtype=float)
    x, y, w, h = cloud
    box = (x, y, x + w, y + h)
    info = type("F", (), {"path": "c.laz"})()
    meets = shapely.intersects(shapely.box(*boxes.T), shapely.box(*box)).any()
    if meets:
        preflight._check_overlap(info, box, boxes, "o.gpkg")
    else:
        with pytest.raises(OysterflowError, match="c.laz: no outline lies within"):
            preflight._check_overlap(info, box, boxes, "o.gpkg")
