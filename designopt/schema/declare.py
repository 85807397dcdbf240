"""Declaring config sections: ``param`` (a leaf value with unit, doc and bounds), ``section_field``,
the field types they may have, and the texts that say what a field expects."""
from __future__ import annotations

import dataclasses
import difflib
import functools
import types
from typing import Literal, Union, get_args, get_origin, get_type_hints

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
