"""The run directory of a simulation (``Simulation.save``, `designopt simulate`): history.csv and
events.csv (every event a row, the contacts resolved), the plots, summary.json and report.md."""
from __future__ import annotations

from designopt.config import Config
from designopt.io import plots
from designopt.io.rundir import RunDir
from designopt.model import robot as robot_model
from designopt.model import weapon as wm
from designopt.simulation.robot_run import RobotRun, history, output_rows, stop_warnings
from designopt.version import __version__


def save_simulation(run: RobotRun, cfg: Config, rundir: RunDir, *, say=lambda *_: None,
                    config_name: str = "config.yaml") -> dict:
    """Write ``run``'s files into ``rundir`` (its config.yaml written already); returns the
    summary. ``config_name``: the config as report.md names it."""
    summary = dict(run.metrics)
    summary.update({"wall_time_s": run.wall_time_s, "config_sha256": rundir.config_sha256(),
                    "designopt_version": __version__})
    rows = output_rows(run)   # the events before and after, the extrema, the contacts resolved
    header, table = history(run, rows)
    rundir.write_csv("history.csv", header, table)
    rundir.write_text("events.csv", rows.event_table(wm.EVENT_NAMES, wm.SPLIT_NAMES))
    model = run.model
    rm = model.robot
    # the plots draw the rows of history.csv, event rows included
    column = dict(zip((h.rsplit(" [", 1)[0] for h in header), table.T))
    dofs = {c: column[c] for c in rm.coordinates if not c.endswith("_hub")}
    rest = {c: model.q_rest[rm.index(c)] for c in rm.coordinates}
    # the paper simulated 15 deg elevation and 15 deg azimuth (its Figs. 12-13; NOTES.md)
    note = "cf. paper Figs. 12-13" if (cfg.aim.elevation_deg, cfg.aim.azimuth_deg) == (15.0, 15.0) else ""
    figs = plots.robot_plots(rows.t, dofs, rest, {w: column[f"{w}_load"] for w in robot_model.WHEELS},
                             column["F_sum"], run.metrics["shot_exit_times_s"], figures_note=note)
    m = run.metrics
    figs.update(plots.target_plot(m["dispersion_impact_horizontal_m"], m["dispersion_impact_vertical_m"],
                                  m["dispersion_range_m"], m["dispersion_extreme_spread_mm"],
                                  m["dispersion_mean_radius_mm"]))
    for name, fig in figs.items():
        rundir.save_figure(name, fig, dpi=110)
    plots.close(figs)
    rundir.write_json("summary.json", summary)
    rundir.write_text("report.md", report_md(cfg, config_name, m, sorted(figs), stop_warnings(m)))
    say(f"designopt simulate: {m['rounds']} round(s), {cfg.integration.method}, {run.wall_time_s:.2f} s; "
        f"run directory {rundir.path}",
        f"  peaks from the equilibrium: x {1e3 * m['x_max_m']:.4f} mm, z {1e3 * m['z_max_m']:.4f} mm, "
        f"roll {1e3 * m['roll_max_rad']:.4f} mrad, pitch {1e3 * m['pitch_max_rad']:.4f} mrad, "
        f"recoil {1e3 * m['recoil_max_m']:.4f} mm",
        f"  bolt stroke {1e3 * m['bolt_stroke_m']:.2f} mm, minimum wheel load {m['wheel_load_min_N']:.1f} N, "
        + (f"settle time {m['settle_time_s']:.3f} s" if m["settled"] else
           f"NOT settled within the run ({m['settle_time_s']:.3f} s): lengthen simulation.duration_s"),
        "  impulses per round (quadratures) [N s]: F_sum "
        + ", ".join(f"{v:.5f}" for v in m["impulse_F_sum_Ns"]) + "; F_barrel "
        + ", ".join(f"{v:.5f}" for v in m["impulse_F_barrel_Ns"]),
        f"  history.csv: {len(rows.t)} rows ({rows.refined} added to resolve the contacts), "
        f"{sum(e.kind != 'extremum' for e in rows.events)} events and "
        f"{sum(e.kind == 'extremum' for e in rows.events)} located extrema (events.csv)",
        "  muzzle errors at each shot exit (elevation, azimuth) [mrad]: "
        + ", ".join(f"({1e3 * e:.4f}, {1e3 * a:.4f})" for e, a in zip(m["muzzle_elevation_error_rad"],
                                                                       m["muzzle_azimuth_error_rad"])),
        dispersion_line(m))
    for line in stop_warnings(m):
        say(f"designopt simulate: {line}")
    return summary


