"""Dataclasses <-> HDF5, derived from the field declarations (:mod:`dea_ic_cli.declare`).

One set of rules stores every result type and reads it back into the same core type:

=========================================  ======================================================
field type                                 stored as
=========================================  ======================================================
nested dataclass                           a group of that name (attribute ``dataclass``)
``np.ndarray`` (real, bool or complex)     a dataset with attributes ``units``, ``description``
                                           and ``equation`` (when declared)
``str``, ``int``, ``float``, ``bool``,     an attribute of the group; its declaration goes into
str-valued ``Enum``                        the attributes ``<name>.units``, ``<name>.description``
                                           and ``<name>.equation``
``tuple[str, ...]``                        an attribute holding an array of strings
``tuple[float, ...]``                      a float dataset
``tuple[<flat dataclass>, ...]``           a compound dataset, one row per entry and one column
                                           per field (``column_units``, ``column_descriptions``);
                                           an absent ``float | None`` is stored as nan
``dict[str, np.ndarray]``                  a group with one dataset per key (units of each key from
                                           the declaration's ``items``)
``dict[str, float | str]``                 a group with one attribute per key
``dict[str, <dataclass>]``                 a group with one subgroup per key
``X | None``                               as X, absent when None
=========================================  ======================================================

Groups keep the insertion order of their members (``track_order``), so dicts come back in the
order they were written.  Fields declared ``stored=False`` are skipped (the reader takes them
from ``extra``).  A field missing from a file is read as its default if it has one (so a field
added with a default reads older files of the same format), as None if it is optional, and is
an error otherwise.  :func:`layout` lists what a type stores, for ``docs/hdf5.md``.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import types
import typing
from dataclasses import dataclass
from enum import Enum
from typing import Any

import h5py
import numpy as np

log = logging.getLogger(__name__)

COMPRESS_MIN_ELEMENTS = 4096
"""Arrays at least this large are chunked and gzip-compressed (lossless) when written whole."""

COMPRESSION: dict[str, Any] = dict(compression="gzip", compression_opts=4, shuffle=True)
"""Byte-shuffled gzip level 4: lossless, ~2-3x on smooth traces, cheap to read."""

RESERVED_ATTRS = ("units", "description", "equation", "dataclass")
"""Attribute names that carry declarations; not allowed as dict keys stored as attributes."""


class MappingError(ValueError):
    """A file does not hold what the declared type needs (missing entry, wrong kind)."""


# ---------------------------------------------------------------------------------------------
# Type analysis
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Kind:
    """How one field is stored: ``kind`` and the inner type(s)."""

    kind: str  # 'dataclass', 'array', 'scalar', 'strings', 'floats', 'table', 'arrays', 'attrs', 'groups'
    tp: Any
    optional: bool


def _strip_optional(tp: Any) -> tuple[Any, bool]:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _classify(tp: Any) -> _Kind:
    inner, optional = _strip_optional(tp)
    origin, args = typing.get_origin(inner), typing.get_args(inner)
    if _is_dataclass_type(inner):
        return _Kind("dataclass", inner, optional)
    if inner is np.ndarray:
        return _Kind("array", inner, optional)
    if inner in (str, int, float, bool) or (isinstance(inner, type) and issubclass(inner, Enum)):
        return _Kind("scalar", inner, optional)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        item = args[0]
        if item is str:
            return _Kind("strings", str, optional)
        if item is float:
            return _Kind("floats", float, optional)
        if _is_dataclass_type(item):
            return _Kind("table", item, optional)
    if origin is dict and args and args[0] is str:
        val, _ = _strip_optional(args[1])
        if val is np.ndarray:
            return _Kind("arrays", val, optional)
        if val in (float, str, int):
            return _Kind("attrs", val, optional)
        if _is_dataclass_type(val):
            return _Kind("groups", val, optional)
    raise TypeError(f"the storage mapper does not know how to store {tp!r}")


@functools.cache
def _fields(cls: type) -> tuple[tuple[dataclasses.Field, _Kind], ...]:
    """Stored fields of ``cls`` with their storage kind (type hints resolved once per class)."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.metadata.get("stored") is False:
            continue
        out.append((f, _classify(hints[f.name])))
    return tuple(out)


