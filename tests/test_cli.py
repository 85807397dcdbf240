"""The `designopt` command line, run as a subprocess: bad input, run directories, JSON output,
multi-round runs, reproducibility and the calibration twin experiment.

Every run is `python -m designopt.cli ...` with `--out` inside tmp_path (or cwd = tmp_path when
the default `results/` directory is under test), so the repository's results/ is never touched.
Expensive runs (the weapon run, the ~30 s calibration) are module-scoped fixtures shared by tests.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

import designopt
from designopt.config import load_config
from designopt.schema import get_path, load_yaml

REPO = Path(__file__).resolve().parents[1]
WEAPON_CFG = REPO / "configs" / "bren2_ss109.yaml"
CALIB_CFG = REPO / "configs" / "calibrate_bren2.yaml"

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
PLOTS = ("pressure.png", "projectile_velocity.png", "carrier.png", "force.png")
SUMMARY_KEYS = ("p_max_Pa", "v_muzzle_m_s", "t_in_bore_s", "p_muzzle_Pa", "t_cycle_s", "rate_rpm", "bolt_v_max_m_s",
                "bolt_stroke_m", "impulse_recoil_Ns", "config_sha256", "designopt_version")
#: summary fields that do not depend on the config (excluded from the reproducibility check)
CONFIG_INDEPENDENT = {"wall_time_s"}

#: overrides of the shared weapon run: a scalar and a list item, both recorded in config.yaml
WEAPON_OVERRIDES = ("weapon.mechanism.friction_N=5.5", "weapon.mechanism.driven_parts[1].mass_kg=0.072")

#: twin experiment: each calibrated parameter starts +5..10 % off its shipped (calibrated) value
PERTURBATION = {
    "weapon.ballistics.burn_coefficient": 1.08,
    "weapon.ballistics.secondary_work_phi1": 1.06,
    "weapon.gas_system.discharge_coefficient": 1.07,
    "weapon.mechanism.rear_buffer.stiffness": 1.10,
    "weapon.mechanism.spring_preload_N": 1.05,
}
#: bounds widened so the start lies inside (phi1 is bounded by 1.1 in calibrate_bren2.yaml); the
#: bound is not active at the solution, so the fit is unchanged
WIDENED_UPPER = {"weapon.ballistics.secondary_work_phi1": 1.2}


# --------------------------------------------------------------------------- helpers


def run_cli(*args, cwd=REPO, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "designopt.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def set_args(overrides) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def ok(result: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert result.returncode == 0, f"exit {result.returncode}\nstdout:\n{result.stdout}\nstderr:\n{result.stderr}"
    assert "Traceback" not in result.stderr
    return result


def copy_with_bases(config: Path, dest: Path) -> Path:
    """Copy a config and every file its `extends:` chain names into dest (same relative layout)."""
    text = config.read_text(encoding="utf-8")
    target = dest / config.name
    target.write_text(text, encoding="utf-8")
    base = (yaml.safe_load(text) or {}).get("extends")
    if base is not None:
        base_src = config.parent / base
        (dest / base).parent.mkdir(parents=True, exist_ok=True)
        copy_with_bases(base_src, (dest / base).parent)
    return target


def listing(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def rel_close(a, b, rel) -> bool:
    return math.isclose(a, b, rel_tol=rel, abs_tol=0.0)


def assert_summaries_match(a: dict, b: dict, rel=1e-9):
    assert a.keys() == b.keys()
    for key in a.keys() - CONFIG_INDEPENDENT:
        x, y = a[key], b[key]
        if isinstance(x, list):
            assert len(x) == len(y), key
            for rx, ry in zip(x, y):
                if isinstance(rx, dict):
                    assert_summaries_match(rx, ry, rel)
                else:   # a list of numbers (e.g. each round's impulse)
                    assert rel_close(rx, ry, rel) if isinstance(rx, float) else rx == ry, key
        elif isinstance(x, float):
            assert rel_close(x, y, rel), f"{key}: {x!r} != {y!r}"
        else:
            assert x == y, key


def perturbed_start_overrides() -> list[str]:
    """--set overrides starting each calibrated parameter +5..10 % off its shipped value."""
    shipped, _ = load_config(WEAPON_CFG)
    calib, _ = load_config(CALIB_CFG)
    paths = [fp.path for fp in calib.calibration.parameters]
    assert sorted(paths) == sorted(PERTURBATION), "calibrate_bren2.yaml fits other parameters than this test perturbs"
    overrides = []
    for i, fp in enumerate(calib.calibration.parameters):
        start = float(get_path(shipped, fp.path)) * PERTURBATION[fp.path]
        overrides.append(f"{fp.path}={start!r}")
        upper = WIDENED_UPPER.get(fp.path, fp.upper)
        if upper != fp.upper:
            overrides.append(f"calibration.parameters[{i}].upper={upper!r}")
        assert fp.lower <= start <= upper, fp.path
    return overrides


# --------------------------------------------------------------------------- bad input


def _ballistics(d):
    return d["weapon"]["ballistics"]


def _rename(mapping, old, new):
    mapping[new] = mapping.pop(old)


def _syntax_error(text: str) -> tuple[str, int]:
    lines = text.splitlines()
    n = next(i for i, line in enumerate(lines) if line.strip().startswith("charge_mass_kg:"))
    lines[n] = lines[n].replace("charge_mass_kg: 1.70e-3", "charge_mass_kg: 1.70e-3: 2")
    assert lines[n] != text.splitlines()[n]
    return "\n".join(lines) + "\n", n + 1


def _duplicate_key(text: str) -> str:
    assert "\nfiring:\n  rounds: 1\n" in text
    return text.replace("\nfiring:\n  rounds: 1\n", "\nfiring:\n  rounds: 1\n  rounds: 2\n")


# (id, mutation of the resolved shipped data, substrings the one-line message must hold besides the file)
FILE_CASES = [
    ("unknown-key", lambda d: _rename(_ballistics(d), "projectile_mass_kg", "projectile_mas_kg"),
     ["weapon.ballistics.projectile_mas_kg", "unknown key 'projectile_mas_kg'", "did you mean 'projectile_mass_kg'"]),
    ("unknown-section", lambda d: _rename(d, "firing", "firng"), ["firng", "unknown key", "did you mean 'firing'"]),
    ("missing-key", lambda d: _ballistics(d).pop("projectile_mass_kg"),
     ["weapon.ballistics.projectile_mass_kg", "missing required key", "expected a number in [0.0005, 1] kg"]),
    ("missing-section", lambda d: d["weapon"].pop("gas_system"),
     ["weapon.gas_system", "missing required key", "expected a mapping (section)"]),
    ("string-for-number", lambda d: _ballistics(d).update(projectile_mass_kg="heavy"),
     ["weapon.ballistics.projectile_mass_kg", "got 'heavy'", "expected a number in [0.0005, 1] kg"]),
    ("mapping-for-number", lambda d: _ballistics(d).update(bore_area_m2={"value": 2.5e-5}),
     ["weapon.ballistics.bore_area_m2", "got {'value': 2.5e-05}", "expected a number in [1e-06, 0.01] m^2"]),
    ("number-for-section", lambda d: d["weapon"]["mechanism"].update(rear_buffer=2.5e5),
     ["weapon.mechanism.rear_buffer", "got 250000.0", "expected a mapping (section)"]),
    ("float-for-int", lambda d: d["firing"].update(rounds=2.5), ["firing.rounds", "got 2.5", "expected an integer"]),
    ("bad-choice", lambda d: d["integration"].update(method="rk4"),
     ["integration.method", "got 'rk4'", "expected one of 'cvodes', 'idas'"]),
    ("nonpositive-mass", lambda d: _ballistics(d).update(projectile_mass_kg=-4.0e-3),
     ["weapon.ballistics.projectile_mass_kg", "got -0.004", "[0.0005, 1] kg"]),
    ("nonpositive-area", lambda d: _ballistics(d).update(bore_area_m2=0.0),
     ["weapon.ballistics.bore_area_m2", "got 0.0", "[1e-06, 0.01] m^2"]),
    ("nonpositive-volume", lambda d: _ballistics(d).update(chamber_volume_m3=-1.65e-6),
     ["weapon.ballistics.chamber_volume_m3", "got -1.65e-06", "[1e-08, 0.01] m^3"]),
    ("nonpositive-stiffness", lambda d: d["weapon"]["mechanism"]["rear_buffer"].update(stiffness=0.0),
     ["weapon.mechanism.rear_buffer.stiffness", "got 0.0", "(0, 100000000000000] N/m^n"]),
    ("efficiency-above-1", lambda d: d["weapon"]["mechanism"]["driven_parts"][2].update(efficiency=1.5),
     ["weapon.mechanism.driven_parts[2].efficiency", "got 1.5", "expected a number in (0, 1]"]),
    ("adiabatic-index-below-1", lambda d: _ballistics(d).update(adiabatic_index=0.9),
     ["weapon.ballistics.adiabatic_index", "got 0.9", "expected a number in (1, 1.7]"]),
    ("cross-field-port-beyond-muzzle", lambda d: d["weapon"]["gas_system"].update(port_travel_m=0.3),
     ["weapon.gas_system", "port_travel_m", "travel_to_muzzle_m", "0.245"]),
    ("cross-field-interval", lambda d: d["firing"].update(mode="fixed_interval"),
     ["firing.interval_s", "got None", "when mode is fixed_interval"]),
]

# (id, --set overrides and other arguments, substrings; the file named is the config unless "--set")
SET_CASES = [
    ("unknown-key", ["--set", "weapon.ballistics.projctile_mass_kg=1"],
     ["weapon.ballistics.projctile_mass_kg", "unknown key 'projctile_mass_kg'", "did you mean 'projectile_mass_kg'"]),
    ("nonpositive-mass", ["--set", "weapon.ballistics.projectile_mass_kg=-1"],
     ["weapon.ballistics.projectile_mass_kg", "got -1", "expected a number in [0.0005, 1] kg"]),
    ("nonpositive-area", ["--set", "weapon.ballistics.bore_area_m2=0"],
     ["weapon.ballistics.bore_area_m2", "got 0", "[1e-06, 0.01] m^2"]),
    ("nonpositive-volume", ["--set", "weapon.ballistics.chamber_volume_m3=-1.0e-6"],
     ["weapon.ballistics.chamber_volume_m3", "got -1e-06", "[1e-08, 0.01] m^3"]),
    ("nonpositive-stiffness", ["--set", "weapon.mechanism.rear_buffer.stiffness=-5"],
     ["weapon.mechanism.rear_buffer.stiffness", "got -5", "(0, 100000000000000] N/m^n"]),
    ("string-for-number", ["--set", "weapon.ballistics.projectile_mass_kg=heavy"],
     ["weapon.ballistics.projectile_mass_kg", "got 'heavy'", "expected a number"]),
    ("mapping-for-number", ["--set", "weapon.ballistics.projectile_mass_kg={a: 1}"],
     ["weapon.ballistics.projectile_mass_kg", "got {'a': 1}", "expected a number"]),
    ("bool-for-number", ["--set", "weapon.ballistics.projectile_mass_kg=true"],
     ["weapon.ballistics.projectile_mass_kg", "got True", "expected a number"]),
    ("nan", ["--set", "weapon.ballistics.projectile_mass_kg=.nan"],
     ["weapon.ballistics.projectile_mass_kg", "got nan", "expected a finite number"]),
    ("efficiency-above-1", ["--set", "weapon.mechanism.driven_parts[0].efficiency=1.5"],
     ["weapon.mechanism.driven_parts[0].efficiency", "got 1.5", "(0, 1]"]),
    ("adiabatic-index-below-1", ["--set", "weapon.ballistics.adiabatic_index=0.9"],
     ["weapon.ballistics.adiabatic_index", "got 0.9", "(1, 1.7]"]),
    ("cross-field-port-beyond-muzzle", ["--set", "weapon.gas_system.port_travel_m=0.3"],
     ["weapon.gas_system", "port_travel_m", "travel_to_muzzle_m"]),
    ("rounds-zero", ["--set", "firing.rounds=0"], ["firing.rounds", "got 0", "expected an integer in [1, 50]"]),
    ("rounds-option-zero", ["--rounds", "0"], ["firing.rounds", "got 0", "expected an integer in [1, 50]"]),
    ("no-equals", ["--set", "weapon.ballistics.projectile_mass_kg"],
     ["--set", "'weapon.ballistics.projectile_mass_kg'", "expected key.path=value"]),
    ("malformed-path", ["--set", "weapon..ballistics=1"], ["--set", "malformed key path 'weapon..ballistics'"]),
    ("index-out-of-range", ["--set", "weapon.mechanism.driven_parts[9].mass_kg=1"],
     ["--set", "weapon.mechanism.driven_parts[9].mass_kg", "out of range", "has 5 items"]),
    ("value-not-yaml", ["--set", "firing.rounds=[1"], ["--set", "firing.rounds", "invalid YAML"]),
]


def check_rejected(result: subprocess.CompletedProcess, file: str, needles) -> str:
    """Exit 2, one line on stderr naming the file and every needle, no traceback, nothing on stdout."""
    assert result.returncode == 2, f"exit {result.returncode}\nstderr:\n{result.stderr}"
    assert "Traceback" not in result.stderr
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    line = lines[0]
    assert line.startswith("designopt: ")
    for needle in [file, *needles]:
        assert needle in line, f"{needle!r} not in {line!r}"
    return line


MODES = ("out", "default-results")
#: cases also run without --out (one or more per rejection class); every case runs with --out
DEFAULT_MODE_CASES = {"unknown-key", "missing-key", "string-for-number", "mapping-for-number", "nonpositive-mass",
                      "nonpositive-stiffness", "efficiency-above-1", "adiabatic-index-below-1",
                      "cross-field-port-beyond-muzzle", "rounds-option-zero", "no-equals"}


def case_params(cases):
    return [pytest.param(m, *rest, id=f"{m}-{case_id}") for case_id, *rest in cases
            for m in MODES if m == "out" or case_id in DEFAULT_MODE_CASES]


@pytest.fixture(params=MODES)
def mode(request):
    return request.param


def run_bad(mode, tmp_path, *args):
    """Run the CLI in tmp_path. mode "out": --out tmp_path/run, which must not exist afterwards;
    "default-results": no --out, so nothing (in particular no results/) may appear in tmp_path."""
    cwd = tmp_path
    before = listing(tmp_path)
    if mode == "out":
        out = tmp_path / "run"
        result = run_cli(*args, "--out", out, cwd=cwd)
        assert not out.exists()
    else:
        result = run_cli(*args, cwd=cwd)
        assert not (tmp_path / "results").exists()
    assert listing(tmp_path) == before
    return result


@pytest.mark.slow
@pytest.mark.parametrize("mode, mutate, needles", case_params(FILE_CASES))
def test_bad_config_file_is_rejected(mode, tmp_path, mutate, needles):
    data = load_yaml(WEAPON_CFG)  # resolved: an `extends:` chain in the shipped file is merged in
    mutate(data)
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    check_rejected(run_bad(mode, tmp_path, "weapon", "bad.yaml"), "bad.yaml: ", needles)


@pytest.mark.slow
@pytest.mark.parametrize("mode, args, needles", case_params(SET_CASES))
def test_bad_override_is_rejected(mode, tmp_path, args, needles):
    copy_with_bases(WEAPON_CFG, tmp_path)
    # a value the override set is the override's mistake: the message names it beside the file
    override = f"firing.rounds={args[1]}" if args[0] == "--rounds" else args[-1]   # --rounds N is that --set
    file = "--set: " if needles[0] == "--set" else f"{WEAPON_CFG.name} with --set {override}: "
    check_rejected(run_bad(mode, tmp_path, "weapon", WEAPON_CFG.name, *args), file, needles)


def test_bad_override_on_an_extending_config_is_rejected(mode, tmp_path):
    copy_with_bases(CALIB_CFG, tmp_path)
    assert "extends" in CALIB_CFG.read_text() and len(listing(tmp_path)) >= 2  # the base was copied alongside
    result = run_bad(mode, tmp_path, "calibrate", CALIB_CFG.name, "--set", "calibration.parameters[0].upper=1.0e+5")
    check_rejected(result, f"{CALIB_CFG.name} with --set calibration.parameters[0].upper=1.0e+5: ",
                   ["calibration.parameters[0].upper", "got 100000.0", "expected a bound greater than lower"])


def test_yaml_syntax_error_is_rejected_with_its_line(mode, tmp_path):
    text, line_no = _syntax_error(WEAPON_CFG.read_text(encoding="utf-8"))
    (tmp_path / "broken.yaml").write_text(text, encoding="utf-8")
    check_rejected(run_bad(mode, tmp_path, "weapon", "broken.yaml"), "broken.yaml: ",
                   [f"invalid YAML at line {line_no}", "mapping values are not allowed"])


def test_duplicate_yaml_key_is_rejected(mode, tmp_path):
    (tmp_path / "dup.yaml").write_text(_duplicate_key(WEAPON_CFG.read_text(encoding="utf-8")), encoding="utf-8")
    check_rejected(run_bad(mode, tmp_path, "weapon", "dup.yaml"), "dup.yaml: ", ["invalid YAML", "duplicate key 'rounds'"])


def test_top_level_list_is_rejected(mode, tmp_path):
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n", encoding="utf-8")
    check_rejected(run_bad(mode, tmp_path, "weapon", "list.yaml"), "list.yaml: ",
                   ["got [1, 2]", "expected a mapping of config keys at the top level"])


def test_missing_file_is_rejected(mode, tmp_path):
    check_rejected(run_bad(mode, tmp_path, "weapon", "does_not_exist.yaml"), "does_not_exist.yaml: ",
                   ["cannot read file"])


def test_missing_extends_base_is_rejected(mode, tmp_path):
    (tmp_path / "child.yaml").write_text("extends: nowhere.yaml\nfiring: {rounds: 2}\n", encoding="utf-8")
    check_rejected(run_bad(mode, tmp_path, "weapon", "child.yaml"), "nowhere.yaml: ", ["cannot read file"])


# Cross-field and command-specific checks name the offending key and write nothing.

@pytest.mark.parametrize("override, needle, blamed", [
    ("weapon.gas_system.port_travel_m=0.3", "weapon.gas_system.port_travel_m: got 0.3;", True),
    # the key at fault is the file's (the stroke no longer fits the shorter buffer travel)
    ("weapon.mechanism.buffer_travel_m=0.005", "weapon.gas_system.piston_stroke_m: got 0.008;", False),
], ids=["port-travel", "piston-stroke"])
def test_cross_field_error_names_the_offending_key_and_value(tmp_path, override, needle, blamed):
    result = run_cli("weapon", WEAPON_CFG, "--set", override, "--out", tmp_path / "run")
    check_rejected(result, f"{WEAPON_CFG} with --set {override}: " if blamed else f"{WEAPON_CFG}: ", [needle])


@pytest.mark.parametrize("config, args, needles", [
    (CALIB_CFG, ["--set", "calibration.targets.p_max_pa=3.0e+8"],
     ["calibration.targets.p_max_pa", "did you mean 'p_max_Pa'"]),
    (CALIB_CFG, ["--set", "weapon.ballistics.secondary_work_phi1=1.15"],
     ["calibration.parameters[1]", "1.15", "within [1, 1.1]"]),
    (CALIB_CFG, ["--set", "calibration.parameters[0].path=weapon.ballistics.burn_coeficient"],
     ["burn_coeficient", "did you mean 'burn_coefficient'"]),
    (WEAPON_CFG, [], ["calibration", "missing"]),
], ids=["unknown-target-metric", "start-outside-bounds", "misspelt-parameter-path", "no-calibration-section"])
@pytest.mark.slow
def test_calibrate_specific_bad_input_writes_nothing(tmp_path, config, args, needles):
    out = tmp_path / "run"
    result = run_cli("calibrate", config, *args, "--out", out)
    check_rejected(result, f"{config}: ", needles)
    assert not out.exists()


# --------------------------------------------------------------------------- run directories


def test_version_through_python_dash_m():
    result = ok(run_cli("--version"))
    assert result.stdout.strip() == f"designopt {designopt.__version__}"


def test_bad_option_value_exits_2_without_traceback(tmp_path):
    result = run_cli("weapon", WEAPON_CFG, "--rounds", "three", "--out", tmp_path / "run")
    assert result.returncode == 2 and "Traceback" not in result.stderr and "--rounds" in result.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_non_empty_out_is_refused_unless_force(tmp_path):
    out = tmp_path / "existing"
    out.mkdir()
    (out / "notes.txt").write_text("keep me\n")
    refused = run_cli("weapon", WEAPON_CFG, "--out", out)
    check_rejected(refused, str(out), ["non-empty", "--force"])
    assert listing(out) == {"notes.txt"}

    forced = ok(run_cli("weapon", WEAPON_CFG, "--out", out, "--force", "--json"))
    summary = json.loads(forced.stdout)
    assert json.loads((out / "summary.json").read_text()) == summary
    assert (out / "notes.txt").read_text() == "keep me\n"  # --force reuses the directory file by file
    assert {"config.yaml", "summary.json", "history.csv", *PLOTS} <= listing(out)


def test_out_that_is_a_file_is_refused(tmp_path):
    out = tmp_path / "a_file"
    out.write_text("x")
    check_rejected(run_cli("weapon", WEAPON_CFG, "--out", out), str(out), ["not a directory"])
    assert out.read_text() == "x"


@pytest.mark.slow
def test_without_out_the_run_goes_to_results_in_the_working_directory(tmp_path):
    copy_with_bases(WEAPON_CFG, tmp_path)
    result = ok(run_cli("weapon", WEAPON_CFG.name, cwd=tmp_path))
    runs = list((tmp_path / "results").iterdir())
    assert len(runs) == 1
    assert re.fullmatch(rf"{WEAPON_CFG.stem}-\d{{8}}T\d{{6}}Z", runs[0].name)
    assert (runs[0] / "summary.json").is_file()
    assert str(runs[0].name) in result.stdout  # human output on stdout names the run directory


# --------------------------------------------------------------------------- the weapon run


@pytest.fixture(scope="module")
def weapon_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("weapon") / "run"
    result = ok(run_cli("weapon", WEAPON_CFG, "--json", "--out", out, *set_args(WEAPON_OVERRIDES)))
    return SimpleNamespace(result=result, out=out, summary=json.loads(result.stdout))


@pytest.mark.slow
def test_json_stdout_is_exactly_summary_json(weapon_run):
    stdout = weapon_run.result.stdout
    assert json.loads(stdout) == json.loads((weapon_run.out / "summary.json").read_text())  # no other text on stdout
    assert stdout.lstrip().startswith("{") and stdout.rstrip().endswith("}")
    assert "run directory" in weapon_run.result.stderr  # the human report moved to stderr


@pytest.mark.slow
def test_summary_has_the_metrics_and_provenance(weapon_run):
    s = weapon_run.summary
    assert set(SUMMARY_KEYS) <= s.keys()
    assert s["designopt_version"] == designopt.__version__
    for key in SUMMARY_KEYS[:-2]:
        assert isinstance(s[key], float) and math.isfinite(s[key]) and s[key] > 0, key
    assert s["p_max_Pa"] > s["p_muzzle_Pa"]
    assert rel_close(s["rate_rpm"], 60.0 / s["t_cycle_s"], 1e-12)
    assert s["rounds"] == 1


def test_weapon_report_shows_the_paper_model_and_measured_values(weapon_run):
    """report.md of a weapon run: every compared quantity in its engineering unit, its computed value
    (summary.json's), the paper's model value (the calibration target) and its measured value, each
    with the error against it; the plots embedded."""
    from designopt.cli.weapon_cmd import WEAPON_REPORTED
    from designopt.simulation.weapon_run import PAPER_MEASURED, PAPER_VALUES
    s = weapon_run.summary
    report = (weapon_run.out / "report.md").read_text()
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in report.splitlines() if line.startswith("| ") and not line.startswith("| quantity")}
    for key, (label, scale, unit) in WEAPON_REPORTED.items():
        row = rows[label]
        assert row[0] == unit and float(row[1]) == pytest.approx(s[key] * scale, rel=1e-3)
        assert float(row[2]) == pytest.approx(PAPER_VALUES[key] * scale, rel=1e-3)
        assert float(row[4].split()[0]) == pytest.approx(PAPER_MEASURED[key] * scale, rel=1e-3)
        assert float(row[5].rstrip(" %")) == pytest.approx(100 * (s[key] / PAPER_MEASURED[key] - 1), abs=6e-3)
    assert rows["peak space-mean bore pressure"][0] == "MPa" and "350 (test barrel)" in report
    for png in ("carrier.png", "force.png", "pressure.png"):
        assert f"]({png})" in report and (weapon_run.out / png).is_file()


def test_config_sha256_is_that_of_config_yaml(weapon_run):
    text = (weapon_run.out / "config.yaml").read_text(encoding="utf-8")
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    assert weapon_run.summary["config_sha256"] == digest
    assert json.loads((weapon_run.out / "manifest.json").read_text())["config_sha256"] == digest


def test_config_yaml_is_the_resolved_config_with_overrides(weapon_run):
    recorded, _ = load_config(weapon_run.out / "config.yaml")
    expected, _ = load_config(WEAPON_CFG, list(WEAPON_OVERRIDES))
    assert recorded == expected
    assert recorded != load_config(WEAPON_CFG)[0]  # the overrides took effect
    assert recorded.weapon.mechanism.friction_N == 5.5
    assert recorded.weapon.mechanism.driven_parts[1].mass_kg == 0.072
    assert "extends" not in yaml.safe_load((weapon_run.out / "config.yaml").read_text())


def test_history_csv_names_a_unit_for_every_column(weapon_run):
    lines = (weapon_run.out / "history.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[0] == "t [s]"
    for name in header:
        assert re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]* \[[^\[\]]+\]", name), name
    assert len(set(header)) == len(header)
    rows = [[float(v) for v in line.split(",")] for line in lines[1:]]
    assert len(rows) > 10 and all(len(r) == len(header) for r in rows)
    times = [r[0] for r in rows]
    assert all(b >= a for a, b in zip(times, times[1:]))


def test_plots_are_png_files(weapon_run):
    for name in PLOTS:
        data = (weapon_run.out / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 1000, name


@pytest.mark.slow
def test_run_reproduces_from_its_config_yaml(weapon_run, tmp_path):
    again = ok(run_cli("weapon", weapon_run.out / "config.yaml", "--json", "--out", tmp_path / "again"))
    assert_summaries_match(weapon_run.summary, json.loads(again.stdout))
    assert (tmp_path / "again" / "config.yaml").read_text() == (weapon_run.out / "config.yaml").read_text()


@pytest.mark.parametrize("args, rounds", [(["--rounds", "3"], 3), (["--set", "firing.rounds=2"], 2)],
                         ids=["rounds-option", "set-firing-rounds"])
@pytest.mark.slow
def test_multi_round_summary(tmp_path, args, rounds):
    out = tmp_path / "run"
    s = json.loads(ok(run_cli("weapon", WEAPON_CFG, *args, "--json", "--out", out)).stdout)
    assert s["rounds"] == rounds
    assert isinstance(s["per_round"], list) and len(s["per_round"]) == rounds
    assert all(r["t_cycle_s"] > 0 for r in s["per_round"])
    assert all(r["v_muzzle_m_s"] > 0 for r in s["per_round"])
    assert {k: s[k] for k in s["per_round"][0]} == s["per_round"][0]  # top level is round 1
    assert load_config(out / "config.yaml")[0].firing.rounds == rounds


# --------------------------------------------------------------------------- calibration


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    """Calibration from a start perturbed +5..10 % off the shipped (calibrated) values."""
    out = tmp_path_factory.mktemp("calibrate") / "run"
    result = run_cli("calibrate", CALIB_CFG, "--json", "--out", out, *set_args(perturbed_start_overrides()),
                     timeout=240)  # ~30 s; a stalled IPOPT line search would take many minutes
    return SimpleNamespace(result=ok(result), out=out, summary=json.loads(result.stdout))


@pytest.fixture(scope="module")
def calibration_targets():
    return dict(load_config(CALIB_CFG)[0].calibration.targets)


@pytest.mark.slow
def test_twin_calibration_converges_to_the_targets(twin, calibration_targets):
    s = twin.summary
    assert json.loads((twin.out / "summary.json").read_text()) == s
    assert s["success"] is True
    assert s["targets"] == calibration_targets
    for name, target in calibration_targets.items():
        assert rel_close(s["achieved"][name], target, 1e-4), (name, s["achieved"][name], target)
        assert not rel_close(s["achieved_initial"][name], target, 1e-4), f"{name}: the start was not perturbed"


@pytest.mark.slow
def test_calibration_reports_each_iteration_in_physical_terms(twin):
    """A progress line per IPOPT iteration on stderr (never on the --json stdout; IPOPT's own table
    only in ipopt.log), history.csv with a row per iteration (0 is the start: objective 1 and the
    perturbed values) and the final row at the calibrated values, convergence.png."""
    import csv
    iters = [line for line in twin.result.stderr.splitlines() if line.startswith("iter ")]
    assert len(iters) == twin.summary["iterations"] + 1 and iters[0].startswith("iter   0  objective 1.00000 (1 = start)")
    assert "Ipopt" not in twin.result.stdout + twin.result.stderr
    assert "This is Ipopt" in (twin.out / "ipopt.log").read_text()
    with open(twin.out / "history.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(float(r["iteration"])) for r in rows] == list(range(twin.summary["iterations"] + 1))
    assert float(rows[0]["objective"]) == pytest.approx(1.0, rel=1e-12)
    for path, p in twin.summary["parameters"].items():
        assert float(rows[0][path]) == pytest.approx(p["initial"], rel=1e-12)
        assert float(rows[-1][path]) == pytest.approx(p["final"], rel=1e-9)
    assert float(rows[-1]["objective"]) < 1e-3
    assert (twin.out / "convergence.png").read_bytes()[:4] == b"\x89PNG"
    # report.md: the targets in engineering units beside what was achieved, the convergence plot
    report = (twin.out / "report.md").read_text()
    achieved = twin.summary["achieved"]
    assert f"| p_max [MPa] | {1e-6 * twin.summary['targets']['p_max_Pa']:.6g} |" in report
    assert f"| {1e3 * achieved['bolt_stroke_m']:.6g} |" in report and "![convergence](convergence.png)" in report


@pytest.mark.slow
def test_twin_calibration_recovers_the_shipped_parameters(twin):
    shipped, _ = load_config(WEAPON_CFG)
    calibrated, _ = load_config(twin.out / "calibrated.yaml")
    assert set(twin.summary["parameters"]) == set(PERTURBATION)
    for path, p in twin.summary["parameters"].items():
        value = float(get_path(shipped, path))
        assert rel_close(p["initial"], value * PERTURBATION[path], 1e-12), path
        assert rel_close(p["final"], value, 1e-3), (path, p["final"], value)
        assert float(get_path(calibrated, path)) == p["final"], path


@pytest.mark.slow
def test_calibrated_yaml_simulates_to_the_targets(twin, calibration_targets, tmp_path):
    calibrated, _ = load_config(twin.out / "calibrated.yaml")  # a valid config
    assert calibrated.calibration is not None
    s = json.loads(ok(run_cli("weapon", twin.out / "calibrated.yaml", "--json", "--out", tmp_path / "sim")).stdout)
    for name, target in calibration_targets.items():
        assert rel_close(s[name], target, 1e-4), (name, s[name], target)


@pytest.fixture(scope="module")
def unconverged(tmp_path_factory):
    out = tmp_path_factory.mktemp("calibrate_fail") / "run"
    result = run_cli("calibrate", CALIB_CFG, "--json", "--out", out,
                     *set_args([*perturbed_start_overrides(), "calibration.max_iter=1"]))
    return SimpleNamespace(result=result, out=out)


@pytest.mark.slow
def test_unconverged_calibration_exits_4_and_says_what_to_try(unconverged):
    r = unconverged.result
    assert r.returncode == 4, r.stderr
    assert "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("designopt: ") and "did not converge" in last
    assert "max_iter" in last and "calibrated.yaml" in last


def test_unconverged_calibration_still_writes_its_last_iterate(unconverged):
    s = json.loads((unconverged.out / "summary.json").read_text())
    assert json.loads(unconverged.result.stdout) == s
    assert s["success"] is False and s["iterations"] == 1
    calibrated, _ = load_config(unconverged.out / "calibrated.yaml")
    for path, p in s["parameters"].items():
        assert float(get_path(calibrated, path)) == p["final"]
    assert any(p["final"] != p["initial"] for p in s["parameters"].values())


@pytest.mark.parametrize("args, needles", [
    (["--resume", "{tmp}/nothing"], ["--resume", "no config.yaml there", "designopt optimize"]),
    (["--resume", "{tmp}/run_without_iterate"], ["neither last_iterate.yaml", "nothing to continue from"]),
    (["{tmp}/cfg.yaml", "--resume", "{tmp}/run_without_iterate"], ["a CONFIG file or --resume RUN_DIR"]),
    ([], ["a CONFIG file or --resume RUN_DIR"]),
], ids=["no-run-dir", "no-iterate", "both", "neither"])
def test_optimize_resume_refuses_what_it_cannot_continue(tmp_path, args, needles):
    """`optimize --resume RUN_DIR` needs an optimize run's directory with an iterate in it (an
    interrupted run's last_iterate.yaml or a finished run's summary.json): otherwise exit 2, one line
    naming what is missing, and no run directory written."""
    run = tmp_path / "run_without_iterate"
    run.mkdir()
    (run / "config.yaml").write_text(
        f"extends: {REPO / 'configs' / 'burst3_optimize.yaml'}\n")   # an optimize config, but no iterate
    (tmp_path / "cfg.yaml").write_text(f"extends: {REPO / 'configs' / 'burst3_optimize.yaml'}\n")
    result = run_cli("optimize", *[a.format(tmp=tmp_path) for a in args], "--out", tmp_path / "out")
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in result.stderr, (needle, result.stderr)
    assert not (tmp_path / "out").exists()
