"""Config binding: every error names file, key path, value and expected form."""

# String annotations on purpose: bind must resolve them with get_type_hints.
from __future__ import annotations

import copy
import pickle
from dataclasses import dataclass
from typing import Literal, Optional

import pytest
import yaml

from designopt.schema import (MISSING, ConfigError, apply_overrides, bind, describe, get_path, load_yaml, param,
                              replace_path, section_field, to_plain, with_values)


@dataclass(frozen=True)
class Propellant:
    force_J_kg: float = param(unit="J/kg", doc="propellant force f", gt=0.0)
    covolume_m3_kg: float = param(unit="m^3/kg", doc="Noble-Abel covolume", ge=0.0, le=2e-3)
    nu: float = param(unit="-", doc="burning-law exponent", default=1.0, gt=0, le=1.5)
    kind: Literal["ball", "tubular"] = param(doc="grain kind", default="ball")
    count: int = param(doc="grains per charge", default=3, ge=1)
    note: Optional[str] = param(doc="free text", default=None)


@dataclass(frozen=True)
class Part:
    name: str = param(doc="part name")
    mass_kg: float = param(unit="kg", doc="part mass", gt=0.0)


@dataclass(frozen=True)
class Barrel:
    length_m: float = param(unit="m", doc="barrel length", gt=0.0)
    bore_m: float = param(unit="m", doc="bore diameter", gt=0.0)

    def check(self) -> None:
        if self.bore_m >= self.length_m:
            raise ValueError("bore_m", "a bore smaller than length_m")


@dataclass(frozen=True)
class Weapon:
    propellant: Propellant = section_field(doc="propellant")
    barrel: Barrel = section_field(doc="barrel", default=Barrel(length_m=1.0, bore_m=0.02))
    parts: tuple[Part, ...] = section_field(doc="extra masses", default=())
    grid: tuple[float, ...] = param(unit="s", doc="output times", default=(), ge=0.0)
    tags: tuple[str, ...] = param(doc="labels", default=(), choices=("test", "prod"))
    pressure_Pa: float = param(unit="Pa", doc="ambient pressure", default=101325.0)
    enabled: bool = param(doc="fire at all", default=True)


@dataclass(frozen=True)
class Config:
    weapon: Weapon = section_field(doc="the weapon")
    weights: dict[str, float] = param(doc="objective weights", default={"recoil": 1.0}, ge=0.0)


@dataclass(frozen=True)
class Window:
    open_s: float = param(unit="s", default=0.0)
    close_s: float = param(unit="s", default=1.0)

    def check(self) -> None:
        if self.close_s <= self.open_s:
            raise ValueError("window closes before it opens")


@dataclass(frozen=True)
class Gear:
    ratio: Literal[1, 2] = param(default=1)
    locked: Literal[True] = param(default=True)


def minimal() -> dict:
    return {"weapon": {"propellant": {"force_J_kg": 1.0e6, "covolume_m3_kg": 1.0e-3}}}


def error(data: dict, cls=Config) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        bind(cls, data, file="w.yaml")
    return info.value


def with_weapon(**weapon) -> dict:
    data = minimal()
    data["weapon"].update(weapon)
    return data


def with_propellant(**propellant) -> dict:
    data = minimal()
    data["weapon"]["propellant"].update(propellant)
    return data


# --------------------------------------------------------------------------- binding


def test_bind_fills_defaults_and_converts_types():
    config = bind(Config, with_propellant(force_J_kg=2, count="1e1"), file="w.yaml")
    propellant = config.weapon.propellant
    assert propellant.force_J_kg == 2.0 and type(propellant.force_J_kg) is float
    assert propellant.count == 10 and type(propellant.count) is int
    assert (propellant.nu, propellant.kind, propellant.note) == (1.0, "ball", None)
    assert config.weapon.barrel == Barrel(1.0, 0.02)
    assert config.weights == {"recoil": 1.0}


def test_dict_default_is_not_shared_between_instances():
    first, second = bind(Config, minimal(), file="w.yaml"), bind(Config, minimal(), file="w.yaml")
    assert first.weights == second.weights and first.weights is not second.weights


