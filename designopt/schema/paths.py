"""Dotted key paths (``weapon.parts[2].mass_kg``) into bound configs and plain data: get, replace,
set many, check against the declared range and unit, and ``--set`` overrides."""
from __future__ import annotations

import copy
import dataclasses
import re
from collections.abc import Mapping

from designopt.errors import ConfigError
from designopt.schema.declare import _expected, _fields_of, _in_bounds, _unknown_key
from designopt.schema.yaml_files import _parse_yaml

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
