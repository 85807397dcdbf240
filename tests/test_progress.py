"""An optimization's iterations in physical terms (designopt.io.progress)."""
from __future__ import annotations

import numpy as np
import pytest

from designopt.io.progress import IterationRecorder


def _recorder(sinks=()):
    # x = [s (scaled design), tau]; g = [wheel load / scale (>= 0.2), recoil / limit (<= 1, two sides)]
    return IterationRecorder(["robot.mount.stiffness_N_m"], lambda x: x[:1] * 5e4, np.array([0.2, -np.inf, -np.inf]),
                             np.array([np.inf, 1.0, 1.0]), {"wheel_load": np.array([0]),
                                                            "recoil_travel": np.array([1, 2])},
                             {"pitch": 1}, max_iter=10, sinks=list(sinks))


def test_a_row_holds_the_violation_the_worst_margins_and_the_design_in_si():
    rec = _recorder()
    rec(0, [1.0, 0.97], 0.98, [0.5, 0.4, 0.9])
    rec(1, [0.8, 0.95], 0.96, [0.1, 1.25, 0.3])
    first, second = rec.rows
    assert first["constraint_violation"] == 0.0 and second["constraint_violation"] == pytest.approx(0.25)
    assert first["margin_wheel_load"] == pytest.approx(0.3) and first["margin_recoil_travel"] == pytest.approx(0.1)
    assert second["margin_wheel_load"] == pytest.approx(-0.1) and second["margin_recoil_travel"] == pytest.approx(-0.25)
    assert second["robot.mount.stiffness_N_m"] == pytest.approx(4e4) and second["pitch_over_reference"] == 0.95
    assert list(second) == rec.columns


def test_the_line_says_objective_design_and_an_eta_against_max_iter():
    rec = _recorder()
    rec(0, [1.0, 1.0], 1.0, [0.5, 0.4, 0.9])
    rec(2, [0.8, 0.95], 0.96, [0.5, 0.4, 0.9])
    rec.rows[-1]["elapsed_s"] = 10.0
    line = rec.line(rec.rows[-1])
    assert line.startswith("iter   2  objective 0.96000 (1 = start)  violation 0.0e+00  mount.stiffness_N_m 4e+04")
    assert line.endswith("[10 s, at most 40 s more (max_iter 10)]")   # 5 s an iteration, 8 to go


def test_a_failing_sink_is_dropped_with_one_warning_and_the_others_go_on(capsys):
    seen = []

    def broken(rec, row):
        raise OSError("No space left on device")
    rec = _recorder([broken, lambda rec, row: seen.append(row["iteration"])])
    for k in range(3):
        rec(k, [1.0, 1.0], 1.0, [0.5, 0.4, 0.9])
    assert seen == [0, 1, 2]
    assert capsys.readouterr().err.count("No space left on device") == 1


def test_quiet_silences_notices_in_the_command_and_leaves_the_environment_as_it_was(capsys, monkeypatch):
    """-q: the notices (a library being compiled) are off, for the command and its workers
    (DESIGNOPT_QUIET, which every notice asks), and a command run in process does not leave it set."""
    import os
    from pathlib import Path

    from designopt.cli import main
    from designopt.engine import codegen
    monkeypatch.delenv("DESIGNOPT_QUIET", raising=False)
    monkeypatch.setenv("DESIGNOPT_QUIET", "1")
    assert codegen._quiet()
    monkeypatch.delenv("DESIGNOPT_QUIET")
    assert not codegen._quiet()
    config = Path(__file__).resolve().parents[1] / "configs" / "paper_single_15deg.yaml"
    assert main(["check", str(config), "-q"]) == 0
    assert "DESIGNOPT_QUIET" not in os.environ
