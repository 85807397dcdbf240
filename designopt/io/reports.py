"""Tables of report.md shared by the commands that compare designs (optimize, Pareto, export):
the metrics side by side, the design table, a robust run's scenarios and the check cases."""
from __future__ import annotations

from designopt.config import Config
from designopt.schema import declared_unit
from designopt.units import metric_label

#: an optimized value within this fraction of its range from a bound is flagged as at it: the
#: optimizer was stopped by the bound (IPOPT's interior iterates end within ~1e-8 of it), so the
#: bound, not the physics, chose the value
AT_BOUND_FRACTION = 1e-3

#: the `simulate` metrics of the report's table, in its order
REPORTED = ("pitch_max_rad", "x_max_m", "pitch_rms_rad", "x_rms_m", "z_max_m", "roll_max_rad", "recoil_max_m",
            "mount_travel_max_m", "wheel_load_min_N", "static_sinkage_max_m", "suspension_travel_max_m",
            "settle_time_s", "dispersion_extreme_spread_mm", "dispersion_mean_radius_mm")


def metrics_table_md(start: dict, optimum: dict, reference=None, labels=("start", "optimized")) -> list[str]:
    """Start and optimum (and the reference design, with the optimum's change against it) in every
    reported metric and each round's muzzle error (`simulate`'s metrics, in engineering units; a
    metric the reference has not, such as recoil on a rigid mount: a dash). A settle time the run
    ended before is marked "not settled"; a single shot has no group rows."""
    designs = ([reference["metrics"]] if reference else []) + [start, optimum]

    def text(m, key, value, scale):
        if key == "settle_time_s" and m.get("settled") is False:
            return f"not settled by {scale * value:.6g}"
        return f"{scale * value:.6g}"

    def cells(key, pick=lambda v: v):
        scale = metric_label(key)[2]
        values = [pick(m[key]) if key in m else None for m in designs]
        out = ["-" if v is None else text(m, key, v, scale) for m, v in zip(designs, values)]
        if reference:
            r, o = values[0], values[-1]
            settled = all(m.get("settled", True) for m in (designs[0], designs[-1])) or key != "settle_time_s"
            out.append("-" if r is None or o is None or r == 0 or not settled else f"{100 * (o - r) / abs(r):+.1f} %")
        return out

    single_shot = all(len(m.get("muzzle_error_rad", ())) <= 1 for m in designs)
    head = (["reference", *labels, f"{labels[1]} vs reference"] if reference else list(labels))
    rows = ["| metric | " + " | ".join(head) + " |", "|---|" + "---:|" * len(head)]
    for key in REPORTED:
        if (key in start or key in optimum) and not (single_shot and key.startswith("dispersion_")):
            name, unit, _ = metric_label(key)
            rows.append(f"| {name} [{unit}] | " + " | ".join(cells(key)) + " |")
    for k in range(len(optimum["muzzle_error_rad"])):
        rows.append(f"| muzzle_error, round {k + 1} [mrad] | "
                    + " | ".join(cells("muzzle_error_rad", lambda v, k=k: v[k])) + " |")
    return rows


def comparison_images(names) -> list[str]:
    """report.md's image lines of comparison_plots' files (compare_*.png, or prefixed)."""
    return [line for name in names if name.endswith(".png") and "compare_" in name
            for line in (f"![{name.rsplit('compare_', 1)[1][:-4].replace('_', ' ')}]({name})", "")]


# --------------------------------------------------------------------------- the design table


def unit_of(path: str) -> str:
    """The unit the config declares for a key path (`robot.suspension.front.stiffness_N_m` -> "N/m"); "-" if none."""
    return declared_unit(Config, path)


def change_percent(baseline: float, optimized: float) -> float:
    """100 (optimized - baseline) / baseline; NaN for a zero baseline."""
    return 100 * (optimized - baseline) / baseline if baseline else float("nan")


def at_bound(d: dict) -> str:
    """"lower" or "upper" when the optimized value of design row ``d`` sits at that bound
    (``AT_BOUND_FRACTION`` of the range), else ""."""
    tol = AT_BOUND_FRACTION * (d["upper"] - d["lower"])
    return "lower" if d["final"] - d["lower"] <= tol else "upper" if d["upper"] - d["final"] <= tol else ""


#: significant digits of the design values in yaml, csv and md exports (json: full precision)
DIGITS = 6


def rounded(value: float, digits: int = DIGITS) -> float:
    """``value`` to ``digits`` significant digits (what a drawing or a spring catalogue can hold)."""
    return float(f"{value:.{digits}g}")


def design_table_md(design: dict, digits: int = DIGITS) -> list[str]:
    """Markdown rows of a design table: parameter, unit, baseline, optimized, change, bounds, at bound."""
    rows = ["| parameter | unit | baseline | optimized | change | bounds | at bound |",
            "|---|---|---:|---:|---:|---|---|"]
    for p, d in design.items():
        rows.append(f"| {p} | {d['unit']} | {d['initial']:.{digits}g} | {d['final']:.{digits}g} "
                    f"| {change_percent(d['initial'], d['final']):+.1f} % | [{d['lower']:g}, {d['upper']:g}] "
                    f"| {at_bound(d) or '-'} |")
    return rows


# --------------------------------------------------------------------------- robust design and check cases

#: the designs a robust run compares in every scenario, in the report's column order
ROBUST_DESIGNS = ("baseline", "nominal_optimal", "robust_optimal")


def scenario_table_md(block: dict) -> list[str]:
    """The report's side-by-side table: each scenario's objective for the three designs."""
    head = " | ".join(ROBUST_DESIGNS)
    rows = ["## Scenarios (re-simulated by `designopt simulate`)", "",
            f"Objective in each scenario, each term over the baseline design's value in that scenario; robust "
            f"objective: the {block['robust']} case.", "",
            f"| scenario | {head} |", "|---|" + "---:|" * len(ROBUST_DESIGNS)]
    for name, row in block["by_scenario"].items():
        rows.append(f"| {name} | " + " | ".join(f"{row[d]['objective']:.5g}" for d in ROBUST_DESIGNS) + " |")
    by = block["by_design"]
    rows.append("| **worst** | " + " | ".join(f"{by[d]['worst']:.5g} ({by[d]['worst_scenario']})"
                                             for d in ROBUST_DESIGNS) + " |")
    rows.append("| **mean** | " + " | ".join(f"{by[d]['mean']:.5g}" for d in ROBUST_DESIGNS) + " |")
    rows += ["", f"Worst case of the robust optimum against the nominal optimum: "
             f"{block['worst_case_improvement_percent']:.3g} % better (negative: worse).", ""]
    if "worst_case_plots" in block:
        rows += [f"The three designs in the robust optimum's worst scenario, {block['worst_case_plots']['scenario']!r}:",
                 "", *comparison_images(block["worst_case_plots"]["files"])]
    metric_keys = list(next(iter(block["by_scenario"].values()))["baseline"]["metrics"])
    rows += [f"| scenario | metric | {head} |", "|---|---|" + "---:|" * len(ROBUST_DESIGNS)]
    for name, row in block["by_scenario"].items():
        for key in metric_keys:
            label, unit, _ = metric_label(key)
            rows.append(f"| {name} | {label} [{unit}] | " + " | ".join(_cell(row[d]["metrics"][key], key)
                                                                      for d in ROBUST_DESIGNS) + " |")
    violated = {d: by[d]["violated"] for d in ROBUST_DESIGNS if by[d]["violated"]}
    rows += ["", "Constraints violated (by simulate): " + ("; ".join(
        f"{d}: " + ", ".join(f"{k} by {v:.3g}" for k, v in vs.items()) for d, vs in violated.items()) or "none"), ""]
    return rows


def check_table_md(block: dict) -> list[str]:
    """The report's check cases: each design's metrics, stop contacts and violations in each."""
    labels = list(next(iter(block.values())))
    rows = ["## Check cases (re-simulated by `designopt simulate`; design.checks)", "",
            f"| case | metric | {' | '.join(labels)} |", "|---|---|" + "---:|" * len(labels)]
    for name, by in block.items():
        keys = [k for k in by[labels[-1]] if k not in ("stop_contacts", "violations")]
        for key in keys:
            label, unit, _ = metric_label(key)
            rows.append(f"| {name} | {label} [{unit}] | " + " | ".join(_cell(by[d][key], key) if key in by[d] else "-"
                                                                      for d in labels) + " |")
        rows.append(f"| {name} | stop contacts | " + " | ".join(
            ", ".join(c["stop"] for c in by[d]["stop_contacts"]) or "none" for d in labels) + " |")
        rows.append(f"| {name} | constraints violated | " + " | ".join(
            ", ".join(by[d]["violations"]) or "none" if "violations" in by[d] else "-" for d in labels) + " |")
    return rows + [""]


def _cell(value, key: str) -> str:
    """A metric (the largest of a per-round list) in its engineering unit."""
    return f"{metric_label(key)[2] * (max(value) if isinstance(value, list) else value):.6g}"
