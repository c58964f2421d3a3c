"""Cost of the Poisson cleaning per shell: the code before and after, in one run.

On one generated reef (the demo bed of ``cleaning_accuracy.py``), every shell
is lifted three ways, each timed in CPU seconds of this process and its
finished children (the new code's worker process, its start included), in
turns ``--repeats`` times, the least of each counting:

* ``outlier``: the baseline, ``lift_shells(..., Cleaning("outlier"))``;
* ``old poisson``: the Poisson cleaning as shipped before (open3d on all
  threads, fixed depth, open3d's complete octree to depth 5, every point of
  the strip projected onto the trimmed mesh, then the nearest point per
  node, without the tip rule), in this process;
* ``new poisson``: ``lift_shells(..., Cleaning("poisson"))``.

It prints the cost per shell of each, the Poisson part (minus the
baseline) and the ratio old / new (target >= 10). Run:
``.venv/bin/python benchmarks/poisson_cost.py [--n-shells 60] [--density 150] [--old-depth 7]
[--repeats 3]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from cleaning_accuracy import cpu, scene_of  # noqa: E402

from oysterflow.centerline import centerlines  # noqa: E402
from oysterflow.clean import Cleaning, project_to_surface, remove_outliers  # noqa: E402
from oysterflow.clip import CellIndex  # noqa: E402
from oysterflow.lift import Lifting, lift_line, lift_shells, shell_points  # noqa: E402
from oysterflow.synth_cloud import sample_cloud  # noqa: E402


def old_clean(xyz: np.ndarray, depth: int) -> np.ndarray:
    """The Poisson cleaning before this change (clean.clean with mode poisson)."""
    import open3d as o3d

    xyz = xyz[remove_outliers(xyz)]
    if len(xyz) < 32:
        return xyz
    centre = xyz.mean(axis=0)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz - centre))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16))
    cloud.orient_normals_to_align_with_direction(np.array([0.0, 0.0, 1.0]))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            cloud, depth=depth, linear_fit=False)
    density = np.asarray(density)
    mesh.remove_vertices_by_mask(density < np.quantile(density, 0.05))
    moved, shift = project_to_surface(mesh, xyz - centre)
    return (moved + centre)[shift <= 0.005]


def old_lift(xyz, outlines, lines, depth):
    """length_3d of each shell with the old Poisson cleaning (NaN where none), and
    without the tip rule, as before."""
    index, lifting = CellIndex(xyz), Lifting(rim=0.0)
    lengths = np.full(len(outlines), np.nan)
    for i, (outline, line) in enumerate(zip(outlines, lines, strict=True)):
        _, strip = shell_points(index, outline, line, lifting)
        if strip is not None:
            lengths[i] = lift_line(line, old_clean(strip, depth), lifting, outline=outline)[3]
    return lengths


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-shells", type=int, default=60)
    parser.add_argument("--density", type=float, default=150.0)
    parser.add_argument("--old-depth", type=int, default=7,
                        help="7: the default of Cleaning before; 8: config.yaml's")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3,
                        help="runs of each, in turns (the machine may be shared)")
    args = parser.parse_args()
    scene, _ = scene_of("demo", args.n_shells, args.seed)
    outlines = scene.reef["outline"]
    lines = centerlines(outlines)["geometry"]
    xyz = sample_cloud(scene, args.density, seed=args.seed)
    n = len(outlines)
    truth = scene.truth()
    runs = {
        "outlier": lambda: lift_shells(xyz, outlines, lines, Cleaning("outlier"))["length_3d"],
        "old poisson": lambda: old_lift(xyz, outlines, lines, args.old_depth),
        "new poisson": lambda: lift_shells(xyz, outlines, lines,
                                           Cleaning("poisson"))["length_3d"],
    }
    cost, error = {name: np.inf for name in runs}, {}
    for _ in range(args.repeats):  # in turns; the least CPU of each counts
        for name, run in runs.items():
            t0 = cpu()
            length = run()
            cost[name] = min(cost[name], (cpu() - t0) / n)
            error[name] = (np.abs(length - truth["length_3d_true"])
                           / truth["length_3d_true"])[~truth["encrusted"]]
    print(f"{n} shells at {args.density:.0f} points/cm², CPU s per shell, and the "
          "median / p90 |length_3d - true| of those without encrusters (old: without "
          "the tip rule):")
    for name, c in cost.items():
        print(f"  {name:12} {c:.3f} s (Poisson part {c - cost['outlier']:+.3f} s), "
              f"{100 * np.nanmedian(error[name]):.3f} % / "
              f"{100 * np.nanquantile(error[name], 0.9):.2f} %")
    old, new = cost["old poisson"] - cost["outlier"], cost["new poisson"] - cost["outlier"]
    print(f"Poisson part old (depth {args.old_depth}) / new: {old / new:.1f}x "
          f"(whole lift {cost['old poisson'] / cost['new poisson']:.1f}x; target >= 10)")


if __name__ == "__main__":
    main()
