"""The library API (designopt.api, README's "The library API"): README's example runs as written,
and its functions refuse what the commands refuse."""
from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest

import designopt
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