def test_pyyaml_reads_1e6_as_str_and_float_fields_accept_it():
    data = yaml.safe_load("force_J_kg: 1e6\ncovolume_m3_kg: 1.0e-3\nnu: 1.0e0\n")
    # YAML 1.1 wants a dot and a signed exponent: only 1.0e-3 parses as a float.
    assert data == {"force_J_kg": "1e6", "covolume_m3_kg": 1e-3, "nu": "1.0e0"}
    propellant = bind(Propellant, data, file="p.yaml")
    assert (propellant.force_J_kg, propellant.covolume_m3_kg, propellant.nu) == (1e6, 1e-3, 1.0)


@pytest.mark.parametrize("value", [True, False])
@pytest.mark.parametrize("key", ["force_J_kg", "count"])
def test_bools_are_not_numbers(key, value):
    exc = error(with_propellant(**{key: value}))
    assert (exc.key, exc.value) == (f"weapon.propellant.{key}", value)


@pytest.mark.parametrize("value", [float("nan"), float("inf"), "-inf", "nan"])
def test_non_finite_floats_are_rejected(value):
    exc = error(with_propellant(force_J_kg=value))
    assert exc.key == "weapon.propellant.force_J_kg"
    assert exc.expected == "a finite number > 0 [J/kg]"


def test_unknown_nested_key_suggests_the_close_match():
    data = minimal()
    data["weapon"]["propellant"]["forse_J_kg"] = data["weapon"]["propellant"].pop("force_J_kg")
    exc = error(data)
    assert exc.key == "weapon.propellant.forse_J_kg"
    assert str(exc) == (
        "config error: w.yaml: weapon.propellant.forse_J_kg: unknown key 'forse_J_kg'; did you mean 'force_J_kg'?"
    )


def test_unknown_key_without_close_match_lists_valid_keys():
    exc = error(with_propellant(zzz=1))
    assert str(exc).endswith(
        "weapon.propellant.zzz: unknown key 'zzz'; valid keys: force_J_kg, covolume_m3_kg, nu, kind, count, note"
    )


def test_missing_required_key_names_type_unit_and_doc():
    data = minimal()
    del data["weapon"]["propellant"]["force_J_kg"]
    exc = error(data)
    assert exc.key == "weapon.propellant.force_J_kg"
    assert str(exc) == (
        "config error: w.yaml: weapon.propellant.force_J_kg: "
        "missing required key; expected a number > 0 [J/kg] — propellant force f"
    )


@pytest.mark.parametrize(
    "data, key, value, expected",
    [
        (with_weapon(pressure_Pa="high"), "weapon.pressure_Pa", "high", "a number in Pa"),
        (with_propellant(kind="grainy"), "weapon.propellant.kind", "grainy", "one of 'ball', 'tubular'"),
        (with_weapon(propellant=5), "weapon.propellant", 5, "a mapping (section)"),
        (with_weapon(parts={"name": "a"}), "weapon.parts", {"name": "a"}, "a list of mappings (sections)"),
        (with_weapon(grid=0.5), "weapon.grid", 0.5, "a list of numbers [s]"),
        (with_weapon(enabled="yes"), "weapon.enabled", "yes", "true or false"),
        (with_propellant(count=2.5), "weapon.propellant.count", 2.5, "an integer >= 1"),
        (with_propellant(note=3), "weapon.propellant.note", 3, "a string or null"),
        ({**minimal(), "weights": [1.0]}, "weights", [1.0], "a mapping of names to numbers"),
    ],
)
def test_wrong_type(data, key, value, expected):
    exc = error(data)
    assert (exc.file, exc.key, exc.value, exc.expected) == ("w.yaml", key, value, expected)
    assert str(exc) == f"config error: w.yaml: {key}: got {value!r}; expected {expected}"


