"""Robust design over uncertain ground: one NLP over every scenario of ``design.scenarios``.

A scenario is the design config with some key paths replaced (ground constants, soil, aim,
rounds, duration: ``Scenario.set``), re-validated as a whole config. Each scenario gets its own
DesignModel (its own rest state, event schedule and number of rounds) on the same design
variables, so the scenario problems are ``DesignProblem``s of their configs, and the robust NLP
composes their shooting NLPs on one shared vector s of scaled design variables:

    worst:  minimize    t
            subject to  J_s(s, tau_s) <= t                      every scenario s (epigraph of the max)
                        g_s(s, tau_s) within [lbg_s, ubg_s]     every scenario s: its peak epigraphs
                                                                and every constraint of the design
    mean:   minimize    (1/S) sum_s J_s(s, tau_s)               subject to the same g_s

J_s = sum_k w_k J_k,s / J_k,s(baseline): each term normalized by the baseline design's value IN
THAT SCENARIO (the scenario problem's own ``norm``), so a scenario's objective is 1 at the
baseline, and "worst" compares how much each case is improved or made worse relative to today's
design, not raw peaks of cases that differ by orders of magnitude. The Jacobian is exact (each
scenario's HybridFunction); the Hessian quasi-Newton, as in the nominal problem.

Not supported with scenarios (ConfigError in design_config.check_scenarios): the collocation transcription,
Pareto studies (``designopt pareto``).
"""
from __future__ import annotations

import functools
from typing import Optional

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.problems.design_config import check_case_config, check_design, scenario_config, without_scenarios
from designopt.problems.optimize import FEASIBLE_RTOL, DesignProblem
from designopt.problems.shooting import ShootingProblem
from designopt.problems.terms import SIMULATED_TERM, simulated_objective, simulated_violations, term_value
from designopt.schema import with_values
from designopt.simulation.robot_run import Simulations, simulate

#: a scenario whose objective is within this (relative) of the worst one sets the worst case
_SAME_WORST = 1e-3


