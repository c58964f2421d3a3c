"""Process start-up against work per tile, and the Snakefile's parse time.

Two questions decide the workflow's shape (docs/workflow.md):

1. Should the per-tile steps (2D central lines, clean + clip, 3D lift) be one
   job (`oysterflow tile`) or a chain of jobs (`oysterflow centerlines` once,
   then `oysterflow clip` and `oysterflow lift` per tile)? Every job is a new
   process that pays the interpreter and import start-up again.
2. Every cluster job parses the Snakefile again: how long does that take for
   the Stetten count of 10,284 outlines?

Run:  .venv/bin/python benchmarks/job_startup.py [--shells 200] [--density 20]

It prints seconds per tile for each variant in the same run, and the ratios.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from oysterflow import tiling

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
OYSTERFLOW = str(BIN / "oysterflow")
SNAKEMAKE = str(BIN / "snakemake")
PARSE_TILE_SIZE = 4.0  # m, tile_size auto on a Stetten cloud (docs/pointcloud.md)
# What a tile job imports before it does any work (pandas hidden, as the command has it).
TILE_IMPORTS = ("import oysterflow.cli; oysterflow.cli.hide_unused_imports(); "
                "import oysterflow.cli.tile, oysterflow.centerline, oysterflow.lift, "
                "oysterflow.clip, oysterflow.clean, oysterflow.tiling, oysterflow.outlines, "
                "oysterflow.geoparquet, pyogrio, scipy.spatial")


def wall(cmd, repeat=1) -> float:
    """Median wall time of a command, s (it must succeed)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def in_process_work(index, outlines, points_dir, tiles) -> dict:
    """Seconds per tile of the tile job's work alone, in this process (no start-up)."""
    import numpy as np

    from oysterflow.centerline import centerlines
    from oysterflow.clean import Cleaning
    from oysterflow.lift import Lifting, lift_shells
    from oysterflow.outlines import read_outlines

    table, crs = tiling.read_index(index)
    o = read_outlines(outlines)
    have = {str(v): i for i, v in enumerate(o.ids)}
    out = {}
    for tile in tiles:
        row = tiling.tile_row(table, tile)
        t0 = time.perf_counter()
        rows = np.array([have[str(v)] for v in table["shell_ids"][row]])
        lines = centerlines(o.polygons[rows])
        xyz = tiling.read_points(points_dir / f"{tile}.xyz")
        lift_shells(xyz, o.polygons[rows], lines["geometry"], Cleaning(), Lifting())
        out[tile] = time.perf_counter() - t0
    return out


def job_startup(work: Path, shells: int, density: float, tile_size: float):
    demo = work / "demo"
    print(f"demo reef: {shells} shells, {density} points/cm², tiles of {tile_size} m")
    subprocess.run([OYSTERFLOW, "demo", "--out-dir", demo, "--n-shells", str(shells),
                    "--density", str(density)], check=True, capture_output=True)
    outlines, index, points = demo / "outlines.gpkg", work / "tiles.parquet", work / "points"
    subprocess.run([OYSTERFLOW, "tiles", outlines, "-o", index, "--tile-size", str(tile_size)],
                   check=True, capture_output=True)
    subprocess.run([OYSTERFLOW, "tile-points", demo / "cloud.laz", "--tiles", index,
                    "--out-dir", points], check=True, capture_output=True)
    import pyarrow.parquet as pq

    meta = pq.read_table(index, columns=["tile", "n_outlines"]).to_pydict()
    tiles = meta["tile"]
    print(f"{len(tiles)} tiles, {statistics.mean(meta['n_outlines']):.1f} outlines per tile")

    startup = wall([sys.executable, "-c", TILE_IMPORTS], repeat=5)
    bare = wall([sys.executable, "-c", "pass"], repeat=5)
    work_s = in_process_work(index, outlines, points, tiles)
    combined, split = [], []
    cl = work / "centerlines.parquet"
    t_centerlines = wall([OYSTERFLOW, "centerlines", outlines, "-o", cl, "-q"])
    for tile in tiles:
        common = [tile, "--tiles", index, "--outlines", outlines]
        combined.append(wall([OYSTERFLOW, "tile", *common, "--points", points / f"{tile}.xyz",
                              "-o", work / f"{tile}.parquet"]))
        clipped = work / f"{tile}.clipped.parquet"
        split.append(wall([OYSTERFLOW, "clip", *common, "--points", points / f"{tile}.xyz",
                           "--centerlines", cl, "-o", clipped])
                     + wall([OYSTERFLOW, "lift", *common, "--clipped", clipped,
                             "--centerlines", cl, "-o", work / f"{tile}.split.parquet"]))
    per_tile_work = statistics.mean(work_s.values())
    per_tile_combined = statistics.mean(combined)
    per_tile_split = statistics.mean(split) + t_centerlines / len(tiles)
    print(f"bare interpreter start-up:                {bare:.3f} s")
    print(f"start-up of a tile job (its imports):     {startup:.3f} s")
    print(f"work of one tile, in process:             {per_tile_work:.3f} s")
    print(f"`oysterflow tile`, one job per tile:      {per_tile_combined:.3f} s per tile")
    print(f"`centerlines` + `clip` + `lift` chain:    {per_tile_split:.3f} s per tile "
          f"(centerlines {t_centerlines:.2f} s for the reef, shared)")
    print(f"start-up / work:                          {startup / per_tile_work:.1f}x")
    print(f"chain / one job:                          {per_tile_split / per_tile_combined:.2f}x")


