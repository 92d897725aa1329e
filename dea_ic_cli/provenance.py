"""Code versions: the release number plus a hash of the source a result depends on.

One hasher (:func:`source_sha256`) serves every code version of the package:

- :func:`code_version`, recorded with every result and study sample, covers the *core* (the
  packages that compute: model, design, sim, sensing), ``spec.py`` (its defaults resolve the
  values a result is made from) and the writers of the result files (a file of another layout is
  then named as written by other code, not as damaged).  Editing the command line, the batch, the
  studies' orchestration, the page or the docs leaves it, and with it every stored result, as it was.
- :func:`figures_version` adds the figure code: a figure is drawn again when that code changes.
- ``compiled.kernel_code_version`` keys the compiled kernels on the files they compile in.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

from . import __version__

PACKAGE_ROOT = Path(__file__).parent
CORE_PACKAGES = ("model", "design", "sim", "sensing")
"""The subpackages that compute (the core: they import neither the command line nor file formats)."""

CORE_MODULES = ("spec.py", "io/hdf5.py", "io/mapper.py")
"""Modules outside the core packages whose code decides a result's values or its file's layout."""

FIGURE_MODULES = ("io/figures.py",)


def core_package_sources(root: Path = PACKAGE_ROOT) -> list[Path]:
    """Every .py file of the core packages, sorted."""
    return sorted(p for pkg in CORE_PACKAGES for p in (root / pkg).rglob("*.py"))


def core_sources(root: Path = PACKAGE_ROOT) -> list[Path]:
    """The files :func:`code_version` covers, in a fixed order."""
    return core_package_sources(root) + [root / m for m in CORE_MODULES]


def source_sha256(files: Iterable[Path], root: Path = PACKAGE_ROOT, salt: str = "") -> str:
    """SHA-256 (hex) over the relative path and the bytes of every file, in the order given."""
    h = hashlib.sha256(salt.encode())
    for p in files:
        h.update(p.relative_to(root).as_posix().encode() + b"\0")
        h.update(p.read_bytes())
    return h.hexdigest()


@lru_cache(maxsize=1)
def code_version() -> str:
    """'<version>+<first 12 hex digits of source_sha256 over core_sources()>'."""
    return f"{__version__}+{source_sha256(core_sources())[:12]}"


@lru_cache(maxsize=1)
def figures_version() -> str:
    """The code version with the figure code: what a drawn figure depends on."""
    return f"{code_version()}/{source_sha256(PACKAGE_ROOT / m for m in FIGURE_MODULES)[:12]}"
