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
from designopt.errors import ConfigError
from designopt.schema.binding import bind, to_plain
from designopt.schema.declare import MISSING, param, section_field
from designopt.schema.paths import apply_overrides, declared_unit, get_path, out_of_range, replace_path, with_values
from designopt.schema.reference import describe, json_schema, reference_markdown
from designopt.schema.yaml_files import load_yaml

__all__ = ["ConfigError", "MISSING", "param", "section_field", "bind", "to_plain", "describe", "json_schema",
           "reference_markdown", "get_path", "replace_path", "with_values", "out_of_range", "declared_unit",
           "apply_overrides", "load_yaml"]
