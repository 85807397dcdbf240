"""`designopt export`: a run's optimized parameter set as a config (yaml, json) or a table (csv, md).

The run directories are fake but valid: configs/burst3_optimize.yaml with its design values
changed by known factors, and the summary.json / front.csv that `optimize` and `pareto` write,
so no optimization runs. Most cases call designopt.cli.main in process; two go through
`python -m designopt.cli` to check the exit status and stderr of the real process.
"""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

from designopt.cli import main
from designopt.config import load_config
from designopt.schema import get_path, replace_path, to_plain

REPO = Path(__file__).resolve().parents[1]
BASE_CFG = REPO / "configs" / "burst3_optimize.yaml"

#: optimized value = factor * baseline, so the change is 100 (factor - 1) %
FACTORS = {
    "robot.mount.stiffness_N_m": 1.5,
    "robot.mount.damping_N_s_m": 0.8,
    "robot.suspension.front.stiffness_N_m": 1.2,
    "robot.suspension.front.damping_N_s_m": 2.0,
    "robot.suspension.rear.stiffness_N_m": 0.9,
    "robot.suspension.rear.damping_N_s_m": 0.5,
    "robot.tires.hertz_coefficient_N_m1_5": 1.3,
}
#: the two Pareto points: factors per design path
POINT_FACTORS = [{p: 1.1 for p in FACTORS}, {p: f * 0.9 for p, f in FACTORS.items()}]
UNITS = {"robot.mount.stiffness_N_m": "N/m", "robot.mount.damping_N_s_m": "N s/m",
         "robot.suspension.front.stiffness_N_m": "N/m", "robot.suspension.front.damping_N_s_m": "N s/m",
         "robot.suspension.rear.stiffness_N_m": "N/m", "robot.suspension.rear.damping_N_s_m": "N s/m",
         "robot.tires.hertz_coefficient_N_m1_5": "N/m^1.5"}
CSV_HEADER = ["path", "unit", "baseline", "optimized", "change_percent", "lower", "upper", "at_bound"]


# --------------------------------------------------------------------------- fake run directories


@pytest.fixture(scope="module")
def base():
    """The baseline config (bound), its design values and bounds."""
    cfg, _ = load_config(BASE_CFG)
    assert [v.path for v in cfg.design.variables] == list(FACTORS)
    baseline = {p: float(get_path(cfg, p)) for p in FACTORS}
    return SimpleNamespace(cfg=cfg, baseline=baseline, bounds={v.path: (v.lower, v.upper) for v in cfg.design.variables})


def dump_config(cfg, file: Path) -> None:
    plain = {k: v for k, v in to_plain(cfg).items() if v is not None}  # as optimize writes optimized.yaml
    file.parent.mkdir(parents=True, exist_ok=True)
    file.write_text(yaml.safe_dump(plain, sort_keys=False), encoding="utf-8")


def scaled(cfg, factors: dict):
    for path, factor in factors.items():
        cfg = replace_path(cfg, path, float(get_path(cfg, path)) * factor)
    return cfg