@pytest.mark.parametrize(
    "data, key, value, expected",
    [
        (with_propellant(force_J_kg=-1), "weapon.propellant.force_J_kg", -1, "a number > 0 [J/kg]"),
        (with_propellant(force_J_kg=0), "weapon.propellant.force_J_kg", 0, "a number > 0 [J/kg]"),
        (with_propellant(covolume_m3_kg=0.01), "weapon.propellant.covolume_m3_kg", 0.01, "a number in [0, 0.002] m^3/kg"),
        (with_propellant(nu=0), "weapon.propellant.nu", 0, "a number in (0, 1.5]"),  # unit "-" is not shown
        (with_propellant(count=0), "weapon.propellant.count", 0, "an integer >= 1"),
        (with_weapon(tags=["test", "dev"]), "weapon.tags[1]", "dev", "one of 'test', 'prod'"),
    ],
)
def test_out_of_range(data, key, value, expected):
    exc = error(data)
    assert (exc.key, exc.value, exc.expected) == (key, value, expected)


@pytest.mark.parametrize("data, key", [({"ratio": True}, "ratio"), ({"locked": 1}, "locked"), ({"ratio": 3}, "ratio")])
def test_literals_compare_type_as_well_as_value(data, key):
    with pytest.raises(ConfigError) as info:
        bind(Gear, data, file="g.yaml")
    assert info.value.key == key
    assert bind(Gear, {"ratio": 2, "locked": True}, file="g.yaml") == Gear(ratio=2)


def test_boundary_values_are_accepted():
    config = bind(Config, with_propellant(covolume_m3_kg=0, nu=1.5), file="w.yaml")
    assert (config.weapon.propellant.covolume_m3_kg, config.weapon.propellant.nu) == (0.0, 1.5)


@pytest.mark.parametrize(
    "data, key, value",
    [
        (with_weapon(parts=[{"name": "a", "mass_kg": 1}, {"name": "b", "mass_kg": -2}]), "weapon.parts[1].mass_kg", -2),
        (with_weapon(parts=[{"name": "a", "mass_kg": 1}, {"name": "b"}]), "weapon.parts[1].mass_kg", None),
        (with_weapon(parts=[{"name": "a", "mas_kg": 1}]), "weapon.parts[0].mas_kg", 1),
        (with_weapon(grid=[0, 0.1, -0.2]), "weapon.grid[2]", -0.2),
        ({**minimal(), "weights": {"recoil": 1, "mass": -1}}, "weights.mass", -1),
    ],
)
def test_list_and_mapping_items_have_exact_key_paths(data, key, value):
    exc = error(data)
    assert (exc.key, exc.value) == (key, value)


def test_top_level_must_be_a_mapping():
    exc = error([1, 2])
    assert str(exc) == "config error: w.yaml: got [1, 2]; expected a mapping (section)"


def test_check_hook_error_lands_on_the_named_key():
    exc = error(with_weapon(barrel={"length_m": 0.5, "bore_m": 0.6}))
    assert (exc.key, exc.value, exc.expected) == ("weapon.barrel.bore_m", 0.6, "a bore smaller than length_m")


def test_check_hook_with_a_plain_message_lands_on_the_section():
    with pytest.raises(ConfigError) as info:
        bind(Window, {"open_s": 2}, file="win.yaml", path="firing.window")
    assert str(info.value) == "config error: win.yaml: firing.window: window closes before it opens"


def test_config_error_is_one_line_and_picklable():
    exc = error(with_weapon(pressure_Pa="a\nb" * 100))
    assert "\n" not in str(exc) and len(str(exc)) < 200
    assert str(pickle.loads(pickle.dumps(exc))) == str(exc)


def test_declaration_errors_are_type_errors():
    @dataclass
    class Mutable:
        x: float = param()

    @dataclass(frozen=True)
    class Unsupported:
        x: list = param()

    for cls in (Mutable, Unsupported):
        with pytest.raises(TypeError):
            bind(cls, {"x": 1}, file="x.yaml")
    with pytest.raises(TypeError):
        param(gt=0, ge=0)


# --------------------------------------------------------------------------- plain data


