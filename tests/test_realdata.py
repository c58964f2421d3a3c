"""Real LAS/LAZ/COPC files written by laspy's and PDAL's tooling: each works or is refused."""

import numpy as np
import pytest
import shapely
from _points_helpers import REALDATA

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
