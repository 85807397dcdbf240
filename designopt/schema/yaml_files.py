"""Reading YAML config files: unique keys, size and alias-expansion limits, ``extends:`` merged."""
from __future__ import annotations

import math
from pathlib import Path

import yaml

from designopt.errors import ConfigError

# --------------------------------------------------------------------------- YAML files


class _UniqueKeys:
    """A loader mixin that rejects duplicate keys, where PyYAML would silently keep the last."""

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


class _SetValueLoader(_UniqueKeys, yaml.SafeLoader):
    """The pure-Python SafeLoader, for ``--set`` values: its error marks are on the value's own line
    (libyaml puts an unclosed ``[1, 2`` at line 2, where it met the end)."""


class _FileLoader(_UniqueKeys, getattr(yaml, "CSafeLoader", yaml.SafeLoader)):
    """Config files, on libyaml's parser where PyYAML has it: the pure-Python one took half of a
    `check` (44 s of 82 s for the 594 runs of the weapon keys' fuzz test, measured)."""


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
    loader = (_SetValueLoader if key else _FileLoader)(text)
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
