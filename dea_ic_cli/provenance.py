"""Code version of the running package: release number plus a hash of its source files.

Results record it so that batch reruns can tell whether a stored result came from this code.
"""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path

from . import __version__


@lru_cache(maxsize=1)
def code_version() -> str:
    """'<version>+<first 12 hex digits of the SHA-256 over every .py file of the package>'."""
    root = Path(__file__).parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(p.relative_to(root).as_posix().encode())
        h.update(p.read_bytes())
    return f"{__version__}+{h.hexdigest()[:12]}"