class RobustDesignProblem(ShootingProblem):
    """The robust design NLP of a config with ``design.scenarios`` (see the module docstring),
    composed of each scenario's DesignProblem through its public ``nlp``, ``evaluate``,
    ``objective``, ``violations``, ``feasible`` and ``active_constraints``.

    ``evaluate`` gives the nominal case's metrics (the config's own ground: what `simulate` of
    the optimized config reproduces) with every scenario's under ``"scenarios"``; ``objective``
    is the worst or mean scenario objective. ``norm``: None, and each scenario measures its own
    baseline (and reference) for its normalization; or a parent process's ``worker_norm``, the
    nominal case's and every scenario's, and none is measured again.
    """

    def __init__(self, cfg: Config, norm: Optional[dict] = None):
        check_design(cfg, "config")
        self.cfg, self.mode = cfg, cfg.design.robust
        norm = norm or {"nominal": None, "scenarios": {}}
        self.simulations = Simulations()   # every scenario's reference run, which the report reuses
        self.scenarios = {sc.name: DesignProblem(scenario_config(cfg, i), norm["scenarios"].get(sc.name),
                                                 self.simulations)
                          for i, sc in enumerate(cfg.design.scenarios)}
        same = next((p for sc, p in zip(cfg.design.scenarios, self.scenarios.values()) if not sc.set), None)
        self.nominal = (same if same is not None
                        else DesignProblem(without_scenarios(cfg), norm["nominal"], self.simulations))
        nom = self.nominal
        for name, p in self.scenarios.items():  # one design vector for all: same variables, start and scale
            assert np.array_equal(p.theta0, nom.theta0) and np.array_equal(p.scale, nom.scale), name
        self.rounds, self.paths, self.theta0, self.scale = nom.rounds, nom.paths, nom.theta0, nom.scale
        self.lower, self.upper, self.weights, self.norm = nom.lower, nom.upper, nom.weights, nom.norm
        self.load_scale, self.reference = nom.load_scale, nom.reference

    @functools.cached_property
    def baseline(self) -> dict:
        """``evaluate`` at the configured start, of the scenarios' own baselines."""
        return self._combined(self.nominal.baseline, {name: p.baseline for name, p in self.scenarios.items()})

    @property
    def worker_norm(self) -> dict:
        """Every scenario's normalization and the nominal case's: what a worker process needs to
        rebuild this problem without measuring any baseline or reference (each costs a simulation
        per scenario): ``design_problem(cfg, problem.worker_norm)``."""
        return {"nominal": self.nominal.norm, "scenarios": {name: p.norm for name, p in self.scenarios.items()}}

    # ------------------------------------------------------------------ numbers

    def evaluate(self, theta) -> dict:
        return self._combined(self.nominal.evaluate(theta), {name: p.evaluate(theta) for name, p in self.scenarios.items()})

    def _combined(self, nominal: dict, scenarios: dict) -> dict:
        """The nominal case's metrics with every scenario's under "scenarios" and their objectives."""
        out = dict(nominal)
        out["scenarios"] = scenarios
        out["scenario_objectives"] = {name: p.objective(scenarios[name]) for name, p in self.scenarios.items()}
        return out

    def objective(self, metrics: dict) -> float:
        values = list(metrics["scenario_objectives"].values())
        return float(max(values) if self.mode == "worst" else np.mean(values))

    def worst_scenarios(self, metrics: dict) -> list[str]:
        """The scenarios whose objective is the largest (within 1e-3 relative)."""
        objectives = metrics["scenario_objectives"]
        worst = max(objectives.values())
        return [n for n, v in objectives.items() if v >= worst - _SAME_WORST * abs(worst)]

    def violations(self, metrics: dict) -> dict:
        return {f"{name}: {k}": v for name, p in self.scenarios.items()
                for k, v in p.violations(metrics["scenarios"][name]).items()}

    def feasible(self, metrics: dict, rtol: float = FEASIBLE_RTOL) -> bool:
        return all(p.feasible(metrics["scenarios"][name], rtol) for name, p in self.scenarios.items())

    def active_constraints(self, metrics: dict) -> list[str]:
        out = [f"{name}: {a}" for name, p in self.scenarios.items()
               for a in p.active_constraints(metrics["scenarios"][name])]
        if self.mode == "worst":
            out.insert(0, f"worst case set by scenario(s) {', '.join(self.worst_scenarios(metrics))}")
        return out

    # ------------------------------------------------------------------ the robust NLP

    def nlp(self, term_limits: dict):
        """Every scenario's shooting NLP (DesignProblem.nlp) on one shared s; its epigraph
        variables tau_s kept per scenario; the worst-case epigraph variable t last."""
        if term_limits:
            raise ValueError("term limits (epsilon-constraint studies) are not supported with design.scenarios")
        s = ca.MX.sym("s", len(self.paths))
        x, objectives, g, lbg, ubg, extra = [s], [], [], [], [], []
        self.constraint_groups, offset = {}, 0
        for name, p in self.scenarios.items():
            nlp, lb, ub, peak_terms = p.nlp({})
            tau = ca.MX.sym(f"tau_{name}", len(peak_terms))
            f_s, g_s = ca.Function(f"nlp_{name}", [nlp["x"]], [nlp["f"], nlp["g"]])(ca.vertcat(s, tau))
            x.append(tau); objectives.append(f_s); g.append(g_s); lbg.append(lb); ubg.append(ub)
            extra += [(name, t) for t in peak_terms]
            self.constraint_groups.update({f"{name}.{k}": rows + offset for k, rows in p.constraint_groups.items()})
            offset += lb.size
        if self.mode == "worst":
            t = ca.MX.sym("t")
            x.append(t); extra.append((None, "worst"))
            g.append(ca.vertcat(*objectives) - t)
            lbg.append(np.full(len(objectives), -np.inf)); ubg.append(np.zeros(len(objectives)))
            f = t
        else:
            f = sum(objectives) / len(objectives)
        return {"x": ca.vertcat(*x), "f": f, "g": ca.vertcat(*g)}, np.concatenate(lbg), np.concatenate(ubg), extra

    def epigraph_start(self, start: dict, peak_terms) -> np.ndarray:
        """Each scenario's epigraph variables at its own start values; t at the worst objective."""
        return np.array([self.objective(start) if name is None
                         else term_value(start["scenarios"][name], t) / self.scenarios[name].norm[t]
                         for name, t in peak_terms])

    def nlp_functions(self) -> tuple[ca.Function, int]:
        """(x -> [f, g] of the robust NLP, the number of design variables at the head of x):
        for checks of its exact derivatives."""
        nlp, *_ = self.nlp({})
        return ca.Function("robust_nlp", [nlp["x"]], [nlp["f"], nlp["g"]]), len(self.paths)

    def epigraph_multipliers(self) -> dict:
        """Scenario -> multiplier of its worst-case row J_s <= t at the last solve (worst mode).
        Stationarity in t (f = t) makes them sum to 1: the weights with which the scenarios that
        set the worst case enter the optimality condition; 0 for a scenario below it."""
        lam = self.last_solution["lam_g"][-len(self.scenarios):]
        return dict(zip(self.scenarios, lam.tolist()))


