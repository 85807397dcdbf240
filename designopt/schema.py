"""Typed binding of YAML configs to frozen dataclasses, with one-line errors.

A config section is a frozen dataclass whose fields are declared with `param` (a leaf value
with unit, doc and bounds) or `section_field` (a nested section or a list of sections).
`load_yaml` reads a file (following `extends:`), `apply_overrides` applies CLI `--set`
strings, and `bind` turns the plain data into an instance or raises `ConfigError` naming the
file, the dotted key path (`weapon.parts[2].mass_kg`), the value and what was expected.

Supported field annotations: float, int, bool, str, Literal[...], Optional[X], a nested
frozen dataclass, tuple[X, ...] (X a scalar, Literal or dataclass), dict[str, float] and
dict[str, object] (values any YAML scalar: number, string, bool or null; e.g. key-path
overrides, validated by whoever applies them).

YAML 1.1 caveat: PyYAML reads `1e6` and `1.0e6` as *strings* (its float pattern wants a dot,
and a sign on any exponent: `1.0e+6`), so number fields also accept numeric strings, and int
fields accept integral values such as `1e4`. Bools are never numbers; NaN/inf are rejected.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import functools
import math
import re
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import numpy as np
import yaml

from designopt.errors import ConfigError

MISSING = dataclasses.MISSING  # the `default` of required keys, also in `describe` rows
_META_KEY = "designopt.schema"


# --------------------------------------------------------------------------- declaration


@dataclasses.dataclass(frozen=True)
class _Meta:
    unit: str | None = None
    doc: str = ""
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple | None = None


def param(*, unit=None, doc="", default=MISSING, gt=None, ge=None, lt=None, le=None, choices=None):
    """A leaf config value with unit, doc and optional bounds/choices; no default = required.

    Bounds and choices apply to each item of a tuple field and each value of a dict field.
    A dict default is copied per instance so instances never share it.
    """
    if (gt is not None and ge is not None) or (lt is not None and le is not None):
        raise TypeError("give at most one lower bound (gt or ge) and one upper bound (lt or le)")
    meta = {_META_KEY: _Meta(unit, doc, gt, ge, lt, le, None if choices is None else tuple(choices))}
    if isinstance(default, dict):
        frozen_default = dict(default)
        return dataclasses.field(default_factory=lambda: dict(frozen_default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def section_field(*, doc="", default=MISSING):
    """A nested section (frozen dataclass) or a tuple of sections; no default = required.

    A default section instance can be shared safely because sections are frozen.
    """
    return dataclasses.field(default=default, metadata={_META_KEY: _Meta(doc=doc)})


@dataclasses.dataclass(frozen=True)
class _Type:
    kind: str  # float, int, bool, str, literal, section, tuple, dict
    optional: bool = False
    choices: tuple = ()  # Literal values
    cls: type | None = None  # section class
    item: _Type | None = None  # tuple item / dict value


@dataclasses.dataclass(frozen=True)
class _Field:
    name: str
    type: _Type
    meta: _Meta
    field: dataclasses.Field

    @property
    def required(self) -> bool:
        return self.field.default is MISSING and self.field.default_factory is MISSING


_SCALARS = {float: "float", int: "int", bool: "bool", str: "str"}


def _parse_type(tp, where: str) -> _Type:
    origin, args = get_origin(tp), get_args(tp)
    if origin in (Union, types.UnionType) and len(args) == 2 and type(None) in args:
        inner = next(a for a in args if a is not type(None))
        return dataclasses.replace(_parse_type(inner, where), optional=True)
    if origin is Literal:
        return _Type("literal", choices=args)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        item = _parse_type(args[0], where)
        if item.kind in _PLURAL and not item.optional:  # flat lists of scalars or sections only
            return _Type("tuple", item=item)
    if origin is dict and args == (str, float):
        return _Type("dict", item=_Type("float"))
    if origin is dict and args == (str, object):
        return _Type("dict", item=_Type("scalar"))
    if tp in _SCALARS:
        return _Type(_SCALARS[tp])
    if dataclasses.is_dataclass(tp):
        return _Type("section", cls=tp)
    raise TypeError(f"{where}: unsupported config annotation {tp!r}")


@functools.cache
def _fields_of(cls) -> tuple[_Field, ...]:
    if not (dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen):
        raise TypeError(f"config sections must be frozen dataclasses, got {cls!r}")
    hints = get_type_hints(cls)
    return tuple(
        _Field(f.name, _parse_type(hints[f.name], f"{cls.__name__}.{f.name}"), f.metadata.get(_META_KEY, _Meta()), f)
        for f in dataclasses.fields(cls)
        if f.init
    )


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


def _as_number(value) -> float | None:
    """`value` as a float if it is an int, float or numeric string; bools are not numbers."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        return None
    try:
        return float(value)
    except (ValueError, OverflowError):
        return None


