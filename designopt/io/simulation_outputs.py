"""The run directory of a simulation (``Simulation.save``, `designopt simulate`): history.csv and
events.csv (every event a row, the contacts resolved), the plots, summary.json and report.md."""
from __future__ import annotations

from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager

from designopt.config import Config
from designopt.engine.executors import ProcessExecutor, default_workers
from designopt.io import plots
from designopt.io.rundir import RunDir
from designopt.model import robot as robot_model
from designopt.model import weapon as wm
from designopt.simulation.robot_run import RobotRun, history, output_rows, stop_warnings
from designopt.version import __version__

#: the plots' resolution [dots per inch]
DPI = 110


def save_simulation(run: RobotRun, cfg: Config, rundir: RunDir, *, say=lambda *_: None,
                    config_name: str = "config.yaml", figures=None) -> dict:
    """Write ``run``'s files into ``rundir`` (its config.yaml written already); returns the
    summary. ``config_name``: the config as report.md names it; ``figures``: the executor that draws
    the plots while history.csv is written (``figure_worker``), else this process, after it."""
    summary = dict(run.metrics)
    summary.update({"wall_time_s": run.wall_time_s, "config_sha256": rundir.config_sha256(),
                    "designopt_version": __version__})
    rows = output_rows(run)   # the events before and after, the extrema, the contacts resolved
    header, table = history(run, rows)
    data = figure_data(run, cfg, rows, header, table)
    drawing = _start(figures, write_figures, str(rundir.path), data)
    rundir.write_csv("history.csv", header, table)
    rundir.write_text("events.csv", rows.event_table(wm.EVENT_NAMES, wm.SPLIT_NAMES))
    names = _finish(drawing) or write_figures(rundir.path, data)
    m = run.metrics
    rundir.write_json("summary.json", summary)
    rundir.write_text("report.md", report_md(cfg, config_name, m, names, stop_warnings(m)))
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


def figure_data(run: RobotRun, cfg: Config, rows, header: list, table) -> dict:
    """What the plots draw, as arrays and numbers (they cross to a worker process): the rows of
    history.csv, event rows included, and the impacts on the target."""
    model = run.model
    rm = model.robot
    column = dict(zip((h.rsplit(" [", 1)[0] for h in header), table.T))
    m = run.metrics
    # the paper simulated 15 deg elevation and 15 deg azimuth (its Figs. 12-13; NOTES.md)
    note = "cf. paper Figs. 12-13" if (cfg.aim.elevation_deg, cfg.aim.azimuth_deg) == (15.0, 15.0) else ""
    robot = {"t": rows.t, "dofs": {c: column[c] for c in rm.coordinates if not c.endswith("_hub")},
             "rest": {c: float(model.q_rest[rm.index(c)]) for c in rm.coordinates},
             "loads": {w: column[f"{w}_load"] for w in robot_model.WHEELS}, "force": column["F_sum"],
             "shot_times": list(m["shot_exit_times_s"]), "figures_note": note}
    target = tuple(m[k] for k in ("dispersion_impact_horizontal_m", "dispersion_impact_vertical_m", "dispersion_range_m",
                                  "dispersion_extreme_spread_mm", "dispersion_mean_radius_mm"))
    return {"robot": robot, "target": target}


def write_figures(path, data: dict, dpi: float = DPI) -> list:
    """Draw the plots of ``data`` (``figure_data``) and write them into the run directory ``path``
    (atomically, each file); their file names, sorted. Runs in ``figure_worker``'s process too."""
    figs = plots.robot_plots(**data["robot"])
    figs.update(plots.target_plot(*data["target"]))
    rundir = RunDir(path)
    try:
        for name, fig in figs.items():
            rundir.save_figure(name, fig, dpi=dpi)
    finally:
        plots.close(figs)
    return sorted(figs)


def _start(executor, fn, *args):
    """``executor.submit(fn, *args)``; None without an executor or if its worker died (killed from
    outside), when this process does the work instead."""
    try:
        return None if executor is None else executor.submit(fn, *args)
    except BrokenProcessPool:
        return None


def _finish(future):
    """``future``'s result; None without one or if its worker died before it was done."""
    try:
        return None if future is None else future.result()
    except BrokenProcessPool:
        return None


@contextmanager
def figure_worker():
    """An executor of one worker process that draws a simulation's plots (``save_simulation``'s
    ``figures``). Started before the run, it imports matplotlib (0.2-0.4 s) while this process
    simulates, and it draws (0.4 s) while this process writes history.csv (0.3 s): on two cores
    `designopt simulate` ends that much sooner. The worker dies with this process
    (designopt.engine.workers); a run that stops on an exception or an interrupt kills it. With one
    core it yields None (this process draws): a worker would only take turns with the run."""
    if default_workers(None) < 2:
        yield None
        return
    executor = ProcessExecutor(1)
    executor.submit(plots.import_pyplot)
    try:
        yield executor
    except BaseException:
        executor.kill()   # its plots are of a run that did not finish
        raise
    finally:
        executor.close()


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
