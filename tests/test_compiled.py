"""The compiled kernels' cache cannot go stale: it is keyed on every file a kernel compiles in."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

from dea_ic_cli import compiled

PACKAGE = ROOT / "dea_ic_cli"

PROBE = """
import collections, numpy as np
from dea_ic_cli.sim.stages import desired_displacement
P = collections.namedtuple("P", "n_i y0_star_mm inv_k_star_y0_mm inv_k_star_dy_mm inv_k_star_mm_per_N")
p = P(0, 3.0, 0.0, 1.0, np.array([10.0, 20.0, 30.0]))
print(repr(desired_displacement(p, 0.0, 0.5, 0.01)))
"""
"""desired_displacement (sim/stages.py) inlines interp_uniform of sensing/selfsensing.py: y* of (9)
with 1/k* interpolated at y = 0.5 mm, 3 - 0.01 * 15 = 2.85 mm."""


def _uses_numba(path: Path) -> bool:
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "numba" for a in node.names):
            return True
        if isinstance(node, ast.ImportFrom):
            if (node.module or "").split(".")[0] == "numba":
                return True
            if node.level and node.module == "compiled":
                return True
    return False


def test_every_module_that_compiles_code_is_in_the_cache_key():
    users = {p for p in PACKAGE.rglob("*.py") if _uses_numba(p)}
    assert len(users) >= 8  # stages, kernel, metrics, selfsensing, rls, linear, loop, hdf5, compiled
    assert users <= set(compiled.compiled_sources())


def test_the_key_changes_with_any_covered_file(tmp_path):
    copy = tmp_path / "dea_ic_cli"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    code = f"import sys; sys.path.insert(0, {str(tmp_path)!r}); from dea_ic_cli import compiled; " \
           "print(compiled.kernel_code_version())"

    def key() -> str:
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout

    before = key()
    helper = copy / "sensing" / "rls.py"
    helper.write_text(helper.read_text() + "\n# an edit\n")
    assert key() != before
    helper.write_text(helper.read_text().removesuffix("\n# an edit\n"))
    assert key() == before
    (copy / "cli.py").write_text((copy / "cli.py").read_text() + "\n# an edit outside the kernels\n")
    assert key() == before


def test_the_cache_lives_under_its_own_root(tmp_path, monkeypatch):
    monkeypatch.setenv("DEA_IC_CACHE_DIR", str(tmp_path))
    assert compiled.cache_root() == tmp_path / "numba"
    monkeypatch.delenv("DEA_IC_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compiled.cache_root() == tmp_path / "xdg" / "dea-ic" / "numba"


@pytest.mark.slow
def test_an_edited_helper_in_another_file_changes_the_cached_kernel(tmp_path):
    """The stale-kernel case: edit interp_uniform (sensing/selfsensing.py) in a copy of the package
    whose desired_displacement (sim/stages.py) is already cached; the kernel follows the edit, and
    follows the revert too."""
    shutil.copytree(PACKAGE, tmp_path / "dea_ic_cli", ignore=shutil.ignore_patterns("__pycache__"))
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "DEA_IC_CACHE_DIR": str(tmp_path / "cache")}

    def run() -> float:
        out = subprocess.run([sys.executable, "-c", PROBE], cwd=tmp_path, env=env, capture_output=True, text=True,
                             check=True).stdout
        return float(out)

    helper = tmp_path / "dea_ic_cli" / "sensing" / "selfsensing.py"
    original = helper.read_text()
    line = "    return table[k] * (1.0 - w) + table[k + 1] * w\n"
    assert original.count(line) == 1
    assert run() == pytest.approx(2.85)
    assert run() == pytest.approx(2.85)  # now from the cache
    assert any((tmp_path / "cache" / "numba").rglob("*.nbi"))
    helper.write_text(original.replace(line, "    return 2.0 * (table[k] * (1.0 - w) + table[k + 1] * w)\n"))
    assert run() == pytest.approx(3.0 - 0.01 * 30.0)
    helper.write_text(original)
    assert run() == pytest.approx(2.85)