def _in_bounds(x, m: _Meta) -> bool:
    return not (
        (m.gt is not None and not x > m.gt)
        or (m.ge is not None and not x >= m.ge)
        or (m.lt is not None and not x < m.lt)
        or (m.le is not None and not x <= m.le)
    )


# --------------------------------------------------------------------------- error texts

_NOUN = {
    "float": "a number",
    "int": "an integer",
    "bool": "true or false",
    "str": "a string",
    "section": "a mapping (section)",
    "scalar": "a number, string, true/false or null",
}
_PLURAL = {
    "float": "numbers",
    "int": "integers",
    "bool": "booleans",
    "str": "strings",
    "literal": "values",
    "section": "mappings (sections)",
}


def _yaml_choice(value) -> str:
    """A choice as it is written in YAML: true / false for booleans, quoted strings otherwise."""
    return str(value).lower() if isinstance(value, bool) else repr(value)


def _expected(t: _Type, meta: _Meta, *, with_unit: bool = True) -> str:
    """What a field accepts, e.g. "a number in Pa", "one of 'ball', 'tubular'", "a list of numbers [s]"."""
    unit = meta.unit if with_unit and meta.unit not in (None, "", "-") else None
    if t.kind in ("float", "int") and meta.choices is None:
        text = _number_text(_NOUN[t.kind], _range_text(meta), unit)
    else:
        if t.kind == "tuple":
            text = f"a list of {_PLURAL[t.item.kind]}"
        elif t.kind == "dict":
            text = "a mapping of names to " + ("numbers" if t.item.kind == "float" else "scalar values")
        elif t.kind == "literal" or meta.choices is not None:
            text = "one of " + ", ".join(_yaml_choice(c) for c in (t.choices if t.kind == "literal" else meta.choices))
        else:
            text = _NOUN[t.kind]
        text += f" [{unit}]" if unit else ""
    return text + (" or null" if t.optional else "")


def _number_text(noun: str, interval: str | None, unit: str | None) -> str:
    """E.g. "a number in Pa", "a number > 0 [kg]", "a number in [0, 0.002] m^3/kg".

    After a one-sided bound the unit is bracketed, so "> 0 [kg]" cannot read as "> (0 kg)".
    """
    if interval is None:
        return f"{noun} in {unit}" if unit else noun
    if interval[0] in "([":
        return f"{noun} in {interval}" + (f" {unit}" if unit else "")
    return f"{noun} {interval}" + (f" [{unit}]" if unit else "")


def _range_text(m: _Meta) -> str | None:
    """A bound such as "> 0" or "<= 1", or an interval "(0, 1.5]"; None when unbounded."""
    lo = (">", m.gt) if m.gt is not None else (">=", m.ge) if m.ge is not None else None
    hi = ("<", m.lt) if m.lt is not None else ("<=", m.le) if m.le is not None else None
    if lo and hi:
        return f"{'(' if lo[0] == '>' else '['}{_num(lo[1])}, {_num(hi[1])}{')' if hi[0] == '<' else ']'}"
    bound = lo or hi
    return f"{bound[0]} {_num(bound[1])}" if bound else None


def _num(x) -> str:
    """A bound as people write it: 0.0 -> "0", 2e-3 -> "0.002"."""
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e16:
        return str(int(x))
    return repr(x)


