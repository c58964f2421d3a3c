"""Speed of the 2D central line, per shell and end to end.

Prints, in one run on the same generated outlines:

- ms per shell of :func:`oysterflow.centerline.centerlines` (in process, one thread);
- the wall time of ``oysterflow centerlines`` from a GeoPackage to GeoParquet for
  the Stetten count of 10,284 outlines, start-up included, on one thread and on
  ``--threads`` threads (worker processes; runs alternated, best of ``--repeat``),
  and the ratio; with each run's CPU time (user + system, of the command and
  its workers), which other load on the machine changes less than the wall
  time;
- how many cores the machine lent the run: the speed-up of a GIL-free task
  (numpy's sort) on two threads against one, measured between the command's
  runs, and the load average before and after: on a shared machine the
  thread ratio means nothing unless that speed-up is near 2;
- the fixed cost of the command: its wall time on the first 10 of the
  outlines (interpreter start-up, imports, reading, writing, exit), best of
  ``--repeat``, timed between the command's runs;
- the targets' figures last, one line each (``TARGET ...``);
- with ``--baseline SRC``, the same command run from another source tree
  (``PYTHONPATH=SRC``, e.g. ``/work/main/src``), alternated with this one's
  runs, and the ratio of their best times, and of their median times, on
  each thread count (on a shared machine, the medians of ``--repeat 10``
  or more tell small differences apart better);
- where pygeoops is installed (``pip install .[bench]``), ms per shell of
  ``pygeoops.centerline(extend=True, simplifytolerance=0)`` in process on a
  sample of the same shells, timed between the command's runs (best of
  ``--repeat``), and how many times longer that is than the command's whole
  process per shell.

``--mix reef`` draws the reef mix of :func:`oysterflow.synth.random_shell_params`
(point-picked and freehand outlines) with a fifth of wide curved shells;
``--mix simple`` draws
shells of 100-150 vertices, as hand-picked outlines of simple shapes come.

Usage: ``python benchmarks/centerline_speed.py [--mix reef|simple] [--n 10284]
[--sample 300] [--threads 2] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from oysterflow import synth
from oysterflow.centerline import centerlines
from oysterflow.outlines import write_vector

STETTEN_COUNT = 10_284


def outlines(n, seed=0, mix="reef"):
    """``n`` shells of the reef mix with a fifth of wide curved shells (or of
    100-150 vertices each, ``mix="simple"``) laid on a grid (no overlap test
    needed)."""
    rng = np.random.default_rng(seed)
    p = synth.random_shell_params(rng, n, wide_share=0.2 if mix == "reef" else 0.0)
    if mix == "simple":
        p["n_vertices"] = rng.integers(100, 151, n)
        p["jitter"] = np.zeros(n)
    side = int(np.ceil(np.sqrt(n)))
    return np.array([
        synth.shell(p["length"][i], p["width"][i], hinge_width=p["hinge_width"][i],
                    bend=p["bend"][i], bumps=p["bumps"][i], n_vertices=int(p["n_vertices"][i]),
                    jitter=p["jitter"][i], azimuth=rng.uniform(0, 360),
                    center=(500000 + 0.7 * (i % side), 5300000 + 0.7 * (i // side)),
                    rng=rng).outline
        for i in range(n)
    ], dtype=object)


def spare_cores(seconds=0.3):
    """Speed-up of numpy's sort (GIL-free) on two threads against one: about 2
    where the machine has a core to spare for the second thread, 1 where not."""
    from concurrent.futures import ThreadPoolExecutor

    a = np.random.default_rng(0).random(400_000)
    n = max(1, int(seconds / max(timed(lambda: np.sort(a)), 1e-4) / 2))

    def work(_):
        for _ in range(n):
            np.sort(a)

    one = timed(lambda: work(0) or work(0))
    with ThreadPoolExecutor(2) as pool:
        two = timed(lambda: list(pool.map(work, range(2))))
    return one / two


def cmd_of(gpkg, tmp, threads):
    return [sys.executable, "-m", "oysterflow", "centerlines", str(gpkg), "-o",
            str(tmp / f"{gpkg.stem}.parquet"), "-q", "--threads", str(threads)]


def timed(fn):
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def children_cpu():
    """CPU seconds (user + system) of this process's children waited for so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed_command(cmd, env, cpu):
    """Wall seconds of running ``cmd``; its CPU seconds are appended to ``cpu``."""
    before = children_cpu()
    wall = timed(lambda: subprocess.run(cmd, check=True, env=env, capture_output=True))
    cpu.append(children_cpu() - before)
    return wall


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--mix", choices=["reef", "simple"], default="reef")
    ap.add_argument("--n", type=int, default=STETTEN_COUNT, help="outlines")
    ap.add_argument("--sample", type=int, default=300, help="outlines timed with pygeoops")
    ap.add_argument("--threads", type=int, default=2,
                    help="--threads of the second command run (its worker processes)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each timing (best kept)")
    ap.add_argument("--baseline", metavar="SRC",
                    help="also time the command of this source tree, alternated")
    args = ap.parse_args()

    shells = outlines(args.n, mix=args.mix)
    vertices = np.mean([len(s.exterior.coords) for s in shells])
    print(f"{len(shells)} generated outlines ({args.mix} mix), {vertices:.0f} vertices on average")

    centerlines(shells[:200])  # warm caches
    ours = min(timed(lambda: centerlines(shells)) for _ in range(args.repeat)) / len(shells)
    print(f"oysterflow.centerline: {ours * 1e3:.3f} ms per shell (in process, one thread)")

    try:
        import pygeoops
    except ImportError:
        pygeoops = None
    sample = shells[: args.sample]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    walls, theirs, spare = {1: [], args.threads: []}, [], []
    cpus = {threads: [] for threads in walls}
    base = {threads: [] for threads in walls}
    base_env = None if args.baseline is None else {**env, "PYTHONPATH": args.baseline}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        gpkg, few = Path(tmp) / "outlines.gpkg", Path(tmp) / "few.gpkg"
        write_vector(gpkg, shells, {"shell_id": np.arange(1, len(shells) + 1)}, crs="EPSG:25833")
        write_vector(few, shells[:10], {"shell_id": np.arange(1, 11)}, crs="EPSG:25833")
        fixed = []
        # an installed package has its bytecode compiled: so does the first,
        # untimed, run here (where the environment keeps no bytecode)
        env["PYTHONPYCACHEPREFIX"] = str(Path(tmp) / "pycache")
        for first in (env, base_env):
            if first is not None:
                subprocess.run(cmd_of(gpkg, Path(tmp), 1), check=True, env=first,
                               capture_output=True)
        for _ in range(args.repeat):
            # alternated, pygeoops too: the machine's speed drifts
            for threads in walls:
                cmd = cmd_of(gpkg, Path(tmp), threads)
                walls[threads].append(timed_command(cmd, env, cpus[threads]))
                if base_env is not None:
                    base[threads].append(timed(lambda c=cmd: subprocess.run(
                        c, check=True, env=base_env, capture_output=True)))
            spare.append(spare_cores())
            fixed.append(timed(lambda: subprocess.run(cmd_of(few, Path(tmp), 1), check=True,
                                                      env=env, capture_output=True)))
            if pygeoops is not None:
                theirs.append(timed(lambda: [pygeoops.centerline(
                    s, extend=True, simplifytolerance=0) for s in sample]) / len(sample))
    load_after = os.getloadavg()
    best = {k: min(v) for k, v in walls.items()}
    for threads, wall in best.items():
        print(f"oysterflow centerlines --threads {threads}, GeoPackage -> GeoParquet: "
              f"{wall:.2f} s wall, {wall / len(shells) * 1e3:.3f} ms per shell, start-up, "
              f"reading and writing included (runs, wall / CPU s: "
              + ", ".join(f"{w:.2f} / {c:.2f}" for w, c in zip(walls[threads], cpus[threads],
                                                                 strict=True)) + ")")
    for threads, runs in base.items() if base_env is not None else ():
        print(f"baseline {args.baseline} --threads {threads}: {min(runs):.2f} s wall (runs: "
              + ", ".join(f"{w:.2f}" for w in runs) + f"); this tree / baseline, best against "
              f"best: {best[threads] / min(runs):.3f}, median against median: "
              f"{statistics.median(walls[threads]) / statistics.median(runs):.3f}")
    print(f"fixed cost: the command on 10 outlines, 1 thread: {min(fixed):.2f} s (runs: "
          + ", ".join(f"{f:.2f}" for f in fixed) + ")")
    # runs were alternated: each pair saw about the same machine
    pairs = [a / b for a, b in zip(walls[1], walls[args.threads], strict=True)]
    print(f"machine: load average {load_before[0]:.1f} before, {load_after[0]:.1f} after; "
          "a GIL-free task ran " + ", ".join(f"{x:.2f}" for x in spare)
          + "x faster on 2 threads than on 1 (2: a core to spare, 1: none)")
    lines = [f"TARGET threads: --threads {args.threads} is {best[1] / best[args.threads]:.2f}x "
             f"faster than --threads 1, best against best (run by run: "
             + ", ".join(f"{x:.2f}" for x in pairs) + "; target >= 1.6)"]
    if pygeoops is None:
        lines.append("pygeoops not installed (pip install '.[bench]'): no ratio")
    else:
        print(f"pygeoops.centerline(extend=True, simplifytolerance=0): {min(theirs) * 1e3:.2f} ms "
              f"per shell in process ({len(sample)} shells; runs: "
              + ", ".join(f"{t * 1e3:.2f}" for t in theirs) + ")")
        print(f"ratio: pygeoops / oysterflow in process: {min(theirs) / ours:.0f}x")
        target = 200 if args.mix == "reef" else 40
        for threads, wall in best.items():
            lines.append(f"TARGET pygeoops: pygeoops in process / the whole command on "
                         f"{threads} thread(s): {min(theirs) / (wall / len(shells)):.0f}x "
                         f"(target >= {target}x on the {args.mix} mix)")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
