"""Validation that knows physics, before anything is written (issue 14).

Each test drives the command line in-process (``designopt.cli.main``) as a user would and checks
the exit status, the one-line message and that no run directory was made.
"""
from __future__ import annotations

import tracemalloc
from pathlib import Path

import pytest

from designopt.cli import main
from designopt.config import Config, load_config
from designopt.schema import ConfigError, load_yaml
from designopt.schema.declare import _fields_of

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
OPTIMIZE = CONFIGS / "burst3_optimize.yaml"
SINGLE = CONFIGS / "paper_single_15deg.yaml"
# a 100 kg turret whose centre of mass is 2 m ahead: the robot's is 0.85 m ahead of the turret
# axis, far beyond the front axle (0.36 m)
TIPS_OVER = ["--set", "robot.bodies.yaw_mechanism.mass_kg=100", "--set", "robot.bodies.yaw_mechanism.cg_m=[2.0, 0, 0.45]"]


def run(capsys, *argv) -> tuple[int, str, str]:
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def refused(status, err, *needles):
    assert status == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err


# ----------------------------------------------------------------------------- design section


@pytest.mark.parametrize("override, key, needle", [
    ("design.variables[0].path=aim.elevation_deg", "design.variables[0].path", "not a parameter of the design model"),
    ("design.variables[1].path=robot.mount.stiffness_N_m", "design.variables[1].path", "already design.variables[0]"),
    ("design.variables=[]", "design.variables", "nothing to design"),
    ("design.variables[0].path=ground.contact_gate_width_m", "design.variables[0].path", "numerical setting"),
    ("design.variables[0].upper=5.0e+8", "design.variables[0].upper", "(0, 20000000] N/m"),
])
def test_design_section_mistakes_exit_2_before_anything_is_written(capsys, tmp_path, override, key, needle):
    out = tmp_path / "run"
    status, _, err = run(capsys, "optimize", OPTIMIZE, "--set", override, "--out", out)
    refused(status, err, str(OPTIMIZE), key, needle)
    assert not out.exists()


@pytest.mark.parametrize("config, overrides, key, needle", [
    (OPTIMIZE, ["design.variables[0].path=robot.mount.stifness_N_m"], "design.variables[0].path",
     "did you mean 'stiffness_N_m'"),
    (OPTIMIZE, ["design.variables[0].path=aim.elevation_deg"], "design.variables[0].path",
     "not a parameter of the design model"),
    (CONFIGS / "pareto_pitch_vs_x.yaml", ["pareto.objectives=[pitch, x, muzzle]", "pareto.points=5"],
     "pareto.points", "three-objective front is 3 anchors plus an m x m grid"),
    (CONFIGS / "sensitivity_ground.yaml", ["sensitivity.parameters=[robot.mount.stifness_N_m]"],
     "sensitivity.parameters", "stifness_N_m"),
], ids=["design-typo", "design-not-a-parameter", "pareto-points", "sensitivity-typo"])
def test_check_refuses_what_optimize_pareto_and_sensitivity_would(capsys, config, overrides, key, needle):
    """`check` validates every section a later command would: a typo there is found before a run."""
    status, _, err = run(capsys, "check", config, *(a for o in overrides for a in ("--set", o)))
    refused(status, err, key, needle)


def test_an_empty_design_is_refused_by_pareto_too(capsys, tmp_path):
    out = tmp_path / "study"
    status, _, err = run(capsys, "pareto", CONFIGS / "pareto_pitch_vs_x.yaml", "--set", "design.variables=[]",
                         "--out", out)
    refused(status, err, "design.variables", "nothing to design")
    assert not out.exists()


# ----------------------------------------------------------------------------- robot that cannot stand


@pytest.mark.parametrize("command, config", [
    ("check", SINGLE), ("simulate", SINGLE), ("optimize", OPTIMIZE), ("pareto", CONFIGS / "pareto_pitch_vs_x.yaml"),
    ("sensitivity", CONFIGS / "sensitivity_ground.yaml"), ("calibrate", CONFIGS / "calibrate_ground_traces.yaml"),
])
def test_a_robot_that_cannot_stand_is_the_same_exit_2_on_every_command(capsys, tmp_path, command, config):
    out = tmp_path / "run"
    argv = [command, config, *TIPS_OVER] + (["--out", out] if command != "check" else [])
    status, _, err = run(capsys, *argv)
    refused(status, err, f"{config}: robot: ", "cannot stand")
    assert not out.exists()


# ----------------------------------------------------------------------------- unit slips and sanity