def _unknown_key(file, key: str, name, valid: list[str], value) -> ConfigError:
    close = difflib.get_close_matches(str(name), valid, n=1)
    hint = f"did you mean {close[0]!r}?" if close else "valid keys: " + (", ".join(valid) or "(none)")
    return ConfigError(file, key, value, "one of " + ", ".join(map(repr, valid)), reason=f"unknown key {name!r}; {hint}")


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


def describe(cls) -> list[tuple[str, str, str | None, Any, str]]:
    """Rows (key path, type text, unit, default, doc) for every key of section `cls`.

    Nested sections follow their own row depth-first; items of a list of sections appear as
    `parts[i].key`. Defaults are plain data (see `to_plain`); required keys have MISSING.
    """
    rows: list[tuple[str, str, str | None, Any, str]] = []
    _describe_into(cls, "", rows)
    return rows


def _describe_into(cls, prefix: str, rows: list) -> None:
    for f in _fields_of(cls):
        key = _join(prefix, f.name)
        type_text = _expected(f.type, f.meta, with_unit=False).removeprefix("a ").removeprefix("an ")
        rows.append((key, type_text, f.meta.unit, _default_of(f), f.meta.doc))
        if f.type.kind == "section":
            _describe_into(f.type.cls, key, rows)
        elif f.type.kind == "tuple" and f.type.item.kind == "section":
            _describe_into(f.type.item.cls, f"{key}[i]", rows)


def reference_markdown(cls, title: str, regenerate: str) -> str:
    """The config reference as Markdown (docs/config.md): a table per top-level section, a row per
    key (``describe``), with its type and range, unit, default and doc. ``regenerate``: the
    command that writes it, named at the top (the file is generated, and checked to be current)."""
    def cell(text) -> str:
        return str(text).replace("|", "\\|").replace("\n", " ")

    rows = describe(cls)
    sections = [r[0] for r in rows if "." not in r[0]]
    lines = [f"# {title}", "", f"Generated by `{regenerate}` from the declarations every config is "
             "validated against; do not edit by hand (a test checks that it is current).", "",
             "Units are SI. A key not given takes its default; `required` keys must be given (in the file or "
             "a file it `extends:`). `parts[i].key` is a key of every item of a list.", "", "Sections: "
             + ", ".join(f"[`{name}`](#{name})" for name in sections) + ".", ""]
    for name in sections:
        lines += [f"## {name}", "", "| key | type | unit | default | meaning |", "|---|---|---|---|---|"]
        for key, kind, unit, default, doc in rows:
            if key != name and not key.startswith((name + ".", name + "[")):
                continue
            shown = "required" if default is MISSING else ("" if kind.startswith("mapping") else f"`{default!r}`")
            lines.append(f"| `{key}` | {cell(kind)} | {cell(unit or '')} | {cell(shown)} | {cell(doc or '')} |")
        lines.append("")
    return "\n".join(lines)


def _default_of(f: _Field):
    if f.required:
        return MISSING
    dc = f.field
    return to_plain(dc.default if dc.default is not MISSING else dc.default_factory())


# --------------------------------------------------------------------------- JSON Schema

#: a number PyYAML reads as a string (``1e6``: YAML 1.1 wants a dot and a sign), accepted by bind
_NUMERIC_TEXT = r"^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*$"


def json_schema(cls, *, strict: bool = False, title: str = "") -> dict:
    """A JSON Schema (draft 2020-12) of section ``cls``, from the declarations bind validates
    against: every key with its type, range, choices, default, unit and doc; unknown keys are
    refused. ``strict``: required keys required (a complete, merged config); without it a file
    may be a partial overlay (``extends:``), so nothing is required. Cross-field checks (the
    sections' ``check``) are not expressible and stay with ``designopt check``."""
    out = {"$schema": "https://json-schema.org/draft/2020-12/schema", **({"title": title} if title else {}),
           **_section_schema(cls, strict)}
    out["properties"] = {"extends": {"description": "a YAML file (or a list of them) this one is merged onto, "
                                                    "relative to this file",
                                     "anyOf": [{"type": "string"}, {"type": "array", "items": {"type": "string"}}]},
                         **out["properties"]}
    return out


