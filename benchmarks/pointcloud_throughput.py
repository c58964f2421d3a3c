"""Point-cloud throughput and memory: the 3D chain against one bare LAZ decode.

Generates (once, cached in --work-dir) a synthetic reef cloud of at least
2e7 points at the Stetten density (150 points/cm²), then times in one run:

1. the bare decode: laspy + lazrs (``LazBackend.LazrsParallel``), all points
   (and, for reference, the same decode through oysterflow's own reader);
2. the chain: tile index -> tile-points pass (points near outlines only, on
   all CPUs, as the workflow's ``tile-points --outlines --threads 2``) -> per tile read
   + clean (``--cleaning``, the default) + clip + lift, with the tiles run on 2 worker processes,
   largest first, as ``snakemake --cores 2`` runs them (the tile rule's
   priority); the 2D central lines are computed once beforehand and timed on
   their own line;

each three times, keeping the best run of each (the machine may be shared),
and also the ratio of each chain to the decode run just before it;
3. the Poisson cleaning on a sample of shells, extrapolated to all shells.

It prints the chain / decode ratio (target <= 1.5) and, with --rss, runs the
tile-points pass (with and without --outlines) and the largest tile (whole halo)
as CLI commands under ``/usr/bin/time -v``
and prints their peak RSS (target < 2 GB).

Run: ``.venv/bin/python benchmarks/pointcloud_throughput.py [--rss]``
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from oysterflow import pointcloud, tiling
from oysterflow.centerline import centerlines
from oysterflow.clean import Cleaning
from oysterflow.lift import Lifting, lift_shells
from oysterflow.outlines import read_outlines

WORKERS = 1  # processes of the tiling pass, as the workflow runs it


def make_reef(work: Path, n_shells: int, density: float) -> Path:
    if not (work / "cloud.laz").exists():
        subprocess.run([sys.executable, "-m", "oysterflow", "demo", "--out-dir", str(work),
                        "--n-shells", str(n_shells), "--density", str(density), "--seed", "1"],
                       check=True)
    return work


def _cpu() -> float:
    """CPU seconds of this process (all threads) and of its finished children."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def bare_decode(path: Path) -> tuple[float, int]:
    import laspy

    t0 = time.perf_counter()
    n = 0
    with laspy.open(path, laz_backend=laspy.LazBackend.LazrsParallel) as f:
        for chunk in f.chunk_iterator(2_000_000):
            n += len(chunk)
    return time.perf_counter() - t0, n


def reader_decode(path: Path) -> float:
    """The same decode through oysterflow's reader (lazrs on the chunk table, in a thread)."""
    t0 = time.perf_counter()
    for _ in pointcloud.iter_records(path):
        pass
    return time.perf_counter() - t0


def _lift_tile(job):
    path, polygons, lines, mode = job
    xyz = tiling.read_points(path)
    out = lift_shells(xyz, polygons, lines, Cleaning(mode), Lifting())
    return int((out["status"] == "ok").sum())


