"""No required package bundles non-free code, and docs/licences.md lists them all.

Metadata alone does not tell: ``triangle`` declares LGPL-3.0 for its wrapper
but bundles Shewchuk's Triangle, free only for non-commercial use. The
distributions known to bundle it are refused by name.
"""

import importlib.metadata as metadata
import re
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
BUNDLE_TRIANGLE = {"triangle", "cytriangle", "meshpy", "pytriangle"}


def canonical(name):
    return re.sub(r"[-_.]+", "-", name).lower()


def project_requirements(extras=()):
    """The checkout's own requirements (pyproject.toml), with ``extras``."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in extras:
        reqs += [Requirement(r) for r in project["optional-dependencies"][extra]]
    return reqs


def closure(requirements):
    """Names of the distributions ``requirements`` need, recursively, read from
    the installed metadata; and the names that are not installed."""
    seen, missing = set(), set()
    todo = [(r, ()) for r in requirements]
    while todo:
        req, extras = todo.pop()
        env = [{"extra": e} for e in extras] or [{"extra": ""}]
        if req.marker is not None and not any(req.marker.evaluate(e) for e in env):
            continue
        name = canonical(req.name)
        key = (name, tuple(sorted(req.extras)))
        if key in seen:
            continue
        seen.add(key)
        try:
            sub = metadata.requires(req.name) or []
        except metadata.PackageNotFoundError:
            missing.add(name)
            continue
        todo += [(Requirement(s), tuple(req.extras)) for s in sub]
    return {name for name, _ in seen} - missing, missing


def test_no_required_package_bundles_triangle():
    required, missing = closure(project_requirements())
    assert not missing, f"not installed, cannot be checked: {sorted(missing)}"
    assert "numpy" in required and "pythoncdt" in required  # the walk reads the tree
    assert not required & BUNDLE_TRIANGLE


@pytest.mark.parametrize("extra", ["poisson", "workflow"])
def test_no_optional_feature_bundles_triangle(extra):
    required, _ = closure(project_requirements([extra]))
    assert not required & BUNDLE_TRIANGLE


def test_the_walk_finds_a_bundled_triangle():
    # a requirement two steps down is found: the check can fail
    fake = [Requirement("pythoncdt"), Requirement("triangle; python_version > '3'")]
    required, missing = closure(fake)
    assert (required | missing) & BUNDLE_TRIANGLE == {"triangle"}


def test_every_required_distribution_is_in_the_licence_list():
    required, _ = closure(project_requirements())
    text = (ROOT / "docs" / "licences.md").read_text()
    listed = {canonical(m) for m in re.findall(r"^\| `([^`]+)` \|", text, flags=re.M)}
    assert required <= listed, f"missing from docs/licences.md: {sorted(required - listed)}"