def full_config() -> Config:
    data = with_weapon(
        parts=[{"name": "mount", "mass_kg": 2.5}],
        grid=[0, 1e-3, 2e-3],
        tags=["test"],
        enabled=False,
        barrel={"length_m": 0.8, "bore_m": 0.03},
    )
    data["weapon"]["propellant"].update(kind="tubular", count=7, note="lot 42", nu=0.9)
    data["weights"] = {"recoil": 0.3, "mass": 0.7}
    return bind(Config, data, file="w.yaml")


def test_to_plain_bind_round_trip_through_yaml_text():
    config = full_config()
    plain = to_plain(config)
    assert list(plain["weapon"]) == ["propellant", "barrel", "parts", "grid", "tags", "pressure_Pa", "enabled"]
    assert plain["weapon"]["parts"] == [{"name": "mount", "mass_kg": 2.5}]
    assert bind(Config, plain, file="w.yaml") == config
    assert bind(Config, yaml.safe_load(yaml.safe_dump(plain, sort_keys=False)), file="w.yaml") == config


def test_to_plain_converts_numpy():
    np = pytest.importorskip("numpy")
    plain = to_plain({"a": np.float64(1.5), "b": np.arange(3), "c": (np.int64(2), np.bool_(True))})
    assert plain == {"a": 1.5, "b": [0, 1, 2], "c": [2, True]}
    assert type(plain["a"]) is float and type(plain["c"][0]) is int
    yaml.safe_dump(plain)  # raises on any numpy value left over


def test_describe_lists_every_key():
    rows = {row[0]: row[1:] for row in describe(Config)}
    assert rows["weapon.propellant.force_J_kg"] == ("number > 0", "J/kg", MISSING, "propellant force f")
    assert rows["weapon.propellant.covolume_m3_kg"][0] == "number in [0, 0.002]"
    assert rows["weapon.propellant.kind"] == ("one of 'ball', 'tubular'", None, "ball", "grain kind")
    assert rows["weapon.parts[i].mass_kg"] == ("number > 0", "kg", MISSING, "part mass")
    assert rows["weapon.barrel"] == ("mapping (section)", None, {"length_m": 1.0, "bore_m": 0.02}, "barrel")
    assert rows["weapon.grid"] == ("list of numbers", "s", [], "output times")
    assert rows["weights"] == ("mapping of names to numbers", None, {"recoil": 1.0}, "objective weights")
    # weapon + its 7 keys + propellant's 6 + barrel's 2 + a part's 2 + weights
    assert len(rows) == 1 + 7 + 6 + 2 + 2 + 1


# --------------------------------------------------------------------------- overrides


def test_overrides_parse_yaml_values_and_do_not_mutate_input():
    data = with_weapon(parts=[{"name": "a", "mass_kg": 1}, {"name": "b", "mass_kg": 2}])
    before = copy.deepcopy(data)
    result = apply_overrides(
        data,
        [
            "weapon.propellant.count=4",
            "weapon.propellant.force_J_kg=1.5e6",
            "weapon.propellant.kind=tubular",
            "weapon.enabled=false",
            "weapon.grid=[0, 0.5]",
            "weapon.parts[1].mass_kg = 3.5",
            "weights.mass=2",
        ],
    )
    assert data == before
    weapon = result["weapon"]
    assert weapon["propellant"]["count"] == 4
    assert weapon["propellant"]["kind"] == "tubular" and weapon["enabled"] is False
    assert weapon["grid"] == [0, 0.5] and weapon["parts"][1] == {"name": "b", "mass_kg": 3.5}
    assert result["weights"] == {"mass": 2}
    config = bind(Config, result, file="w.yaml")
    assert config.weapon.propellant.force_J_kg == 1.5e6  # "1.5e6" came through as str


def test_overrides_create_missing_mappings_and_append_to_lists():
    result = apply_overrides({}, ["a.b.c=1", "a.items[0].x=2", "a.items[1]=3"])
    assert result == {"a": {"b": {"c": 1}, "items": [{"x": 2}, 3]}}


def test_misspelt_override_key_is_caught_by_bind():
    result = apply_overrides(minimal(), ["weapon.propellant.forse_J_kg=2e6"])
    with pytest.raises(ConfigError, match="did you mean 'force_J_kg'"):
        bind(Config, result, file="w.yaml")


