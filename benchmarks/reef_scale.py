"""Reef scale: the whole workflow against the bare decode, and a rebuild, on Stetten-like reefs.

Builds synthetic reefs at the Stetten densities (22 shells/m², 150 points/cm²)
over a share of the reef's 459 m² (``--scales 64 16 4``: 1/64, 1/16, 1/4; 1
is the whole reef), with the cloud in several LAZ files, then prints for each,
in one run:

* the bare decode of the same files (laspy, ``LazBackend.LazrsParallel``);
* the whole workflow from a cold start (``snakemake --cores 2`` in a fresh
  folder, own data, no demo), its ratio to the decode, and the cost per point;
* each phase (first start to last end of the jobs of each command, sampled
  every 0.05 s with psutil) and each command's peak RSS (from the same
  samples), and the largest peak RSS of all jobs (``getrusage``, exact);
* the disk taken by the intermediates (``results/store``, ``results/tiles``)
  against the input LAZ;
* a rebuild after appending 10 outlines to the outline file: its time as a
  share of the full run, the jobs it ran, and whether any read the raw cloud.

``--sparse`` also builds a sparse reef, 1000 shells at 2 shells/m² and 60
points/cm² (about 300 M points on 500 m²). The reefs are generated once into
``--work-dir`` (both cores: one process per LAZ file) and reused.

Run: ``.venv/bin/python benchmarks/reef_scale.py --scales 64 16 4 [--work-dir DIR]``
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from oysterflow.atomic import atomic_path

REEF_AREA = 459.0  # m², Stetten
REEF_SHELLS = 10_284
DENSITY = 150.0  # points per cm²
POINTS_PER_FILE = 25_000_000
SYNTH_SHELLS_PER_M2 = 8.0  # oysterflow.synth.reef places its shells this densely with ease
SNAKEFILE = Path(__file__).resolve().parents[1] / "Snakefile"
PYTHON = Path(sys.executable)


def reef_outlines(n_shells: int, area: float, seed: int):
    """A synthetic reef of ``n_shells`` on ``area`` m². The generator's shells (mean
    length 27 cm) cannot be packed at Stetten's 22 objects/m² (many of which are
    fragments), so denser reefs are generated on a larger square and shrunk to the area:
    the shells shrink with it."""
    import shapely

    from oysterflow.synth import reef

    side = float(np.sqrt(area))
    grow = max(1.0, float(np.sqrt(n_shells / area / SYNTH_SHELLS_PER_M2)))
    x0, y0 = 500000.0, 5300000.0
    r = reef(n_shells, seed=seed, extent=(x0, y0, x0 + side * grow, y0 + side * grow))
    if grow > 1:
        for key in ("outline", "true_line", "reference_line"):
            r[key] = np.array([shapely.affinity.scale(g, 1 / grow, 1 / grow, origin=(x0, y0))
                               for g in r[key]], dtype=object)
        for key in ("length", "width"):
            r[key] = r[key] / grow
        r["center_x"] = x0 + (r["center_x"] - x0) / grow
        r["center_y"] = y0 + (r["center_y"] - y0) / grow
    return r


def _write_band(job):
    """One LAZ file: the points of band ``k`` of ``n`` (in x) of the reef's scene."""
    import laspy
    import shapely

    from oysterflow.synth_cloud import ReefScene

    r, seed, density, k, n, path = job
    os.environ.setdefault("RAYON_NUM_THREADS", "1")
    scene = ReefScene(r, seed=seed)
    xmin, ymin, xmax, ymax = shapely.total_bounds(r["outline"]) + np.array([-0.1, -0.1, 0.1, 0.1])
    x0, x1 = xmin + (xmax - xmin) * k / n, xmin + (xmax - xmin) * (k + 1) / n
    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales = np.array([1e-4, 1e-4, 1e-4])
    header.offsets = np.array([np.floor(xmin), np.floor(ymin), np.floor(scene.bed.z0 - 10)])
    from pyproj import CRS

    header.add_crs(CRS.from_user_input("EPSG:25833"))
    per_m2 = density * 1e4
    strips = max(int(np.ceil((x1 - x0) * (ymax - ymin) * per_m2 / 2_000_000)), 1)
    edges = np.linspace(ymin, ymax, strips + 1)
    total = 0
    # the temporary name keeps .laz, by which laspy compresses
    with atomic_path(path) as tmp, laspy.open(tmp, mode="w", header=header,
                                              laz_backend=laspy.LazBackend.LazrsParallel) as writer:
        for s in range(strips):
            rng = np.random.default_rng([seed, k, s])
            m = rng.poisson((x1 - x0) * (edges[s + 1] - edges[s]) * per_m2)
            xy = rng.uniform([x0, edges[s]], [x1, edges[s + 1]], size=(m, 2))
            z = scene.z(xy) + rng.normal(0.0, 0.0005, m)
            flying = rng.random(m) < 0.001
            z[flying] += rng.choice([-1, 1], flying.sum()) * rng.uniform(0.02, 0.1, flying.sum())
            record = laspy.ScaleAwarePointRecord.zeros(m, header=header)
            record.x, record.y, record.z = xy[:, 0], xy[:, 1], z
            writer.write_points(record)
            total += m
    return total


