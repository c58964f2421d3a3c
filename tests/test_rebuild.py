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