@pytest.mark.parametrize(
    "override, key, reason_part",
    [
        ("weapon.enabled", "", "expected key.path=value"),
        ("=3", "", "expected key.path=value"),
        ("weapon.parts[x].mass_kg=1", "weapon.parts[x].mass_kg", "malformed key path"),
        ("weapon.parts[-1].mass_kg=1", "weapon.parts[-1].mass_kg", "malformed key path"),
        ("weapon..enabled=1", "weapon..enabled", "malformed key path"),
        ("weapon.parts[5].mass_kg=1", "weapon.parts[5].mass_kg", "index [5] out of range: weapon.parts has 1 items"),
        ("weapon.enabled.x=1", "weapon.enabled.x", "expected weapon.enabled to be a mapping"),
        ("weapon[0]=1", "weapon[0]", "expected weapon to be a list"),
        ("weapon.grid=[1, 2", "weapon.grid", "invalid YAML at line 1"),
    ],
)
def test_malformed_overrides(override, key, reason_part):
    with pytest.raises(ConfigError) as info:
        apply_overrides(with_weapon(parts=[{"name": "a"}], enabled=True), [override])
    assert (info.value.file, info.value.key) == ("--set", key)
    assert str(info.value).startswith("config error: --set: ") and reason_part in str(info.value)


# --------------------------------------------------------------------------- key paths


def test_get_path_on_sections_and_dicts():
    config = full_config()
    assert get_path(config, "weapon.parts[0].mass_kg") == 2.5
    assert get_path(config, "weights.mass") == 0.7
    assert get_path(to_plain(config), "weapon.grid[2]") == 2e-3


def test_replace_path_returns_a_new_object():
    config = full_config()
    changed = replace_path(config, "weapon.parts[0].mass_kg", 9.0)
    assert changed.weapon.parts[0].mass_kg == 9.0 and isinstance(changed.weapon.parts, tuple)
    assert config.weapon.parts[0].mass_kg == 2.5
    assert changed.weapon.propellant is config.weapon.propellant  # untouched branches are shared
    assert replace_path(config, "weights.mass", 0.1).weights == {"recoil": 0.3, "mass": 0.1}
    assert config.weights["mass"] == 0.7


def test_with_values_sets_each_path_to_its_number():
    import numpy as np
    config = full_config()
    changed = with_values(config, ["weapon.parts[0].mass_kg", "weights.mass"], np.array([9.0, 0.1]))
    assert changed.weapon.parts[0].mass_kg == 9.0 and type(changed.weights["mass"]) is float
    assert changed.weights == {"recoil": 0.3, "mass": 0.1} and config.weapon.parts[0].mass_kg == 2.5


@pytest.mark.parametrize(
    "path, key, reason_part",
    [
        ("weapon.propellant.forse_J_kg", "weapon.propellant.forse_J_kg", "did you mean 'force_J_kg'?"),
        ("weapon.parts[3].mass_kg", "weapon.parts[3]", "no item [3]: weapon.parts has 1 items"),
        ("weapon.enabled.x", "weapon.enabled.x", "weapon.enabled is not a section"),
        ("weights.mas", "weights.mas", "did you mean 'mass'?"),
    ],
)
def test_bad_paths_raise_config_error(path, key, reason_part):
    for call in (lambda: get_path(full_config(), path), lambda: replace_path(full_config(), path, 1.0)):
        with pytest.raises(ConfigError) as info:
            call()
        assert info.value.key == key and reason_part in str(info.value)


# --------------------------------------------------------------------------- YAML files


def write(path, text: str):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def test_extends_deep_merges_and_lists_replace(tmp_path):
    write(
        tmp_path / "base" / "root.yaml",
        "weapon:\n  propellant: {force_J_kg: 1.0e+6, covolume_m3_kg: 0.001, count: 2}\n  grid: [0, 1, 2]\n",
    )
    write(tmp_path / "base" / "mid.yaml", "extends: root.yaml\nweapon:\n  propellant: {count: 5}\nweights: {a: 1}\n")
    top = write(tmp_path / "top.yaml", "extends: base/mid.yaml\nweapon:\n  grid: [3]\n  propellant: {nu: 0.5}\n")
    assert load_yaml(top) == {
        "weapon": {"propellant": {"force_J_kg": 1e6, "covolume_m3_kg": 0.001, "count": 5, "nu": 0.5}, "grid": [3]},
        "weights": {"a": 1},
    }