@pytest.mark.parametrize("command", ["check", "simulate"])
@pytest.mark.parametrize("override, key, meant", [
    ("robot.geometry.wheel_radius_m=125", "robot.geometry.wheel_radius_m", "did you mean 0.125 m"),
    ("robot.geometry.muzzle_x_m=300", "robot.geometry.muzzle_x_m", "did you mean 0.3 m"),
    ("robot.bodies.platform.mass_kg=110000", "robot.bodies.platform.mass_kg", "did you mean 110 kg"),
    ("robot.suspension.rear.stiffness_N_m=1.55e+9", "robot.suspension.rear.stiffness_N_m", "did you mean 1.55e+06 N/m"),
])
def test_a_length_or_mass_off_by_1000_is_refused_with_the_unit_slip_named(capsys, tmp_path, command, override, key,
                                                                          meant):
    out = tmp_path / "run"
    status, _, err = run(capsys, command, SINGLE, "--set", override, *(["--out", out] if command != "check" else []))
    refused(status, err, key, meant)
    assert not out.exists()


def test_check_exits_2_when_a_sanity_check_fails(capsys):
    # a soft ground: the static sinkage (load / k_z)^(2/3) is about 31 mm, beyond the 20 mm sanity
    # line but within max_static_sinkage_m (50 mm), so the robot stands
    status, out, err = run(capsys, "check", SINGLE, "--set", "ground.k_z_N_m1_5=6.0e+4")
    assert "static_sinkage_below_20mm = False" in out
    refused(status, err, "sanity check failed", "static_sinkage_below_20mm")


def test_the_shipped_configs_pass_their_sanity_checks(capsys):
    for config in (SINGLE, OPTIMIZE, CONFIGS / "paper_experiment_0deg.yaml"):
        status, out, err = run(capsys, "check", config)
        assert status == 0 and "= False" not in out, err


def test_hubs_heavier_than_the_platform_are_refused(capsys):
    status, _, err = run(capsys, "check", SINGLE, "--set", "robot.bodies.platform.mass_kg=5")
    refused(status, err, "robot.bodies.platform.mass_kg", "hub masses")


def test_a_gun_body_lighter_than_its_inertial_driven_parts_is_refused(capsys):
    """Their mass is part of body 4: a lighter gun body would make the kinetic energy indefinite
    (the fuzz found a 3 g gun body failing in the mass matrix's Cholesky factorization)."""
    status, _, err = run(capsys, "check", SINGLE, "--set", "robot.bodies.gun_body.mass_kg=0.1")
    refused(status, err, "robot.bodies.gun_body.mass_kg", "0.152 kg")
    status, _, err = run(capsys, "check", SINGLE, "--set", "robot.bodies.gun_body.mass_kg=0.1",
                         "--set", "weapon.mechanism.driven_parts_momentum=relative")
    assert status == 0, err


# ----------------------------------------------------------------------------- YAML bombs, output directories


def _bomb(levels: int, key_text: str) -> str:
    """A billion-laughs document: each level an anchor of 9 aliases of the previous one."""
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, levels)]
    return "\n".join(lines) + f"\n{key_text}: *a{levels - 1}\n"


