"""Cleaning methods compared: accuracy of length_3d and cost per shell.

On generated reefs with known truth (:mod:`oysterflow.synth_cloud`): the
shipped demo bed, and a steeper, more undulating bed seen by four TLS-like
scanners (noise along their beams). Shells are convex up and down, some
strongly arched. For each density and method it prints, over the shells
without encrusters, the median and 90th percentile of
|length_3d − true| / true, the shells lifted, and the lift's CPU seconds per
shell (clip + clean + lift, the 2D central lines excluded), with the cost of
``outlier`` measured in the same run as the baseline.

Run: ``.venv/bin/python benchmarks/cleaning_accuracy.py [--n-shells 300]
[--densities 20 150] [--methods surface outlier poisson]``
"""

from __future__ import annotations

import argparse

import numpy as np

from oysterflow.centerline import centerlines
from oysterflow.clean import Cleaning
from oysterflow.lift import lift_shells
from oysterflow.synth import reef
from oysterflow.synth_cloud import Bed, ReefScene, sample_cloud

METHODS = {
    "none": Cleaning("none"),
    "outlier": Cleaning("outlier"),
    "surface": Cleaning("surface"),
    "surface-plane": Cleaning("surface", fit_degree=1, fit_radius=0.005),
    "poisson": Cleaning("poisson"),
}


def scene_of(kind: str, n_shells: int, seed: int):
    r = reef(n_shells, seed=seed)
    x0, y0 = r["outline"][0].bounds[:2]
    if kind == "demo":
        return ReefScene(r, seed=seed), None
    bed = Bed(x0=x0, y0=y0, slope_x=0.25, slope_y=-0.2, amplitude=0.05,
              wavelength_x=1.1, wavelength_y=0.9)
    scene = ReefScene(r, seed=seed, bed=bed)
    import shapely

    xmin, ymin, xmax, ymax = shapely.total_bounds(r["outline"])
    corners = np.array([[xmin - 1, ymin - 1], [xmax + 1, ymin - 1], [xmin - 1, ymax + 1],
                        [xmax + 1, ymax + 1]])
    scanners = np.c_[corners, bed(corners[:, 0], corners[:, 1]) + 1.6]
    return scene, scanners


def cpu() -> float:
    """CPU seconds of this process and its finished children (the Poisson worker)."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def errors(out, truth):
    keep = (~truth["encrusted"]) & (out["status"] == "ok")
    rel = np.abs(out["length_3d"][keep] - truth["length_3d_true"][keep]) / truth[
        "length_3d_true"][keep]
    return rel, keep


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-shells", type=int, default=300)
    parser.add_argument("--densities", type=float, nargs="+", default=[20.0, 150.0])
    parser.add_argument("--beds", nargs="+", default=["demo", "tls"])
    parser.add_argument("--methods", nargs="+", default=list(METHODS))
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()
    print(f"{'bed':5} {'pts/cm²':>7} {'method':16} {'median %':>8} {'p90 %':>6} "
          f"{'lifted':>7} {'ms/shell':>8} {'x outlier':>9}")
    for kind in args.beds:
        scene, scanners = scene_of(kind, args.n_shells, args.seed)
        truth = scene.truth()
        lines = centerlines(scene.reef["outline"])["geometry"]
        for density in args.densities:
            xyz = sample_cloud(scene, density, seed=args.seed, scanners=scanners)
            cost = {}
            for name in ["outlier"] + [m for m in args.methods if m != "outlier"]:
                t0 = cpu()
                out = lift_shells(xyz, scene.reef["outline"], lines, METHODS[name])
                cost[name] = (cpu() - t0) / len(lines)
                if name not in args.methods:
                    continue
                rel, keep = errors(out, truth)
                total = int((~truth["encrusted"]).sum())
                print(f"{kind:5} {density:7.0f} {name:16} {100 * np.median(rel):8.3f} "
                      f"{100 * np.quantile(rel, 0.9):6.2f} {keep.sum():3d}/{total:3d} "
                      f"{1e3 * cost[name]:8.1f} {cost[name] / cost['outlier']:9.2f}", flush=True)


if __name__ == "__main__":
    main()