def compare_designs(cfg: Config, designs: dict, norms: dict, runs: Optional[dict] = None, sim=simulate) -> dict:
    """Every design (label -> theta) re-simulated by `simulate` in every scenario of ``cfg``
    (with ``runs`` given, each RobotRun is kept in it: scenario -> label -> run, for plots).

    ``norms``: scenario -> term -> the baseline design's value in that scenario (the robust
    NLP's normalization), so that a scenario's ``objective`` here is the NLP's J_s measured by
    `simulate`. Returns per scenario and design the weighted terms' metrics (SI, `simulate`'s
    names), the wheel-load minimum, the objective and constraint violations (> 0: violated);
    per design the worst and mean objective and the worst scenario. ``sim``: the ``simulate`` to
    use (a robot_run.Simulations shares the runs of a report).
    """
    weights = {t: w for t, w in cfg.design.weights.items() if w > 0}   # relative (simulated_objective)
    keys = sorted({SIMULATED_TERM[t] for t in weights} | {"wheel_load_min_N"})
    paths = [v.path for v in cfg.design.variables]
    table = {}
    for i, sc in enumerate(cfg.design.scenarios):
        base = scenario_config(cfg, i)
        table[sc.name] = {}
        for label, theta in designs.items():
            case = with_values(base, paths, theta)
            run = sim(case)
            if runs is not None:
                runs.setdefault(sc.name, {})[label] = run
            metrics = run.metrics
            table[sc.name][label] = {
                "metrics": {k: metrics[k] for k in keys},
                "objective": simulated_objective(metrics, weights, norms[sc.name]),
                "violations": simulated_violations(metrics, case)}
    summary = {}
    for label in designs:
        objectives = {name: row[label]["objective"] for name, row in table.items()}
        worst = max(objectives, key=objectives.get)
        summary[label] = {"worst": objectives[worst], "worst_scenario": worst,
                          "mean": float(np.mean(list(objectives.values()))),
                          "violated": {f"{name}: {k}": v for name, row in table.items()
                                       for k, v in row[label]["violations"].items() if v > 0}}
    return {"by_scenario": table, "by_design": summary}


#: the `simulate` metrics a check case reports for each design (design.checks)
CHECK_METRICS = ("pitch_max_rad", "x_max_m", "wheel_load_min_N", "mount_travel_max_m", "suspension_travel_max_m")


def check_cases(cfg: Config, designs: dict, sim=simulate) -> dict:
    """design.checks: each design (label -> its config) re-simulated by `simulate` in every check
    case: check -> label -> the CHECK_METRICS, the largest muzzle error, the stop contacts and (for
    a design with the study's design section) the constraints it violates there (``sim``: as
    compare_designs')."""
    out = {}
    for i, check in enumerate(cfg.design.checks):
        out[check.name] = {}
        for label, design_cfg in designs.items():
            case = check_case_config(cfg, design_cfg, i)
            m = sim(case).metrics
            row = {k: m[k] for k in CHECK_METRICS if k in m}
            row["muzzle_error_max_rad"] = max(m["muzzle_error_rad"])
            row["stop_contacts"] = m["stop_contacts"]
            if case.design is not None:
                row["violations"] = {k: v for k, v in simulated_violations(m, case).items() if v > 0}
            out[check.name][label] = row
    return out


def scenario_norms(metrics_initial: dict, weights) -> dict:
    """Scenario -> term -> normalization, from RobustDesignProblem.evaluate at the baseline (as
    each scenario's DesignProblem.norm)."""
    return {name: {t: max(term_value(m, t), 1e-12) for t in weights}
            for name, m in metrics_initial["scenarios"].items()}
