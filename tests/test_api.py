"""The library API (designopt.api, README's "The library API"): README's example runs as written,
and its functions refuse what the commands refuse."""
from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np
import pytest

import designopt
import designopt.api
import designopt.schema
from designopt.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def readme_example() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## The library API"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readme_example_runs_and_prints_what_simulate_measures(monkeypatch):
    monkeypatch.chdir(ROOT)   # the example's paths are the repository's
    out = io.StringIO()
    scope: dict = {}
    with contextlib.redirect_stdout(out):
        exec(compile(readme_example(), "README.md", "exec"), scope)
    run, h = scope["run"], scope["h"]
    assert isinstance(run, designopt.Simulation) and run.metrics["rounds"] == 1
    printed = out.getvalue()
    assert f"peak pitch {1e3 * run.metrics['pitch_max_rad']:.3f} mrad" in printed
    # history() is history.csv's columns: the pitch column peaks at the metric (from rest), every row
    pitch = h["pitch"] - h["pitch"][0]
    assert abs(pitch).max() == pytest.approx(run.metrics["pitch_max_rad"], rel=1e-6)
    header, rows = run.table()
    assert rows.shape == (h["t"].size, len(header)) and header[0] == "t [s]"
    # simulate's least load is over the integrator's samples; history's rows add the contact-resolved
    # ones, which find the dip 0.07 % deeper (89.162 against 89.227 N, measured): never shallower
    least = run.metrics["wheel_load_min_by_wheel_N"]["front_left"]
    assert least * (1 - 1e-3) <= h["front_left_load"].min() <= least


def test_the_api_refuses_what_the_commands_refuse(tmp_path):
    cfg = designopt.load_config(ROOT / "configs" / "paper_single_15deg.yaml")
    with pytest.raises(ConfigError, match="design"):
        designopt.optimize(cfg)            # no design section
    with pytest.raises(ConfigError, match="pareto"):
        designopt.pareto(designopt.load_config(ROOT / "configs" / "burst3_optimize.yaml"))
    with pytest.raises(ConfigError, match="calibration"):
        designopt.calibrate(cfg)           # nothing to calibrate
    with pytest.raises(ConfigError, match="robot"):
        designopt.simulate(designopt.load_config(ROOT / "configs" / "bren2_ss109.yaml"))
    with pytest.raises(ConfigError, match="simulation.duration_s"):
        designopt.load_config(ROOT / "configs" / "paper_single_15deg.yaml", ["simulation.duration_s=-1"])


def test_a_simulation_saved_by_the_library_is_the_commands_run_directory(tmp_path):
    """``Simulation.save(path)`` writes what `designopt simulate --out` writes: the same files, the
    same summary (its wall time aside), the exact config with its sha256; an existing run is
    refused unless ``force``."""
    import hashlib
    import json

    from designopt.cli import main
    from designopt.errors import RunDirError
    config = ROOT / "configs" / "paper_single_15deg.yaml"
    short = "simulation.duration_s=0.08"   # the shot's cycle (64 ms) and more: every file, a sixth of the run
    assert main(["simulate", str(config), "--out", str(tmp_path / "cli"), "-q", "--set", short]) == 0
    run = designopt.simulate(designopt.load_config(config, [short]))
    saved = run.save(tmp_path / "lib")
    files = {d: sorted(p.relative_to(tmp_path / d).as_posix() for p in (tmp_path / d).rglob("*")) for d in ("cli", "lib")}
    assert files["cli"] == files["lib"] and "history.csv" in files["lib"] and "target.png" in files["lib"]
    cli = json.loads((tmp_path / "cli" / "summary.json").read_text())
    lib = json.loads((tmp_path / "lib" / "summary.json").read_text())
    assert lib == saved
    assert {k: v for k, v in lib.items() if k != "wall_time_s"} == {k: v for k, v in cli.items() if k != "wall_time_s"}
    assert lib["config_sha256"] == hashlib.sha256((tmp_path / "lib" / "config.yaml").read_bytes()).hexdigest()
    with pytest.raises(RunDirError, match="non-empty"):
        run.save(tmp_path / "lib")
    assert run.save(tmp_path / "lib", force=True)["rounds"] == 1


@pytest.mark.slow
def test_optimize_sensitivity_and_calibrate_return_their_results(tmp_path):
    """The API's studies, each cut to one IPOPT iteration or two parameters: their result objects
    and what they say (an iterate at IPOPT's limit, elasticities of the named metrics, a fit's
    parameters within their bounds)."""
    single = ROOT / "configs" / "paper_single_15deg.yaml"
    small = ["simulation.duration_s=0.08", "integration.rtol=1e-6", "integration.atol=1e-7"]
    cfg = designopt.load_config(ROOT / "configs" / "burst3_optimize.yaml",
                                small + ["firing.rounds=1", "design.max_iter=1", "design.multistart.starts=1"])
    result = designopt.optimize(cfg)
    assert isinstance(result, designopt.api.DesignResult) and result.iterations == 1
    assert result.status == "Maximum_Iterations_Exceeded" and not result.success
    optimized = result.config(cfg)
    for path, value in zip(result.paths, result.final):
        assert designopt.schema.get_path(optimized, path) == pytest.approx(value)
    # saved, the optimized config is a config again, at the result's design
    summary = result.save(tmp_path / "optimize")
    again = designopt.load_config(tmp_path / "optimize" / "optimized.yaml")
    assert [designopt.schema.get_path(again, p) for p in result.paths] == pytest.approx(list(result.final))
    assert summary["round_trip_max_relative"] <= 1e-3 and (tmp_path / "optimize" / "report.md").is_file()
    ranked = designopt.sensitivity(designopt.load_config(single, small + [
        "sensitivity.parameters=[robot.suspension.front.stiffness_N_m, ground.k_x_N_m]"]))
    assert ranked.sobol is None and {p for p, _ in ranked.ranking("pitch_peak")} <= {
        "robot.suspension.front.stiffness_N_m", "ground.k_x_N_m"}
    assert all(np.isfinite(e) for _, e in ranked.ranking("x_peak"))
    assert set(ranked.save(tmp_path / "sensitivity")["metrics"]) == set(ranked.local.metrics)
    assert (tmp_path / "sensitivity" / "sensitivities.csv").is_file()
    fit = designopt.calibrate(designopt.load_config(ROOT / "configs" / "calibrate_bren2.yaml",
                                                    ["calibration.max_iter=1"]))
    assert isinstance(fit, designopt.api.CalibrationResult) and fit.iterations == 1
    assert np.all(fit.lower <= fit.final) and np.all(fit.final <= fit.upper)
    fit.save(tmp_path / "calibrate")
    calibrated = designopt.load_config(tmp_path / "calibrate" / "calibrated.yaml")
    assert [designopt.schema.get_path(calibrated, p) for p in fit.paths] == pytest.approx(list(fit.final))