def _section_schema(cls, strict: bool) -> dict:
    props, required = {}, []
    for f in _fields_of(cls):
        node = _type_schema(f.type, f.meta, strict)
        doc = f.meta.doc + (f" [{f.meta.unit}]" if f.meta.unit not in (None, "", "-") else "")
        if doc:
            node["description"] = doc
        if not f.required:
            node["default"] = _default_of(f)
        elif strict:
            required.append(f.name)
        props[f.name] = node
    out = {"type": "object", "properties": props, "additionalProperties": False}
    if required:
        out["required"] = required
    return out


def _type_schema(t: _Type, meta: _Meta, strict: bool) -> dict:
    if t.kind == "section":
        node = _section_schema(t.cls, strict)
    elif t.kind == "tuple":
        node = {"type": "array", "items": _type_schema(t.item, meta, strict)}
    elif t.kind == "dict":
        node = {"type": "object", "additionalProperties": (_type_schema(t.item, meta, strict)
                                                           if t.item.kind == "float" else True)}
    elif t.kind == "literal" or meta.choices is not None:
        node = {"enum": list(t.choices if t.kind == "literal" else meta.choices)}
    elif t.kind in ("float", "int"):
        node = {"type": "number" if t.kind == "float" else "integer"}
        for bound, key in ((meta.gt, "exclusiveMinimum"), (meta.ge, "minimum"), (meta.lt, "exclusiveMaximum"),
                           (meta.le, "maximum")):
            if bound is not None:
                node[key] = bound
        if t.kind == "float":   # `1e6` reaches bind as text; its range is checked there
            node = {"anyOf": [node, {"type": "string", "pattern": _NUMERIC_TEXT}]}
    elif t.kind == "scalar":
        node = {"type": ["string", "number", "boolean", "null"]}
    else:
        node = {"type": {"bool": "boolean", "str": "string"}[t.kind]}
    if t.optional:   # null allowed in place (not an anyOf around a section: errors stay at their key)
        if "enum" in node:
            node["enum"].append(None)
        elif "anyOf" in node:
            node["anyOf"].append({"type": "null"})
        else:
            node["type"] = [*([node["type"]] if isinstance(node["type"], str) else node["type"]), "null"]
    return node


# --------------------------------------------------------------------------- key paths

_SEGMENT = re.compile(r"([^.\[\]]+)((?:\[\d+\])*)")
_INDEX = re.compile(r"\[(\d+)\]")


def _tokens(path: str, file) -> list[str | int]:
    """Split a key path: "a.b[0].c" -> ["a", "b", 0, "c"]."""
    tokens: list[str | int] = []
    for segment in path.split("."):
        match = _SEGMENT.fullmatch(segment)
        if match is None:
            hint = "expected dotted keys with optional [index], e.g. parts[1].mass_kg"
            raise ConfigError(file, path, None, reason=f"malformed key path {path!r}; {hint}")
        tokens.append(match[1])
        tokens.extend(int(i) for i in _INDEX.findall(match[2]))
    return tokens


def _join(path: str, name) -> str:
    return f"{path}.{name}" if path else str(name)


def _extend(path: str, token: str | int) -> str:
    return f"{path}[{token}]" if isinstance(token, int) else _join(path, token)


def _child(node, token: str | int, where: str, file):
    """node[token] for a section, mapping or list, or a ConfigError (with did-you-mean)."""
    key = _extend(where, token)
    if isinstance(token, int):
        if isinstance(node, (list, tuple)) and token < len(node):
            return node[token]
        size = f"has {len(node)} items" if isinstance(node, (list, tuple)) else "is not a list"
        raise ConfigError(file, key, None, "", reason=f"no item [{token}]: {where or 'the top level'} {size}")
    if dataclasses.is_dataclass(node) and not isinstance(node, type):
        names = [f.name for f in dataclasses.fields(node)]
        if token in names:
            return getattr(node, token)
    elif isinstance(node, Mapping):
        if token in node:
            return node[token]
        names = [str(k) for k in node]
    else:
        raise ConfigError(file, key, node, "", reason=f"{where or 'the top level'} is not a section")
    raise _unknown_key(file, key, token, names, None)