def parse_time(work: Path, n_outlines: int):
    """Wall time of `snakemake -n` on a reef of n_outlines, index current and stale."""
    from oysterflow.outlines import write_vector
    from oysterflow.synth import reef

    reef_dir = work / "reef"
    reef_dir.mkdir()
    r = reef(n_outlines, seed=1)
    write_vector(reef_dir / "outlines.gpkg", r["outline"],
                 {"shell_id": r["shell_id"], "overlap": r["overlap"],
                  "convexity": r["convexity"].astype(str)}, crs="EPSG:25833")
    write_corners(reef_dir / "cloud.laz", r["outline"])  # the dry run reads only its header
    config = reef_dir / "config.yaml"
    config.write_text(f"outlines: {reef_dir}/outlines.gpkg\npoints: {reef_dir}/cloud.laz\n"
                      f"reference: null\ntile_size: {PARSE_TILE_SIZE}\n")
    base = [SNAKEMAKE, "-s", ROOT / "Snakefile", "--directory", reef_dir, "--configfile",
            config]
    # As the config has it (an index of another size is ignored): the auto size of a
    # Stetten cloud, given, since the cloud here is an empty file.
    subprocess.run([OYSTERFLOW, "tiles", reef_dir / "outlines.gpkg", "-o",
                    reef_dir / "results" / "tiles.parquet", "--tile-size", str(PARSE_TILE_SIZE)],
                   check=True, capture_output=True)
    n_tiles = pq_rows(reef_dir / "results" / "tiles.parquet")
    rules = wall(base + ["--list-rules"], repeat=3)
    current = wall(base + ["-n"], repeat=3)
    (reef_dir / "outlines.gpkg").touch()  # newer than the index: digests computed at parse
    stale = wall(base + ["-n"], repeat=1)
    print(f"\n{n_outlines} outlines, {n_tiles} tiles of {PARSE_TILE_SIZE:g} m:")
    print(f"snakemake --list-rules (start-up, config check):  {rules:.2f} s")
    print(f"snakemake -n, tile index current:                 {current:.2f} s "
          f"(+{current - rules:.2f} s over --list-rules, DAG of {n_tiles} tiles included)")
    print(f"snakemake -n, outlines newer than the index:      {stale:.2f} s "
          f"(+{stale - current:.2f} s: digests computed at parse, once per outline change)")


def write_corners(path, outlines):
    """A LAZ file of four points at the corners of the outlines' extent: a header
    the dry run's checks accept (oysterflow.preflight)."""
    import laspy
    import numpy as np
    import shapely
    from pyproj import CRS

    x0, y0, x1, y1 = shapely.total_bounds(outlines)
    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales, header.offsets = np.full(3, 1e-4), np.array([np.floor(x0), np.floor(y0), 0.0])
    header.add_crs(CRS.from_user_input("EPSG:25833"))
    las = laspy.LasData(header)
    las.x, las.y, las.z = np.array([x0, x1, x0, x1]), np.array([y0, y0, y1, y1]), np.zeros(4)
    las.write(str(path))


def pq_rows(path) -> int:
    import pyarrow.parquet as pq

    return pq.read_metadata(path).num_rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shells", type=int, default=200)
    parser.add_argument("--density", type=float, default=20.0)
    parser.add_argument("--tile-size", type=float, default=2.0)
    parser.add_argument("--parse-outlines", type=int, default=10284,
                        help="outlines of the parse-time reef (the Stetten count)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        job_startup(Path(tmp), args.shells, args.density, args.tile_size)
        parse_time(Path(tmp), args.parse_outlines)


if __name__ == "__main__":
    main()
