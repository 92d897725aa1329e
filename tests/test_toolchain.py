"""The lock: lock/requirements.txt satisfies pyproject.toml's ranges, pins every package to one
version with its hashes, and is what this environment has installed."""

from __future__ import annotations

import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from conftest import ROOT
from packaging.markers import Marker
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
LOCK = ROOT / "lock" / "requirements.txt"
UV_LOCK = ROOT / "lock" / "uv.txt"


def _pins(path) -> list[tuple[str, Version, Marker | None, int]]:
    """(name, version, marker, number of hashes) of every requirement line of a lock file."""
    text = path.read_text()
    pins = []
    for block in re.split(r"\n(?=[A-Za-z0-9])", text):
        head = block.split("\\", 1)[0].strip()
        if not head or head.startswith("#"):
            continue
        req = Requirement(head)
        (spec,) = req.specifier
        assert spec.operator == "==", f"{path.name}: {head} is not pinned to one version"
        pins.append((canonicalize_name(req.name), Version(spec.version), req.marker, block.count("--hash=sha256:")))
    return pins


def _declared() -> list[Requirement]:
    project = PYPROJECT["project"]
    reqs = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        reqs += extra
    reqs += PYPROJECT["build-system"]["requires"]
    for group in PYPROJECT["dependency-groups"].values():
        reqs += group
    return [Requirement(r) for r in reqs]


PINS = _pins(LOCK)
PYTHONS = ("3.11", "3.12", "3.13")


def test_the_supported_pythons_are_the_declared_range():
    from packaging.specifiers import SpecifierSet

    declared = SpecifierSet(PYPROJECT["project"]["requires-python"])
    assert [v for v in ("3.10", *PYTHONS, "3.14") if f"{v}.0" in declared] == list(PYTHONS)
    assert "Python 3.11, 3.12 or 3.13" in (ROOT / "README.md").read_text()


def test_every_pin_has_hashes():
    assert len(PINS) > 50
    assert [name for name, _, _, hashes in PINS if hashes == 0] == []


@pytest.mark.parametrize("python", PYTHONS)
def test_the_lock_satisfies_every_declared_range_on_every_supported_python(python):
    env = {"python_version": python, "python_full_version": f"{python}.0"}
    for req in _declared():
        name = canonicalize_name(req.name)
        chosen = [v for n, v, m, _ in PINS if n == name and (m is None or m.evaluate(env))]
        assert len(chosen) == 1, f"{req.name}: {len(chosen)} pinned versions apply on Python {python}"
        assert req.specifier.contains(chosen[0], prereleases=True), f"{req.name}: lock has {chosen[0]}, pyproject {req}"


def test_the_build_backend_is_locked_with_the_rest():
    assert PYPROJECT["dependency-groups"]["build"] == PYPROJECT["build-system"]["requires"]


def test_the_installer_is_pinned_where_make_reads_it():
    (uv,) = _pins(UV_LOCK)
    makefile = (ROOT / "Makefile").read_text()
    assert uv[0] == "uv" and uv[3] > 0
    assert re.search(rf"^UV_VERSION := {re.escape(str(uv[1]))}$", makefile, re.M)


@pytest.mark.skipif(Path(sys.prefix).resolve().parent != ROOT or not Path(sys.prefix).name.startswith(".venv"),
                    reason="not an environment of make setup (.venv): its packages are the user's choice")
def test_this_environment_runs_the_locked_versions():
    """What make setup installed is the lock, for the tools as for the libraries (pytest, mypy and ruff
    included): a package upgraded by hand, or an older lock, fails here."""
    env = {"python_version": "{}.{}".format(*sys.version_info[:2]),
           "python_full_version": "{}.{}.{}".format(*sys.version_info[:3])}
    wanted = {n: v for n, v, m, _ in PINS if m is None or m.evaluate(env)}
    installed = {canonicalize_name(d.metadata["Name"]): Version(d.version) for d in metadata.distributions()}
    for tool in ("pytest", "mypy", "ruff", "numpy", "numba", "scipy", "h5py"):
        assert installed[tool] == wanted[tool], f"{tool} {installed[tool]} is installed, the lock says {wanted[tool]}"
    installed.pop("dea-ic", None)
    assert {n: v for n, v in installed.items() if wanted.get(n) != v} == {}