def new_run(path: Path, base, summary: dict) -> Path:
    """A run directory with the config that ran and its summary.json."""
    dump_config(base.cfg, path / "config.yaml")
    (path / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return path


@pytest.fixture
def optimize_run(tmp_path, base):
    design = {p: {"initial": base.baseline[p], "final": base.baseline[p] * f, "lower": base.bounds[p][0],
                  "upper": base.bounds[p][1], "unit": UNITS[p]} for p, f in FACTORS.items()}
    run = new_run(tmp_path / "opt-run", base, {"objective_initial": 2.0, "objective_final": 1.25,
                                               "status": "Solve_Succeeded", "success": True, "design": design})
    dump_config(scaled(base.cfg, FACTORS), run / "optimized.yaml")
    return run


@pytest.fixture
def pareto_run(tmp_path, base):
    run = new_run(tmp_path / "pareto-study", base, {"points": 2, "status": "Solve_Succeeded"})
    rows = []
    for n, factors in enumerate(POINT_FACTORS):
        dump_config(scaled(base.cfg, factors), run / "points" / f"{n:03d}.yaml")
        rows.append({"point": n, **{p: base.baseline[p] * f for p, f in factors.items()}, "pitch": 0.5 + n,
                     "x": 0.9 - n / 4})
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    (run / "front.csv").write_text(buffer.getvalue(), encoding="utf-8")
    return run


def export(capsys, *args) -> str:
    """stdout of a successful `designopt export ...`."""
    assert main(["export", *map(str, args)]) == 0
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return out


def rejected(capsys, *args) -> str:
    """Exit 2 with one line on stderr and nothing on stdout; returns the line."""
    assert main(["export", *map(str, args)]) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert out == "" and len(lines) == 1 and lines[0].startswith("designopt: ") and "Traceback" not in err, err
    return lines[0]


def loads_as_config(text: str, file: Path) -> dict:
    file.write_text(text, encoding="utf-8")
    _, plain = load_config(file)
    return plain


def design_values(plain: dict) -> dict:
    return {p: get_path(plain, p) for p in FACTORS}


# --------------------------------------------------------------------------- formats


def test_yaml_is_the_optimized_config_loadable_with_the_table_as_comments(capsys, optimize_run, base, tmp_path):
    text = export(capsys, optimize_run)
    plain = loads_as_config(text, tmp_path / "exported.yaml")
    assert design_values(plain) == pytest.approx({p: base.baseline[p] * f for p, f in FACTORS.items()}, rel=1e-15)
    assert plain == load_config(optimize_run / "optimized.yaml")[1]  # the whole config, not just the design
    data = yaml.safe_load(text)
    assert "extends" not in data and "\nextends:" not in text
    comments = [line for line in text.splitlines() if line.startswith("#")]
    assert any("Solve_Succeeded" in line and "2 -> 1.25" in line for line in comments)
    assert any("robot.mount.stiffness_N_m" in line and "+50.0 %" in line and "[10000, 500000]" in line
               for line in comments)


def test_design_values_are_rounded_for_the_builder_and_full_in_json(capsys, optimize_run, tmp_path):
    """An optimizer's 16 digits (4999.549911075054 N s/m) are 4999.55 in yaml, csv and md (6
    significant digits, stated in the yaml), N with --digits N, and exact in json; the rounded yaml
    is still a valid config."""
    path, exact = "robot.mount.damping_N_s_m", 4999.549911075054
    summary = json.loads((optimize_run / "summary.json").read_text())
    summary["design"][path]["final"] = exact
    (optimize_run / "summary.json").write_text(json.dumps(summary))
    optimized = yaml.safe_load((optimize_run / "optimized.yaml").read_text())
    optimized["robot"]["mount"]["damping_N_s_m"] = exact
    (optimize_run / "optimized.yaml").write_text(yaml.safe_dump(optimized, sort_keys=False))
    text = export(capsys, optimize_run)
    assert get_path(loads_as_config(text, tmp_path / "rounded.yaml"), path) == 4999.55
    assert "rounded to 6 significant digits" in text and "4999.549911" not in text
    assert get_path(json.loads(export(capsys, optimize_run, "--format", "json")), path) == exact
    rows = {r[0]: r for r in csv.reader(io.StringIO(export(capsys, optimize_run, "--format", "csv")))}
    assert rows[path][3] == "4999.55"
    assert "| 4999.55 |" in export(capsys, optimize_run, "--format", "md")
    three = export(capsys, optimize_run, "--digits", "3")
    assert get_path(yaml.safe_load(three), path) == 5000.0 and "rounded to 3 significant digits" in three


def test_json_is_a_pure_config_loadable_with_the_optimized_values(capsys, optimize_run, base, tmp_path):
    text = export(capsys, optimize_run, "--format", "json")
    data = json.loads(text)  # the whole output is JSON: no comments, no table
    assert "extends" not in data and "design" in data and "weapon" in data
    plain = loads_as_config(text, tmp_path / "exported.json")
    assert design_values(plain) == pytest.approx({p: base.baseline[p] * f for p, f in FACTORS.items()}, rel=1e-15)
    assert plain == load_config(optimize_run / "optimized.yaml")[1]


def test_csv_has_a_row_per_design_parameter_with_the_percent_change(capsys, optimize_run, base):
    baseline, bounds = base.baseline, base.bounds
    rows = list(csv.reader(io.StringIO(export(capsys, optimize_run, "--format", "csv"))))
    assert rows[0] == CSV_HEADER
    table = {r[0]: dict(zip(CSV_HEADER, r)) for r in rows[1:]}
    assert list(table) == list(FACTORS)
    for path, factor in FACTORS.items():
        row = table[path]
        assert row["unit"] == UNITS[path]
        assert float(row["baseline"]) == baseline[path]
        assert float(row["optimized"]) == pytest.approx(baseline[path] * factor, rel=1e-15)
        assert float(row["change_percent"]) == pytest.approx(100 * (factor - 1), rel=1e-12)
        assert (float(row["lower"]), float(row["upper"])) == bounds[path]
        assert row["at_bound"] == ""   # every fixture value is inside its bounds


def test_md_names_the_run_status_objective_and_tabulates_the_design(capsys, optimize_run):
    text = export(capsys, optimize_run, "--format", "md")
    header = text.splitlines()[0]
    assert str(optimize_run) in header and "IPOPT: Solve_Succeeded" in header and "objective 2 -> 1.25" in header
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines() if line.startswith("| robot.")}
    assert rows["robot.mount.stiffness_N_m"] == ["N/m", "50000", "75000", "+50.0 %", "[10000, 500000]", "-"]
    assert rows["robot.mount.damping_N_s_m"][1:4] == ["500", "400", "-20.0 %"]
    assert [r[3] for r in rows.values()] == [f"{100 * (f - 1):+.1f} %" for f in FACTORS.values()]


