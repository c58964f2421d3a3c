"""Real LAS/LAZ/COPC files written by laspy's and PDAL's tooling: each works or is refused."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely
from conftest import REALDATA

from oysterflow import pointcloud, tiling
from oysterflow.clean import remove_outliers
from oysterflow.errors import OysterflowError
from oysterflow.lift import lift_shells

pytestmark = pytest.mark.skipif(not REALDATA.is_dir(),
                                reason=f"{REALDATA} (real point-cloud files) is absent")

UTM10 = "EPSG:26910"     # NAD83 / UTM zone 10N, the CRS of autzen-utm.las
OREGON = "EPSG:2991"     # NAD83 / Oregon LCC (m), horizontal CRS of the COPC sample

# file -> (outline CRS, crs mode that must be refused, why, crs mode that works)
FILES = {
    "laspy-simple1_4.las": (UTM10, "check", "geographic", "ignore"),
    "laspy-simple_with_page.copc.laz": (OREGON, "check", "US survey foot", "transform"),
    "pdal-autzen-utm.las": (UTM10, None, None, "check"),
    "pdal-noise-dirty.las": (UTM10, None, None, "check"),   # no CRS: the outlines'
}


def test_every_file_in_the_folder_is_covered():
    found = sorted(p.name for p in REALDATA.iterdir() if p.suffix in (".las", ".laz"))
    assert found == sorted(FILES)


@pytest.mark.parametrize("name", sorted(FILES))
def test_file_works_or_is_refused_with_a_reason(name):
    crs, refused, why, works = FILES[name]
    path = REALDATA / name
    info = pointcloud.check_file(path)
    assert info.point_count > 0
    if refused:
        with pytest.raises(OysterflowError, match=why):
            pointcloud.check_cloud([path], crs, refused)
    files, transforms = pointcloud.check_cloud([path], crs, works)
    x0, y0, x1, y1 = info.mins[0], info.mins[1], info.maxs[0], info.maxs[1]
    if transforms[0] is not None:
        x0, y0 = transforms[0](np.array([[x0, y0, 0.0]]))[0, :2]
        x1, y1 = transforms[0](np.array([[x1, y1, 0.0]]))[0, :2]
    xyz = tiling.load_tile_points([path], (x0, y0, x1 + 1, y1 + 1), crs, works)
    assert len(xyz) == info.point_count
    # Shell-size outlines on a sparse airborne scan mostly get no points: reported per shell.
    centre = xyz[len(xyz) // 2, :2]
    outlines = [shapely.Point(centre).buffer(0.1), shapely.Point(centre + 1e6).buffer(0.1)]
    lines = [shapely.LineString([centre - [0.09, 0], centre + [0.09, 0]]),
             shapely.LineString([centre + 1e6 - [0.09, 0], centre + 1e6 + [0.09, 0]])]
    out = lift_shells(xyz, outlines, lines)
    assert out["status"].tolist() == ["failed:no_points", "failed:no_points"]
    assert out["n_points"][1] == 0


def test_copc_heights_are_converted_from_feet():
    path = REALDATA / "laspy-simple_with_page.copc.laz"
    info = pointcloud.check_file(path)
    xyz = tiling.load_tile_points([path], (info.mins[0], info.mins[1], info.maxs[0] + 1,
                                           info.maxs[1] + 1), OREGON, "transform")
    assert xyz[:, 2].max() == pytest.approx(info.maxs[2] * 0.3048006096, abs=0.01)
    assert xyz[:, 0].min() == pytest.approx(info.mins[0], abs=0.01)  # metres already


def test_outlier_removal_on_a_real_airborne_distribution():
    path = REALDATA / "pdal-noise-dirty.las"
    xyz = tiling.load_tile_points([path], (-1e9, -1e9, 1e9, 1e9), None, "ignore")
    rng = np.random.default_rng(0)
    flying = xyz[rng.choice(len(xyz), 20, replace=False)] + [0, 0, 300.0]   # 300 m up
    keep = remove_outliers(np.r_[xyz, flying])
    assert not keep[len(xyz):].any()
    assert keep[: len(xyz)].mean() > 0.9


# -- through the workflow: the default config, outlines drawn over the file's points ------

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
# file -> (outline CRS, what the default config (points_crs: check) gives, and the mode
# that gives rows where it refuses)
# The merged table and summary (`oysterflow carbonate` cannot yet make its tables from
# a reef whose every shell failed).
SHELLS = "results/shells.parquet"
WORKFLOW = {
    "laspy-simple1_4.las": (UTM10, "declares a geographic CRS", "ignore"),
    "laspy-simple_with_page.copc.laz": (OREGON, "US survey foot", "transform"),
    "pdal-autzen-utm.las": (UTM10, None, None),
    "pdal-noise-dirty.las": (UTM10, None, None),
}


def run_workflow(workdir, name, crs, *args):
    """Outlines of shell size around three nearby points of the file, the file as the cloud;
    ``snakemake`` with the default config and ``args``."""
    import laspy

    from oysterflow.outlines import write_vector

    path = REALDATA / name
    las = laspy.read(path)
    xy = np.c_[las.x, las.y]
    # The middle point and its two nearest (a reef-sized area: one routing table).
    xy = xy[np.argsort(np.hypot(*(xy - xy[len(xy) // 2]).T))[:3]]
    workdir.mkdir(exist_ok=True)
    write_vector(workdir / "outlines.gpkg", shapely.buffer(shapely.points(xy), 0.1),
                 {"shell_id": np.arange(3)}, crs=crs, layer="outlines")
    (workdir / "reef.yaml").write_text(f"outlines: outlines.gpkg\npoints: {path}\n")
    cmd = [SNAKEMAKE, "-s", str(ROOT / "Snakefile"), "--directory", str(workdir),
           "--configfile", str(workdir / "reef.yaml"), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    return proc, proc.stdout + proc.stderr


def assert_rows(workdir, out):
    import pyarrow.parquet as pq

    shells = pq.read_table(workdir / "results" / "shells.parquet").to_pydict()
    assert sorted(shells["shell_id"]) == [0, 1, 2], out[-3000:]
    # Sparse airborne points: one point in each outline, reported per shell, never dropped.
    assert shells["status"] == ["failed:no_points"] * 3
    assert shells["n_points"] == [1, 1, 1]
    return shells


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(WORKFLOW))
def test_every_file_gives_rows_or_a_clear_refusal_with_the_default_config(name, tmp_path):
    crs, refusal, works = WORKFLOW[name]
    proc, out = run_workflow(tmp_path / "default", name, crs, "--cores", "2", SHELLS)
    assert "Traceback" not in out
    if refusal is None:
        assert proc.returncode == 0, out[-3000:]
        assert_rows(tmp_path / "default", out)
        assert ("declares no CRS" in out) == (name == "pdal-noise-dirty.las")
        return
    assert proc.returncode != 0 and refusal in out and name in out
    assert not (tmp_path / "default" / "results").exists()
    proc, out = run_workflow(tmp_path / "works", name, crs, "--cores", "2", SHELLS,
                             "--config", f"points_crs={works}")
    assert proc.returncode == 0, out[-3000:]
    assert_rows(tmp_path / "works", out)


@pytest.mark.slow
def test_copc_end_to_end_through_the_workflow_with_transform(tmp_path):
    # COPC: no tiling pass; each tile job reads its bounds from the octree, and the
    # heights come from US survey feet into metres.
    name = "laspy-simple_with_page.copc.laz"
    proc, out = run_workflow(tmp_path, name, OREGON, "--cores", "2", SHELLS,
                             "--config", "points_crs=transform")
    assert proc.returncode == 0, out[-3000:]
    assert "rule partition:" not in out and "rule tile:" in out
    assert_rows(tmp_path, out)
    assert (tmp_path / "results" / "reef_summary.csv").stat().st_size > 0