def get_path(obj, path: str, *, file: str = "<key path>"):
    """The value at `path` ("a.b[0].c") in a bound section or plain dict."""
    node, where = obj, ""
    for token in _tokens(path, file):
        node = _child(node, token, where, file)
        where = _extend(where, token)
    return node


def out_of_range(obj, path: str, value: float, *, file: str = "<key path>") -> str | None:
    """What the number field at ``path`` of a bound section accepts, if ``value`` is outside its
    declared range (None when inside): e.g. a design variable's bound checked against the key's."""
    node, section, name = obj, None, None
    for token in _tokens(path, file):
        if isinstance(token, str) and dataclasses.is_dataclass(node):
            section, name = type(node), token
        node = _child(node, token, "", file)
    field = next((f for f in _fields_of(section) if f.name == name), None) if section else None
    if field is None or _in_bounds(value, field.meta):
        return None
    t = field.type.item if field.type.kind == "tuple" else field.type
    return _expected(dataclasses.replace(t, optional=False), field.meta)


def declared_unit(cls, path: str) -> str:
    """The unit the declarations give the key at ``path`` of section class ``cls`` (its ``param(unit=)``):
    ``declared_unit(Config, "robot.suspension.front.stiffness_N_m")`` -> "N/m"; "-" for none or no such key."""
    unit = None
    for token in _tokens(path, "<key path>"):
        if isinstance(token, int):
            continue   # an item of a tuple of sections: its class is already the current one
        field = next((f for f in _fields_of(cls) if f.name == token), None) if cls is not None else None
        if field is None:
            return "-"
        t = field.type.item if field.type.kind == "tuple" else field.type
        cls, unit = (t.cls if t.kind == "section" else None), field.meta.unit
    return unit or "-"


def replace_path(obj, path: str, value, *, file: str = "<key path>"):
    """A copy of `obj` with the value at `path` replaced; `obj` is left unchanged.

    Sections are rebuilt with `dataclasses.replace` and are *not* re-validated, so `value`
    may be a symbolic (CasADi) design variable.
    """
    tokens = _tokens(path, file)

    def rebuild(node, i: int, where: str):
        if i == len(tokens):
            return value
        token = tokens[i]
        new_child = rebuild(_child(node, token, where, file), i + 1, _extend(where, token))
        if isinstance(token, int):
            items = list(node)
            items[token] = new_child
            return type(node)(items)
        if dataclasses.is_dataclass(node):
            return dataclasses.replace(node, **{token: new_child})
        return {**node, token: new_child}

    return rebuild(obj, 0, "")


def with_values(obj, paths, values):
    """A copy of `obj` with each of `paths` set to the number in `values` (a design, a fit, a
    Pareto point, an iterate: a config at a point of its parameter space)."""
    for path, value in zip(paths, values):
        obj = replace_path(obj, path, float(value))
    return obj


def apply_overrides(data: dict, overrides: list[str], *, file: str = "--set") -> dict:
    """A copy of `data` with each `key.path=value` override applied in order.

    Values are parsed as YAML (`3`, `1.5e+6`, `true`, `[1, 2]`, `ball`). Missing mappings
    along the path are created and `[n]` with n equal to the list length appends. Keys are
    not validated here: `bind` afterwards catches misspellings with a did-you-mean.
    """
    result = copy.deepcopy(data)
    for text in overrides:
        key_text, sep, value_text = text.partition("=")
        key_text = key_text.strip()
        if not sep or not key_text:
            raise ConfigError(file, "", text, "key.path=value")
        tokens = _tokens(key_text, file)
        _assign(result, tokens, _parse_yaml(value_text, file, key_text), file, key_text)
    return result