def test_md_and_yaml_show_what_the_design_achieves_against_its_limits(capsys, optimize_run, tmp_path):
    """The build team's numbers: each simulated metric of summary.json (metrics_initial/final) in mm,
    mrad or N, its change, the config's limit on it and the margin (negative: VIOLATED); the mount's
    stops bound its travel when no tighter constraint is set; the stops touched; every round's
    muzzle error. No such table without simulated metrics."""
    summary = json.loads((optimize_run / "summary.json").read_text())
    assert "achieved" not in export(capsys, optimize_run, "--format", "md")
    metrics = {"pitch_max_rad": 2.5e-3, "x_max_m": 8e-4, "wheel_load_min_N": 30.0, "recoil_max_m": 4e-3,
               "mount_travel_max_m": 4.4e-3, "static_sinkage_max_m": 7.4e-3, "muzzle_error_rad": [1e-5, 2e-3],
               "stop_contacts": []}
    summary["metrics_initial"] = metrics
    summary["metrics_final"] = dict(metrics, pitch_max_rad=2.0e-3, wheel_load_min_N=15.0, mount_travel_max_m=5e-3,
                                    muzzle_error_rad=[1e-5, 1e-3], stop_contacts=["mount front stop at 0.01 s"])
    (optimize_run / "summary.json").write_text(json.dumps(summary))
    optimized = yaml.safe_load((optimize_run / "optimized.yaml").read_text())
    optimized["design"]["wheel_load_margin_N"] = 20.0
    optimized["design"].setdefault("constraints", {})["static_sinkage_max_m"] = 8e-3
    (optimize_run / "optimized.yaml").write_text(yaml.safe_dump(optimized, sort_keys=False))
    text = export(capsys, optimize_run, "--format", "md")
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines() if line.startswith("| ") and not line.startswith("| robot.")}
    assert rows["peak pitch"] == ["mrad", "2.5", "2", "-20.0 %", "", ""]
    assert rows["least wheel load"] == ["N", "30", "15", "-50.0 %", ">= 20", "-5 VIOLATED"]
    assert rows["static sinkage"][4:] == ["<= 8", "+0.6"]
    travel = optimized["robot"]["mount"]["travel_m"]
    assert rows["mount travel from its free position"][4] == f"<= {travel * 1e3:.4g}"
    assert rows["muzzle error, round 2"][:3] == ["mrad", "2", "1"]
    assert rows["stop contacts"][:3] == ["-", "0", "1"]
    assert "| achieved (by simulate) |" in export(capsys, optimize_run, "--format", "yaml")


def test_unconverged_run_exports_with_a_warning(capsys, optimize_run):
    summary = json.loads((optimize_run / "summary.json").read_text())
    summary.update(success=False, status="Maximum_Iterations_Exceeded")
    (optimize_run / "summary.json").write_text(json.dumps(summary))
    assert main(["export", str(optimize_run), "--format", "md"]) == 0
    out, err = capsys.readouterr()
    assert "Maximum_Iterations_Exceeded" in out and "did not converge" in err and "last iterate" in err


def test_pareto_point_exports_its_config_against_the_study_baseline(capsys, pareto_run, base, tmp_path):
    baseline = base.baseline
    plain = loads_as_config(export(capsys, pareto_run, "--point", "1"), tmp_path / "p1.yaml")
    assert design_values(plain) == pytest.approx({p: baseline[p] * f for p, f in POINT_FACTORS[1].items()}, rel=1e-15)
    rows = list(csv.DictReader(io.StringIO(export(capsys, pareto_run, "--point", "0", "--format", "csv"))))
    assert [r["path"] for r in rows] == list(FACTORS)
    for row in rows:
        assert float(row["baseline"]) == baseline[row["path"]]  # from the study's config.yaml
        assert float(row["change_percent"]) == pytest.approx(10.0, rel=1e-12)
    md = export(capsys, pareto_run, "--point", "1", "--format", "md")
    assert "Pareto point 1" in md.splitlines()[0] and "001.yaml" in md.splitlines()[0]
    assert "pitch = 1.5" in md and "x = 0.65" in md  # the point's other front.csv columns
    assert "| robot.mount.stiffness_N_m | N/m | 50000 | 67500 | +35.0 % |" in md
    plain = loads_as_config(export(capsys, pareto_run, "--point", "0", "--format", "json"), tmp_path / "p0.json")
    assert design_values(plain) == pytest.approx({p: baseline[p] * 1.1 for p in FACTORS}, rel=1e-15)


