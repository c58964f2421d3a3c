import os
import shutil

import numpy as np

from oysterflow import rebuild, tiling
from oysterflow.cli import main


def test_settings_digest_hashes_values_not_their_spelling():
    a = rebuild.settings_digest({"lift": {"step": 0.01, "jump": 0.01}, "layer": None})
    assert a == rebuild.settings_digest({"layer": None, "lift": {"jump": 1e-2, "step": 0.010}})
    assert a == rebuild.settings_digest({"layer": None, "lift": {"jump": np.float64(0.01),
                                                                 "step": 0.01}})
    assert a != rebuild.settings_digest({"lift": {"step": 0.02, "jump": 0.01}, "layer": None})


def test_cloud_digest_follows_size_and_modification_time(tmp_path):
    p = tmp_path / "a.laz"
    p.write_bytes(b"x" * 10)
    before = rebuild.cloud_digest([p])
    assert rebuild.cloud_digest([p]) == before
    os.utime(p, ns=(1, 1))
    assert rebuild.cloud_digest([p]) != before


def test_tile_summary_reads_a_current_index_and_marks_a_resaved_file_current(tmp_path):
    from oysterflow.cli.demo import DEMO_CRS, write_vector
    from oysterflow.synth import reef

    r = reef(12, seed=3)
    outlines = tmp_path / "outlines.gpkg"
    write_vector(outlines, r["outline"], {"shell_id": r["shell_id"]}, DEMO_CRS)
    index = tmp_path / "tiles.parquet"
    assert main(["tiles", str(outlines), "-o", str(index), "--tile-size", "1.0"]) == 0
    expected, _ = tiling.index_of_file(outlines, 1.0)
    summary = rebuild.tile_summary(index, outlines, 1.0)
    assert list(summary) == expected["tile"].tolist()
    assert [s["digest"] for s in summary.values()] == expected["digest"].tolist()
    assert sum(s["n_outlines"] for s in summary.values()) == 12
    # saved again as it was: computed, found equal, and the index marked current
    shutil.copy(outlines, tmp_path / "copy.gpkg")
    os.replace(tmp_path / "copy.gpkg", outlines)
    assert os.stat(index).st_mtime_ns < os.stat(outlines).st_mtime_ns
    assert rebuild.tile_summary(index, outlines, 1.0) == summary
    assert os.stat(index).st_mtime_ns >= os.stat(outlines).st_mtime_ns
    # another tile size: the index is not used
    other = rebuild.tile_summary(index, outlines, 2.0)
    assert list(other) == tiling.index_of_file(outlines, 2.0)[0]["tile"].tolist()
    # one outline moved: its tile's digest changes, read from the outlines
    moved = r["outline"].copy()
    import shapely

    moved[0] = shapely.affinity.translate(moved[0], 0.002, 0.0)
    write_vector(outlines, moved, {"shell_id": r["shell_id"]}, DEMO_CRS)
    after = rebuild.tile_summary(index, outlines, 1.0)
    changed = [t for t in summary if summary[t]["digest"] != after[t]["digest"]]
    assert changed == [expected["assignment"][0]]


def test_auto_tile_size_is_the_largest_whose_fullest_halo_fits_the_memory():
    for density, largest in [(1.5e6, 0.4), (6e5, 0.4), (1.5e6, 0.6), (2e4, 0.1)]:
        auto = tiling.auto_tile_size(density, largest, margin=0.05)
        size, grow = auto["tile_size"], 2 * (largest + 0.05)

        def held(s, grow=grow, density=density):
            return (s + grow) ** 2 * density * tiling.BYTES_PER_POINT

        assert size % tiling.AUTO_STEP == 0
        assert held(size) <= tiling.TILE_MEMORY < held(size + tiling.AUTO_STEP)
        assert auto["memory"] == held(size)
    # Stetten (150 points/cm²) and the sparse reef (60 points/cm²)
    assert tiling.auto_tile_size(1.5e6, 0.4)["tile_size"] == 4.0
    assert tiling.auto_tile_size(6e5, 0.4)["tile_size"] == 7.0
    # a cloud so dense that no tile fits: a clear error, not a zero tile
    import pytest

    from oysterflow.errors import OysterflowError

    with pytest.raises(OysterflowError, match="give tile_size"):
        tiling.auto_tile_size(1e8, 0.4)


def _cloud(path, n, box):
    from conftest import write_las

    rng = np.random.default_rng(n)
    xy = rng.uniform(box[:2], box[2:], (n, 2))
    xy[:2] = [box[:2], box[2:]]  # the header's extent is the box
    return write_las(path, np.c_[xy, np.full(n, 180.0)], crs="EPSG:25833")


def test_auto_tile_size_follows_the_densest_file_and_the_index_keeps_it(tmp_path, capsys):
    from oysterflow.cli.demo import DEMO_CRS, write_vector
    from oysterflow.synth import reef

    r = reef(12, seed=3)
    outlines = tmp_path / "outlines.gpkg"
    write_vector(outlines, r["outline"], {"shell_id": r["shell_id"]}, DEMO_CRS)
    x0, y0 = 500000.0, 5300000.0
    sparse = _cloud(tmp_path / "a.las", 4000, (x0, y0, x0 + 2.0, y0 + 1.0))  # 2000 / m²
    dense = _cloud(tmp_path / "b.las", 6000, (x0, y0 + 1, x0 + 1.0, y0 + 2.0))  # 6000 / m²
    assert tiling.points_density([sparse, dense]) == 6000.0
    index = tmp_path / "tiles.parquet"
    assert main(["tiles", str(outlines), "-o", str(index), "--points", str(sparse),
                 str(dense)]) == 0  # auto is the default
    expected = tiling.auto_tile_size(6000.0, tiling.largest_outline(
        tiling.index_of_file(outlines, 1.0)[1]))
    assert expected["message"] in capsys.readouterr().err
    tiles, _ = tiling.read_index(index)
    assert set(tiles["tile_size"]) == {expected["tile_size"]}
    assert set(tiles["auto_density"]) == {6000.0}
    summary = rebuild.tile_summary(index, outlines, "auto", points=[sparse, dense])
    assert list(summary) == tiles["tile"].tolist()
    # the index of a given size is not taken for auto, nor one of another density
    assert main(["tiles", str(outlines), "-o", str(index), "--tile-size",
                 str(expected["tile_size"])]) == 0
    assert rebuild._read_index(index, ("auto", 6000.0)) is None
    assert rebuild._read_index(index, (expected["tile_size"], None)) is not None
    assert main(["tiles", str(outlines), "-o", str(index), "--points", str(sparse)]) == 0
    assert rebuild._read_index(index, ("auto", 6000.0)) is None
    assert rebuild._read_index(index, ("auto", 2000.0)) is not None
    # auto without the cloud: a clear error
    assert main(["tiles", str(outlines), "-o", str(index)]) == 2
    assert "--tile-size auto needs --points" in capsys.readouterr().err


def test_auto_tile_size_without_a_usable_density_is_a_clear_error(tmp_path):
    import pytest
    from conftest import write_las

    from oysterflow.errors import OysterflowError

    one = write_las(tmp_path / "one.las", np.array([[500000.0, 5300000.0, 180.0]]))
    with pytest.raises(OysterflowError, match="give tile_size in m"):
        tiling.points_density([one])