def _assign(root: dict, tokens: list[str | int], value, file, key_text: str) -> None:
    node, where = root, ""
    for token, next_token in zip(tokens, [*tokens[1:], None]):
        if isinstance(token, int):
            if not isinstance(node, list):
                raise ConfigError(file, key_text, node, f"{where} to be a list")
            if token > len(node):
                raise ConfigError(
                    file, key_text, None, "", reason=f"index [{token}] out of range: {where} has {len(node)} items"
                )
            if token == len(node):
                node.append(None)
        elif not isinstance(node, dict):
            raise ConfigError(file, key_text, node, f"{where} to be a mapping")
        if next_token is None:
            node[token] = value
            return
        child = node[token] if isinstance(token, int) else node.get(token)
        if child is None:  # absent or null: create the container the next token needs
            child = [] if isinstance(next_token, int) else {}
            node[token] = child
        node, where = child, _extend(where, token)


# --------------------------------------------------------------------------- YAML files


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys, where PyYAML would silently keep the last."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                key = self.construct_object(key_node)
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        "while constructing a mapping", node.start_mark, f"found duplicate key {key!r}", key_node.start_mark
                    )
                seen.add(key)
        return super().construct_mapping(node, deep)


#: a config is small: refuse a file above this size, or YAML whose aliases expand it beyond
#: this many nodes (a few hundred bytes of nested aliases can expand to billions: a "YAML bomb")
MAX_YAML_BYTES = 1_000_000
MAX_YAML_NODES = 100_000


def _expanded_nodes(root) -> int:
    """Nodes of the document with every alias expanded, counted without expanding (memoized on
    the shared nodes); a recursive alias counts as unbounded."""
    memo: dict[int, float] = {}

    def count(node) -> float:
        key = id(node)
        if key in memo:
            return memo[key]
        memo[key] = math.inf   # seen again before finished: the node contains itself
        if isinstance(node, yaml.SequenceNode):
            total = 1 + sum(count(child) for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            total = 1 + sum(count(k) + count(v) for k, v in node.value)
        else:
            total = 1
        memo[key] = total
        return total

    return count(root)


def _parse_yaml(text: str, file, key: str = ""):
    loader = _UniqueKeyLoader(text)
    try:
        node = loader.get_single_node()
        if node is not None and _expanded_nodes(node) > MAX_YAML_NODES:
            raise ConfigError(file, key, None, "a config of plain YAML",
                              reason=f"YAML aliases expand this document beyond {MAX_YAML_NODES} nodes (or refer to "
                                     "themselves); refused")
        return None if node is None else loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(file, key, None, "valid YAML", reason=f"invalid YAML{where}: {problem}") from exc
    finally:
        loader.dispose()


def load_yaml(path) -> dict:
    """Read a YAML config into a dict, following `extends: <path relative to this file>`.

    `extends` may also be a list of paths, merged in order (later bases win). The including
    file overrides its bases key by key in nested mappings; lists and scalars replace
    wholesale. `extends` chains may nest; cycles are a ConfigError. An empty file is `{}`.
    """
    return _load(Path(path), ())


def _load(path: Path, chain: tuple[Path, ...]) -> dict:
    file = str(path)
    try:
        if path.stat().st_size > MAX_YAML_BYTES:
            raise ConfigError(file, "", None, "a config file", reason=f"the file is {path.stat().st_size} bytes, "
                                                                    f"above the {MAX_YAML_BYTES} a config may have")
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(file, "", None, "a readable YAML file", reason=f"cannot read file: {_why(exc)}") from exc
    data = _parse_yaml(text, file)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(file, "", data, "a mapping of config keys at the top level")
    if "extends" not in data:
        return data
    refs = data.pop("extends")
    refs = [refs] if isinstance(refs, str) else refs
    if not isinstance(refs, list) or not refs or not all(isinstance(r, str) for r in refs):
        raise ConfigError(file, "extends", refs, "a path to another YAML file, relative to this one, or a list of them")
    chain = (*chain, path.resolve())
    merged: dict = {}
    for base_ref in refs:
        base_path = path.parent / base_ref
        if base_path.resolve() in chain:
            cycle = " -> ".join(p.name for p in (*chain, base_path))
            raise ConfigError(file, "extends", base_ref, "", reason=f"extends cycle: {cycle}")
        merged = _deep_merge(merged, _load(base_path, chain))
    return _deep_merge(merged, data)


def _why(exc: Exception) -> str:
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)


def _deep_merge(base: dict, override: dict) -> dict:
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged
