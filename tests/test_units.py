"""One presentation convention: SI in summary.json and CSV, engineering units (mrad, mm, MPa) in the
console, report.md and every plot axis. The report tables and the plots are built here from known
SI values and read back: label units and numbers must agree."""
from __future__ import annotations

import re

import numpy as np
import pytest

from designopt.io import plots, study_plots
from designopt.units import engineering, metric_label

#: an SI length or angle on a plot axis or in a report's label ("[rad]", "pitch_max_rad", "x_max_m"):
#: what the convention forbids (a config key path such as robot.mount.stiffness_N_m is a parameter)
SI_LABEL = re.compile(r"\[(rad|m)\]|_rad\b|^\w+_m$")


def axis_labels(figs: dict) -> list[str]:
    return [text for fig in figs.values() for ax in fig.axes for text in (ax.get_xlabel(), ax.get_ylabel()) if text]


@pytest.mark.parametrize("key, expected", [
    ("pitch_max_rad", ("pitch_max", "mrad", 1e3)), ("x_rms_m", ("x_rms", "mm", 1e3)),
    ("wheel_load_min_N", ("wheel_load_min", "N", 1.0)), ("settle_time_s", ("settle_time", "s", 1.0)),
    ("dispersion_extreme_spread_mm", ("dispersion_extreme_spread", "mm", 1.0)),
    ("bolt_v_max_m_s", ("bolt_v_max", "m/s", 1.0)), ("impulse_F_sum_Ns", ("impulse_F_sum", "N s", 1.0)),
    ("p_max_Pa", ("p_max", "MPa", 1e-6)), ("rounds", ("rounds", "-", 1.0)),
])
def test_a_metric_key_names_its_engineering_unit(key, expected):
    assert metric_label(key) == expected


def test_optimize_and_robust_tables_are_in_engineering_units():
    from designopt.io.reports import check_table_md, metrics_table_md, scenario_table_md
    start = {"pitch_max_rad": 2.5e-3, "x_max_m": 7.6e-4, "wheel_load_min_N": 89.2, "settle_time_s": 0.27,
             "muzzle_error_rad": [1e-4, 1.7e-3]}
    optimum = {"pitch_max_rad": 1.2e-3, "x_max_m": 5.0e-4, "wheel_load_min_N": 120.0, "settle_time_s": 0.2,
               "muzzle_error_rad": [1e-4, 0.9e-3]}
    rows = metrics_table_md(start, optimum, {"metrics": start})
    assert "| pitch_max [mrad] | 2.5 | 2.5 | 1.2 | -52.0 % |" in rows
    assert "| x_max [mm] | 0.76 | 0.76 | 0.5 | -34.2 % |" in rows
    assert "| wheel_load_min [N] | 89.2 | 89.2 | 120 | +34.5 % |" in rows
    assert "| muzzle_error, round 2 [mrad] | 1.7 | 1.7 | 0.9 | -47.1 % |" in rows
    metrics = {"pitch_max_rad": 2e-3, "muzzle_error_max_rad": 1.5e-3}
    design = {"objective": 1.0, "metrics": metrics}
    block = {"robust": "worst", "worst_case_improvement_percent": 3.0,
             "by_scenario": {"soft": {d: design for d in ("baseline", "nominal_optimal", "robust_optimal")}},
             "by_design": {d: {"worst": 1.0, "worst_scenario": "soft", "mean": 1.0, "violated": {}}
                           for d in ("baseline", "nominal_optimal", "robust_optimal")}}
    table = scenario_table_md(block)
    assert "| soft | pitch_max [mrad] | 2 | 2 | 2 |" in table and "| soft | muzzle_error_max [mrad] | 1.5 | 1.5 | 1.5 |" in table
    checks = check_table_md({"steep": {"start": {"x_max_m": 1e-3, "stop_contacts": [], "violations": []}}})
    assert "| steep | x_max [mm] | 1 |" in checks
    labels = [c.strip() for line in rows + table + checks if line.startswith("| ") for c in line.split("|")[1:3]]
    assert labels and not [c for c in labels if SI_LABEL.search(c)]


def test_pareto_axes_are_in_engineering_units_and_the_data_scaled_alike():
    shown = {"pitch": engineering("rad"), "x": engineering("m")}
    records = {0: {"objectives": {"pitch": 1e-3, "x": 3e-4}, "theta": [1.0, 2.0]},
               1: {"objectives": {"pitch": 2e-3, "x": 1e-4}, "theta": [2.0, 3.0]}}
    figs = study_plots.pareto_plots(records, [0, 1], 1, ["pitch", "x"], shown, {"pitch": 3e-3, "x": 4e-4},
                              ["robot.a_N_m", "robot.b_N_s_m"], lambda p: "N/m")
    ax = figs["front.png"].axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("pitch [mrad]", "x [mm]")
    front = next(ln for ln in ax.get_lines() if ln.get_label() == "front")
    assert np.allclose(front.get_xdata(), [1.0, 2.0]) and np.allclose(front.get_ydata(), [0.3, 0.1])
    baseline = next(ln for ln in ax.get_lines() if ln.get_label() == "baseline")
    assert np.allclose(baseline.get_xdata(), [3.0]) and np.allclose(baseline.get_ydata(), [0.4])
    assert not any(SI_LABEL.search(t) for t in axis_labels(figs))
    plots.close(figs)


def test_run_plots_label_lengths_in_mm_and_angles_in_mrad():
    t = np.linspace(0, 0.1, 50)
    dofs = {"x": 1e-3 * np.sin(40 * t), "z": 1e-4 * t, "roll": 1e-3 * t, "pitch": 2e-3 * np.sin(30 * t), "bolt": 0.1 * t}
    rest = {k: 0.0 for k in dofs}
    loads = {w: 80 + t for w in ("front_left", "front_right", "rear_left", "rear_right")}
    figs = plots.robot_plots(t, dofs, rest, loads, 1e3 * t, [0.01])
    figs.update(plots.target_plot([0.01, -0.02], [0.03, 0.2], 100.0, 170.0, 70.0))
    figs.update(plots.tornado_plot({"pitch_peak": [("robot.k", 0.5)]}, {"pitch_peak": "2.4 mrad"}))
    labels = axis_labels(figs)
    assert {"x [mm]", "z [mm]", "bolt [mm]", "left of the aim point [mm] (seen from the weapon)"} <= set(labels)
    assert any(label.startswith("pitch [mrad]") for label in labels)
    assert not any(SI_LABEL.search(label) for label in labels), labels
    # the drawn values are the SI ones times 1e3
    x_line = figs["dofs.png"].axes[0].get_lines()[0]
    assert np.allclose(x_line.get_ydata(), 1e3 * dofs["x"])
    plots.close(figs)


def test_the_groups_of_two_designs_are_drawn_in_mm_left_and_up_as_the_shooter_sees_them():
    from types import SimpleNamespace
    def run(h, v):
        return SimpleNamespace(metrics={"dispersion_impact_horizontal_m": h, "dispersion_impact_vertical_m": v,
                                        "dispersion_range_m": 100.0, "dispersion_extreme_spread_mm": 1.0,
                                        "dispersion_mean_radius_mm": 0.5})
    figs = study_plots.groups_plot({"baseline": run([0.004, -0.003], [0.03, 0.19]), "optimum": run([0.002, 0.001], [0.02, 0.05])})
    ax = figs["compare_target.png"].axes[0]
    groups = {ln.get_label().split(":")[0]: ln for ln in ax.get_lines() if not ln.get_label().startswith("_")}
    assert set(groups) == {"baseline", "optimum"}
    assert np.allclose(groups["baseline"].get_xdata(), [4.0, -3.0]) and np.allclose(groups["optimum"].get_ydata(), [20.0, 50.0])
    assert ax.xaxis_inverted() and [t.get_text() for t in ax.texts] == ["1", "2", "1", "2"]
    assert not any(SI_LABEL.search(t) for t in axis_labels(figs))
    plots.close(figs)
    assert study_plots.groups_plot({"a": SimpleNamespace(metrics={})}) == {}   # no target: no plot


def test_the_side_by_side_table_flags_an_unsettled_run_and_omits_a_single_shots_group():
    from designopt.io.reports import metrics_table_md
    def design(settled, rounds):
        return {"settle_time_s": 0.08 if not settled else 0.05, "settled": settled, "muzzle_error_rad": [1e-4] * rounds,
                "dispersion_extreme_spread_mm": 0.0 if rounds == 1 else 12.0}
    one = metrics_table_md(design(False, 1), design(True, 1))
    assert "| settle_time [s] | not settled by 0.08 | 0.05 |" in one and not any("dispersion" in r for r in one)
    three = metrics_table_md(design(True, 3), design(True, 3), {"metrics": design(False, 3)})
    assert "| settle_time [s] | not settled by 0.08 | 0.05 | 0.05 | - |" in three   # no change against a cut run
    assert "| dispersion_extreme_spread [mm] | 12 | 12 | 12 | +0.0 % |" in three


def test_every_sensitivity_metric_has_its_si_unit():
    """The metrics `designopt sensitivity` ranks (a burst of 3, an elastic mount, hub travel) each
    name their unit: by suffix, by the round's suffix (muzzle_error_rad_2) or by their term."""
    from designopt.design_terms import COMPRESSIONS
    from designopt.problems.sensitivity import summary_definitions
    from designopt.problems.terms import metric_unit
    raw = [f"{d}_{side}" for d in ("x", "pitch", "recoil") + COMPRESSIONS for side in ("above", "below")]
    raw += ["x_rms", "pitch_rms"]   # DesignModel.metric_names of such a design
    expected = {"pitch_peak": "rad", "x_peak": "m", "recoil_travel_m": "m", "suspension_travel_m": "m",
                "pitch_rms": "rad", "x_rms": "m", "wheel_load_min_N": "N", "static_sinkage_max_m": "m",
                "muzzle_peak": "rad", **{f"muzzle_error_rad_{k}": "rad" for k in range(3)}}
    assert {name: metric_unit(name) for name in summary_definitions(raw, 3)} == expected
