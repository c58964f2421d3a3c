"""Peak memory of a tile job with the Poisson cleaning, its worker process included.

On the reef of ``pointcloud_throughput.py`` (generated once in --work-dir,
150 points/cm²), it writes the tiles' points (``oysterflow tile-points``),
then runs the job of the largest tile, ``oysterflow tile ... --method
poisson``, under ``/usr/bin/time -v``. It prints the job's peak RSS as
``time`` reports it (the largest single process), the peak of the job's own
process and of its Poisson worker (VmHWM, read from /proc while the job
runs), their sum (a bound on the two together; target < 2 GB), and the
shells of each status.

Run: ``.venv/bin/python benchmarks/poisson_memory.py [--work-dir /tmp/oysterflow-bench-cloud]``
(Linux: /proc and /usr/bin/time).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).parent))
from pointcloud_throughput import make_reef  # noqa: E402

from oysterflow import tiling  # noqa: E402


def high_water(pid: int) -> int:
    """VmHWM of a process, kB (0 once it has ended)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return 0
    found = re.search(r"VmHWM:\s+(\d+) kB", status)
    return int(found.group(1)) if found else 0


def descendants(pid: int) -> list[int]:
    """Processes below ``pid``, from /proc/<pid>/task/*/children."""
    found = []
    for children in Path(f"/proc/{pid}/task").glob("*/children"):
        try:
            found += [int(c) for c in children.read_text().split()]
        except OSError:
            continue
    return found + [d for c in found for d in descendants(c)]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work-dir", default="/tmp/oysterflow-bench-cloud")
    parser.add_argument("--n-shells", type=int, default=125)
    parser.add_argument("--density", type=float, default=150.0)
    parser.add_argument("--tile-size", type=float, default=tiling.DEFAULT_TILE_SIZE)
    args = parser.parse_args()
    work = make_reef(Path(args.work_dir), args.n_shells, args.density)
    exe = [sys.executable, "-m", "oysterflow"]
    idx, tiles = work / "poisson-tiles.parquet", work / "poisson-tiles"
    subprocess.run([*exe, "tiles", str(work / "outlines.gpkg"), "--tile-size",
                    str(args.tile_size), "-o", str(idx)], check=True, capture_output=True)
    subprocess.run([*exe, "tile-points", str(work / "cloud.laz"), "--tiles", str(idx),
                    "--outlines", str(work / "outlines.gpkg"), "--out-dir", str(tiles)],
                   check=True, capture_output=True)
    index, _ = tiling.read_index(idx)
    sizes = {name: tiling.count_points(tiles / f"{name}.xyz") for name in index["tile"]}
    big = max(sizes, key=sizes.get)
    out = work / "poisson-tile.parquet"
    t0 = time.perf_counter()
    job = subprocess.Popen(["/usr/bin/time", "-v", *exe, "tile", big, "--tiles", str(idx),
                            "--outlines", str(work / "outlines.gpkg"), "--points",
                            str(tiles / f"{big}.xyz"), "--method", "poisson", "-o", str(out)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peaks = {}  # pid -> VmHWM, kB
    while job.poll() is None:
        for pid in descendants(job.pid):
            peaks[pid] = max(peaks.get(pid, 0), high_water(pid))
        time.sleep(0.05)
    wall = time.perf_counter() - t0
    report = job.stderr.read()
    if job.returncode:
        raise SystemExit(report)
    reported = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", report).group(1))
    ranked = sorted(peaks.values(), reverse=True)
    statuses = pq.read_table(out, columns=["status"]).column("status").to_pylist()
    counts = {s: statuses.count(s) for s in sorted(set(statuses))}
    print(f"largest tile {big}: {sizes[big]:,} points, {len(statuses)} rows {counts}, "
          f"{wall:.1f} s")
    print(f"peak RSS (/usr/bin/time -v, the largest process): {reported / 1024**2:.2f} GB")
    print(f"VmHWM of the job and its worker: "
          f"{', '.join(f'{kb / 1024**2:.2f}' for kb in ranked[:2])} GB, "
          f"sum {sum(ranked[:2]) / 1024**2:.2f} GB (target < 2 GB)")


if __name__ == "__main__":
    main()
