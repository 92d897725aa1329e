"""A study folder on disk: one small JSON fragment per sample, named by the sample's content key.

Layout of ``<study>/``::

    study.json            what was asked (command, spec, distributions or grid, seeds, modes, keys)
    samples/<key>.json    one fragment per sample, written (atomically) as the sample completes
    traces/<key>.h5       the sample's traces (--store-traces only), the traces.h5 layout
    table.parquet, table.csv, summary.md, summary.json, figures/*.png

A sample's key is the SHA-256 of everything its result depends on: the kind of study, the
resolved nominal spec (values after defaults, force CSV, code version), the stored design's
content hash (Monte-Carlo), the sample's overrides (truth values, noise seed, duration) and the
modes.  A rerun skips every sample whose fragment is there with its key, so an interrupted
study resumes where it stopped, and two studies that share samples share their fragments.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from ..identity import sha256_text
from ..workspace import atomic_write_text

STUDY_FILE = "study.json"
SAMPLES_DIR, TRACES_DIR, FIGURES_DIR = "samples", "traces", "figures"
FRAGMENT_FORMAT = "dea-ic/study-sample"
FRAGMENT_VERSION = 1


def _canonical(obj: Any) -> Any:
    """JSON-able canonical form: floats exactly (hex), mappings sorted."""
    if isinstance(obj, float):
        return {"f": obj.hex()}
    if isinstance(obj, dict):
        return {str(k): _canonical(obj[k]) for k in sorted(obj)}
    if isinstance(obj, (list, tuple)):
        return [_canonical(x) for x in obj]
    return obj


def sample_key(**parts: Any) -> str:
    """Content key of a sample from the named parts (see the module docstring)."""
    return sha256_text(json.dumps(_canonical(parts), sort_keys=True, separators=(",", ":")))


def _json_safe(obj: Any) -> Any:
    """NaN and inf as strings (strict JSON has neither), recursively."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return "nan" if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(x) for x in obj]
    return obj


def _json_back(obj: Any) -> Any:
    if obj in ("nan", "inf", "-inf"):
        return float(obj)
    if isinstance(obj, dict):
        return {k: _json_back(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_back(x) for x in obj]
    return obj


def dumps(obj: Any) -> str:
    """Strict JSON (NaN and inf spelled as strings), indented."""
    return json.dumps(_json_safe(obj), indent=1, allow_nan=False) + "\n"


class StudyFolder:
    """Paths of a study folder and its fragments."""

    def __init__(self, root: Path):
        self.root = Path(root)

    @property
    def samples(self) -> Path:
        return self.root / SAMPLES_DIR

    @property
    def traces(self) -> Path:
        return self.root / TRACES_DIR

    @property
    def figures(self) -> Path:
        return self.root / FIGURES_DIR

    def fragment_path(self, key: str) -> Path:
        return self.samples / f"{key}.json"

    def traces_path(self, key: str) -> Path:
        return self.traces / f"{key}.h5"

    def write_fragment(self, fragment: dict[str, Any]) -> Path:
        """Store one sample's fragment (atomically: a fragment that exists is complete)."""
        p = self.fragment_path(fragment["key"])
        atomic_write_text(p, dumps(dict(format=FRAGMENT_FORMAT, format_version=FRAGMENT_VERSION, **fragment)))
        return p

    def read_fragment(self, key: str) -> dict[str, Any] | None:
        """The fragment of ``key``, or None when it is missing, unreadable or of another key."""
        try:
            data = json.loads(self.fragment_path(key).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(data, dict) or data.get("format") != FRAGMENT_FORMAT or data.get("key") != key \
                or data.get("format_version") != FRAGMENT_VERSION:
            return None
        return _json_back(data)

    def is_done(self, key: str, want_traces: bool) -> bool:
        """Whether the sample of ``key`` need not run again: its fragment is there, it did not fail
        for a reason outside the sample (a lost worker), and its traces are there if wanted."""
        frag = self.read_fragment(key)
        if frag is None or frag.get("transient"):
            return False
        if want_traces and not (frag.get("traces") and self.traces_path(key).exists()):
            return False
        return True

    def write_study(self, study: dict[str, Any]) -> None:
        atomic_write_text(self.root / STUDY_FILE, dumps(study))
