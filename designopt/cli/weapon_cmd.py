"""The `weapon` and `calibrate` commands: compute, then write the run directory."""
from __future__ import annotations

import time
from typing import Optional

import numpy as np

from designopt.api import calibrate
from designopt.cli.trace_cmd import run_trace_fit_command
from designopt.config import Config
from designopt.engine import interrupts
from designopt.io import plots, progress
from designopt.io.rundir import RunDir
from designopt.model import rigid_mount as rm
from designopt.model import weapon as wm
from designopt.simulation.weapon_run import (PAPER_MEASURED, PAPER_VALUES, WeaponModel, energy_balance, output_rows,
                                             time_history)
from designopt.version import __version__


def comparison_table(metrics: dict, reference: dict, title=("quantity", "computed", "paper", "rel. error"),
                     measured: Optional[dict] = None) -> list[str]:
    """Rows 'name  computed  reference  relative error' for the metrics that have a reference, then
    the measured value and the error against it where ``measured`` has one."""
    extra = "" if measured is None else f" {'measured':>14} {'rel. error':>10}"
    lines = [f"{title[0]:<18} {title[1]:>14} {title[2]:>14} {title[3]:>10}" + extra]
    for name, ref in reference.items():
        val = metrics[name]
        line = f"{name:<18} {val:>14.6g} {ref:>14.6g} {100 * (val - ref) / ref:>9.3f}%"
        if measured is not None and name in measured:
            line += f" {measured[name]:>14.6g} {100 * (val - measured[name]) / measured[name]:>9.3f}%"
        lines.append(line)
    return lines


#: report.md's weapon table: metric -> (label, scale to the engineering unit, unit)
WEAPON_REPORTED = {"p_max_Pa": ("peak space-mean bore pressure", 1e-6, "MPa"),
                   "v_muzzle_m_s": ("muzzle velocity", 1.0, "m/s"),
                   "t_cycle_s": ("firing cycle (ignition to the next ignition)", 1e3, "ms"),
                   "bolt_v_max_m_s": ("peak carrier velocity", 1.0, "m/s"),
                   "bolt_stroke_m": ("carrier stroke", 1e3, "mm")}
#: where the paper's measured values come from (PAPER_MEASURED)
MEASURED_SOURCE = {"p_max_Pa": "test barrel", "v_muzzle_m_s": "manufacturer", "t_cycle_s": "850 rounds/min",
                   "bolt_v_max_m_s": "high-speed camera", "bolt_stroke_m": "high-speed camera"}


def weapon_report_md(cfg: Config, args, summary: dict, figures: list) -> str:
    """report.md of a weapon run: the computed values beside the paper's model values (what the
    weapon was calibrated to) and its measured ones, each with the relative error, in engineering
    units; the recoil impulse against (q + beta omega) v0; the plots."""
    rows = ["| quantity | unit | computed | paper model | error | paper measured | error |",
            "|---|---|---:|---:|---:|---:|---:|"]
    for key, (label, scale, unit) in WEAPON_REPORTED.items():
        value, model, measured = summary[key], PAPER_VALUES[key], PAPER_MEASURED[key]
        rows.append(f"| {label} | {unit} | {value * scale:.4g} | {model * scale:.4g} | "
                    f"{100 * (value - model) / model:+.2f} % | {measured * scale:.4g} ({MEASURED_SOURCE[key]}) | "
                    f"{100 * (value - measured) / measured:+.2f} % |")
    rows.append(f"| firing rate | rounds/min | {summary['rate_rpm']:.4g} | 876 | "
                f"{100 * (summary['rate_rpm'] - 876) / 876:+.2f} % | 850 +- 100 | "
                f"{100 * (summary['rate_rpm'] - 850) / 850:+.2f} % |")
    impulse = momentum_of_shot(cfg.weapon, summary["v_muzzle_m_s"])
    return "\n".join([
        "# Weapon cycle", "",
        f"`designopt weapon {args.config}`: {summary['rounds']} round(s) on a rigid mount (the paper's test bench). "
        "The paper's model values are what the weapon's parameters were calibrated to; its measured values are "
        "the experiment's. SI values in summary.json and history.csv.", "", *rows, "",
        f"Recoil impulse of round 1 (F_sum in its momentum form): {summary['impulse_recoil_Ns']:.5g} N s, against "
        f"(q + beta omega) v0 = {impulse:.5g} N s; barrel impulse {summary['impulse_barrel_Ns']:.5g} N s.", "",
        *(line for name in figures for line in (f"![{name.removesuffix('.png')}]({name})", ""))])


def momentum_of_shot(weapon, v_muzzle_m_s: float) -> float:
    """(q + beta omega) v0 (N s): the projectile's and the powder gas's momentum at exit (the
    SAAMI gas-velocity factor beta, after_effect.gas_velocity_coefficient)."""
    ib = weapon.ballistics
    return (ib.projectile_mass_kg + weapon.after_effect.gas_velocity_coefficient * ib.charge_mass_kg) * v_muzzle_m_s


@interrupts.recorded
def run_weapon_command(cfg: Config, plain: dict, rundir: RunDir, args, say) -> dict:
    rounds = cfg.firing.rounds
    t0 = time.perf_counter()
    model = WeaponModel.build(cfg)
    traj = model.simulate(rounds)
    per_round = model.numeric_metrics(traj, rounds)
    wall = time.perf_counter() - t0
    sha = rundir.write_provenance(plain, args.config.read_text(), args.argv)
    summary = dict(per_round[0])   # the top-level metrics are round 1's; every round's below
    summary.update({
        "rounds": rounds,
        "per_round": per_round if rounds > 1 else None,
        "impulse_recoil_by_round_Ns": [r["impulse_recoil_Ns"] for r in per_round],
        "impulse_recoil_total_Ns": float(sum(r["impulse_recoil_Ns"] for r in per_round)),
        "energy_balance_residual": energy_balance(model, traj),
        "wall_time_s": wall,
        "config_sha256": sha,
        "designopt_version": __version__,
    })
    rows = output_rows(model, traj)   # the events before and after, the extrema, the contacts resolved
    header, table, sig = time_history(model, traj, rows)
    rundir.write_csv("history.csv", header, table)
    rundir.write_text("events.csv", rows.event_table(wm.EVENT_NAMES, wm.SPLIT_NAMES))
    # the plots draw the rows of history.csv, event rows included
    columns = {name: rows.x[i] for i, name in enumerate(rm.STATES)}
    columns.update({name: sig[i] for i, (name, _) in enumerate(rm.SIGNALS)})
    first_cycle_end = traj.phase_ends(model.mount.round_phases[-1])[0]
    bore_segments = [k for k, s in enumerate(traj.segments[:first_cycle_end + 1]) if s.phase in rm.BORE_PHASES]
    columns["t_bore_mask"] = np.isin(rows.phase_index, bore_segments)
    # the carrier's events: the shot exit starts its stroke, max travel ends it, battery ends its return
    events = [(s.t_start, "shot exit") for s in traj.segments if s.phase == "rearward"]
    events += [(s.t_start + s.duration, {"rearward": "max travel", "return": "battery"}[s.phase])
               for s in traj.segments if s.phase in ("rearward", "return")]
    figs = plots.weapon_plots(rows.t, columns, traj.event_times()[first_cycle_end], events=sorted(events),
                              measured=PAPER_MEASURED)
    for name, fig in figs.items():
        rundir.save_figure(name, fig, dpi=110)
    plots.close(figs)
    rundir.write_text("report.md", weapon_report_md(cfg, args, summary, sorted(figs)))
    rundir.write_json("summary.json", summary)
    say(f"designopt weapon: {rounds} round(s), {wall:.2f} s; run directory {rundir.path}",
        *comparison_table(summary, PAPER_VALUES, ("quantity", "computed", "paper model", "rel. error"),
                          measured=PAPER_MEASURED),
        f"{'rate_rpm':<18} {summary['rate_rpm']:>14.6g} {876.0:>14.6g} {100 * (summary['rate_rpm'] - 876) / 876:>9.3f}%",
        f"{'impulse_recoil_Ns':<18} {summary['impulse_recoil_Ns']:>14.6g}   (round 1; momentum form of F_sum, "
        f"(q + beta omega) v0 = {momentum_of_shot(cfg.weapon, summary['v_muzzle_m_s']):.6g} N s)"
        + (f"; {rounds} rounds: {summary['impulse_recoil_total_Ns']:.6g} N s" if rounds > 1 else ""),
        f"{'impulse_barrel_Ns':<18} {summary['impulse_barrel_Ns']:>14.6g}",
        f"history.csv: {len(rows.t)} rows ({rows.refined} added to resolve the contacts), "
        f"{sum(e.kind != 'extremum' for e in rows.events)} events and "
        f"{sum(e.kind == 'extremum' for e in rows.events)} located extrema (events.csv)")
    return summary


@interrupts.recorded
def run_calibrate_command(cfg: Config, plain: dict, rundir: RunDir, args, say) -> dict:
    if cfg.calibration.traces:   # the robot transient fitted to measured traces
        return run_trace_fit_command(cfg, plain, rundir, args, say)
    rundir.write_provenance(plain, args.config.read_text(), args.argv)
    # a progress line per IPOPT iteration on stderr and history.csv; IPOPT's own log in the run
    # directory, and on the terminal with -v
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
    try:
        result = calibrate(cfg, log_file=rundir.log_path("ipopt.log"), echo=verbose and not args.json,
                           progress=progress.command_sinks(rundir.path / "history.csv", quiet))
    except interrupts.RunInterrupted as err:
        raise interrupts.save_calibration_iterate(cfg, plain, rundir, err) from None
    return result.save(rundir, say=say)
