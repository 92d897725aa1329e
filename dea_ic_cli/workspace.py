"""Where an experiment's results live and which experiment is current.  Paths only; whether a
result is stale is decided in :mod:`dea_ic_cli.identity`.

Layout: ``<out>/<spec-name>/design.h5``, ``traces.h5``, ``figures/*.png`` and ``manifest.json``
(what each step was made from, see :mod:`dea_ic_cli.identity`); the current experiment is
recorded in ``<out>/.current`` (JSON: spec path and results folder).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from .errors import UsageError
from .spec import LoadedSpec, load_spec

DEFAULT_OUT = Path("results")
CURRENT_FILE = ".current"
DESIGN_FILE, TRACES_FILE, FIGURES_DIR = "design.h5", "traces.h5", "figures"


@dataclass(frozen=True)
class Experiment:
    """One experiment: its spec file (may be None if only results exist) and results folder."""

    spec_path: Path | None
    results_dir: Path

    @property
    def name(self) -> str:
        return self.results_dir.name

    @property
    def design_path(self) -> Path:
        return self.results_dir / DESIGN_FILE

    @property
    def traces_path(self) -> Path:
        return self.results_dir / TRACES_FILE

    @property
    def figures_dir(self) -> Path:
        return self.results_dir / FIGURES_DIR


def temp_name(path: Path, pid: int | None = None) -> Path:
    """The temporary name a file is written under before it is renamed into place."""
    return path.with_name(f".{path.name}.tmp-{os.getpid() if pid is None else pid}")


def remove_temp_files(out: Path, pid: int) -> list[Path]:
    """Remove the temporary files that process ``pid`` left under the results root ``out``
    (for a worker that had to be killed); returns what was removed."""
    removed = []
    for pattern in (f".*.tmp-{pid}", f"*/.*.tmp-{pid}", f"*/{FIGURES_DIR}/.*.tmp-{pid}"):
        for p in Path(out).glob(pattern):
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; move it onto ``path`` when the block succeeds.

    The parent directory is created and the data is on disk (fsync) before the rename makes it
    visible.  On any exception the temporary file is removed and the previous ``path`` (if any)
    is left untouched, so a file that exists is complete.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(path)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through :func:`atomic_output`."""
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def experiment_for_spec(loaded: LoadedSpec, out: Path) -> Experiment:
    """The experiment of a parsed spec: results in ``out/<name>/``, a plain child of ``out``."""
    results = out / loaded.spec.name
    if os.path.dirname(os.path.abspath(results)) != os.path.abspath(out) or not loaded.spec.name:
        raise UsageError(f"name: {loaded.spec.name!r} would put results outside {out}/; allowed: a plain folder name")
    return Experiment(loaded.path.resolve() if loaded.path else None, results)


def set_current(exp: Experiment, out: Path) -> None:
    data = {"spec_path": str(exp.spec_path) if exp.spec_path else None, "results_dir": str(exp.results_dir.resolve())}
    atomic_write_text(out / CURRENT_FILE, json.dumps(data, indent=1) + "\n")


def current(out: Path) -> Experiment:
    """The current experiment, or a UsageError telling to run ``dea-ic design SPEC`` first."""
    f = out / CURRENT_FILE
    if not f.exists():
        raise UsageError(f"no current experiment under {out}/: run 'dea-ic design SPEC' first "
                         f"(or name a spec or results folder)")
    try:
        data = json.loads(f.read_text(encoding="utf-8"))
        spec = Path(data["spec_path"]) if data.get("spec_path") else None
        return Experiment(spec, Path(data["results_dir"]))
    except (ValueError, KeyError, TypeError):
        raise UsageError(f"{f}: unreadable current-experiment record; run 'dea-ic design SPEC' again") from None


def resolve_target(target: str | None, out: Path) -> Experiment:
    """A spec path, a results folder, or (None) the current experiment."""
    if target is None:
        return current(out)
    p = Path(target)
    if p.is_dir():
        spec = _spec_of_results(p)
        return Experiment(spec, p)
    if p.suffix in (".yaml", ".yml") or p.is_file():
        loaded = load_spec(p)
        return experiment_for_spec(loaded, out)
    raise UsageError(f"{target}: neither a spec file nor a results folder")


def _spec_of_results(results_dir: Path) -> Path | None:
    """The spec path a results folder was made from, if the current record or a sibling says so."""
    for cand in (results_dir.parent / CURRENT_FILE,):
        if cand.exists():
            try:
                data = json.loads(cand.read_text(encoding="utf-8"))
                if Path(data.get("results_dir", "")).resolve() == results_dir.resolve() and data.get("spec_path"):
                    return Path(data["spec_path"])
            except ValueError:
                pass
    return None


def all_experiments(out: Path) -> list[Experiment]:
    """Every results folder under ``out`` that holds a design."""
    if not out.is_dir():
        return []
    return [Experiment(_spec_of_results(d), d) for d in sorted(out.iterdir()) if (d / DESIGN_FILE).exists()]
