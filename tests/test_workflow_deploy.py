"""The workflow deployed as the Snakemake ecosystem expects, from a folder of the user's.

The user's folder holds its own ``config/config.yaml``, profile and a
Snakefile that uses this workflow as a ``module`` (what snakedeploy writes);
the repository is not touched. Also: the workflow catalog's file, and the
``.smk`` files formatted with snakefmt.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml

from oysterflow.cli import main

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
SNAKEMAKE = str(BIN / "snakemake")

MODULE_SNAKEFILE = """\
from snakemake.utils import min_version

min_version("9.0")


configfile: "config/config.yaml"


module oysterflow:
    snakefile:
        "{snakefile}"
    config:
        config


use rule * from oysterflow as oysterflow_*
"""


def run(workdir, *args):
    proc = subprocess.run([SNAKEMAKE, *args], cwd=workdir, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    return proc.stdout + proc.stderr


def user_folder(folder: Path) -> Path:
    """A user's folder: a small reef under data/, its own config and profile."""
    assert main(["demo", "--out-dir", str(folder / "data"), "--n-shells", "20", "--seed", "2",
                 "--density", "2"]) == 0
    (folder / "config").mkdir(exist_ok=True)
    (folder / "config" / "config.yaml").write_text(
        "outlines: data/outlines.gpkg\npoints: data/cloud.laz\n"
        "reference: data/reference.gpkg\ntile_size: 1.0\n")
    (folder / "profiles" / "default").mkdir(parents=True, exist_ok=True)
    (folder / "profiles" / "default" / "config.yaml").write_text("cores: 2\n")
    return folder


@pytest.mark.slow
def test_runs_as_a_module_from_the_users_own_folder(tmp_path):
    folder = user_folder(tmp_path / "my_reef")
    assert ROOT not in folder.parents
    (folder / "Snakefile").write_text(MODULE_SNAKEFILE.format(snakefile=ROOT / "Snakefile"))
    before = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain"],
                            capture_output=True, text=True).stdout
    run(folder, "--workflow-profile", "profiles/default")
    run(folder, "--report", "report.html")
    import pyogrio

    ids = pyogrio.read_dataframe(folder / "data" / "outlines.gpkg", read_geometry=False)
    shells = pq.read_table(folder / "results" / "shells.parquet").to_pydict()
    assert sorted(shells["shell_id"]) == sorted(ids["shell_id"].tolist())
    assert shells["status"].count("ok") >= 18
    assert (folder / "results" / "evaluation" / "table2.csv").exists()
    assert not (folder / "demo").exists()
    html = (folder / "report.html").read_text()
    assert "oysterflow measures every outlined fossil oyster shell" in html
    assert "data/outlines.gpkg" in html
    # Nothing was written into the repository.
    after = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain"],
                           capture_output=True, text=True).stdout
    assert after == before
    assert "Nothing to be done" in run(folder, "-n")


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("snakedeploy", path=str(BIN)) is None,
                    reason="snakedeploy is not installed")
def test_snakedeploy_copies_the_config_and_profiles(tmp_path):
    branch = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--abbrev-ref", "HEAD"],
                            capture_output=True, text=True).stdout.strip()
    if branch in ("", "HEAD"):
        pytest.skip("the repository is not on a branch")
    dest = tmp_path / "deployed"
    subprocess.run([str(BIN / "snakedeploy"), "deploy-workflow", str(ROOT), str(dest),
                    "--branch", branch], check=True, capture_output=True, timeout=300)
    assert (dest / "config" / "README.md").exists()
    assert (dest / "profiles" / "default" / "config.yaml").exists()
    shipped = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    assert yaml.safe_load((dest / "config" / "config.yaml").read_text()) == shipped
    text = (dest / "workflow" / "Snakefile").read_text()
    assert "module " in text and "use rule * from" in text
    # From GitHub, snakedeploy names the Snakefile with github(..., path="Snakefile");
    # from a local clone it writes the bare path: point it at the repository.
    (dest / "workflow" / "Snakefile").write_text(
        text.replace('"Snakefile"', f'"{ROOT / "Snakefile"}"'))
    out = run(dest, "-n", "-s", "workflow/Snakefile")
    assert "demo" in out and "merge" in out   # the shipped config: the demo reef


def test_catalog_file_names_what_the_catalog_asks_for():
    catalog = yaml.safe_load((ROOT / ".snakemake-workflow-catalog.yml").read_text())
    assert catalog["usage"]["software-stack-deployment"]["conda"] is True
    assert catalog["usage"]["report"] is True
    assert "--configfile" not in catalog["usage"]["mandatory-flags"]["flags"]
    for required in ("config/README.md", "config/config.yaml",
                     "workflow/schemas/config.schema.yaml", "Snakefile"):
        assert (ROOT / required).exists(), required


@pytest.mark.skipif(shutil.which("snakefmt", path=str(BIN)) is None,
                    reason="snakefmt is not installed")
@pytest.mark.parametrize("path", ["Snakefile", "workflow/rules/common.smk",
                                  "workflow/rules/data.smk", "workflow/rules/reef.smk"])
def test_snakefiles_are_formatted_with_snakefmt(path):
    proc = subprocess.run([str(BIN / "snakefmt"), "--check", "--diff", str(ROOT / path)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