#: report.md's table: (metric, label, scale to the engineering unit, unit)
REPORTED = (("x_max_m", "peak x of the centre of mass", 1e3, "mm"), ("z_max_m", "peak z", 1e3, "mm"),
            ("roll_max_rad", "peak roll", 1e3, "mrad"), ("pitch_max_rad", "peak pitch", 1e3, "mrad"),
            ("recoil_max_m", "peak recoil of the gun in its mount", 1e3, "mm"),
            ("bolt_stroke_m", "carrier stroke", 1e3, "mm"), ("wheel_load_min_N", "least wheel load", 1.0, "N"),
            ("static_sinkage_max_m", "largest static sinkage", 1e3, "mm"),
            ("suspension_travel_max_m", "largest suspension travel from rest", 1e3, "mm"),
            ("x_rms_m", "RMS x", 1e3, "mm"), ("pitch_rms_rad", "RMS pitch", 1e3, "mrad"))


def report_md(cfg: Config, config_name, m: dict, figures: list, warnings: list) -> str:
    """report.md of a simulate run: what ran, the peaks in engineering units, the plots."""
    rows = ["| quantity | value | unit |", "|---|---:|---|"]
    rigid = cfg.robot.mount.mode != "elastic"   # the gun does not recoil: a 0 would read as a result
    rows += [f"| {label} | {scale * m[key]:.4g} | {unit} |" for key, label, scale, unit in REPORTED
             if key in m and not (rigid and key == "recoil_max_m")]
    rows += [f"| muzzle error at shot exit, round {k + 1} | {1e3 * e:.4g} | mrad |"
             for k, e in enumerate(m["muzzle_error_rad"])]
    rows.append(f"| settle time | {m['settle_time_s']:.3f}{'' if m['settled'] else ' (NOT settled)'} | s |")
    if m["rounds"] > 1:
        rows.append(f"| group at {m['dispersion_range_m']:g} m: extreme spread, mean radius | "
                    f"{m['dispersion_extreme_spread_mm']:.4g}, {m['dispersion_mean_radius_mm']:.4g} | mm |")
    return "\n".join([
        "# Simulation", "",
        f"`designopt simulate {config_name}`: {m['rounds']} round(s) at elevation {cfg.aim.elevation_deg:g} deg and "
        f"azimuth {cfg.aim.azimuth_deg:g} deg, {cfg.simulation.duration_s:g} s, {m['method']}. Peaks are from the "
        "static equilibrium; SI values in summary.json, history.csv (every event a row) and events.csv.", "",
        *rows, "", *(f"- {w}" for w in warnings), *([""] if warnings else []),
        *(line for name in figures for line in (f"![{name.removesuffix('.png')}]({name})", ""))])


def dispersion_line(m: dict) -> str:
    """The group on the target, one line (designopt.model.dispersion)."""
    points = ", ".join(f"({1e3 * h:.2f}, {1e3 * v:.2f})" for h, v in zip(m["dispersion_impact_horizontal_m"],
                                                                         m["dispersion_impact_vertical_m"]))
    head = f"  impacts at {m['dispersion_range_m']:g} m (left, up) [mm]: {points}"
    if len(m["dispersion_impact_horizontal_m"]) < 2:   # a group needs two rounds: 0 would read as a result
        return head + " (one round: no group spread)"
    return (f"{head}; extreme spread {m['dispersion_extreme_spread_mm']:.2f} mm "
            f"({m['dispersion_extreme_spread_mil']:.3f} mil), mean radius {m['dispersion_mean_radius_mm']:.2f} mm "
            f"({m['dispersion_mean_radius_mil']:.3f} mil)")