def make_reef(work: Path, n_shells: int, area: float, density: float, seed: int = 1):
    """Outlines and a cloud in LAZ files of about POINTS_PER_FILE points (cached)."""
    from oysterflow.cli.demo import DEMO_CRS, write_vector

    work.mkdir(parents=True, exist_ok=True)
    done = work / "done"
    if done.exists():
        return sorted(work.glob("cloud_*.laz"))
    r = reef_outlines(n_shells, area, seed)
    n_files = max(2, round(area * density * 1e4 / POINTS_PER_FILE))
    paths = [work / f"cloud_{k + 1:02d}.laz" for k in range(n_files)]
    t0 = time.perf_counter()
    # not fork: this process may already hold lazrs' and the sampler's threads
    import multiprocessing

    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("forkserver")) as pool:
        n = sum(pool.map(_write_band, [(r, seed, density, k, n_files, p)
                                      for k, p in enumerate(paths)]))
    write_vector(work / "outlines.gpkg", r["outline"],
                 {"shell_id": r["shell_id"], "overlap": r["overlap"],
                  "convexity": r["convexity"].astype(str)}, DEMO_CRS)
    print(f"  generated {n_shells} shells (mean length {r['length'].mean():.3f} m), {n:,} "
          f"points in {n_files} files in {time.perf_counter() - t0:.0f} s", flush=True)
    done.write_text(f"{n}\n")
    return paths


def bare_decode(paths) -> tuple[float, int, float]:
    """Wall time, points and CPU time (all threads) of decoding every file."""
    import laspy

    t0, c0 = time.perf_counter(), time.process_time()
    n = 0
    for p in paths:
        with laspy.open(p, laz_backend=laspy.LazBackend.LazrsParallel) as f:
            for chunk in f.chunk_iterator(2_000_000):
                n += len(chunk)
    return time.perf_counter() - t0, n, time.process_time() - c0


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


class JobSampler(threading.Thread):
    """Samples every ``oysterflow`` process under this one: each command's first and
    last time seen, its largest RSS and the CPU time of each of its processes (as last
    seen, at most one interval before it ended)."""

    def __init__(self, interval: float = 0.05):
        super().__init__(daemon=True)
        self.interval, self.stop, self.seen, self.cpu = interval, threading.Event(), {}, {}

    def run(self):
        import psutil

        me = psutil.Process()
        while not self.stop.is_set():
            now = time.perf_counter()
            for p in me.children(recursive=True):
                try:
                    cmd = p.cmdline()
                    rss = p.memory_info().rss
                    times = p.cpu_times()
                except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                    continue
                names = [Path(c).name for c in cmd[:2]]
                if "oysterflow" not in names or len(cmd) < names.index("oysterflow") + 2:
                    continue
                command = cmd[names.index("oysterflow") + 1]
                first, last, peak, pids = self.seen.get(command, (now, now, 0, set()))
                pids.add(p.pid)
                self.seen[command] = (first, now, max(peak, rss), pids)
                self.cpu[p.pid] = (command, times.user + times.system)
            time.sleep(self.interval)

    def command_cpu(self, command: str) -> float:
        """CPU time of a command's processes, s (all threads)."""
        return sum(cpu for name, cpu in self.cpu.values() if name == command)


def tile_startup_cpu(repeat: int = 3) -> float:
    """CPU time of a tile job's start-up: the interpreter and the imports of
    ``oysterflow tile`` (benchmarks/job_startup.py), median of ``repeat`` runs."""
    imports = ("import oysterflow.cli; oysterflow.cli.hide_unused_imports(); "
               "import oysterflow.cli.tile, oysterflow.centerline, oysterflow.lift, "
               "oysterflow.clean, oysterflow.tiling.store, oysterflow.outlines, "
               "oysterflow.orientation, oysterflow.geoparquet, pyogrio, scipy.spatial")
    cpu = []
    for _ in range(repeat):
        c0 = children_cpu()
        subprocess.run([str(PYTHON), "-c", imports], check=True)
        cpu.append(children_cpu() - c0)
    return float(np.median(cpu))