@pytest.mark.parametrize("key_text", ["robot", "firing"])
def test_an_alias_bomb_is_refused_within_100_MB(tmp_path, key_text):
    """Refused before it is expanded: 387 million strings would take gigabytes (a bound on memory,
    which does not depend on how fast the machine is, not on wall time)."""
    path = tmp_path / "bomb.yaml"
    path.write_text(_bomb(9, key_text))   # 9^9 = 387 million strings once expanded, 500 bytes
    tracemalloc.start()
    with pytest.raises(ConfigError) as err:
        load_yaml(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert "aliases expand" in str(err.value) and peak < 100e6, peak


def test_a_bad_value_is_reported_in_bounded_size(capsys, tmp_path):
    # an aliased value is a graph of shared lists: rendering it whole (9^9 strings here) would take
    # minutes and gigabytes; the message renders a bounded part of it
    value = ["lol"] * 9
    for _ in range(8):
        value = [value] * 9
    tracemalloc.start()
    text = str(ConfigError("c.yaml", "aim.elevation_deg", value, "a number in [-30, 60] deg"))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # rendered whole it would be 2.7 GB of text: a bounded part allocates far below 10 MB
    assert peak < 10e6 and len(text) < 300 and "aim.elevation_deg" in text, peak
    # and through the command line: a typed key holding a small aliased value, one short line
    row = "[" + ", ".join(["1.0"] * 9) + "]"
    path = tmp_path / "wide.yaml"
    path.write_text(f"extends: {SINGLE}\naim:\n  elevation_deg: [&a2 [" + ", ".join([row] * 9) + "], "
                    + ", ".join(["*a2"] * 8) + "]\n")
    status, _, err = run(capsys, "check", path)
    refused(status, err, "aim.elevation_deg", "...")
    assert len(err) < 600, len(err)


def test_an_out_whose_parent_is_a_file_is_refused(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    status, _, err = run(capsys, "simulate", SINGLE, "--out", blocker / "run")
    refused(status, err, "is a file, not a directory")


# ----------------------------------------------------------------------------- the schema fuzz


def _numeric_keys(cls, obj, prefix=""):
    """(key path, shipped value) of every number (and every item of a list of numbers) in a config."""
    for f in _fields_of(cls):
        key = f"{prefix}.{f.name}" if prefix else f.name
        value = getattr(obj, f.name) if obj is not None else None
        t = f.type
        if t.kind == "section":
            yield from _numeric_keys(t.cls, value, key)
        elif t.kind == "tuple" and t.item.kind == "section":
            for i, item in enumerate(value or ()):
                yield from _numeric_keys(t.item.cls, item, f"{key}[{i}]")
        elif t.kind == "tuple" and t.item.kind in ("float", "int"):
            for i, item in enumerate(value or ()):
                yield f"{key}[{i}]", item
        elif t.kind in ("float", "int"):
            yield key, value


#: what `check` reads (the design, Pareto and calibration sections are the other commands')
_CHECKED = ("robot", "ground", "weapon", "aim", "firing", "simulation", "target", "integration")
_FUZZ_CONFIG = OPTIMIZE
_KEYS = [(k, v) for k, v in _numeric_keys(Config, load_config(_FUZZ_CONFIG)[0]) if k.startswith(_CHECKED)]


def _candidates(value):
    out = ["-1", "0", ".nan", "abc", "[1, 2]"]
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value != 0:
        out += [repr(-value), repr(value * 1000), repr(value / 1000)]
    return out


@pytest.fixture(scope="module")
def fuzz_config(tmp_path_factory):
    """_FUZZ_CONFIG resolved (its `extends:` chain merged) into one file without comments, as JSON
    (plain YAML): the same config, asserted equal, but each `check` reads one small file instead of
    the chain of four commented ones. Most of the fuzz's 1252 runs end at validation, where reading
    the YAML (pure Python) is most of their cost: the weapon keys' runs take half the CPU time
    (225 runs: 8.3 s against 15.9 s, measured); the robot keys' mostly build the model, as before."""
    import json
    path = tmp_path_factory.mktemp("fuzz") / f"{_FUZZ_CONFIG.stem}.json"
    path.write_text(json.dumps(load_yaml(_FUZZ_CONFIG)))
    assert load_config(path)[0] == load_config(_FUZZ_CONFIG)[0]
    return path


@pytest.mark.slow
@pytest.mark.parametrize("section", sorted({k.split(".")[0] for k, _ in _KEYS}))
def test_every_numeric_key_either_runs_or_is_refused_naming_it(capsys, fuzz_config, section):
    """Negative, zero, NaN, a string, a list, and -1, 1000 and 1/1000 times the shipped value of
    every numeric key, through `check`: each runs with its sanity checks passed, or exits 2 with
    one line naming the key (or its section, or its name in a rule between keys), or saying the robot cannot
    stand or which of `check`'s sanity checks failed (a mode pushed out of 1-40 Hz by a 1000x rate). Never a traceback, never exit 0 with a failed sanity check."""
    wrong = []
    for key, value in (kv for kv in _KEYS if kv[0].split(".")[0] == section):
        for text in _candidates(value):
            status, out, err = run(capsys, "check", fuzz_config, "--set", f"{key}={text}")
            section_path, leaf = key.rsplit(".", 1)[0].split("[")[0], key.rsplit(".", 1)[-1].split("[")[0]
            if status == 0:
                ok = "= False" not in out
            else:
                ok = (status == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
                      and any(name in err for name in (key, leaf, section_path, "robot: ", "sanity check failed")))
            if not ok:
                wrong.append(f"{key}={text}: exit {status}: {err.strip()[-300:] or out[-300:]}")
    assert not wrong, "\n".join(wrong)


# ----------------------------------------------------------------------------- the config reference


def _leaf_paths(node, prefix=""):
    """Key paths of every leaf of plain config data, list indices written [i] as the reference does."""
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaf_paths(value, f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(node, list) and node and all(isinstance(v, dict) for v in node):
        for value in node:
            yield from _leaf_paths(value, f"{prefix}[i]")
    else:
        yield prefix


def test_the_config_reference_lists_every_key_the_shipped_configs_use(capsys):
    import json
    status, out, _ = run(capsys, "keys", "--json")
    reference = {row["key"]: row for row in json.loads(out)}
    assert status == 0
    for config in sorted(CONFIGS.glob("*.yaml")):
        data = load_yaml(config)
        for path in _leaf_paths(data):
            parts = path.split(".")
            # a mapping of names to values (design.weights, a scenario's set): the reference has the mapping
            named = next((".".join(parts[:k]) for k in range(1, len(parts))
                          if reference.get(".".join(parts[:k]), {}).get("type", "").startswith("mapping of")), None)
            assert (named or path) in reference, (config.name, path)
    wheel = reference["robot.geometry.wheel_radius_m"]
    assert wheel["unit"] == "m" and "[0.02, 1]" in wheel["type"] and wheel["required"] and wheel["doc"]


def test_the_config_reference_filters_and_refuses_an_unknown_pattern(capsys):
    status, out, _ = run(capsys, "keys", "wheel_radius")
    assert status == 0 and "robot.geometry.wheel_radius_m: number in [0.02, 1] [m]; required" in out
    status, _, err = run(capsys, "keys", "no_such_key")
    refused(status, err, "no config key path contains 'no_such_key'")