@functools.cache
def _table_dtype(cls: type) -> np.dtype:
    cols = []
    for f, k in _fields(cls):
        if k.kind != "scalar":
            raise TypeError(f"{cls.__name__}.{f.name}: a table row may hold only scalars")
        if k.tp is float:
            cols.append((f.name, "f8"))
        elif k.tp is int:
            if k.optional:
                raise TypeError(f"{cls.__name__}.{f.name}: an optional int cannot be a table column")
            cols.append((f.name, "i8"))
        elif k.tp is bool:
            cols.append((f.name, "?"))
        else:  # str and str-valued enums
            if k.optional:
                raise TypeError(f"{cls.__name__}.{f.name}: an optional string cannot be a table column")
            cols.append((f.name, h5py.string_dtype()))
    return np.dtype(cols)


def _meta(f: dataclasses.Field) -> dict[str, Any]:
    return dict(f.metadata)


def _text(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------
def _strings(values: Any) -> np.ndarray:
    return np.array([str(v) for v in values], dtype=h5py.string_dtype())


def declaration_attrs(meta: dict[str, Any]) -> dict[str, str]:
    """The ``units`` / ``description`` / ``equation`` attributes a declaration gives a dataset."""
    out = {"units": str(meta.get("units", "")), "description": str(meta.get("description", ""))}
    if meta.get("equation"):
        out["equation"] = str(meta["equation"])
    return out


def _scalar_value(v: Any) -> Any:
    if isinstance(v, Enum):
        return str(v.value)
    if isinstance(v, (bool, np.bool_)):
        return np.bool_(v)
    if isinstance(v, (int, np.integer)):
        return np.int64(v)
    if isinstance(v, (float, np.floating)):
        return np.float64(v)
    if isinstance(v, str):
        return v
    raise TypeError(f"not a scalar: {v!r}")


def write_dataset(group: h5py.Group, name: str, data: Any, meta: dict[str, Any], compress: bool | None = None,
                  **create_kw: Any) -> h5py.Dataset:
    """Create dataset ``name`` holding ``data`` with the declaration attributes of ``meta``."""
    arr = np.asarray(data)
    if compress is None:
        compress = arr.size >= COMPRESS_MIN_ELEMENTS
    kw = dict(COMPRESSION) if compress and arr.ndim > 0 and arr.size > 0 else {}
    kw.update(create_kw)
    ds = group.create_dataset(name, data=arr, **kw)
    for k, v in declaration_attrs(meta).items():
        ds.attrs[k] = v
    return ds


def _write_table(group: h5py.Group, name: str, rows: tuple, cls: type, meta: dict[str, Any]) -> None:
    dt = _table_dtype(cls)
    cols = _fields(cls)
    data = np.zeros(len(rows), dtype=dt)
    for i, r in enumerate(rows):
        for f, _ in cols:
            v = getattr(r, f.name)
            if v is None:
                v = np.nan
            data[i][f.name] = str(v.value) if isinstance(v, Enum) else v
    ds = write_dataset(group, name, data, meta, compress=False)
    ds.attrs["units"] = "per column (column_units)"
    ds.attrs["dataclass"] = cls.__name__
    ds.attrs["column_units"] = _strings(str(f.metadata.get("units", "")) for f, _ in cols)
    ds.attrs["column_descriptions"] = _strings(str(f.metadata.get("description", "")) for f, _ in cols)


def write(group: h5py.Group, obj: Any, skip: tuple[str, ...] = ()) -> None:
    """Store the dataclass instance ``obj`` into ``group`` (see the module docstring).

    ``skip`` names fields of ``obj`` not to write (already written, e.g. streamed traces).
    """
    group.attrs["dataclass"] = type(obj).__name__
    for f, k in _fields(type(obj)):
        if f.name in skip:
            continue
        v = getattr(obj, f.name)
        if v is None:
            if not k.optional:
                raise ValueError(f"{type(obj).__name__}.{f.name} is None but not declared optional")
            continue
        meta = _meta(f)
        name = f.name
        if k.kind == "dataclass":
            g = group.create_group(name, track_order=True)
            write(g, v)
            g.attrs["description"] = str(meta.get("description", ""))
            if meta.get("equation"):
                g.attrs["equation"] = str(meta["equation"])
        elif k.kind == "array":
            write_dataset(group, name, v, meta)
        elif k.kind == "floats":
            write_dataset(group, name, np.asarray(v, dtype=float).reshape(-1), meta)
        elif k.kind == "table":
            _write_table(group, name, tuple(v), k.tp, meta)
        elif k.kind in ("scalar", "strings"):
            group.attrs[name] = _strings(v) if k.kind == "strings" else _scalar_value(v)
            for key, text in declaration_attrs(meta).items():
                group.attrs[f"{name}.{key}"] = text
        elif k.kind == "arrays":
            g = group.create_group(name, track_order=True)
            g.attrs["description"] = str(meta.get("description", ""))
            items = meta.get("items") or {}
            unknown = [key for key in v if key not in items]
            if items and unknown:
                log.warning("%s without a declaration are stored without units: %s", name, ", ".join(unknown))
            for key, arr in v.items():
                unit, desc = items.get(key, ("", ""))
                write_dataset(g, key, arr, {"units": unit, "description": desc})
        elif k.kind == "attrs":
            g = group.create_group(name, track_order=True)
            for key, text in declaration_attrs(meta).items():
                g.attrs[key] = text
            for key, val in v.items():
                if key in RESERVED_ATTRS:
                    raise ValueError(f"{type(obj).__name__}.{name}: key {key!r} is reserved")
                g.attrs[key] = _scalar_value(val)
        elif k.kind == "groups":
            g = group.create_group(name, track_order=True)
            g.attrs["description"] = str(meta.get("description", ""))
            for key, item in v.items():
                write(g.create_group(key, track_order=True), item)
        else:  # pragma: no cover - _classify knows no other kinds
            raise TypeError(k.kind)


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------
def _text_value(v: Any, where: str) -> str:
    if isinstance(v, bytes):
        try:
            return v.decode("utf-8")
        except UnicodeDecodeError:
            raise MappingError(f"{where}: not UTF-8 text") from None
    if isinstance(v, str):
        return v
    raise MappingError(f"{where}: {_short(v)} is not a string")


def _short(v: Any) -> str:
    if isinstance(v, np.generic) or (isinstance(v, np.ndarray) and v.size == 1):
        v = v.item()
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _read_scalar(v: Any, tp: Any, where: str) -> Any:
    """A stored attribute (or table cell) as ``tp``; MappingError if it is of another kind
    (a string where a number belongs, 2.5 where an integer belongs, an array, ...)."""
    if isinstance(v, np.ndarray):
        if v.shape != ():
            raise MappingError(f"{where}: an array of shape {v.shape} where a single value belongs")
        v = v[()]
    if isinstance(tp, type) and issubclass(tp, Enum):
        text = _text_value(v, where)
        try:
            return tp(text)
        except ValueError:
            raise MappingError(f"{where}: {text!r} is not one of {', '.join(m.value for m in tp)}") from None
    if tp is str:
        return _text_value(v, where)
    if tp is bool:
        if isinstance(v, (bool, np.bool_)) or (isinstance(v, (int, np.integer)) and int(v) in (0, 1)):
            return bool(v)
        raise MappingError(f"{where}: {_short(v)} is not a boolean")
    if isinstance(v, (bool, np.bool_, str, bytes)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise MappingError(f"{where}: {_short(v)} is not {'an integer' if tp is int else 'a number'}")
    if tp is int:
        if isinstance(v, (int, np.integer)):
            return int(v)
        raise MappingError(f"{where}: {_short(v)} is not an integer")
    return float(v)


def read_int(v: Any, where: str) -> int:
    """An integer attribute (``format_version``, ...); MappingError naming ``where`` otherwise."""
    return _read_scalar(v, int, where)


def _missing(f: dataclasses.Field, k: _Kind, where: str) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    if k.optional:
        return None
    raise MappingError(f"missing {where}")


def _dataset(group: h5py.Group, name: str, where: str) -> h5py.Dataset:
    obj = group[name]
    if not isinstance(obj, h5py.Dataset):
        raise MappingError(f"{where} is not a dataset")
    return obj


def _subgroup(group: h5py.Group, name: str, where: str) -> h5py.Group:
    obj = group[name]
    if not isinstance(obj, h5py.Group):
        raise MappingError(f"{where} is not a group")
    return obj


NUMERIC_KINDS = "biufc"
"""numpy dtype kinds an array field may be stored as (bool, integers, floats, complex)."""


def _numbers(ds: h5py.Dataset, where: str) -> np.ndarray:
    """The values of a dataset that must hold numbers (not strings, not a compound table)."""
    if ds.dtype.kind not in NUMERIC_KINDS:
        what = "strings" if ds.dtype.kind in "OSU" else f"values of type {ds.dtype}"
        raise MappingError(f"{where} holds {what}, numbers are expected")
    return np.asarray(ds[()])


def _parse_shape(text: str) -> tuple[int | str, ...] | None:
    """A declared shape, e.g. "(N, n_a, n_a)" -> ('N', 'n_a', 'n_a'), "(1, 1)" -> (1, 1),
    "(n,) each" -> ('n',); None for a shape that cannot be parsed (documentation only)."""
    text = text.strip().removesuffix("each").strip()
    if not (text.startswith("(") and text.endswith(")")):
        return None
    dims: list[int | str] = []
    for tok in (t.strip() for t in text[1:-1].split(",")):
        if not tok:
            continue
        if tok.isdigit():
            dims.append(int(tok))
        elif tok.replace("_", "").isalnum() and not tok[0].isdigit():
            dims.append(tok)
        else:
            return None
    return tuple(dims)


Dims = dict[str, tuple[int, str]]
"""Sizes of the shape symbols met so far while reading: symbol -> (size, entry that set it)."""


def _check_shape(shape: tuple[int, ...], declared_shape: str, where: str, dims: Dims) -> None:
    """MappingError unless ``shape`` has the declared rank, literal sizes and the same size for a
    symbol as every earlier entry of the same object (N of the design grid, n of a run, ...)."""
    spec = _parse_shape(declared_shape)
    if spec is None:
        return
    if len(shape) != len(spec):
        raise MappingError(f"{where} has shape {shape}, {declared_shape.removesuffix(' each')} is declared")
    for axis, (size, sym) in enumerate(zip(shape, spec)):
        if isinstance(sym, int):
            if size != sym:
                raise MappingError(f"{where} has shape {shape}, {declared_shape} is declared")
        elif sym in dims and dims[sym][0] != size:
            size0, first = dims[sym]
            if size0 == 0:  # name the empty one first: it is the likelier damage
                raise MappingError(f"{first} is empty ({sym} = 0), but {where} has {sym} = {size}")
            if size == 0:
                raise MappingError(f"{where} is empty ({sym} = 0), but {first} has {sym} = {size0}")
            raise MappingError(f"{where} has {sym} = {size} (axis {axis} of shape {shape}), but {first} has "
                               f"{sym} = {size0}")
        else:
            dims.setdefault(sym, (size, where))


def _read_table(ds: h5py.Dataset, cls: type, where: str) -> tuple:
    names = ds.dtype.names or ()
    if not names:
        raise MappingError(f"{where} is not a table (a compound dataset with one column per field)")
    if ds.ndim != 1:
        raise MappingError(f"{where} has shape {ds.shape}, one row per entry (n,) is expected")
    data = ds[()]
    cols = _fields(cls)
    for f, k in cols:
        if f.name not in names and f.default is dataclasses.MISSING and not k.optional:
            raise MappingError(f"{where}: missing column {f.name!r}")
    out = []
    for i, row in enumerate(data):
        kw = {}
        for f, k in cols:
            if f.name not in names:
                kw[f.name] = _missing(f, k, f"{where} column {f.name}")
                continue
            v = row[f.name]
            if k.optional and k.tp is float and isinstance(v, (float, np.floating)) and np.isnan(v):
                kw[f.name] = None
            else:
                kw[f.name] = _read_scalar(v, k.tp, f"{where}[{i}] column {f.name}")
        out.append(cls(**kw))
    return tuple(out)


READ_ERRORS = (KeyError, TypeError, ValueError, OSError, RuntimeError, IndexError)
"""What h5py raises for a damaged file (a dangling link, an unreadable chunk, a corrupt heap)."""


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:200]


def read(group: h5py.Group, cls: type, extra: dict[str, Any] | None = None,
         skip: tuple[str, ...] = (), dims: Dims | None = None) -> Any:
    """Read an instance of dataclass ``cls`` from ``group`` (written by :func:`write`).

    ``extra`` supplies fields that are not stored (``stored=False``); ``skip`` leaves stored
    fields unread (they get their default, or None when optional: for partial reads).

    What is read is checked against the declarations: attributes have the declared type (an
    integer is an integer, a string a string), arrays hold numbers, have the declared rank and
    literal sizes, and every shape symbol (``N``, ``n_m``, ...) has one size within an object;
    a nested object sees the sizes its parent set before it (``dims``: the ``N`` of the design
    grid binds the augmented plant) but keeps its own to itself, so that two siblings (the
    statics of the nominal and of the worst-case plant, two runs) may differ; a dict of arrays
    with declared ``items`` holds every item.

    Raises
    ------
    MappingError
        A required entry is missing, of the wrong kind, type or shape, or cannot be read from a
        damaged file; the message names its HDF5 path.
    """
    dims = {} if dims is None else dims
    kw: dict[str, Any] = dict(extra or {})
    base = group.name.rstrip("/")
    for f, k in _fields(cls):
        name = f.name
        where = f"{base}/{name}"
        if name in skip:
            kw[name] = _missing(f, dataclasses.replace(k, optional=True), where)
            continue
        try:
            kw[name] = _read_field(group, f, k, where, dims)
        except MappingError:
            raise
        except READ_ERRORS as exc:
            raise MappingError(f"{where}: cannot be read ({_first_line(exc)})") from None
    try:
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise MappingError(f"{base or '/'}: not a valid {cls.__name__} ({_first_line(exc)})") from None


def _read_field(group: h5py.Group, f: dataclasses.Field, k: _Kind, where: str, dims: Dims) -> Any:
    name, base = f.name, group.name.rstrip("/")
    meta = _meta(f)
    if k.kind in ("scalar", "strings"):
        if name not in group.attrs:
            return _missing(f, k, f"attribute {name!r} of {base or '/'}")
        v = group.attrs[name]
        if k.kind == "strings":
            items = np.atleast_1d(v) if np.size(v) else ()
            return tuple(_text_value(x, f"{where}[{i}]") for i, x in enumerate(items))
        return _read_scalar(v, k.tp, where)
    if name not in group:
        return _missing(f, k, where)
    if k.kind == "dataclass":  # sees the sizes set so far; its own stay inside (siblings may differ)
        return read(_subgroup(group, name, where), k.tp, dims=dict(dims))
    if k.kind == "array":
        arr = _numbers(_dataset(group, name, where), where)
        _check_shape(arr.shape, str(meta.get("shape", "")), where, dims)
        return arr
    if k.kind == "floats":
        arr = _numbers(_dataset(group, name, where), where)
        if arr.ndim != 1 or arr.dtype.kind == "c":
            raise MappingError(f"{where} has shape {arr.shape} ({arr.dtype}), a list of real numbers is expected")
        _check_shape(arr.shape, str(meta.get("shape", "")), where, dims)
        return tuple(float(x) for x in arr)
    if k.kind == "table":
        return _read_table(_dataset(group, name, where), k.tp, where)
    if k.kind == "arrays":
        g = _subgroup(group, name, where)
        missing = [key for key in (meta.get("items") or {}) if key not in g]
        if missing:
            raise MappingError(f"missing {where}/{missing[0]}" + (f" (and {len(missing) - 1} more)" if len(missing) > 1
                                                                  else ""))
        out = {}
        for key in g:
            try:
                arr = _numbers(_dataset(g, key, f"{where}/{key}"), f"{where}/{key}")
            except READ_ERRORS as exc:
                if isinstance(exc, MappingError):
                    raise
                raise MappingError(f"{where}/{key}: cannot be read ({_first_line(exc)})") from None
            _check_shape(arr.shape, str(meta.get("shape", "")), f"{where}/{key}", dims)
            out[key] = arr
        return out
    if k.kind == "attrs":
        g = _subgroup(group, name, where)
        return {key: _read_scalar(v, k.tp, f"{where}.{key}") for key, v in g.attrs.items() if key not in RESERVED_ATTRS}
    if k.kind == "groups":
        g = _subgroup(group, name, where)
        return {key: read(_subgroup(g, key, f"{where}/{key}"), k.tp, dims={}) for key in g}
    raise TypeError(k.kind)  # pragma: no cover - _classify knows no other kinds


# ---------------------------------------------------------------------------------------------
# Layout (for docs/hdf5.md)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Row:
    """One stored entry: HDF5 path, what it is, units, equation, description, shape."""

    path: str
    kind: str
    units: str
    equation: str
    description: str
    shape: str = ""
    optional: bool = False


def _kind_label(k: _Kind) -> str:
    return {"array": "dataset", "floats": "dataset (float)", "table": "dataset (compound)",
            "strings": "attribute (strings)", "arrays": "group of datasets", "attrs": "group of attributes",
            "groups": "group of groups", "dataclass": "group"}.get(k.kind, "")


def _scalar_label(tp: Any) -> str:
    if isinstance(tp, type) and issubclass(tp, Enum):
        return "attribute (string: " + " | ".join(m.value for m in tp) + ")"
    return f"attribute ({tp.__name__})"


def layout(cls: type, prefix: str = "", key_names: dict[str, str] | None = None) -> list[Row]:
    """Every entry that storing ``cls`` at ``prefix`` creates, depth first (docs/hdf5.md).

    ``key_names`` gives the placeholder for the keys of dict fields (``{"runs": "mode"}`` lists
    ``runs/<mode>/...``).
    """
    key_names = key_names or {}
    rows: list[Row] = []
    for f, k in _fields(cls):
        m = _meta(f)
        path = f"{prefix}{f.name}"
        units, eq, desc, shape = (str(m.get("units", "")), str(m.get("equation", "")), str(m.get("description", "")),
                                  str(m.get("shape", "")))
        if k.kind == "scalar":
            rows.append(Row(path, _scalar_label(k.tp), units, eq, desc, "", k.optional))
        elif k.kind == "dataclass":
            rows.append(Row(path, f"group ({k.tp.__name__})", "", eq, desc, "", k.optional))
            rows += layout(k.tp, path + "/", key_names)
        elif k.kind == "table":
            rows.append(Row(path, f"dataset (compound, one {k.tp.__name__} per row)", "per column", eq, desc,
                            "(n,)", k.optional))
            for c, _ in _fields(k.tp):
                cm = _meta(c)
                rows.append(Row(f"{path}[{c.name}]", "column", str(cm.get("units", "")), str(cm.get("equation", "")),
                                str(cm.get("description", ""))))
        elif k.kind == "arrays":
            rows.append(Row(path, _kind_label(k), "", eq, desc, "", k.optional))
            for key, (u, d) in (m.get("items") or {}).items():
                rows.append(Row(f"{path}/{key}", "dataset", u, "", d, shape.replace(" each", "")))
        elif k.kind == "groups":
            key = key_names.get(f.name, "key")
            rows.append(Row(f"{path}/<{key}>", f"group ({k.tp.__name__}), one per {key}", "", eq, desc, "", k.optional))
            rows += layout(k.tp, f"{path}/<{key}>/", key_names)
        else:
            rows.append(Row(path, _kind_label(k), units, eq, desc, shape, k.optional))
    return rows