@pytest.mark.parametrize("self_cycle", [True, False])
def test_extends_cycle_is_detected(tmp_path, self_cycle):
    if self_cycle:
        a = write(tmp_path / "a.yaml", "extends: a.yaml\n")
        expected = "extends cycle: a.yaml -> a.yaml"
    else:
        a = write(tmp_path / "a.yaml", "extends: b.yaml\n")
        write(tmp_path / "b.yaml", "extends: ./a.yaml\n")
        expected = "extends cycle: a.yaml -> b.yaml -> a.yaml"
    with pytest.raises(ConfigError) as info:
        load_yaml(a)
    assert info.value.key == "extends" and str(info.value).endswith(expected)


def test_yaml_syntax_error_gives_line_and_column(tmp_path):
    path = write(tmp_path / "bad.yaml", "weapon:\n  propellant: [1, 2\n  grid: 3\n")
    with pytest.raises(ConfigError) as info:
        load_yaml(path)
    assert info.value.key == ""
    assert str(info.value).startswith(f"config error: {path}: invalid YAML at line 3, column 7: ")


def test_duplicate_keys_are_an_error(tmp_path):
    path = write(tmp_path / "dup.yaml", "a: 1\nb: 2\na: 3\n")
    with pytest.raises(ConfigError, match="line 3, column 1: found duplicate key 'a'"):
        load_yaml(path)


def test_yaml_merge_keys_still_work(tmp_path):
    path = write(tmp_path / "merge.yaml", "base: &b {x: 1, y: 2}\nuse:\n  <<: *b\n  y: 3\n")
    assert load_yaml(path)["use"] == {"x": 1, "y": 3}


@pytest.mark.parametrize(
    "text, message",
    [
        ("- 1\n- 2\n", "got [1, 2]; expected a mapping of config keys at the top level"),
        ("extends: [1, 2]\n", "extends: got [1, 2]; expected a path to another YAML file"),
        ("extends: missing.yaml\n", "missing.yaml: cannot read file: No such file or directory"),
    ],
)
def test_bad_files(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_yaml(write(tmp_path / "f.yaml", text))


def test_missing_file_and_empty_file(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_yaml(tmp_path / "nope.yaml")
    assert str(info.value) == f"config error: {tmp_path / 'nope.yaml'}: cannot read file: No such file or directory"
    assert load_yaml(write(tmp_path / "empty.yaml", "# nothing yet\n")) == {}


def test_extends_list_merges_in_order(tmp_path):
    (tmp_path / "a.yaml").write_text("x: {p: 1, q: 1}\nlist: [1]\n")
    (tmp_path / "b.yaml").write_text("x: {q: 2, r: 2}\n")
    (tmp_path / "c.yaml").write_text("extends: [a.yaml, b.yaml]\nx: {r: 3}\n")
    assert load_yaml(tmp_path / "c.yaml") == {"x": {"p": 1, "q": 2, "r": 3}, "list": [1]}


def test_declared_unit_is_the_param_unit_at_a_key_path():
    from designopt.config import Config
    from designopt.schema import declared_unit
    assert declared_unit(Config, "robot.suspension.front.stiffness_N_m") == "N/m"
    assert declared_unit(Config, "robot.tires.hertz_coefficient_N_m1_5") == "N/m^1.5"
    assert declared_unit(Config, "weapon.ballistics.burn_coefficient") == "Pa^nu s"   # no suffix to guess from
    assert declared_unit(Config, "design.variables[0].lower") == declared_unit(Config, "design.variables.lower")
    assert declared_unit(Config, "robot.nothing_here") == "-" and declared_unit(Config, "robot.suspension") == "-"