# --------------------------------------------------------------------------- --out


def test_out_writes_the_file_and_refuses_to_overwrite_without_force(capsys, optimize_run, tmp_path):
    stdout_text = export(capsys, optimize_run, "--format", "csv")
    out = tmp_path / "deliver" / "design.csv"
    message = export(capsys, optimize_run, "--out", out)  # format from the suffix
    assert out.read_text() == stdout_text and str(out) in message
    assert [p.name for p in out.parent.iterdir()] == ["design.csv"]  # no temporary file left behind
    line = rejected(capsys, optimize_run, "--format", "md", "--out", out)
    assert str(out) in line and "--force" in line
    assert out.read_text() == stdout_text
    assert export(capsys, optimize_run, "--format", "md", "--out", out, "--force", "-q") == ""   # -q: no closing line
    assert out.read_text().startswith("Design parameters of")


def test_failed_write_leaves_the_previous_file_intact(capsys, optimize_run, tmp_path, monkeypatch):
    out = tmp_path / "design.yaml"
    out.write_text("previous\n")

    def fail(*_):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("designopt.io.rundir.os.replace", fail)
    line = rejected(capsys, optimize_run, "--out", out, "--force")
    assert str(out) in line and "No space left on device" in line
    assert out.read_text() == "previous\n" and [p.name for p in tmp_path.iterdir() if p.is_file()] == ["design.yaml"]


# --------------------------------------------------------------------------- bad input


def _without(name: str, *extra):
    """A case: delete `name` from the run directory, then export it with `extra` arguments."""
    return lambda run: ((run / name).unlink(), [run, *extra])[1]


def _with_text(name: str, text: str, *extra):
    return lambda run: ((run / name).write_text(text, encoding="utf-8"), [run, *extra])[1]


def _with_summary(edit):
    def prepare(run):
        summary = json.loads((run / "summary.json").read_text())
        edit(summary)
        (run / "summary.json").write_text(json.dumps(summary))
        return [run]
    return prepare


def _args(*extra):
    return lambda run: [run, *extra]


#: (id, prepare(run) -> the arguments after `export`, what the message says besides the path)
OPTIMIZE_CASES = [
    ("missing-run-dir", lambda run: [run.parent / "nowhere"], ["nowhere: no such directory",
                                                                "expected a run directory of `designopt optimize`"]),
    ("file-as-run-dir", lambda run: [run / "summary.json"], ["summary.json: not a directory"]),
    ("no-summary", _without("summary.json"), ["not a run directory (no summary.json)"]),
    ("no-optimized-yaml", _without("optimized.yaml"), ["optimized.yaml: missing", "expected the optimized config"]),
    ("summary-invalid-json", _with_text("summary.json", '{"design": {'),
     ["summary.json: corrupt", "invalid JSON at line 1"]),
    ("summary-not-an-object", _with_text("summary.json", "[1, 2]"), ["summary.json: corrupt", "expected a JSON object"]),
    ("summary-without-design", _with_summary(lambda s: s.pop("design")),
     ["summary.json: corrupt: design: got None", "expected a mapping of design paths"]),
    ("summary-bad-bound", _with_summary(lambda s: s["design"]["robot.mount.damping_N_s_m"].update(lower="low")),
     ["summary.json: corrupt: design.robot.mount.damping_N_s_m.lower: got 'low'", "expected a number"]),
    ("summary-path-not-in-config", _with_summary(lambda s: s["design"].update(
        {"robot.mount.stifness_N_m": s["design"]["robot.mount.stiffness_N_m"]})),
     ["optimized.yaml: robot.mount.stifness_N_m", "did you mean 'stiffness_N_m'"]),
    ("optimized-yaml-invalid", _with_text("optimized.yaml", "firing: {rounds: 2}\n"),
     ["optimized.yaml: weapon", "missing required key"]),
    ("point-for-optimize-run", _args("--point", "0"), ["--point 0 given for an optimize run", "Pareto study"]),
    ("out-is-a-directory", lambda run: [run, "--out", run], ["is a directory", "expected a file path for --out"]),
]

