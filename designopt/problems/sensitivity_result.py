"""The result of a key-parameter ranking (``designopt.sensitivity``, `designopt sensitivity`):
exact local sensitivities d ln J / d ln p of every summary metric, and Sobol' indices when the
config asks for them, with ``summary()`` (what summary.json holds) and ``save(run_dir)``
(sensitivities.json and .csv, the tornado plot, summary.json, report.md)."""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from typing import Optional

import numpy as np

from designopt.config import Config
from designopt.io import plots
from designopt.io.reports import unit_of
from designopt.io.rundir import RunDir
from designopt.problems import sensitivity as sens
from designopt.problems.terms import metric_unit
from designopt.schema import to_plain
from designopt.units import engineering
from designopt.version import __version__

#: metrics drawn in the tornado plot (those the model has)
TORNADO = ("pitch_peak", "x_peak", "muzzle_peak", "wheel_load_min_N", "recoil_travel_m")
#: parameters per metric in the report's tables and the tornado plot
TOP = 12


def _local_json(local: sens.LocalSensitivity) -> dict:
    metrics = {}
    for name, m in local.metrics.items():
        metrics[name] = {"value": m["value"], "unit": metric_unit(name), "active": m["active"],
                         "gap_to_runner_up": m["gap"],
                         "ranking": [{"path": p, "elasticity": e} for p, e in local.ranking(name)],
                         "gradient": dict(zip(local.paths, m["gradient"].tolist())),
                         "elasticity": {p: (float(e) if np.isfinite(e) else None)
                                        for p, e in zip(local.paths, m["elasticity"])}}
    return {"parameters": [{"path": p, "value": float(v), "unit": unit_of(p),
                            "reference": float(r) if np.isfinite(r) else None}
                           for p, v, r in zip(local.paths, local.values, local.reference)],
            "unused": local.unused, "zero_left_out": local.zero, "metrics": metrics, "timing": local.timing}


def _sobol_json(res: sens.SobolResult, comparison: dict) -> dict:
    return {"N": res.N, "runs": res.runs, "failed_runs": res.failed, "confidence_level": res.confidence_level,
            "resamples": res.resamples, "wall_time_s": res.wall_time_s,
            "ranges": [{"path": p, "lower": float(lo), "upper": float(hi)}
                       for p, (lo, hi) in zip(res.names, res.bounds)],
            "outputs": {o: {"mean": res.mean[o], "std": res.std[o],
                            **{k: dict(zip(res.names, v.tolist())) for k, v in res.indices[o].items()}}
                        for o in res.outputs},
            "comparison": comparison}


def _csv_text(local: sens.LocalSensitivity) -> str:
    """sensitivities.csv: one row a parameter, d ln J / d ln p of each summary metric (empty: undefined)."""
    names = list(local.metrics)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["path", "unit", "value", "reference"] + [f"e_{n}" for n in names])
    for i, p in enumerate(local.paths):
        cells = [local.values[i], local.reference[i]] + [local.metrics[n]["elasticity"][i] for n in names]
        writer.writerow([p, unit_of(p)] + [repr(float(c)) if np.isfinite(c) else "" for c in cells])
    return buf.getvalue()


def _value_text(metric: str, value: float, digits: int = 4) -> str:
    """A summary metric in its engineering unit (sensitivities.json keeps SI)."""
    unit, factor = engineering(metric_unit(metric))
    return f"{factor * value:.{digits}g} {unit}"


def _report(cfg: Config, local: sens.LocalSensitivity, sobol_block) -> list[str]:
    t = local.timing
    lines = ["# Key-parameter ranking", "",
             f"Design point: the config's values; {cfg.firing.rounds} round(s), {cfg.simulation.duration_s:g} s, "
             f"{cfg.integration.method} rtol {cfg.integration.rtol:g}.", "",
             f"Local sensitivities e = d ln J / d ln p, exact (forward sensitivities through the transient, "
             f"{t['n_parameters']} parameters): simulation {t['simulation_s']:.2f} s, Jacobian {t['jacobian_s']:.2f} s "
             f"({t['jacobian_over_simulation']:.1f}x the simulation; the cost grows with the number of parameters, "
             "the adjoint through the weapon graph being unavailable).", "",
             "A peak is the larger of the extremes above and below rest; its derivative is the active one's "
             "(named, with the relative gap to the runner-up: a derivative is one-sided where it is ~0). "
             "A parameter of value 0 has no elasticity unless sensitivity.scales gives it a reference size.", "",
             "![tornado](tornado.png)", ""]
    params = {p: i for i, p in enumerate(local.paths)}
    for name, m in local.metrics.items():
        active = f"; active: {m['active']} (gap {m['gap']:.2g})" if m["active"] else ""
        lines += [f"## {name} = {_value_text(name, m['value'], 6)}{active}", "",
                  "| rank | parameter | value | d ln J / d ln p | dJ/dp |", "|---:|---|---:|---:|---:|"]
        ranked = local.ranking(name)
        if not ranked:
            lines.append("| - | (J = 0: no elasticity; see sensitivities.json for dJ/dp) | | | |")
        for k, (p, e) in enumerate(ranked[:TOP]):
            i = params[p]
            lines.append(f"| {k + 1} | {p} | {local.values[i]:.6g} {unit_of(p)} | {e:+.4g} | {m['gradient'][i]:.4g} |")
        lines.append("")
    lines += ["## Parameters not ranked", "",
              "Unused by this config's model (no expression depends on them): "
              + (", ".join(local.unused) or "none") + ".", ""]
    if local.zero:
        lines += ["At 0 and left out of the automatic list (no elasticity; sensitivity.scales gives them a reference "
                  "size): " + ", ".join(local.zero) + ".", ""]
    zero = [p for p, r in zip(local.paths, local.reference) if not np.isfinite(r)]
    if zero:
        lines += ["Value 0 and no sensitivity.scales entry (dJ/dp only, in sensitivities.json): "
                  + ", ".join(zero) + ".", ""]
    if sobol_block is not None:
        res, comparison = sobol_block
        lines += ["## Global indices (Sobol')", "",
                  f"SALib: Saltelli sampling (scrambled Sobol' sequence), N = {res.N}, {res.runs} model runs "
                  f"(N (D + 2), D = {len(res.names)}; {res.failed} failed) by `designopt simulate`, "
                  f"{res.wall_time_s:.1f} s; Saltelli (2010) first order, Jansen total order; "
                  f"{100 * res.confidence_level:g} % bootstrap intervals "
                  f"({res.resamples} resamples). Ranges (uniform, independent): "
                  + ", ".join(f"{p} [{lo:g}, {hi:g}]" for p, (lo, hi) in zip(res.names, res.bounds)) + ".", "",
                  "S_lin: the first-order index of the model linearized at the design point (exact gradient, "
                  "(g sigma)^2 shares); Spearman: rank correlation of S_lin with ST.", ""]
        for o in res.outputs:
            ind, c = res.indices[o], comparison[o]
            lines += [f"### {o} (mean {res.mean[o]:.4g}, std {res.std[o]:.3g})", "",
                      f"Spearman(S_lin, ST) = {c['spearman_linear_vs_ST']:.3f}", "",
                      "| parameter | S1 | ST | S_lin (local) |", "|---|---:|---:|---:|"]
            for i in np.argsort(-ind["ST"]):
                lines.append(f"| {res.names[i]} | {ind['S1'][i]:.3f} +- {ind['S1_conf'][i]:.3f} "
                             f"| {ind['ST'][i]:.3f} +- {ind['ST_conf'][i]:.3f} | {c['S_linear'][i]:.3f} |")
            lines.append("")
    return lines


