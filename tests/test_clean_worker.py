"""The Poisson path end to end, and a crash of its native call (see
benchmarks/poisson_stress.py for the stress test of many runs side by side)."""

import os
import signal

import numpy as np
import pytest

from oysterflow import clean, lift
from oysterflow.centerline import centerlines
from oysterflow.clean import Cleaning, NativeCrash, Worker
from oysterflow.synth import reef
from oysterflow.synth_cloud import Bed, ReefScene, sample_cloud


def crashing_heights(strips, cleaning):
    """Poisson heights, but a segmentation fault for a shell west of the set x."""
    if min(nodes[:, 0].min() for nodes, _, _ in strips) < float(
            os.environ["OYSTERFLOW_TEST_CRASH_X"]):
        os.kill(os.getpid(), signal.SIGSEGV)
    return clean.poisson_heights(strips, cleaning)


def segfault():
    os.kill(os.getpid(), signal.SIGSEGV)


@pytest.fixture(scope="module")
def steep_reef():
    r = reef(6, seed=21)
    x0, y0 = r["outline"][0].bounds[:2]
    scene = ReefScene(r, seed=21, bed=Bed(x0=x0, y0=y0, slope_x=0.25, slope_y=-0.2,
                                          amplitude=0.05))
    xyz = sample_cloud(scene, density=20, seed=21)
    return scene, xyz, centerlines(r["outline"])["geometry"]


def test_poisson_lift_follows_the_true_surface(steep_reef):
    scene, xyz, lines = steep_reef
    out = lift.lift_shells(xyz, scene.reef["outline"], lines, Cleaning("poisson"))
    truth = scene.truth()
    assert out["status"].tolist() == ["ok"] * len(lines)
    rel = np.abs(out["length_3d"] - truth["length_3d_true"]) / truth["length_3d_true"]
    clean_shells = ~truth["encrusted"]
    assert np.median(rel[clean_shells]) < 0.005


def test_a_worker_crash_is_retried_then_reported():
    with Worker(segfault, lean_open3d=True) as worker:
        with pytest.raises(NativeCrash, match=r"died twice \(exit status -11\)"):
            worker()
        assert not worker.lean              # restarted with the whole of open3d
    with Worker(abs) as worker:           # a fresh worker serves the next calls
        assert worker(-2) == 2


def test_an_exception_of_the_target_reaches_the_caller_and_the_worker_goes_on():
    with Worker(int) as worker:
        with pytest.raises(ValueError, match="invalid literal"):
            worker("three")
        first = worker.process.pid
        assert worker("3") == 3 and worker.process.pid == first


def test_a_script_without_a_main_guard_can_use_the_worker(tmp_path):
    import subprocess
    import sys

    script = tmp_path / "lift_here.py"
    script.write_text("from oysterflow.clean import Worker\n"
                      "with Worker(abs, lean_open3d=True) as w:\n"
                      "    print(w(-4))\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["4"]


def test_a_native_crash_in_one_shell_keeps_every_row(steep_reef, monkeypatch):
    scene, xyz, lines = steep_reef
    first = min(range(len(lines)), key=lambda i: lines[i].bounds[0])
    west = sorted(ln.bounds[0] for ln in lines)
    monkeypatch.setenv("OYSTERFLOW_TEST_CRASH_X", str((west[0] + west[1]) / 2))
    monkeypatch.setattr(lift, "poisson_heights", crashing_heights)
    out = lift.lift_shells(xyz, scene.reef["outline"], lines, Cleaning("poisson"))
    expected = ["ok"] * len(lines)
    expected[first] = "failed:poisson"
    assert out["status"].tolist() == expected
    assert np.isnan(out["length_3d"][first])
    assert np.isfinite(np.delete(out["length_3d"], first)).all()


def test_the_worker_ends_with_its_parent(tmp_path):
    import subprocess
    import sys
    import time

    script = ("import os, time\n"
              "from oysterflow.clean import Worker\n"
              "w = Worker(os.getpid)\n"
              "print(w(), flush=True)\n"
              "time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    worker = int(parent.stdout.readline())
    parent.kill()
    parent.wait()
    for _ in range(50):
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    os.kill(worker, signal.SIGKILL)
    raise AssertionError("the worker outlived its killed parent")
