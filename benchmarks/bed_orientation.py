"""Cost of the orientation to the bed against the rest of the tile job.

Generates (once, cached in --work-dir) a synthetic reef cloud at the Stetten
density (150 points/cm²) and its tile files, then, per tile and three times
in turn (the machine may be shared): the tile job's work without the bed
(read the tile's points, 2D central lines, clean(outlier) + clip + lift) and
:func:`oysterflow.orientation.bed_columns` on the same points. It prints the
best time of each, and the share the bed adds to the tile job (target
<= 30 %), also as the median of the per-round ratios.

With ``--accuracy`` it first prints the accuracy on a generated reef of 24
shells at known yaws on a bed dipping 16.3° (20 points/cm²), as
``tests/test_orientation.py`` checks it: |pitch_to_bed|, the plunges, the
yaw error and |roll_to_bed| of the shells without encrusters, with all the
points and with only those within 1.2 cm of an outline (what
``tile-points --outlines`` keeps).

Run: ``.venv/bin/python benchmarks/bed_orientation.py [--n-shells 60] [--accuracy]``
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from oysterflow import orientation, pointcloud, tiling
from oysterflow.centerline import centerlines
from oysterflow.clean import Cleaning
from oysterflow.lift import Lifting, lift_shells
from oysterflow.outlines import read_outlines


def prepare(work: Path, n_shells: int, density: float, tile_size: float):
    if not (work / "cloud.laz").exists():
        subprocess.run([sys.executable, "-m", "oysterflow", "demo", "--out-dir", str(work),
                        "--n-shells", str(n_shells), "--density", str(density), "--seed", "4"],
                       check=True, capture_output=True)
    outlines = read_outlines(work / "outlines.gpkg")
    tiles = tiling.tile_index(outlines, tile_size)
    if not (work / "tiles").exists():
        files, transforms = pointcloud.check_cloud([work / "cloud.laz"], outlines.crs)
        tiling.write_tile_points(files, transforms, tiles, work / "tiles", outlines=outlines)
    where = {v: i for i, v in enumerate(outlines.ids.tolist())}
    jobs = [(work / "tiles" / f"{name}.xyz", [where[v] for v in ids])
            for name, ids in zip(tiles["tile"], tiles["shell_ids"], strict=True)]
    return outlines, jobs


def tile_job(path, polygons):
    t0 = time.perf_counter()
    xyz = tiling.read_points(path)
    lines = centerlines(polygons)["geometry"]
    lifted = lift_shells(xyz, polygons, lines, Cleaning("outlier"), Lifting())
    return time.perf_counter() - t0, xyz, lifted["geometry"]


def accuracy(work: Path, seed: int = 8, n: int = 24):
    import laspy
    import shapely

    from oysterflow import synth
    from oysterflow.metrics import plunge
    from oysterflow.synth_cloud import Bed, ReefScene, write_cloud

    yaw = np.random.default_rng(seed).uniform(0, 360, n)
    x0, y0 = shapely.total_bounds(synth.reef(n, seed=seed)["outline"])[:2]
    bed = Bed(x0=x0, y0=y0, slope_x=0.15, slope_y=0.25, amplitude=0.01, wavelength_x=3.0,
              wavelength_y=4.0)
    reef = synth.reef(n, seed=seed, azimuth=bed.azimuth_at_yaw(yaw))
    path = work / f"tilted_{seed}.las"
    if not path.exists():
        work.mkdir(parents=True, exist_ok=True)
        write_cloud(ReefScene(reef, seed=seed, bed=bed), [path], density=20.0, seed=seed)
    las = laspy.read(path)
    xyz = np.c_[las.x, las.y, las.z]
    lines = lift_shells(xyz, reef["outline"], centerlines(reef["outline"])["geometry"])["geometry"]
    clean = reef["overlap"] == 0
    dip = np.degrees(np.arctan(np.hypot(bed.slope_x, bed.slope_y)))
    p = plunge(lines)[clean]
    print(f"bed dipping {dip:.2f}°, {clean.sum()} shells without encrusters; plunge "
          f"{p.min():.1f}° to {p.max():.1f}°")
    near = shapely.union_all(shapely.buffer(reef["outline"], 0.012))
    for label, points in (("all points", xyz),
                          ("points within 1.2 cm", xyz[shapely.contains_xy(near, *xyz[:, :2].T)])):
        got = orientation.bed_columns(points, reef["outline"], lines)
        pitch = np.abs(got["pitch_to_bed"][clean])
        error = np.abs((got["yaw_to_bed"] - yaw + 180) % 360 - 180)[clean]
        print(f"  {label}: bed dip median {np.median(got['bed_dip']):.2f}°, |pitch_to_bed| "
              f"median {np.median(pitch):.2f}° (max {pitch.max():.2f}°), yaw error median "
              f"{np.median(error):.2f}° (max {error.max():.2f}°), |roll_to_bed| median "
              f"{np.median(np.abs(got['roll_to_bed'][clean])):.2f}°")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work-dir", default="/tmp/oysterflow-bench-bed")
    parser.add_argument("--n-shells", type=int, default=60)
    parser.add_argument("--density", type=float, default=150.0)
    parser.add_argument("--tile-size", type=float, default=3.0, help="tile side, m")
    parser.add_argument("--accuracy", action="store_true",
                        help="first print the accuracy on a generated tilted bed")
    args = parser.parse_args()
    if args.accuracy:
        accuracy(Path(args.work_dir))
    outlines, jobs = prepare(Path(args.work_dir), args.n_shells, args.density, args.tile_size)
    base, bed, ratios, n_points = [], [], [], 0
    for _ in range(3):
        t_base = t_bed = 0.0
        for path, rows in jobs:
            polygons = outlines.polygons[rows]
            seconds, xyz, lines = tile_job(path, polygons)
            t_base += seconds
            t0 = time.perf_counter()
            orientation.bed_columns(xyz, polygons, lines, others=outlines.polygons)
            t_bed += time.perf_counter() - t0
            n_points = max(n_points, len(xyz))
        base.append(t_base)
        bed.append(t_bed)
        ratios.append(t_bed / t_base)
    print(f"{len(outlines)} shells at {args.density:g} points/cm² in {len(jobs)} tiles "
          f"(largest {n_points:,} points)")
    print(f"tile job without the bed (read, 2D lines, clean+clip+lift): best {min(base):.2f} s")
    print(f"bed_columns (ring fit, pitch/yaw, roll): best {min(bed):.2f} s")
    print(f"bed / tile job: {min(bed) / min(base):.1%} best against best; per round "
          f"{', '.join(f'{r:.1%}' for r in ratios)} (median {np.median(ratios):.1%}; "
          "target <= 30%)")


if __name__ == "__main__":
    main()