def slurm_plugin_wait() -> float:
    """Wall time of importing the SLURM executor plugin, which every ``snakemake``
    call does: about 9 s where the SLURM client is installed and slurmctld is down."""
    t0 = time.perf_counter()
    subprocess.run([str(PYTHON), "-c", "import snakemake_executor_plugin_slurm"],
                   capture_output=True)
    return time.perf_counter() - t0


def run_workflow(workdir: Path, config: Path, snakefile: Path = SNAKEFILE, env=None):
    """``snakemake --cores 2`` in ``workdir`` (with ``snakefile``, in ``env``):
    (wall s, stdout+stderr, sampler)."""
    sampler = JobSampler()
    sampler.start()
    t0 = time.perf_counter()
    proc = subprocess.run([str(PYTHON.with_name("snakemake")), "-s", str(snakefile),
                           "--directory", str(workdir), "--configfile", str(config),
                           "--cores", "2"], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    sampler.stop.set()
    sampler.join()
    if proc.returncode:
        raise SystemExit(f"workflow failed in {workdir}:\n{proc.stderr[-4000:]}")
    return wall, proc.stdout + proc.stderr, sampler


def jobs_run(log: str) -> dict:
    import re

    counts = {}
    for rule in re.findall(r"^(?:local)?rule (\w+):", log, re.M):
        counts[rule] = counts.get(rule, 0) + 1
    return counts


def append_outlines(path: Path, n: int = 10) -> None:
    """Append ``n`` outlines (half-size copies of the ``n`` outlines nearest the middle
    of the reef), as a user drawing new shells in one area would."""
    import pyogrio.raw
    import shapely

    meta, _, wkb, fields = pyogrio.raw.read(path)
    polygons = shapely.from_wkb(wkb)
    centres = shapely.centroid(polygons)
    x, y = shapely.get_x(centres), shapely.get_y(centres)
    corner = np.argsort(np.hypot(x - np.median(x), y - np.median(y)))[:n]
    added = np.array([shapely.affinity.scale(polygons[i], 0.5, 0.5) for i in corner])
    names = list(meta["fields"])
    id_column = names.index("shell_id")
    fields = [np.append(f, np.arange(f.max() + 1, f.max() + 1 + n) if k == id_column
                        else f[corner]) for k, f in enumerate(fields)]
    with atomic_path(path) as tmp:
        pyogrio.raw.write(tmp, shapely.to_wkb(np.append(polygons, added)), fields, names,
                          layer=meta.get("layer_name") or path.stem, driver="GPKG",
                          geometry_type="Polygon", crs=meta["crs"])


def du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.exists() else 0


def shell_lengths(path: Path) -> dict:
    import pyarrow.parquet as pq

    t = pq.read_table(path, columns=["shell_id", "status", "length_2d", "length_3d",
                                     "bed_dip", "roll_to_bed"])
    return {k: t.column(k).to_numpy(zero_copy_only=False) for k in t.column_names}


def compare_lengths(a: dict, b: dict) -> str:
    """How two shells tables of the same outlines differ: status and lengths."""
    order_a, order_b = np.argsort(a["shell_id"]), np.argsort(b["shell_id"])
    if not np.array_equal(a["shell_id"][order_a], b["shell_id"][order_b]):
        return "different shells"
    out = [f"{len(order_a)} shells, status equal: "
           f"{np.array_equal(a['status'][order_a], b['status'][order_b])}"]
    for k in ("length_2d", "length_3d"):
        d = np.abs(a[k][order_a] - b[k][order_b])
        out.append(f"{k} differs by at most {np.nanmax(d, initial=0) * 1e3:.4f} mm")
    for k in ("bed_dip", "roll_to_bed"):  # orientation.thin samples each tile's own points
        d = np.abs(a[k][order_a] - b[k][order_b])
        out.append(f"{k} by at most {np.nanmax(d, initial=0):.3f}° ({np.sum(d > 0.1)} "
                   "shells over 0.1°)")
    return ", ".join(out)


def tile_phase(sampler, startup: float) -> str:
    """The tile jobs' number and CPU, and the share of it their start-up takes."""
    jobs = len(sampler.seen.get("tile", (0, 0, 0, ()))[3])
    cpu = sampler.command_cpu("tile")
    if not cpu:
        return "  tile phase: no tile job seen"
    return (f"  tile phase: {jobs} jobs, {cpu:.1f} CPU-s ({cpu / jobs:.1f} per job); start-up "
            f"{startup:.2f} CPU-s a job, {100 * jobs * startup / cpu:.0f}% of the tile phase")


def bench(name: str, n_shells: int, area: float, density: float, work: Path,
          tile_size="auto", compare=()):
    print(f"\n== {name}: {n_shells} shells on {area:.1f} m², {density:g} points/cm²", flush=True)
    reef_dir = work / f"reef-{name}"
    paths = make_reef(reef_dir, n_shells, area, density)
    laz = sum(p.stat().st_size for p in paths)
    decode, n_points, decode_cpu = bare_decode(paths)
    load = os.getloadavg()[0]
    print(f"  {n_points:,} points in {len(paths)} LAZ files ({laz / 1e9:.2f} GB); "
          f"load average before the run {load:.1f}")
    print(f"  bare decode: {decode:.1f} s ({n_points / decode / 1e6:.1f} M points/s), "
          f"{decode_cpu:.1f} CPU-s")
    print(f"  each snakemake call imports the SLURM executor plugin: {slurm_plugin_wait():.1f} s "
          "(about 9 s while slurmctld is down: start it with .ci/slurm-up.sh)")
    run_dir = work / f"run-{name}"
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir()
    shutil.copy(reef_dir / "outlines.gpkg", run_dir / "outlines.gpkg")
    config = run_dir / "config.yaml"
    config.write_text(f"outlines: outlines.gpkg\npoints: [{', '.join(map(str, paths))}]\n"
                      f"reference: null\ntile_size: {tile_size}\ndemo:\n  dir: unused\n")
    children_before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    cpu0 = children_cpu()
    wall, log, sampler = run_workflow(run_dir, config)
    cpu = children_cpu() - cpu0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    decode_after, _, decode_cpu_after = bare_decode(paths)
    print(f"  full workflow, cold: {wall:.1f} s = {wall / decode:.2f}x the decode before it, "
          f"{wall / decode_after:.2f}x the decode after it ({decode_after:.1f} s); "
          f"{wall / n_points * 1e9:.0f} ns per point")
    print(f"  CPU: workflow {cpu:.1f} CPU-s = {cpu / decode_cpu:.2f}x / "
          f"{cpu / decode_cpu_after:.2f}x the decode's CPU before / after it "
          f"({decode_cpu:.1f} / {decode_cpu_after:.1f} CPU-s); load average now "
          f"{os.getloadavg()[0]:.1f}")
    print("  phases (first start to last end; peak RSS per job):")
    for command, (first, last, rss, pids) in sorted(sampler.seen.items(),
                                                    key=lambda kv: kv[1][0]):
        print(f"    {command:<12} {len(pids):>4} jobs  {last - first:7.1f} s  "
              f"{rss / 1e9:5.2f} GB")
    startup = tile_startup_cpu()
    print(tile_phase(sampler, startup))
    print("  CPU per command: " + ", ".join(
        f"{c} {sampler.command_cpu(c):.1f}" for c in sorted(sampler.seen)) + " CPU-s")
    print(f"  largest peak RSS of any job (getrusage): {max(peak, children_before) / 1e6:.2f} GB")
    results = run_dir / "results"
    import pyarrow.parquet as pq

    index = pq.read_table(results / "tiles.parquet", columns=["tile_size", "n_outlines"])
    print(f"  tile_size {tile_size}: {index.num_rows} tiles of "
          f"{index.column('tile_size')[0].as_py():g} m, "
          f"{np.mean(index.column('n_outlines').to_numpy()):.0f} outlines each on average")
    store, tiles = du(results / "store"), du(results / "tiles")
    print(f"  intermediates: store {store / 1e9:.2f} GB + tile tables {tiles / 1e6:.1f} MB = "
          f"{(store + tiles) / laz:.2f}x the input LAZ")
    append_outlines(run_dir / "outlines.gpkg")
    cpu0 = children_cpu()
    rebuild, log2, sampler2 = run_workflow(run_dir, config)
    rebuild_cpu = children_cpu() - cpu0
    jobs = jobs_run(log2)
    raw = [c for c in sampler2.seen if c in ("partition", "tile-points")]
    print(f"  rebuild after appending 10 outlines: {rebuild:.1f} s = "
          f"{100 * rebuild / wall:.1f}% of the full run ({rebuild_cpu:.1f} CPU-s = "
          f"{100 * rebuild_cpu / cpu:.1f}% of its CPU); jobs {jobs}; "
          f"jobs reading the raw cloud: {raw or 'none'}")
    print(tile_phase(sampler2, startup).replace("tile phase", "rebuild's tile phase"))
    print("  CPU per command: " + ", ".join(
        f"{c} {sampler2.command_cpu(c):.1f}" for c in sorted(sampler2.seen)) + " CPU-s")
    for command, (first, last, rss, pids) in sorted(sampler2.seen.items(),
                                                    key=lambda kv: kv[1][0]):
        print(f"    {command:<12} {len(pids):>4} jobs  {last - first:7.1f} s  "
              f"{rss / 1e9:5.2f} GB")
    lengths = shell_lengths(results / "shells.parquet")
    for size in compare:
        # the same store, another tile size: every tile runs again, then one more rebuild
        other = run_dir / f"config-{size}.yaml"
        other.write_text(config.read_text().replace(f"tile_size: {tile_size}\n",
                                                    f"tile_size: {size}\n"))
        shutil.rmtree(results / "tiles")
        (results / "tiles.parquet").unlink()
        cpu0 = children_cpu()
        again, _, sampler3 = run_workflow(run_dir, other)
        n_tiles = pq.read_metadata(results / "tiles.parquet").num_rows
        print(f"  tile_size {size} on the same store: {n_tiles} tiles, all tiles and what "
              f"follows {again:.1f} s, {children_cpu() - cpu0:.1f} CPU-s")
        print(tile_phase(sampler3, startup))
        print(f"  per-shell results against tile_size {tile_size}: "
              f"{compare_lengths(lengths, shell_lengths(results / 'shells.parquet'))}")
        append_outlines(run_dir / "outlines.gpkg")
        cpu0 = children_cpu()
        again, _, sampler4 = run_workflow(run_dir, other)
        print(f"  its rebuild after appending 10 more outlines: {again:.1f} s, "
              f"{children_cpu() - cpu0:.1f} CPU-s")
        print(tile_phase(sampler4, startup).replace("tile phase", "rebuild's tile phase"))
    return {"points": n_points, "decode": decode, "wall": wall, "rebuild": rebuild,
            "cpu": cpu, "decode_cpu": decode_cpu}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", type=int, nargs="*", default=[64, 16, 4],
                        help="reef shares to run, as 1/N of the Stetten reef (default: 64 16 4)")
    parser.add_argument("--sparse", action="store_true",
                        help="also a sparse reef: 1000 shells at 2 shells/m², 60 points/cm² "
                        "(about 300 M points)")
    parser.add_argument("--work-dir", type=Path, default=Path("/tmp/oysterflow-reef-scale"))
    parser.add_argument("--keep", action="store_true", help="keep the run folders")
    parser.add_argument("--tile-size", default="auto",
                        help="config key tile_size of the runs (default: %(default)s)")
    parser.add_argument("--compare-tile-size", nargs="*", default=[],
                        help="after the rebuild, run every tile again at these tile sizes "
                        "on the same store, and a rebuild after each")
    args = parser.parse_args()
    runs = {}
    for scale in args.scales:
        name = f"1-{scale}"
        runs[name] = bench(name, round(REEF_SHELLS / scale), REEF_AREA / scale, DENSITY,
                           args.work_dir, args.tile_size, args.compare_tile_size)
        if not args.keep:
            shutil.rmtree(args.work_dir / f"run-{name}", ignore_errors=True)
    if args.sparse:
        runs["sparse"] = bench("sparse", 1000, 500.0, 60.0, args.work_dir, args.tile_size,
                               args.compare_tile_size)
    if len(runs) > 1:
        print("\nper point (full run / points):")
        base = next(iter(runs.values()))
        for name, r in runs.items():
            per = r["wall"] / r["points"]
            cpu = r["cpu"] / r["points"]
            print(f"  {name:<8} {per * 1e9:6.0f} ns  ({per / (base['wall'] / base['points']):.2f}x "
                  f"the first); CPU {cpu * 1e9:.0f} ns "
                  f"({cpu / (base['cpu'] / base['points']):.2f}x the first); "
                  f"decode {r['decode'] / r['points'] * 1e9:.0f} ns")


if __name__ == "__main__":
    main()
