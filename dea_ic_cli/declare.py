"""Declared quantities: the units, description and equation of a stored field, said once.

A field of a core result dataclass (``Design``, ``Trace``, ``Metrics``, ...) declares what it is
with ``field(metadata={"units": ..., "description": ..., "equation": ...})``;
:func:`declared` builds that mapping: ``field(metadata=declared("mm", "what it is", "(11)"))``.
The storage mapper (:mod:`dea_ic_cli.io.mapper`), the readers, the figure labels and
``docs/hdf5.md`` are all derived from these declarations, so adding a stored field is one edit:
the field with its metadata.

Metadata keys
-------------
units : str
    Unit of the value ('-' dimensionless, 'mixed' for matrices whose rows and columns carry the
    state units).
description : str
    What it is; arrays state their axis order ("axis 0 = dense grid point").
equation : str, optional
    Paper equation(s) it implements, e.g. "(18), (32)".
shape : str, optional
    Array shape in symbols, e.g. "(N, n_a, n_a)", "(1, 1)", "(n,) each" (each array of a dict).
    The reader checks it: the rank, the literal sizes, and one size per symbol within an object
    and in the objects nested in it after the symbol was set (N of the design grid is the N of
    the augmented plant and of the verification's design-grid curves); sibling objects keep
    their own sizes.  Use a new symbol for a size that may differ within one object.
volatile : bool, optional
    The value changes between two runs on identical inputs (wall-clock times): it is stored but
    left out of content hashes (:func:`dea_ic_cli.identity.content_sha256`).
stored : bool, optional
    False for fields that live only in memory (never written, filled by the reader).
items : dict name -> (units, description), optional
    For a dict of arrays: the units and description of each key (``Trace.signals``).

Pure Python: imported by the core and by io alike.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def declared(units: str, description: str, equation: str = "", *, shape: str = "", volatile: bool = False,
             **extra: Any) -> dict[str, Any]:
    """The ``metadata`` of a declared field: ``x: float = field(metadata=declared("mm", "what x is"))``.

    Parameters
    ----------
    units, description, equation : str
        The declaration; ``equation`` may be empty.
    shape : str
        Optional array shape in symbols.
    volatile : bool
        Excluded from content hashes (timings).
    **extra
        Further metadata keys (``items``, ``stored``).
    """
    meta: dict[str, Any] = {"units": units, "description": description}
    if equation:
        meta["equation"] = equation
    if shape:
        meta["shape"] = shape
    if volatile:
        meta["volatile"] = True
    meta.update(extra)
    return meta


def declaration(cls: type, name: str) -> dict[str, Any]:
    """The metadata of field ``name`` of dataclass ``cls`` (KeyError if there is no such field)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return dict(f.metadata)
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def units_of(cls: type, name: str) -> str:
    """Declared unit of field ``name`` of ``cls`` ('' when undeclared)."""
    return str(declaration(cls, name).get("units", ""))
