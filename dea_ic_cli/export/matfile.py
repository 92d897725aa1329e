"""The controller description as a MATLAB file (nested structs), for MATLAB/Simulink users.

The JSON description maps one to one: a JSON object becomes a struct with the same field names, a
quantity ``{value, units, description[, equation]}`` a struct with those fields (``value`` a double
scalar, row vector or matrix), a list of strings a cell array of char rows, a string a char row,
true/false a logical.  Read it with ``s = load('controller.mat'); s.controller.gain.K.value``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy import io as sio


def to_mat(obj: Any) -> Any:
    """The MATLAB value of a JSON value of the description."""
    if isinstance(obj, dict):
        return {k: to_mat(v) for k, v in obj.items()}
    if isinstance(obj, bool):
        return np.bool_(obj)
    if isinstance(obj, (int, float)):
        return float(obj)
    if isinstance(obj, str):
        return obj
    if isinstance(obj, list):
        if all(isinstance(x, str) for x in obj):
            cell = np.empty((len(obj),), dtype=object)
            for j, x in enumerate(obj):
                cell[j] = x
            return cell
        return np.asarray(obj, dtype=float)
    raise TypeError(f"no MATLAB form for a {type(obj).__name__}")


def write_mat(path: Path, description: dict[str, Any]) -> None:
    """Write ``description`` to ``path`` (a MATLAB 5 file; the name is the caller's temporary one)."""
    with open(path, "wb") as fh:
        sio.savemat(fh, to_mat(description), long_field_names=True, do_compression=True, oned_as="row")