@dataclass
class SensitivityResult:
    """``local``: the exact local sensitivities (designopt.problems.sensitivity.LocalSensitivity);
    ``sobol`` and ``comparison``: the Sobol' indices and their comparison with the linearized
    model's (None unless ``cfg.sensitivity.sobol``)."""

    cfg: Config
    local: sens.LocalSensitivity
    sobol: Optional[sens.SobolResult] = None
    comparison: Optional[dict] = None

    def ranking(self, metric: str) -> list:
        """[(parameter path, elasticity)] of ``metric``, the largest |e| first."""
        return self.local.ranking(metric)

    def tornado_metrics(self) -> list[str]:
        """The metrics the tornado plot draws: TORNADO's that this model has and that rank a parameter."""
        return [m for m in TORNADO if m in self.local.metrics and self.local.ranking(m)]

    def summary(self) -> dict:
        local = self.local
        return {
            "design_point": {p: float(v) for p, v in zip(local.paths, local.values)},
            "metrics": {n: {"value": m["value"], "active": m["active"], "gap_to_runner_up": m["gap"],
                            "top": [p for p, _ in local.ranking(n)[:5]]} for n, m in local.metrics.items()},
            "n_parameters": len(local.paths), "unused": local.unused, "zero_left_out": local.zero,
            "timing": local.timing,
            "sobol": None if self.sobol is None else _sobol_json(self.sobol, self.comparison),
            "config_sha256": None, "designopt_version": __version__}

    def save_local(self, rundir: RunDir) -> None:
        """The local ranking's files (sensitivities.json and .csv, tornado.png): written before the
        Sobol' runs begin, so that an interrupt there keeps them."""
        local = self.local
        rundir.write_json("sensitivities.json", _local_json(local))
        rundir.write_text("sensitivities.csv", _csv_text(local))
        shown = self.tornado_metrics()
        if shown:  # (every metric 0 or every parameter unused: nothing to draw)
            figs = plots.tornado_plot({m: local.ranking(m)[:TOP] for m in shown},
                                      {m: _value_text(m, local.metrics[m]["value"]) for m in shown})
            for name, fig in figs.items():
                rundir.save_figure(name, fig, dpi=110)
            plots.close(figs)

    def save(self, run_dir, *, say=lambda *_: None, force: bool = False, local_saved: bool = False) -> dict:
        """Write the run directory (a path, or a command's RunDir; ``local_saved``: the local files
        are there already); returns the summary."""
        rundir = RunDir.for_result(run_dir, to_plain(self.cfg), force=force)
        if not local_saved:
            self.save_local(rundir)
        summary = dict(self.summary(), config_sha256=rundir.config_sha256())
        rundir.write_json("summary.json", summary)
        block = None if self.sobol is None else (self.sobol, self.comparison)
        rundir.write_text("report.md", "\n".join(_report(self.cfg, self.local, block)))
        local = self.local
        lines = [f"designopt sensitivity: {len(local.paths)} parameters ({len(local.unused)} unused), Jacobian "
                 f"{local.timing['jacobian_s']:.1f} s; run directory {rundir.path}"]
        for n in self.tornado_metrics():
            lines.append(f"  {n}: " + ", ".join(f"{p} {e:+.3g}" for p, e in local.ranking(n)[:3]))
        for o, c in (self.comparison or {}).items():
            lines.append(f"  sobol {o}: Spearman(S_lin, ST) = {c['spearman_linear_vs_ST']:.3f}")
        say(*lines)
        return summary
