"""Coverage of the per-shell length intervals on generated reefs with a known truth.

For each seed: a generated reef (``oysterflow.synth.reef``) on a tilted,
undulating bed with convex-up and convex-down, curved and encrusted shells
(``oysterflow.synth_cloud``), sampled at --density points/cm² (cached in
--work-dir), then the 2D central lines, the lift and the intervals of
:mod:`oysterflow.uncertainty`. Prints, for the shells without encrusters,
the share of 95 % intervals holding the true 2D and 3D length (target
90-98 %) and the median half-width relative to the length (target <= 2 %),
and the cost of the redrawn outlines against the 2D lines and the lift of
the same shells. ``--table`` writes the per-shell figures as Parquet.

Run: ``.venv/bin/python benchmarks/uncertainty_calibration.py [--seeds 31 32] [--n 300]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import laspy
import numpy as np

from oysterflow import synth, uncertainty
from oysterflow.centerline import centerlines
from oysterflow.lift import lift_shells
from oysterflow.synth_cloud import ReefScene, write_cloud


def lift_each(xyz, outlines, lines) -> dict:
    """The lift shell by shell on the points under each outline's bounds; a shell
    whose lift raises gets a NaN length and is left out."""
    length = np.full(len(outlines), np.nan)
    order = np.argsort(xyz[:, 0])
    x = xyz[order, 0]
    for i, (outline, line) in enumerate(zip(outlines, lines, strict=True)):
        x0, y0, x1, y1 = outline.bounds
        near = order[np.searchsorted(x, x0):np.searchsorted(x, x1, side="right")]
        near = near[(xyz[near, 1] >= y0) & (xyz[near, 1] <= y1)]
        try:
            length[i] = lift_shells(xyz[near], [outline], [line])["length_3d"][0]
        except IndexError:
            print(f"  lift failed on shell {i + 1}")
    return {"length_3d": length}


def run_seed(work: Path, seed: int, n: int, density: float) -> dict:
    reef = synth.reef(n, seed=seed)
    scene = ReefScene(reef, seed=seed)
    path = work / f"reef_{seed}_{n}_{density:g}.las"
    if not path.exists():
        work.mkdir(parents=True, exist_ok=True)
        write_cloud(scene, [path], density=density, seed=seed)
    las = laspy.read(path)
    xyz = np.c_[las.x, las.y, las.z]
    truth = scene.truth()
    t0 = time.perf_counter()
    lines = centerlines(reef["outline"])
    t_2d = time.perf_counter() - t0
    t0 = time.perf_counter()
    lifted = lift_each(xyz, reef["outline"], lines["geometry"])
    t_lift = time.perf_counter() - t0
    t0 = time.perf_counter()
    spread = uncertainty.length_spread(reef["outline"], seed=seed)
    t_spread = time.perf_counter() - t0
    bounds = uncertainty.intervals(lines["length_2d"], lifted["length_3d"], spread["spread"])
    return {"seed": np.full(n, seed), "length_2d": lines["length_2d"],
            "length_3d": lifted["length_3d"], "true_2d": truth["length_2d_true"],
            "true_3d": truth["length_3d_true"], "encrusted": truth["encrusted"],
            "spread": spread["spread"], "rule_change": spread["rule_change"],
            "hinge_rule": lines["hinge_rule"],
            "distal_rule": lines["distal_rule"], **bounds,
            "_cost": (t_2d, t_lift, t_spread)}


def report(r: dict) -> None:
    clean = ~r["encrusted"] & np.isfinite(r["length_3d"])
    for dim in ("2d", "3d"):
        lo, hi, true = r[f"length_{dim}_lo"], r[f"length_{dim}_hi"], r[f"true_{dim}"]
        cover = ((lo <= true) & (true <= hi))[clean].mean()
        half = ((hi - lo) / 2 / r[f"length_{dim}"])[clean]
        err = np.abs(r[f"length_{dim}"] - true)[clean] / true[clean]
        print(f"  {dim.upper()}: coverage {cover:.1%} of {clean.sum()} shells without "
              f"encrusters, median half-width {np.median(half):.2%} "
              f"(median |error| {np.median(err):.2%}, p90 {np.quantile(err, 0.9):.2%})")
    t_2d, t_lift, t_spread = r["_cost"]
    print(f"  cost: redrawn outlines {t_spread:.2f} s = {t_spread / t_2d:.1f}x the 2D lines, "
          f"{t_spread / (t_2d + t_lift):.0%} of 2D lines + lift ({t_2d + t_lift:.2f} s)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[31, 32])
    parser.add_argument("--n", type=int, default=300)
    parser.add_argument("--density", type=float, default=20.0)
    parser.add_argument("--work-dir", default="/tmp/oysterflow-bench-uncertainty")
    parser.add_argument("--table", default=None, help="write the per-shell figures (.parquet)")
    args = parser.parse_args()
    results = []
    for seed in args.seeds:
        r = run_seed(Path(args.work_dir), seed, args.n, args.density)
        print(f"seed {seed}, {args.n} shells at {args.density:g} points/cm²:")
        report(r)
        results.append(r)
    if args.table:
        import pyarrow as pa
        import pyarrow.parquet as pq

        keys = [k for k in results[0] if not k.startswith("_")]
        pq.write_table(pa.table({k: np.concatenate([r[k] for r in results]) for k in keys}),
                       args.table)


if __name__ == "__main__":
    main()