PARETO_CASES = [
    ("no-point", _args(), ["a Pareto study with 2 points", "expected --point N with N in 0..1"]),
    ("point-out-of-range", _args("--point", "2"), ["--point 2 out of range", "expected N in 0..1"]),
    ("negative-point", _args("--point", "-1"), ["--point -1 out of range"]),
    ("missing-point-file", _without("points/001.yaml", "--point", "1"),
     ["001.yaml: missing", "the config of point 1"]),
    ("missing-front", _without("front.csv", "--point", "0"), ["front.csv: missing", "column `point`"]),
    ("corrupt-front", _with_text("front.csv", "point,pitch\nzero,1\n", "--point", "0"),
     ["front.csv: corrupt: row 2, column point: got 'zero'"]),
    ("missing-baseline", _without("config.yaml", "--point", "0"), ["config.yaml: missing", "baseline"]),
]


def _rejected_case(capsys, run: Path, prepare, needles):
    args = prepare(run)
    line = rejected(capsys, *args)
    assert str(args[0]) in line  # the path named in full
    for needle in needles:
        assert needle in line, f"{needle!r} not in {line!r}"


@pytest.mark.parametrize("prepare, needles", [pytest.param(p, n, id=i) for i, p, n in OPTIMIZE_CASES])
def test_bad_optimize_input_exits_2_with_one_line(capsys, optimize_run, prepare, needles):
    _rejected_case(capsys, optimize_run, prepare, needles)


@pytest.mark.parametrize("prepare, needles", [pytest.param(p, n, id=i) for i, p, n in PARETO_CASES])
def test_bad_pareto_input_exits_2_with_one_line(capsys, pareto_run, prepare, needles):
    _rejected_case(capsys, pareto_run, prepare, needles)


def test_an_out_suffix_that_names_no_format_is_refused(capsys, optimize_run, tmp_path):
    """`--out design.xlsx` wrote YAML into a file Excel cannot open; now it is refused, nothing written."""
    line = rejected(capsys, optimize_run, "--out", tmp_path / "design.xlsx")
    assert "design.xlsx" in line and "'.xlsx'" in line and "--format" in line
    assert not (tmp_path / "design.xlsx").exists()
    export(capsys, optimize_run, "--out", tmp_path / "design.xlsx", "--format", "yaml")   # stated: as asked
    assert yaml.safe_load((tmp_path / "design.xlsx").read_text())["design"]


def test_a_simulate_run_is_named_as_such_not_called_corrupt(capsys, tmp_path):
    run = tmp_path / "sim"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps({"x_max_m": 1e-4, "rounds": 1}))
    (run / "manifest.json").write_text(json.dumps({"argv": ["designopt", "simulate", "configs/x.yaml"]}))
    line = rejected(capsys, run)
    assert "a run of `designopt simulate`" in line and "corrupt" not in line


def test_unknown_format_is_an_argparse_error(capsys, optimize_run):
    with pytest.raises(SystemExit) as info:
        main(["export", str(optimize_run), "--format", "xml"])
    assert info.value.code == 2 and "invalid choice: 'xml'" in capsys.readouterr().err


@pytest.mark.parametrize("args, needles", [
    (["export", "no/such/run"], ["designopt: no/such/run: no such directory"]),
    (["export", ".", "--format", "pdf"], ["invalid choice: 'pdf'"]),
])
def test_bad_input_through_the_real_process(tmp_path, args, needles):
    result = subprocess.run([sys.executable, "-m", "designopt.cli", *args], cwd=tmp_path, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2 and "Traceback" not in result.stderr and result.stdout == ""
    for needle in needles:
        assert needle in result.stderr


def test_a_value_at_a_bound_is_flagged_for_the_build_team():
    """The bound, not the physics, chose a value that sits at it: csv and md say which bound."""
    from designopt.cli.export_cmd import at_bound, design_table_md
    row = {"initial": 1.0, "lower": 0.5, "upper": 2.0, "unit": "N/m"}
    assert at_bound(dict(row, final=0.5 + 1e-9)) == "lower" and at_bound(dict(row, final=2.0)) == "upper"
    assert at_bound(dict(row, final=0.51)) == "" and at_bound(dict(row, final=1.99)) == ""
    md = design_table_md({"robot.x_N_m": dict(row, final=2.0)})
    assert md[0].endswith("| at bound |") and md[-1].endswith("| upper |")
