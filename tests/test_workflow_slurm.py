"""A 2-file reef through profiles/slurm on a real SLURM controller.

Needs a running controller (`.ci/slurm-up.sh` starts a single-node one on
localhost; `.ci/run` does so and sets OYSTERFLOW_REQUIRE_SLURM=1, which turns
the skip into a failure). The partition jobs of the two cloud files must be
separate SLURM jobs, and the tables must equal those of the local run.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import pytest
from test_workflow import ROOT, assert_same_tables, snakemake


def slurm_answers() -> str | None:
    """None when a SLURM controller answers and a node is up, else the reason it does not."""
    if shutil.which("sbatch") is None or shutil.which("squeue") is None:
        return "SLURM client commands (sbatch, squeue) not installed"
    try:
        ping = subprocess.run(["scontrol", "ping"], capture_output=True, text=True, timeout=10)
        if "UP" not in ping.stdout:
            return f"no SLURM controller answers: {(ping.stdout + ping.stderr).strip()}"
        nodes = subprocess.run(["sinfo", "-h", "-o", "%T"], capture_output=True, text=True,
                               timeout=10)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"SLURM does not answer: {exc}"
    if not {"idle", "mixed", "allocated"} & set(nodes.stdout.split()):
        return f"no SLURM node is up (sinfo: {nodes.stdout.strip() or nodes.stderr.strip()})"
    return None


@pytest.fixture(scope="session")
def slurm():
    reason = slurm_answers()
    if reason and os.environ.get("OYSTERFLOW_REQUIRE_SLURM") == "1":
        pytest.fail(f"OYSTERFLOW_REQUIRE_SLURM=1 but {reason}")
    if reason:
        pytest.skip(reason)


CONFIG = ("outlines: data/outlines.gpkg\npoints: [data/cloud_*.laz]\n"
          "reference: data/reference.gpkg\ntile_size: 1.0\ndemo:\n  dir: unused\n")


@pytest.fixture(scope="session")
def two_file_reef(slurm, tmp_path_factory):
    """A reef whose cloud is two LAZ files, and its workflow run on the local cores."""
    data = tmp_path_factory.mktemp("two-files") / "data"
    subprocess.run([sys.executable, "-m", "oysterflow", "demo", "--out-dir", str(data),
                    "--n-shells", "40", "--seed", "3", "--density", "5", "--n-files", "2"],
                   check=True, capture_output=True)
    local = tmp_path_factory.mktemp("local")
    shutil.copytree(data, local / "data")
    (local / "reef.yaml").write_text(CONFIG)
    snakemake(local, "--cores", "2", config=local / "reef.yaml")
    return data, local


def slurm_job(job_id: str) -> dict:
    """The fields of ``scontrol show job`` (finished jobs stay for MinJobAge)."""
    out = subprocess.run(["scontrol", "show", "job", job_id], capture_output=True, text=True,
                         timeout=10).stdout
    return dict(re.findall(r"(\w+)=(\S+)", out))


@pytest.mark.slow
@pytest.mark.slurm
def test_partition_jobs_run_as_separate_slurm_jobs_and_tables_equal_local(two_file_reef,
                                                                         tmp_path):
    data, local = two_file_reef
    workdir = tmp_path / "slurm"
    shutil.copytree(data, workdir / "data")
    (workdir / "reef.yaml").write_text(CONFIG)
    snakemake(workdir, "--workflow-profile", str(ROOT / "profiles" / "slurm"),
              # a test cluster answers at once: check job states early; keep the job logs
              "--slurm-init-seconds-before-status-checks", "2", "--slurm-keep-successful-logs",
              config=workdir / "reef.yaml")
    assert_same_tables(local, workdir)
    logs = workdir / "logs" / "slurm"
    # One SLURM job per cloud file's partition, named by the executor's log folders
    # .../rule_partition/<part>/<SLURM job id>.log
    parts = {p.parent.name: p.stem for p in logs.glob("rule_partition/*/*.log")}
    assert sorted(parts) == ["cloud_1-0", "cloud_2-0"], parts
    ids = list(parts.values())
    assert len(set(ids)) == 2 and all(i.isdigit() for i in ids), parts
    for part, job_id in parts.items():
        job = slurm_job(job_id)
        assert job.get("JobState") == "COMPLETED", (part, job)
        assert "rule_partition" in job.get("Comment", ""), (part, job)
    # The tile jobs still go in groups.
    assert any("group_tiles" in str(p) for p in logs.rglob("*.log"))
