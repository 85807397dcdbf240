"""Binding plain YAML data to the declared sections (``bind``), and back (``to_plain``)."""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from designopt.errors import ConfigError
from designopt.schema.declare import _as_number, _expected, _fields_of, _in_bounds, _Meta, _Type, _unknown_key
from designopt.schema.paths import _join, get_path

# --------------------------------------------------------------------------- binding


def bind(cls, data, *, file: str, path: str = ""):
    """Validate plain data (a mapping from YAML) against section `cls` and return an instance.

    `path` is the key path of `data` inside the file, used in error messages. Unknown keys are
    reported before missing ones, so a typo gets a did-you-mean rather than "missing". After
    the fields bind, the section's optional `check()` runs; a `ValueError(key, expected)` from
    it becomes a ConfigError at `path.key`, any other ValueError one at `path`.
    """
    fields = _fields_of(cls)
    if not isinstance(data, Mapping):
        raise ConfigError(file, path, data, "a mapping (section)")
    names = [f.name for f in fields]
    for name in data:
        if name not in names:
            raise _unknown_key(file, _join(path, name), name, names, data[name])
    values = {}
    for f in fields:
        key = _join(path, f.name)
        if f.name in data:
            values[f.name] = _bind_value(f.type, f.meta, data[f.name], file, key)
        elif f.required:
            expected = _expected(f.type, f.meta) + (f" — {f.meta.doc}" if f.meta.doc else "")
            raise ConfigError(file, key, None, expected, reason=f"missing required key; expected {expected}")
    section = cls(**values)
    check = getattr(section, "check", None)
    if check is not None:
        try:
            check()
        except ValueError as exc:
            if len(exc.args) != 2:
                raise ConfigError(file, path, None, "", reason=str(exc)) from exc
            name, expected = exc.args
            try:
                value = get_path(section, name)
            except ConfigError:  # check() named a non-field; still report its message
                value = None
            raise ConfigError(file, _join(path, name), value, expected) from exc
    return section


def _bind_value(t: _Type, meta: _Meta, value, file, key: str):
    if value is None and t.optional:
        return None
    if t.kind == "section":
        return bind(t.cls, value, file=file, path=key)
    if t.kind == "tuple":
        if not isinstance(value, (list, tuple)):
            raise ConfigError(file, key, value, _expected(t, meta))
        return tuple(_bind_value(t.item, meta, v, file, f"{key}[{i}]") for i, v in enumerate(value))
    if t.kind == "dict":
        if not isinstance(value, Mapping) or not all(isinstance(name, str) for name in value):
            raise ConfigError(file, key, value, _expected(t, meta))
        return {name: _bind_value(t.item, meta, v, file, _join(key, name)) for name, v in value.items()}
    return _bind_scalar(t, meta, value, file, key)


_BUILTIN = {"bool": bool, "str": str}


def _bind_scalar(t: _Type, meta: _Meta, value, file, key: str):
    expected = _expected(t, meta)
    if t.kind == "literal":
        # Compare types too: YAML `1` must not select Literal[True] (True == 1 in Python).
        if not any(value == c and type(value) is type(c) for c in t.choices):
            raise ConfigError(file, key, value, expected)
        return value
    if t.kind == "scalar":  # any YAML scalar; NaN/inf rejected as everywhere
        if value is None or isinstance(value, (bool, int, str)) or (isinstance(value, float) and math.isfinite(value)):
            return value
        raise ConfigError(file, key, value, expected)
    if t.kind == "float":
        result = _as_number(value)
        if result is not None and not math.isfinite(result):
            raise ConfigError(file, key, value, "a finite " + expected.removeprefix("a "))
    elif t.kind == "int":
        if isinstance(value, int) and not isinstance(value, bool):
            result = value
        else:  # an integral float or numeric string, e.g. `max_iter: 1e4`
            number = _as_number(value)
            result = int(number) if number is not None and number.is_integer() else None
    else:
        result = value if type(value) is _BUILTIN[t.kind] else None
    if result is None or not _in_bounds(result, meta) or (meta.choices is not None and result not in meta.choices):
        slip = _unit_slip(result, meta) if result is not None and meta.choices is None else ""
        raise ConfigError(file, key, value, expected + slip)
    return result


def _unit_slip(x: float, meta: _Meta) -> str:
    """A hint when ``x`` is far (over 10x) beyond a bound and 1000 times smaller or larger would be
    accepted: the usual unit slip (mm typed for m, g for kg, N/mm for N/m)."""
    unit = f" {meta.unit}" if meta.unit not in (None, "", "-") else ""
    hi = meta.lt if meta.lt is not None else meta.le
    lo = meta.gt if meta.gt is not None else meta.ge
    far_above = hi is not None and hi > 0 and x > 10 * hi
    far_below = lo is not None and lo > 0 and 0 < x < lo / 10
    for factor, how, far in ((1e-3, "1000 times too large", far_above), (1e3, "1000 times too small", far_below)):
        if far and _in_bounds(x * factor, meta):
            return (f" ({how}: did you mean {x * factor:.6g}{unit}? values are SI; a unit slip such as mm for m, "
                    "g for kg or N/mm for N/m)")
    return ""


# --------------------------------------------------------------------------- plain data


def to_plain(obj):
    """A bound section as plain YAML/JSON-safe data: dicts in field order, lists, scalars.

    `bind(type(x), to_plain(x)) == x`. Tuples become lists and numpy scalars/arrays become
    Python numbers/lists, so results holding numpy values can be written too.
    """
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):  # before float: np.float64 subclasses float but YAML rejects it
        return obj.item()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_plain(v) for k, v in obj.items()}
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot convert {type(obj).__name__} to plain config data")
