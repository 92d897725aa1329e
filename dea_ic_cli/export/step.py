"""``dea-ic export``: from the stored design of an experiment to files for a real-time target.

Never re-solves: the design is read from design.h5 (exit 6 if it is missing or damaged) and must
be 'designed' (exit 4 otherwise); the spec is chosen as ``simulate`` chooses it (the spec file if
it exists, else the text stored in design.h5) and a spec that changed after its design is refused
(exit 2) unless ``force``.  Every file is written through
:func:`dea_ic_cli.workspace.atomic_output`: a file that exists is complete.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import NumericalError, ResultFileError, UsageError
from ..workspace import Experiment, atomic_output, atomic_write_text, write_error

FORMATS = ("json", "mat", "c", "python-control")
JSON_NAME = "controller.json"
MAT_NAME = "controller.mat"


@dataclass
class ExportOutcome:
    """What an export wrote, and the notes to show."""

    exp: Experiment
    paths: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    description: dict = field(default_factory=dict)


def export_step(exp: Experiment, fmt: str, out_dir: Path, force: bool = False) -> ExportOutcome:
    """Write the export of ``exp`` in format ``fmt`` into ``out_dir``; see the module notes."""
    from ..identity import check_design_for_spec, spec_identity
    from ..io.hdf5 import dea_ic_version, read_design
    from ..pipeline import naming_spec, require_certificate, spec_for
    from .description import describe

    if fmt not in FORMATS:
        raise UsageError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    if not exp.design_path.exists():
        if exp.failed_design_path.exists():  # a failed design is kept apart: say what it was
            failed = read_design(exp.failed_design_path).design
            raise NumericalError(f"{exp.failed_design_path}: the only design is {failed.status}, not designed: nothing "
                                 f"to export ({failed.advice or 'see dea-ic design'})")
        raise ResultFileError(f"{exp.design_path}: no such file: run 'dea-ic design SPEC' first (export never designs)")
    df = read_design(exp.design_path)
    outcome = ExportOutcome(exp)
    loaded, from_file = spec_for(exp, df)
    if not from_file:
        outcome.notes.append("spec file not found: using the spec text stored in design.h5")
    inputs = spec_identity(loaded)
    outcome.notes += check_design_for_spec(inputs, df.inputs, str(loaded.path or loaded.name), force)
    design = df.design
    if not design.designed or design.K is None:
        raise NumericalError(f"{exp.design_path}: the stored design is {design.status}, not designed: nothing to "
                             f"export ({design.advice or 'see dea-ic design'})")
    require_certificate(exp.design_path, design)  # the stored K is backed by its certificate, as simulate asks
    with naming_spec(loaded):
        d = describe(df, loaded, inputs, dea_ic_version(), tuple(outcome.notes))
    outcome.description = d
    out_dir = Path(out_dir)
    if fmt == "json":
        p = out_dir / JSON_NAME
        atomic_write_text(p, json.dumps(d, indent=1, allow_nan=False) + "\n")
        outcome.paths.append(p)
    elif fmt == "mat":
        from .matfile import write_mat

        p = out_dir / MAT_NAME
        with atomic_output(p) as tmp:
            try:
                write_mat(tmp, d)
            except OSError as exc:  # full disk, ...: one line, exit 8
                raise write_error(p, exc) from None
        outcome.paths.append(p)
    elif fmt == "c":
        from .ccode import c_sources

        for name, text in c_sources(d).items():
            p = out_dir / name
            atomic_write_text(p, text)
            outcome.paths.append(p)
    else:
        from .control_models import GENERATED_MODULE, module_text

        p = out_dir / GENERATED_MODULE
        atomic_write_text(p, module_text(d, loaded.text, design.K))
        outcome.paths.append(p)
    return outcome
