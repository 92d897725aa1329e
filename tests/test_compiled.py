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
import numpy as np
from dea_ic_cli.sensing.selfsensing import EstimatorParams, EstimatorState
from dea_ic_cli.sim.records import SensingParams, SensingState, TableParams
from dea_ic_cli.sim.stages import sensing_tick
est = EstimatorParams(b0=0.2, b1=0.0, b2=-0.2, a1=-1.5, a2=0.6, sample_period_s=5e-5, forgetting=0.99)
st = EstimatorState(0.0, 0.0, 0.0, 0.0, 1.0, 0.5, 2.0, 1.0, 20.0, 2.0, 1.0, 0.0, 1.0)
p = SensingParams(est, 0.1, 0.01, np.linspace(1.0, 4.0, 50), False, 0.0, 0.0, 0.0,
                  TableParams(0.0, 1.0, np.zeros((3, 9))), 0.9, 100.0, 0.5)
s = SensingState(st, 0.5, 2.0, 0.0, 2.0, 2.0, 0.0, 0.0, 0.0)
print(repr(sensing_tick(p, s, 1.2, 0.5, 1.4, 0.015).estimator.Re_hat_kohm))
"""
"""sensing_tick (sim/stages.py) inlines estimator_step (sensing/selfsensing.py), which inlines
rls_update_2 (sensing/rls.py): the RLS estimate of Re after one sample.  Two files away from the
cached function, the case numba's own cache does not see: on the former njit(cache=True) the
edit below left the printed value unchanged."""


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
def test_an_edited_helper_two_files_away_changes_the_cached_kernel(tmp_path):
    """The stale-kernel case: edit rls_update_2 (sensing/rls.py) in a copy of the package whose
    sensing_tick (sim/stages.py) is already cached; the kernel follows the edit, and the revert."""
    shutil.copytree(PACKAGE, tmp_path / "dea_ic_cli", ignore=shutil.ignore_patterns("__pycache__"))
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "DEA_IC_CACHE_DIR": str(tmp_path / "cache")}

    def run() -> float:
        out = subprocess.run([sys.executable, "-c", PROBE], cwd=tmp_path, env=env, capture_output=True, text=True,
                             check=True).stdout
        return float(out)

    helper = tmp_path / "dea_ic_cli" / "sensing" / "rls.py"
    original = helper.read_text()
    line = "    return t0, t1, q00, q01, q11\n"
    assert original.count(line) == 1
    before = run()
    assert run() == before  # now from the cache
    assert any((tmp_path / "cache" / "numba").rglob("*.nbi"))
    helper.write_text(original.replace(line, "    return 1.5 * t0, t1, q00, q01, q11\n"))
    assert run() == pytest.approx(1.5 * before)
    helper.write_text(original)
    assert run() == before
