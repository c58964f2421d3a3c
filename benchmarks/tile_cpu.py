"""CPU of the partition and of a tile job, this checkout against another, on one cached reef.

On a reef that ``benchmarks/reef_scale.py`` generated (``outlines.gpkg`` and
``cloud_*.laz``), prints in one run:

* the bare decode of the cloud files (laspy, ``LazBackend.LazrsParallel``), CPU;
* ``oysterflow partition`` of every part of the point store (one thread each,
  as the workflow runs them side by side on 2 cores), with each source: its
  CPU, the CPU beyond the decode per million points, and whether the part
  files are byte-identical;
* ``oysterflow tile`` of the tile with the most outlines (``OMP_NUM_THREADS=1``,
  as the workflow's rule), with each source, alternately ``--runs`` times:
  user and system CPU of each run, the medians and their ratio; each source
  reads its own store (their formats may differ);
* whether the two tile tables agree: ``status`` equal, and the largest
  difference of ``length_3d`` and of every other numeric column;
* with ``--floor``, the floor of the store and of the tile phase, as ratios
  to the decode: the partition's own decode alone (``iter_records``, one
  process for all the parts), then the cheapest store write (that decode,
  part by part, cell keys, one radix sort, the sorted raw int32 planes
  written: no per-cell work at all) against this checkout's partition;
  and, over every tile of the reef, this checkout's tile jobs against the
  part of them no per-shell code can avoid (a process with the tile job's
  imports, its outlines and router, its store read and one bucketing of
  its points, as ``CellIndex`` does), each by stage.

CPU is ``getrusage`` of the children (user + system), so the ratios hold on a
shared machine better than wall times. The baseline is another checkout's
``src`` (``--baseline /work/main/src``); this checkout's is used for the other.

Run: ``.venv/bin/python benchmarks/tile_cpu.py --baseline /work/main/src
[--reef /tmp/oysterflow-reef-scale/reef-1-16] [--runs 3] [--floor]``
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent.parent / "src"
OYSTERFLOW = [sys.executable, "-m", "oysterflow"]


def children_cpu() -> tuple[float, float]:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime, r.ru_stime


def run(cmd, src, env=None, stages=None) -> tuple[float, float]:
    """User and system CPU of one command run with ``src`` first on the path; with
    ``stages`` (a dict), adds to it the CPU of each stage the command prints."""
    env = dict(os.environ, PYTHONPATH=str(src), **(env or {}))
    u0, s0 = children_cpu()
    done = subprocess.run(cmd, env=env, check=True, stderr=subprocess.DEVNULL,
                          stdout=subprocess.DEVNULL if stages is None else subprocess.PIPE)
    u1, s1 = children_cpu()
    if stages is not None:
        for name, cpu in json.loads(done.stdout.splitlines()[-1]).items():
            stages[name] = stages.get(name, 0.0) + cpu
    return u1 - u0, s1 - s0


def breakdown(stages, decode) -> str:
    return ", ".join(f"{name} {cpu:.2f} ({cpu / decode:.2f}x)" for name, cpu in stages.items())


def bare_decode(paths) -> float:
    code = ("import sys, laspy\n"
            "for p in sys.argv[1:]:\n"
            "    with laspy.open(p, laz_backend=laspy.LazBackend.LazrsParallel) as f:\n"
            "        for chunk in f.chunk_iterator(2_000_000): pass\n")
    return sum(run([sys.executable, "-c", code, *map(str, paths)], HERE,
                   {"RAYON_NUM_THREADS": "1"}))


STAGES = """
import json, resource, time
stages = {}
def stage(name, t0=[0.0]):
    r = resource.getrusage(resource.RUSAGE_SELF)
    now = r.ru_utime + r.ru_stime
    stages[name] = stages.get(name, 0.0) + now - t0[0]
    t0[0] = now
"""

CHEAPEST_STORE = STAGES + """
import sys, numpy as np
from oysterflow import pointcloud
from oysterflow.tiling.store import _cells_of, part_names, part_range
stage("start-up and imports")
files = [pointcloud.check_file(p) for p in sys.argv[3:]]
for label, (path, part, n_parts) in part_names(files).items():  # the partition's parts
    start, stop = part_range(path, part, n_parts)
    raw, done = np.empty((3, stop - start), dtype=np.int32), 0
    for chunk, scales, offsets in pointcloud.iter_records(path, start=start, stop=stop):
        for k, name in enumerate("XYZ"):
            raw[k, done:done + len(chunk)] = chunk[name]
        done += len(chunk)
    stage("decode")
    if sys.argv[1] == "decode":
        continue
    cx, cy = _cells_of(raw, scales, offsets, 0.5)
    cx -= cx.min()
    cy -= cy.min()
    key = (cx * (cy.max() + 1) + cy).astype(np.uint16)  # a part's cells fit in 16 bits
    stage("cell keys")
    order = np.argsort(key, kind="stable")
    counts = np.bincount(key)
    stage("radix sort")
    with open(f"{sys.argv[2]}/{label}.raw", "wb") as f:
        f.write(counts.tobytes())
        for k in range(3):
            f.write(np.take(raw[k], order).tobytes())
    stage("gather and write")
