"""Stress test of the Poisson path: many reefs and seeds, two jobs side by side.

Each round generates a small reef (:mod:`oysterflow.synth_cloud`, the steep
TLS-like bed of ``cleaning_accuracy.py``), splits its shells in two halves
and lifts each half in its own process, both at once, as ``snakemake
--cores 2`` runs two tile jobs. ``--code new`` lifts with
``Cleaning("poisson")`` (one-thread Poisson in a worker process per job);
``--code old`` runs the shipped code before this change on the same strips
(open3d's Poisson on all threads, depth 8, in the job's own process). It
prints, per round, each job's exit code (-11 is a segmentation fault) and
the shells it took through Poisson (old code: one reconstruction each; new
code: each job's strips share its reconstructions, at least one per job),
and at the end the totals.

Run: ``.venv/bin/python benchmarks/poisson_stress.py [--rounds 6] [--code new|old]``
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from cleaning_accuracy import scene_of  # noqa: E402

from oysterflow.centerline import centerlines  # noqa: E402
from oysterflow.clean import Cleaning, remove_outliers  # noqa: E402
from oysterflow.clip import CellIndex  # noqa: E402
from oysterflow.lift import corridor_points, lift_shells  # noqa: E402
from oysterflow.synth_cloud import sample_cloud  # noqa: E402


def old_poisson(strip: np.ndarray) -> int:
    """The Poisson cleaning as shipped before: all threads, depth 8, every point projected."""
    import open3d as o3d

    xyz = strip[remove_outliers(strip)]
    xyz = xyz - xyz.mean(axis=0)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16))
    cloud.orient_normals_to_align_with_direction(np.array([0.0, 0.0, 1.0]))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            cloud, depth=8, linear_fit=False)
    density = np.asarray(density)
    mesh.remove_vertices_by_mask(density < np.quantile(density, 0.05))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    scene.compute_closest_points(o3d.core.Tensor(xyz.astype(np.float32)))
    return 1


def job(code, xyz, outlines, lines, queue):
    if code == "new":
        out = lift_shells(xyz, outlines, lines, Cleaning("poisson"))
        status = out["status"]
        queue.put((int((status == "ok").sum()), int((status == "failed:poisson").sum())))
    else:
        index = CellIndex(xyz)
        calls = sum(old_poisson(corridor_points(index, o, ln, 0.01))
                    for o, ln in zip(outlines, lines, strict=True) if ln is not None)
        queue.put((calls, 0))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--n-shells", type=int, default=12)
    parser.add_argument("--code", choices=("new", "old"), default="new")
    args = parser.parse_args()
    ctx = multiprocessing.get_context("spawn")
    calls = crashes = failed = 0
    for r in range(args.rounds):
        kind, density = ("tls", "demo")[r % 2], (20.0, 150.0)[(r // 2) % 2]
        scene, scanners = scene_of(kind, args.n_shells, seed=100 + r)
        outlines = scene.reef["outline"]
        lines = centerlines(outlines)["geometry"]
        xyz = sample_cloud(scene, density, seed=100 + r, scanners=scanners)
        half = len(outlines) // 2
        queue = ctx.Queue()
        procs = [ctx.Process(target=job, args=(args.code, xyz, outlines[s], lines[s], queue))
                 for s in (slice(0, half), slice(half, None))]
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        codes = [p.exitcode for p in procs]
        done = [queue.get() for c in codes if c == 0]
        calls += sum(d[0] + d[1] for d in done)
        failed += sum(d[1] for d in done)
        crashes += sum(c != 0 for c in codes)
        print(f"round {r + 1}: {kind} bed, {density:.0f} points/cm², exit codes {codes}, "
              f"shells through Poisson {[d[0] + d[1] for d in done]}", flush=True)
    print(f"{args.code} code: {calls} shells through Poisson in {2 * args.rounds} jobs "
          f"({args.rounds} rounds), {crashes} job(s) died, {failed} shell(s) failed:poisson")


if __name__ == "__main__":
    main()