def chain(work: Path, tile_size: float, lines, cleaning: str) -> dict:
    t = {}
    t0 = time.perf_counter()
    outlines = read_outlines(work / "outlines.gpkg")
    tiles = tiling.tile_index(outlines, tile_size)
    t["index"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    files, transforms = pointcloud.check_cloud([work / "cloud.laz"], outlines.crs)
    counts = tiling.write_tile_points(files, transforms, tiles, work / "tiles",
                                      outlines=outlines, workers=WORKERS)
    t["tile-points"] = time.perf_counter() - t0
    where = {v: i for i, v in enumerate(outlines.ids.tolist())}
    jobs = []
    # The workflow's tile jobs have their number of outlines as priority: largest first.
    for row in np.argsort(-tiles["n_outlines"], kind="stable"):
        name = tiles["tile"][row]
        rows = [where[v] for v in tiles["shell_ids"][row]]
        jobs.append((work / "tiles" / f"{name}.xyz", outlines.polygons[rows], lines[rows],
                     cleaning))
    t0 = time.perf_counter()
    with ProcessPoolExecutor(2) as pool:
        ok = sum(pool.map(_lift_tile, jobs))
    t["clean+clip+lift"] = time.perf_counter() - t0
    t["ok"] = ok
    t["tiles"] = len(jobs)
    t["written"] = sum(counts.values())
    return t


def poisson_cost(work: Path, lines, tile_size: float, n_sample: int = 12) -> float:
    """Seconds of Poisson cleaning per shell, from a sample of shells of one tile."""
    outlines = read_outlines(work / "outlines.gpkg")
    tiles = tiling.tile_index(outlines, tile_size)
    row = int(np.argmax(tiles["n_outlines"]))
    where = {v: i for i, v in enumerate(outlines.ids.tolist())}
    rows = [where[v] for v in tiles["shell_ids"][row]][:n_sample]
    xyz = tiling.read_points(work / "tiles" / f"{tiles['tile'][row]}.xyz")
    args = (xyz, outlines.polygons[rows], lines[rows])
    t0 = time.perf_counter()
    lift_shells(*args, Cleaning("outlier"), Lifting())
    base = time.perf_counter() - t0
    t0 = time.perf_counter()
    lift_shells(*args, Cleaning("poisson"), Lifting())
    return (time.perf_counter() - t0 - base) / len(rows)


def measured(cmd: list[str]) -> tuple[float, float]:
    """Peak resident set size (GB) and wall time (s) of a command, from /usr/bin/time -v."""
    res = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
    if res.returncode:
        raise SystemExit(res.stderr)
    kb = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", res.stderr).group(1))
    clock = re.search(r"Elapsed \(wall clock\) time.*: (?:(\d+):)?(\d+):([\d.]+)", res.stderr)
    h, m, sec = clock.groups()
    return kb / 1024**2, int(h or 0) * 3600 + int(m) * 60 + float(sec)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work-dir", default="/tmp/oysterflow-bench-cloud")
    parser.add_argument("--n-shells", type=int, default=125)
    parser.add_argument("--density", type=float, default=150.0)
    parser.add_argument("--tile-size", type=float, default=3.0, help="tile side, m")
    parser.add_argument("--rss", action="store_true", help="also measure peak RSS per step")
    parser.add_argument("--cleaning", default=Cleaning().method,
                        help="cleaning of the chain's tile jobs (default: %(default)s)")
    args = parser.parse_args()
    work = make_reef(Path(args.work_dir), args.n_shells, args.density)

    outlines = read_outlines(work / "outlines.gpkg")
    t0 = time.perf_counter()
    lines = centerlines(outlines.polygons)["geometry"]
    t_lines = time.perf_counter() - t0
    # The machine may be shared: decode and chain alternate, three times, and the best
    # wall time and the best CPU time (all threads and worker processes) of each count.
    runs = {"decode": [], "chain": [], "reader": []}
    for _ in range(3):
        c0 = _cpu()
        decode_wall, n = bare_decode(work / "cloud.laz")
        runs["decode"].append((decode_wall, _cpu() - c0, None))
        runs["reader"].append(reader_decode(work / "cloud.laz"))
        c0 = _cpu()
        t = chain(work, args.tile_size, lines, args.cleaning)
        total_wall = t["index"] + t["tile-points"] + t["clean+clip+lift"]
        runs["chain"].append((total_wall, _cpu() - c0, t))
    decode = min(r[0] for r in runs["decode"])
    decode_cpu = min(r[1] for r in runs["decode"])
    total, _, t = min(runs["chain"], key=lambda r: r[0])
    total_cpu = min(r[1] for r in runs["chain"])
    print(f"cloud: {n:,} points, {args.n_shells} shells, {args.density} points/cm²")
    print(f"bare decode (laspy LazrsParallel): {decode:.2f} s ({n / decode / 1e6:.1f} M points/s), "
          f"{decode_cpu:.2f} CPU s")
    print(f"the same through oysterflow's reader (no work on the points): "
          f"{min(runs['reader']):.2f} s")
    print(f"2D central lines (not in the chain): {t_lines:.2f} s")
    print(f"chain at tile size {args.tile_size} m ({t['tiles']} tiles, {t['written']:,} points "
          f"written, {t['ok']} shells lifted): index {t['index']:.2f} s, "
          f"tile-points {t['tile-points']:.2f} s, clean({args.cleaning})+clip+lift "
          f"{t['clean+clip+lift']:.2f} s, total {total:.2f} s, {total_cpu:.2f} CPU s")
    print(f"ratio chain / bare decode: {total / decode:.2f} wall, {total_cpu / decode_cpu:.2f} CPU "
          "(target <= 1.5)")
    # Each chain runs right after a decode: the median of those pairs' ratios follows
    # the machine's speed from moment to moment.
    pairs = [c[0] / d[0] for d, c in zip(runs["decode"], runs["chain"], strict=True)]
    print(f"ratio of each chain to the decode just before it: "
          f"{', '.join(f'{r:.2f}' for r in pairs)} (median {np.median(pairs):.2f})")
    per_shell = poisson_cost(work, lines, args.tile_size)
    print(f"Poisson cleaning: +{per_shell:.2f} s per shell, about "
          f"{per_shell * len(outlines) / 2:.0f} s for these {len(outlines)} shells on 2 cores "
          f"({per_shell * len(outlines) / 2 / decode:.1f}x the bare decode)")
    if args.rss:
        exe = [sys.executable, "-m", "oysterflow"]
        idx = work / "tiles.parquet"
        subprocess.run([*exe, "tiles", str(work / "outlines.gpkg"), "--tile-size",
                        str(args.tile_size), "-o", str(idx)], check=True, capture_output=True)
        rss, wall = measured([*exe, "tile-points", str(work / "cloud.laz"), "--tiles", str(idx),
                              "--outlines", str(work / "outlines.gpkg"),
                              "--out-dir", str(work / "rss-tiles")])
        print(f"peak RSS tile-points --outlines: {rss:.2f} GB ({wall:.1f} s)")
        rss, wall = measured([*exe, "tile-points", str(work / "cloud.laz"), "--tiles", str(idx),
                              "--out-dir", str(work / "rss-tiles")])
        print(f"peak RSS tile-points: {rss:.2f} GB ({wall:.1f} s)")
        index, _ = tiling.read_index(idx)
        sizes = {name: tiling.count_points(work / "rss-tiles" / f"{name}.xyz")
                 for name in index["tile"]}
        big = max(sizes, key=sizes.get)
        n_big = sizes[big]
        _, start = measured([*exe, "tile", "--help"])
        for mode in ("outlier", "none"):
            rss, wall = measured([*exe, "tile", big, "--tiles", str(idx), "--outlines",
                                  str(work / "outlines.gpkg"), "--points",
                                  str(work / "rss-tiles" / f"{big}.xyz"), "--method", mode,
                                  "-o", str(work / f"rss-{mode}.parquet")])
            print(f"peak RSS tile (largest tile {big}, {n_big:,} points, {mode}): {rss:.2f} GB, "
                  f"{wall:.1f} s")
        _, imports = measured([sys.executable, "-c", "import oysterflow.cli; "
                               "oysterflow.cli.hide_unused_imports(); import oysterflow.cli.tile, "
                               "oysterflow.centerline, oysterflow.lift, oysterflow.geoparquet, "
                               "pyogrio"])
        print(f"process start-up: {start:.2f} s to parse arguments, {imports:.2f} s with the "
              f"imports of a tile job ({100 * imports / wall:.0f}% of the largest tile's job)")


if __name__ == "__main__":
    main()