print(json.dumps(stages))
"""

TILE_FLOOR = STAGES + """
import sys
from oysterflow.cli import tile  # the tile job's imports
from oysterflow import centerline, geoparquet, lift, orientation, tilejob, tiling, uncertainty
from oysterflow.clip import CellIndex
stage("start-up and imports")
index, outlines, name, parts = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
tiles, row, crs, shells, rows = tilejob.tile_outlines(index, outlines, name)
router = tiling.router_of(tiles, row, shells, 0.05)
stage("outlines and router")
xyz = tiling.load_tile_points(parts, tiling.halo_bounds(tiles, row), crs, "check", router=router)
stage("store read")
CellIndex(xyz)
stage("bucketing")
print(json.dumps(stages))
"""


def floor(args, work, clouds, decode, index, outlines, tiles):
    """The floor section (see the module docstring)."""
    raw = work / "raw"
    raw.mkdir(exist_ok=True)
    paths = [str(raw), *map(str, clouds)]
    store_stages = {}
    own = sum(run([sys.executable, "-c", CHEAPEST_STORE, "decode", *paths], HERE,
                  {"RAYON_NUM_THREADS": "1"}, {}))
    cheapest = sum(run([sys.executable, "-c", CHEAPEST_STORE, "store", *paths], HERE,
                       {"RAYON_NUM_THREADS": "1"}, store_stages))
    for path in raw.glob("*.raw"):
        path.unlink()
    partition = args.partition_cpu
    print(f"  floor of the store: the partition's own decode (pointcloud.iter_records, one "
          f"process) {own:.2f} CPU-s = {own / decode:.2f}x the bare decode; the cheapest "
          f"write (that decode, cell keys, one radix sort, raw planes) {cheapest:.2f} CPU-s = "
          f"{cheapest / decode:.2f}x; this partition {partition:.2f} CPU-s = "
          f"{partition / decode:.2f}x")
    print(f"    the cheapest write by stage, CPU-s (x the decode): "
          f"{breakdown(store_stages, decode)}")
    parts = [str(p) for p in sorted((work / "this" / "store").glob("*.cells"))]
    full = unavoidable = 0.0
    tile_stages = {}
    for name in tiles["tile"]:
        full += sum(run([*OYSTERFLOW, "tile", name, "--tiles", str(index), "--outlines",
                         str(outlines), "--points", *parts, "-o", str(work / "floor.parquet")],
                        HERE, {"OMP_NUM_THREADS": "1"}))
        unavoidable += sum(run([sys.executable, "-c", TILE_FLOOR, str(index), str(outlines),
                                name, *parts], HERE, {"OMP_NUM_THREADS": "1"}, tile_stages))
    start = sum(run([sys.executable, "-c", "import sys"], HERE))
    print(f"  floor of the tile phase, {len(tiles['tile'])} tiles: the jobs {full:.2f} CPU-s "
          f"= {full / decode:.2f}x the decode; start-up, imports, store read and bucketing "
          f"{unavoidable:.2f} CPU-s = {unavoidable / decode:.2f}x (of which a bare Python "
          f"start {start * len(tiles['tile']):.2f} CPU-s); the per-shell work "
          f"{full - unavoidable:.2f} CPU-s = {(full - unavoidable) / decode:.2f}x")
    print(f"    the unavoidable part by stage, CPU-s (x the decode): "
          f"{breakdown(tile_stages, decode)}")
    total = (cheapest + unavoidable) / decode
    print(f"  floor of store + tile phase: {total:.2f}x the decode, against "
          f"{(partition + full) / decode:.2f}x for this checkout")


def compare_tables(a, b) -> str:
    import pyarrow.parquet as pq

    ta, tb = pq.read_table(a), pq.read_table(b)
    if ta.column("status").to_pylist() != tb.column("status").to_pylist():
        return "status differs"
    diffs = []
    only = sorted(set(ta.column_names) ^ set(tb.column_names))
    for name in ta.column_names:
        if name in only:
            continue
        col = ta.column(name)
        if name == "geometry" or not (col.type.equals("double") or str(col.type).startswith("int")):
            continue
        x = np.asarray(col.to_numpy(zero_copy_only=False), dtype=float)
        y = np.asarray(tb.column(name).to_numpy(zero_copy_only=False), dtype=float)
        same_nan = np.array_equal(np.isnan(x), np.isnan(y))
        worst = np.nanmax(np.abs(x - y)) if np.isfinite(x).any() else 0.0
        diffs.append(f"{name} {worst:.3g}" + ("" if same_nan else " (NaN differ)"))
    return ("status equal; largest differences: " + ", ".join(diffs)
            + (f"; columns of one table only: {', '.join(only)}" if only else ""))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True, type=Path, help="the other checkout's src")
    ap.add_argument("--reef", type=Path, default=Path("/tmp/oysterflow-reef-scale/reef-1-16"))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--work-dir", type=Path, default=None)
    ap.add_argument("--floor", action="store_true", help="also print the floor section")
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    from oysterflow import pointcloud
    from oysterflow.tiling import store

    work = Path(args.work_dir or tempfile.mkdtemp(prefix="tile-cpu-"))
    clouds = sorted(args.reef.glob("cloud_*.laz"))
    outlines = args.reef / "outlines.gpkg"
    files = [pointcloud.check_file(p) for p in clouds]
    n_points = sum(f.point_count for f in files)
    parts = store.part_names(files)
    print(f"reef {args.reef}: {n_points:,} points in {len(clouds)} files, {len(parts)} parts; "
          f"load average {os.getloadavg()[0]:.1f}")
    decode = bare_decode(clouds)
    print(f"  bare decode: {decode:.2f} CPU-s ({decode / n_points * 1e9:.0f} ns a point)")
    sources = {"baseline": args.baseline, "this": HERE}
    for name, src in sources.items():
        commit = subprocess.run(["git", "-C", str(src), "log", "-1", "--format=%h %s"],
                                capture_output=True, text=True).stdout.strip()
        print(f"  {name}: {src} ({commit or 'not a git checkout'})")
    beyond = {}
    for name, src in sources.items():
        cpu = 0.0
        for part, (path, k, n) in parts.items():
            cpu += sum(run([*OYSTERFLOW, "partition", str(path), "-o",
                            str(work / name / "store" / f"{part}.cells"), "--part", str(k),
                            "--parts", str(n), "--threads", "1"], src))
        beyond[name] = (cpu - decode) / n_points * 1e6
        args.partition_cpu = cpu
        print(f"  partition, {name}: {cpu:.2f} CPU-s, beyond the decode "
              f"{beyond[name]:.3f} CPU-s per million points")
    same = all(filecmp.cmp(work / "baseline" / "store" / f"{p}.cells",
                           work / "this" / "store" / f"{p}.cells", shallow=False) for p in parts)
    size = {name: sum(p.stat().st_size for p in (work / name / "store").glob("*.cells"))
            for name in sources}
    laz = sum(c.stat().st_size for c in clouds)
    print(f"  partition beyond the decode, this / baseline: "
          f"{beyond['this'] / beyond['baseline']:.2f}; part files byte-identical: {same}; "
          f"store on disk / input LAZ: baseline {size['baseline'] / laz:.2f}, "
          f"this {size['this'] / laz:.2f}")
    index = work / "tiles.parquet"
    run([*OYSTERFLOW, "tiles", str(outlines), "-o", str(index), "--tile-size", "auto",
         "--points", *map(str, clouds)], HERE)
    import pyarrow.parquet as pq

    tiles = pq.read_table(index, columns=["tile", "n_outlines"]).to_pydict()
    tile = tiles["tile"][int(np.argmax(tiles["n_outlines"]))]
    print(f"  tile {tile}: {max(tiles['n_outlines'])} outlines")
    cpu = {name: [] for name in sources}
    for _ in range(args.runs):
        for name, src in sources.items():
            cpu[name].append(run([*OYSTERFLOW, "tile", tile, "--tiles", str(index),
                                  "--outlines", str(outlines), "--points",
                                  *map(str, sorted((work / name / "store").glob("*.cells"))),
                                  "-o", str(work / name / "tile.parquet")], src,
                                 {"OMP_NUM_THREADS": "1"}))
    median = {}
    for name, runs in cpu.items():
        median[name] = float(np.median([u + s for u, s in runs]))
        listed = ", ".join(f"{u:.2f} + {s:.2f}" for u, s in runs)
        print(f"  tile job, {name}: user + system {listed} CPU-s; median {median[name]:.2f}")
    print(f"  tile job, this / baseline: {median['this'] / median['baseline']:.2f}")
    print("  tile tables: " + compare_tables(work / "baseline" / "tile.parquet",
                                             work / "this" / "tile.parquet"))
    if args.floor:
        floor(args, work, clouds, decode, index, outlines, tiles)
    print(f"  load average now {os.getloadavg()[0]:.1f}; work dir {work}")


if __name__ == "__main__":
    main()
