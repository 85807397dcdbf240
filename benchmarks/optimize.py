"""designopt's design optimizer against scipy's SLSQP over solve_ivp, on the same design problem.

Run: python benchmarks/optimize.py [--config benchmarks/configs_optimize_small.yaml] [--budget S]
         [--eps E] [--method LSODA] [--fallback BDF] [--stall-factor F] [--repeats N] [--verbose]
         [--no-compiled]

Issue acceptance item: ``designopt optimize`` side by side, in one run, with what a user would do
without designopt, on the same model and the same objective:

  designopt: ``designopt.problems.optimize.optimize`` (IPOPT, single shooting through CVODES,
      exact derivatives: event times by the implicit-function theorem, peaks by the envelope
      theorem) interpreted (``integration.compile: false``); the same compiled, what the default
      (auto) does for a design (the DAE compiled to C once per model structure and cached; the
      build, about 20 s, is timed apart); and its ``collocation``
      transcription when designopt.problems.collocation exists;
  (a) scipy.optimize.minimize(method="SLSQP"), finite-difference gradients, each function value
      a scipy.integrate.solve_ivp run of the hybrid system (benchmarks/simulate.py's
      ``scipy_hybrid``) with the NumPy right-hand side of benchmarks/numpy_model.py, rebuilt at
      each design point from the config with the design values put in;
  (b) the same SLSQP, each function value the same solve_ivp loop calling the project's own
      CasADi Functions (rhs, its Jacobian, guards, transitions) of a numeric coupled model built
      at each design point by ``designopt.simulation.robot_run.build_coupled`` (``casadi_peer``).

The NLP is designopt's (designopt.problems.optimize.DesignProblem): variables s = theta / scale
(scale: the start value) within the bounds; objective sum_k w_k J_k / J_k(baseline) over the
configured weights, J_pitch = peak |pitch - pitch_rest| and J_x = peak |x - x_rest| over the run,
from the design's own rest state; constraint: every wheel's load >= design.wheel_load_margin_N
throughout the run (scaled by the baseline's mean static wheel load). SLSQP gets the peaks as
they are (a max over time: a user's objective); designopt takes them as epigraph variables.
The scipy peers measure a peak on the union of the solver's steps and a uniform grid of 1001
points (a minimum wheel load on the uniform grid), refined by a bounded scalar search on the
dense output around the grid's extreme (designopt locates each extremum by Newton's method on its rate). solve_ivp's
method: LSODA (the fastest in benchmarks/simulate.py), same rtol and per-state atol as designopt;
LSODA can stall (ever smaller steps: on the small config it does in bore_open at a point on
SLSQP's path, and over the NumPy right-hand side, its Jacobian by LSODA's own differences, on the
baseline itself), so each peer's method is chosen on the baseline first (``choose_method``: LSODA
unless it takes over ``--stall-factor`` times BDF's time there; untimed, as designopt's library
build), and a later simulation longer than ``--stall-factor`` times the baseline's is stopped and
redone with BDF (the time lost counted, the number reported). SLSQP stops by
``ftol = design.tol`` and ``maxiter = design.max_iter``; its objective and constraint share one
simulation per design point (cached), so a 2-point gradient costs n simulations.

Finite-difference step: SLSQP's default eps (1.5e-8) is far below the noise of an adaptive
integrator at rtol 1e-8 (a change of the step pattern moves the objective). Measured on the small
config at the start, forward differences of (a) against designopt's exact gradient are off by
~3e-2 at h = 1e-6, ~1e-2 at 1e-5, ~5e-4 at 1e-4 and ~5e-5 at 1e-3 (objective noise ~4e-8, the
truncation error still ~4e-5 at 1e-3): the default here is eps = 1e-3 on the scaled variables
(s ~ 1), ``--eps`` to change it.

Reported: wall time (the whole optimize call for designopt, model building included, and its
IPOPT time; everything for scipy, the baseline simulation included), objective, status,
simulations (scipy), the ratios scipy / designopt, the cost of designopt's full design gradient
over one simulation (``F.jacobian_at(theta)`` vs ``F(theta)``, F = DesignProblem(cfg).F, a new
theta each call, medians), and every optimum re-evaluated by ``designopt.simulation.robot_run.simulate``
(one yardstick for all: its objective from the peaks over its output samples, normalized by its
baseline). Aims stated in the issue: >= 30x less wall time than (a), >= 5x less than (b), at the
same or better objective, a gradient <= 3 simulations. No assertion is made on any time; whether
each aim is met is printed. ``--budget`` caps each scipy run (stopped, reported over budget with
the best feasible objective so far). A JSON record goes to results/benchmarks/optimize-<UTC>.json.
"""
from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize, minimize_scalar

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import numpy_model as NM  # noqa: E402
import simulate as S  # noqa: E402

from designopt.config import load_config  # noqa: E402
from designopt.engine.hybrid import HybridSystem  # noqa: E402
from designopt.problems.design import WHEEL_LOADS  # noqa: E402
from designopt.problems.optimize import DesignProblem  # noqa: E402
from designopt.problems.solve import optimize
from designopt.problems.terms import term_value
from designopt.schema import replace_path  # noqa: E402
from designopt.simulation import robot_run  # noqa: E402

#: objective terms the scipy peers compute (designopt's peak terms of the coordinates)
PEER_TERMS = ("pitch", "x")
#: relative objective difference read as "the same" (the yardstick's own sampling is ~1e-5)
SAME = 1e-4
AIMS = {"a": 30.0, "b": 5.0, "gradient": 3.0}


# ============================================================================== scipy peers

def with_design(cfg, paths, theta):
    for path, value in zip(paths, theta):
        cfg = replace_path(cfg, path, float(value))
    return cfg


def _refine(f, t, values, k, lo, hi):
    """max of f (a scalar function of time) near the grid maximum values[k] at t[k]."""
    a, b = t[max(k - 1, 0)], t[min(k + 1, t.size - 1)]
    best = values[k]
    if b > a:
        r = minimize_scalar(lambda s: -f(s), bounds=(max(a, lo), min(b, hi)), method="bounded",
                            options={"xatol": 1e-10 * max(hi, 1.0)})
        best = max(best, -float(r.fun))
    return best


def peer_metrics(run, states, q_rest, loads_many, loads_one):
    """Peaks of pitch and x from rest (above / below) and each wheel's minimum load over the run."""
    pieces = run["pieces"]
    lo, hi = pieces[0][0], pieces[-1][1]
    t = np.union1d(np.concatenate([p[2].ts for p in pieces]), np.linspace(lo, hi, 1001))
    t = t[(t >= lo) & (t <= hi)]
    xs = S.evaluate_pieces(pieces, t)
    at = lambda s: S.evaluate_pieces(pieces, np.array([s]))[:, 0]  # noqa: E731
    out = {}
    for d in PEER_TERMS:
        i = states.index(d)
        dev = xs[i] - q_rest[d]
        for side, sign in (("above", 1.0), ("below", -1.0)):
            k = int(np.argmax(sign * dev))
            out[f"{d}_{side}"] = _refine(lambda s, i=i, sign=sign: sign * (at(s)[i] - q_rest[d]), t, sign * dev, k, lo, hi)
        out[f"{d}_peak"] = max(out[f"{d}_above"], out[f"{d}_below"])
    t = np.linspace(lo, hi, 1001)  # the loads (costlier than states) on the uniform grid only
    loads = loads_many(S.evaluate_pieces(pieces, t))
    for j, w in enumerate(WHEEL_LOADS):
        k = int(np.argmin(loads[j]))
        out[f"{w}_min_N"] = -_refine(lambda s, j=j: -loads_one(at(s))[j], t, -loads[j], k, lo, hi)
    out["wheel_load_min_N"] = min(out[f"{w}_min_N"] for w in WHEEL_LOADS)
    return out


def numpy_model(cfg):
    return NM.CoupledNumpy(cfg, interval_s=cfg.firing.interval_s if cfg.firing.mode == "fixed_interval" else None)


def numpy_point(cfg):
    """(a): the NumPy model of cfg and what solve_ivp and the metrics need of it."""
    nm = numpy_model(cfg)
    x0 = nm.x0()
    q_rest = dict(zip(nm.coordinates, x0[nm.i_q:nm.i_q + nm.n]))
    peer = S.numpy_peer(nm)
    return dict(peer=peer, x0=x0, schedule=nm.schedule(cfg.firing.rounds), horizons=nm.max_duration,
                states=list(nm.states), q_rest=q_rest, use_jac=False,
                loads_many=lambda X: np.column_stack([nm.wheel_loads(X[:, c]) for c in range(X.shape[1])]),
                loads_one=nm.wheel_loads)


def casadi_point(cfg):
    """(b): designopt's numeric coupled model of cfg, its Functions called by solve_ivp."""
    model = robot_run.build_coupled(cfg)
    peer = S.casadi_peer(model)
    sig = model.signals["settle"]  # the robot signals are the same expressions in every phase
    rows = [model.signal_names.index(w) for w in WHEEL_LOADS]
    return dict(peer=peer, x0=np.asarray(model.x0([])).ravel(), schedule=model.schedule(cfg.firing.rounds),
                horizons={n: ph.max_duration_s for n, ph in model.system.phases.items()},
                states=list(model.states), q_rest=dict(zip(model.robot.coordinates, model.q_rest)), use_jac=True,
                loads_many=lambda X: np.asarray(sig.map(X.shape[1])(X, []))[rows],
                loads_one=lambda x: np.asarray(sig(x, [])).ravel()[rows])


class PeerProblem:
    """designopt's design NLP evaluated by one scipy peer: one simulation per design point (cached)."""

    def __init__(self, cfg, problem: DesignProblem, build_point, method, atol_vec, deadline, *, fallback="BDF",
                 stall_factor=10.0, say=None):
        self.say = say or (lambda *_: None)
        self.cfg, self.paths, self.scale = cfg, problem.paths, problem.scale
        self.weights = problem.weights
        self.margin = cfg.design.wheel_load_margin_N
        self.build_point, self.method, self.atol_vec, self.deadline = build_point, method, atol_vec, deadline
        self.rtol = cfg.integration.rtol
        self.cache, self.history = {}, []
        self.build_s = self.integrate_s = 0.0
        self.fallback, self.stall_factor, self.stall_s, self.fallbacks = fallback, stall_factor, None, 0
        self.stall_lost_s = 0.0
        base = self.metrics(np.ones(len(self.paths)))
        self.norm = {t: max(base[t + "_peak"], 1e-12) for t in self.weights}
        self.load_scale = base["rest_load_mean_N"]
        self.baseline = base

    def metrics(self, s):
        s = np.asarray(s, float)
        key = s.tobytes()
        if key in self.cache:
            return self.cache[key]
        if time.perf_counter() > self.deadline:
            raise S.OverBudget
        theta = s * self.scale
        self.say(f"    simulation {len(self.cache) + 1} at {', '.join(f'{v:.6g}' for v in theta)} ...")
        t0 = time.perf_counter()
        pt = self.build_point(with_design(self.cfg, self.paths, theta))
        t1 = time.perf_counter()
        self.build_s += t1 - t0
        try:
            run = self._simulate(pt)
            m = peer_metrics(run, pt["states"], pt["q_rest"], pt["loads_many"], pt["loads_one"])
        finally:
            self.integrate_s += time.perf_counter() - t1
        m["rest_load_mean_N"] = float(np.mean(pt["loads_one"](pt["x0"])))
        if self.stall_s is None:  # the baseline: later runs of the method stall past stall_factor times it
            self.stall_s = self.stall_factor * (time.perf_counter() - t1)
        self.cache[key] = m
        return m

    def _simulate(self, pt):
        """The method's run; one stalled (longer than stall_s) is stopped and redone by the fallback."""
        for method in (self.method, self.fallback):
            t1 = time.perf_counter()
            cap = self.deadline if (self.stall_s is None or method == self.fallback) else min(self.deadline,
                                                                                              t1 + self.stall_s)
            try:
                return S.scipy_hybrid(pt["peer"], pt["x0"], pt["schedule"], pt["horizons"], method, self.rtol,
                                      self.atol_vec, use_jac=pt["use_jac"], budget_s=cap - t1)
            except S.OverBudget:
                if time.perf_counter() >= self.deadline or method == self.fallback:
                    raise
                self.fallbacks += 1
                self.stall_lost_s += time.perf_counter() - t1
                self.say(f"      {method} stalled (> {self.stall_s:.1f} s): redone with {self.fallback}")
        raise AssertionError("unreachable")

    def objective(self, s):
        m = self.metrics(s)
        value = float(sum(w * term_value(m, t) / self.norm[t] for t, w in self.weights.items()))
        if "objective" not in m:  # first time at this point: its history entry
            m["objective"] = value
            self.history.append((np.asarray(s, float) * self.scale, value, self.feasible(s)))
            self.say(f"      objective {value:.8g}, min wheel load {m['wheel_load_min_N']:.2f} N")
        return value

    def constraints(self, s):
        m = self.metrics(s)
        return np.array([(m[f"{w}_min_N"] - self.margin) / self.load_scale for w in WHEEL_LOADS])

    def feasible(self, s):
        # designopt's rule (DesignProblem.feasible): violation <= 1e-4 of the mean static load
        return bool(np.all(self.constraints(s) >= -1e-4))


def choose_method(cfg, build_point, args, atol_vec):
    """(the solve_ivp method of a peer, what decided it): ``--method`` unless it stalls on the baseline,
    taking longer than ``--stall-factor`` times ``--fallback``'s run there, else the faster of the two;
    what a user does after one hang (LSODA with the NumPy right-hand side and its own difference
    Jacobian ran 120 s on the small problem's baseline without finishing, 423,800 right-hand sides;
    BDF took 2.5 s). Untimed setup, as designopt's library build is timed apart."""
    if args.method == args.fallback:
        return args.method, f"{args.method} (no fallback to compare)"
    pt = build_point(cfg)
    def run(method, budget_s):
        t0 = time.perf_counter()
        S.scipy_hybrid(pt["peer"], pt["x0"], pt["schedule"], pt["horizons"], method, cfg.integration.rtol, atol_vec,
                       use_jac=pt["use_jac"], budget_s=budget_s)
        return time.perf_counter() - t0
    t_fallback = run(args.fallback, args.budget)
    cap = args.stall_factor * t_fallback
    try:
        t_method = run(args.method, cap)
    except S.OverBudget:
        return args.fallback, (f"{args.method} stalled on the baseline (over {cap:.1f} s, {args.stall_factor:g} x "
                               f"{args.fallback}'s {t_fallback:.2f} s): {args.fallback} throughout")
    best = args.method if t_method <= t_fallback else args.fallback
    return best, f"baseline {args.method} {t_method:.2f} s, {args.fallback} {t_fallback:.2f} s: {best}"


def run_slsqp(label, cfg, problem, build_point, args, atol_vec):
    """One SLSQP run; returns a report dict (over budget / failed: the best feasible point so far)."""
    design = cfg.design
    try:
        method, why = choose_method(cfg, build_point, args, atol_vec)
    except Exception as err:  # noqa: BLE001 - OverBudget or a failure: the run below meets it again and reports it
        method, why = args.method, f"{args.method}: not compared on the baseline ({type(err).__name__})"
    print(f"  {label}: solve_ivp method {why}")
    t0 = time.perf_counter()
    deadline = t0 + args.budget
    pp, res, status = None, None, None
    try:
        pp = PeerProblem(cfg, problem, build_point, method, atol_vec, deadline, fallback=args.fallback,
                         stall_factor=args.stall_factor, say=print if args.verbose else None)
        bounds = list(zip(problem.lower / problem.scale, problem.upper / problem.scale))
        res = minimize(pp.objective, np.ones(len(problem.paths)), method="SLSQP", bounds=bounds,
                       constraints=[{"type": "ineq", "fun": pp.constraints}],
                       options={"maxiter": design.max_iter, "ftol": design.tol, "eps": args.eps})
        status = f"{'converged' if res.success else 'not converged'}: {res.message} ({res.nit} it)"
    except S.OverBudget:
        status = f"over budget ({args.budget:g} s)"
    except Exception as err:  # noqa: BLE001 - report and go on
        status = f"failed: {type(err).__name__}: {str(err).splitlines()[0][:80] if str(err) else ''}"
    wall = time.perf_counter() - t0
    out = dict(label=label, method=method, method_choice=why, wall_s=wall, status=status,
               over_budget=status.startswith("over budget"),
               success=bool(res is not None and res.success), simulations=len(pp.cache) if pp else 0,
               fallbacks=pp.fallbacks if pp else 0,
               build_s=pp.build_s if pp else None, integrate_s=pp.integrate_s if pp else None,
               iterations=int(res.nit) if res is not None else None, final=None, objective=None, feasible=None)
    if pp is None:
        return out
    if pp.fallbacks:
        out["status"] += (f"; {pp.fallbacks} {method} stall(s) redone by {args.fallback}, "
                          f"{pp.stall_lost_s:.0f} s lost")
    out["stall_lost_s"] = pp.stall_lost_s
    if res is not None:
        s = np.clip(res.x, problem.lower / problem.scale, problem.upper / problem.scale)
        if s.tobytes() in pp.cache:
            out.update(final=(s * problem.scale).tolist(), objective=pp.objective(s), feasible=pp.feasible(s))
    if out["final"] is None:  # stopped, or its last point was not evaluated: the best point seen
        seen = [h for h in pp.history if h[2]] or pp.history
        if seen:
            theta, obj, feas = min(seen, key=lambda h: h[1])
            out.update(final=np.asarray(theta).tolist(), objective=obj, feasible=feas, best_so_far=True)
    out["baseline_terms"] = {t: pp.baseline[t + "_peak"] for t in pp.weights}
    return out


# ============================================================================== designopt

@contextlib.contextmanager
def counting_simulations():
    """Count designopt's numeric hybrid simulations (HybridSystem.simulate calls) meanwhile."""
    count, original = [0], HybridSystem.simulate

    def counted(self, *args, **kwargs):
        count[0] += 1
        return original(self, *args, **kwargs)
    HybridSystem.simulate = counted
    try:
        yield count
    finally:
        HybridSystem.simulate = original


def run_designopt(label, cfg):
    t0 = time.perf_counter()
    try:
        with counting_simulations() as sims:
            r = optimize(cfg, echo=False)
    except Exception as err:  # noqa: BLE001
        return dict(label=label, wall_s=time.perf_counter() - t0, status=f"failed: {type(err).__name__}: {err}",
                    final=None, objective=None)
    wall = time.perf_counter() - t0
    return dict(label=label, wall_s=wall, solve_s=r.wall_time_s, status=r.status, success=r.success,
                iterations=r.iterations, final=np.asarray(r.final).tolist(), objective=r.objective_final,
                feasible=not r.violated, simulations=sims[0],
                baseline_terms={t: term_value(r.metrics_initial, t) for t in r.weights})


def collocation_available():
    try:
        from designopt.problems import collocation
    except Exception as err:  # noqa: BLE001 - any import failure: not available
        return False, f"{type(err).__name__}: {err}"
    return hasattr(collocation, "solve_collocation"), "designopt.problems.collocation has no solve_collocation"


def gradient_cost(problem: DesignProblem, repeats: int):
    """Median wall time of F(theta) and of F.jacobian_at(theta), a new theta at every call."""
    F = problem.F
    k = [0]

    def new_theta():
        k[0] += 1
        return np.clip(problem.theta0 * (1 + 0.003 * k[0]), problem.lower, problem.upper)

    F(new_theta())
    F.jacobian_at(new_theta())  # warm-up: the graph Functions of this event structure
    t_f, t_j = [], []
    for _ in range(repeats):
        th = new_theta()
        t0 = time.perf_counter()
        F(th)
        t_f.append(time.perf_counter() - t0)
        th = new_theta()
        t0 = time.perf_counter()
        F.jacobian_at(th)
        t_j.append(time.perf_counter() - t0)
    return statistics.median(t_f), statistics.median(t_j), t_f, t_j


# ============================================================================== yardstick

def yardstick(cfg, paths, weights, theta, norm=None):
    """designopt.simulation.robot_run.simulate at a design: its terms, objective (normalized by ``norm``)."""
    m = robot_run.simulate(with_design(cfg, paths, theta) if theta is not None else cfg).metrics
    terms = {"pitch": m["pitch_max_rad"], "x": m["x_max_m"]}
    norm = norm or terms
    total = sum(weights.values())   # relative weights, as designopt's objective (1 at the baseline)
    return dict(terms=terms, wheel_load_min_N=m["wheel_load_min_N"],
                objective=float(sum(w / total * terms[t] / norm[t] for t, w in weights.items()))), norm


# ============================================================================== main

def check_numpy_loads(cfg, model, traj, nm, n=6):
    """Worst relative difference of the NumPy wheel loads against designopt's signals on its trajectory."""
    sig = model.signals["settle"]
    rows = [model.signal_names.index(w) for w in WHEEL_LOADS]
    worst = 0.0
    for j in np.linspace(0, traj.t.size - 1, n).astype(int):
        ref = np.asarray(sig(traj.x[:, j], [])).ravel()[rows]
        worst = max(worst, float(np.max(np.abs(nm.wheel_loads(traj.x[:, j]) - ref) / np.maximum(np.abs(ref), 1e-9))))
    return worst


def fmt(v, spec):
    return "-" if v is None else format(v, spec)


def write_json(record):
    out_dir = ROOT / "results" / "benchmarks"
    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    path = out_dir / f"optimize-{stamp}.json"
    fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=".optimize-", suffix=".json.tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(record, f, indent=2, default=lambda o: o.tolist() if isinstance(o, np.ndarray) else str(o))
    os.replace(tmp, path)
    return path


def report_aims(rows, ratio_g):
    """Print whether each aim of the issue is met; rows[0] is the designopt run compared. The time
    ratios leave out the scipy runs' stalled LSODA attempts (scipy's time as if BDF had been
    chosen for those points from the start), the all-in ratio is printed beside."""
    print("\n== aims")
    d, aims = rows[0], {}
    for r in rows:
        if "key" not in r:
            continue
        key = r["key"]
        ratio = (r["wall_s"] - (r.get("stall_lost_s") or 0.0)) / d["wall_s"]
        bound = ">= " if r["over_budget"] else ""
        same = (d["check"] is not None and r["check"] is not None
                and d["check"]["objective"] <= r["check"]["objective"] * (1 + SAME))
        diff = (d["check"]["objective"] / r["check"]["objective"] - 1) if (d["check"] and r["check"]) else None
        if r["check"] is None:   # the peer reached no design point to compare with
            verdict = "undetermined (scipy has no objective: " + str(r["status"]) + ")"
        elif not same:
            verdict = "NOT met (designopt's objective worse)"
        elif ratio >= AIMS[key]:
            verdict = "met"
        elif r["over_budget"]:
            verdict = "undetermined (scipy stopped by the budget; the ratio is a lower bound below the aim)"
        else:
            verdict = "NOT met (time)"
        aims[key] = dict(ratio=ratio, ratio_with_stalls=r["wall_s"] / d["wall_s"], lower_bound=r["over_budget"],
                         same_or_better=same, relative_objective=diff, verdict=verdict)
        if ratio < 1:
            verdict += f"; designopt is {1 / ratio:.2f}x SLOWER"
        stalls = f", {r['wall_s'] / d['wall_s']:.2f} with its stalled attempts" if r.get("stall_lost_s") else ""
        compared = "-" if r["check"] is None else ("same or better" if same else "WORSE")
        print(f"designopt vs {r['label']}: wall time ratio scipy / designopt {bound}{ratio:.2f}{stalls} "
              f"(aim >= {AIMS[key]:g}); designopt's checked objective {compared} "
              f"({fmt(diff and 100 * diff, '+.3f')} % relative to scipy's): {verdict}")
    if ratio_g is not None:
        aims["gradient"] = dict(ratio=ratio_g, verdict="met" if ratio_g <= AIMS["gradient"] else "NOT met")
        print(f"gradient / simulation: {ratio_g:.2f} (aim <= {AIMS['gradient']:g}): {aims['gradient']['verdict']}")
    return aims


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(HERE / "configs_optimize_small.yaml"))
    ap.add_argument("--budget", type=float, default=1800.0, help="seconds allowed for each scipy SLSQP run")
    ap.add_argument("--eps", type=float, default=1e-3, help="SLSQP finite-difference step on the scaled variables")
    ap.add_argument("--method", default="LSODA", help="solve_ivp method (LSODA: the fastest in benchmarks/simulate.py)")
    ap.add_argument("--repeats", type=int, default=3, help="repeats of the gradient / simulation timing")
    ap.add_argument("--fallback", default="BDF", help="solve_ivp method redoing a simulation on which --method stalls")
    ap.add_argument("--stall-factor", type=float, default=10.0,
                    help="a simulation (and its peaks) longer than this times the baseline's is taken as stalled")
    ap.add_argument("--verbose", action="store_true", help="a line per scipy simulation (design point, objective)")
    ap.add_argument("--no-compiled", dest="compiled", action="store_false",
                    help="leave out the row of designopt with integration.compile: true")
    args = ap.parse_args()

    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    # every row on the model the NumPy peer transcribes (the driven parts relative to the gun)
    cfg, _ = load_config(args.config, NM.TRANSCRIBED)
    design = cfg.design
    paths = [v.path for v in design.variables]
    weights = {t: w for t, w in design.weights.items() if w > 0}
    print(f"config: {Path(args.config).name}: {cfg.firing.rounds} round(s), {cfg.simulation.duration_s} s, "
          f"mount {cfg.robot.mount.mode}; variables {', '.join(paths)}; weights {weights}; wheel load >= "
          f"{design.wheel_load_margin_N:g} N; max_iter {design.max_iter}, tol {design.tol:g}; "
          f"integration rtol {cfg.integration.rtol:g}, atol {cfg.integration.atol:g} (scaled states)")
    unsupported = set(weights) - set(PEER_TERMS)
    lim = design.constraints
    extra = [k for k in ("recoil_travel_max_m", "suspension_travel_max_m", "static_sinkage_max_m",
                         "natural_frequency_min_Hz", "natural_frequency_max_Hz") if getattr(lim, k) is not None]
    if unsupported or extra or any(v.initial is not None for v in design.variables) or design.multistart.starts > 1:
        sys.exit(f"the scipy peers implement the weights {PEER_TERMS}, the wheel-load constraint and a single start "
                 f"from the config's values only (got weights {sorted(weights)}, constraints {extra}, "
                 f"{design.multistart.starts} starts)")

    record = dict(config=str(args.config), eps=args.eps, method=args.method, budget_s=args.budget, rows=[])
    rows = record["rows"]

    # ---------------------------------------------------------------- designopt
    print("\n== designopt optimize (IPOPT, shooting, exact derivatives)")
    # interpreted explicitly: integration.compile's default (auto) compiles a design model
    rows.append(run_designopt("designopt (shooting)", replace_path(cfg, "integration.compile", False)))
    print(f"  {rows[-1]['status']}, objective {fmt(rows[-1]['objective'], '.6g')}, {rows[-1]['wall_s']:.1f} s")
    if args.compiled:
        # integration.compile: the DAE as C (gcc -Og), cached by its structure, not its values: built once,
        # whatever its values (every design point reuses it), timed apart
        cfg_c = replace_path(cfg, "integration.compile", True)
        t0 = time.perf_counter()
        DesignProblem(cfg_c)
        record["compile_s"] = time.perf_counter() - t0
        print(f"  building the compiled model (or loading it from the cache): {record['compile_s']:.1f} s, not counted below")
        rows.append(run_designopt("designopt (shooting, compiled)", cfg_c))
        print(f"  compiled: {rows[-1]['status']}, objective {fmt(rows[-1]['objective'], '.6g')}, {rows[-1]['wall_s']:.1f} s")
    ok, why = collocation_available()
    if ok:
        rows.append(run_designopt("designopt (collocation)", replace_path(cfg, "design.transcription", "collocation")))
        print(f"  collocation: {rows[-1]['status']}, objective {fmt(rows[-1]['objective'], '.6g')}, "
              f"{rows[-1]['wall_s']:.1f} s")
    else:
        print(f"collocation: not available ({why.splitlines()[0][:100]})")
        record["collocation"] = "not available"

    # the design problem's numbers, untimed setup: scale, bounds, gradient cost
    problem = DesignProblem(replace_path(cfg, "integration.compile", args.compiled))
    med_f, med_j, t_f, t_j = gradient_cost(problem, args.repeats)
    record["gradient"] = dict(simulation_s=t_f, gradient_s=t_j, ratio=med_j / med_f)
    print(f"design gradient F.jacobian_at(theta) {med_j:.3f} s vs F(theta) {med_f:.3f} s (medians of "
          f"{args.repeats}, a new theta each call; both include the simulation): ratio {med_j / med_f:.2f}")

    # ---------------------------------------------------------------- scipy peers
    # the peers' state vector: the coupled model without simulate's impulse quadratures
    base_model = S.build_designopt(cfg)
    base_traj = S.designopt_simulate(base_model, cfg.firing.rounds)
    atol_vec = cfg.integration.atol * base_model.system.x_scale
    nm0 = numpy_model(cfg)
    rows_np, worst_rhs = S.verify_numpy(base_model, nm0, base_traj, np.random.default_rng(20240601))
    worst_load = check_numpy_loads(cfg, base_model, base_traj, nm0)
    record["numpy_check"] = dict(rhs_worst_rel=worst_rhs, wheel_load_worst_rel=worst_load)
    print(f"\nNumPy peer vs designopt's CasADi (baseline): rhs worst relative difference {worst_rhs:.1e} "
          f"(4 random states per phase), wheel loads {worst_load:.1e}")
    print(f"== scipy SLSQP, finite differences (2-point, eps {args.eps:g} on s = theta / scale), solve_ivp "
          f"{args.method}, rtol {cfg.integration.rtol:g}, atol {cfg.integration.atol:g} x state scale; "
          f"budget {args.budget:g} s per run")
    for key, label, build in (("a", "(a) scipy SLSQP, NumPy rhs", numpy_point),
                              ("b", "(b) scipy SLSQP, CasADi Fns", casadi_point)):
        r = run_slsqp(label, cfg, problem, build, args, atol_vec)
        r["key"] = key
        rows.append(r)
        print(f"  {label}: {r['status']}, objective {fmt(r['objective'], '.6g')}, {r['simulations']} simulations, "
              f"{r['wall_s']:.1f} s (building the model per point {fmt(r['build_s'], '.1f')} s, solve_ivp and "
              f"peaks {fmt(r['integrate_s'], '.1f')} s)")

    # ---------------------------------------------------------------- one yardstick
    base, norm = yardstick(cfg, paths, weights, None)
    record["yardstick_baseline"] = base
    for r in rows:
        r["check"] = yardstick(cfg, paths, weights, r["final"], norm)[0] if r["final"] is not None else None
        if r.get("baseline_terms"):
            r["baseline_vs_yardstick"] = {t: r["baseline_terms"][t] / norm[t] - 1 for t in r["baseline_terms"]}

    # ---------------------------------------------------------------- table
    head = " / ".join(p.split(".")[-2] + "." + p.split(".")[-1] for p in paths)
    print(f"\n== results (objective 1 = the baseline design; 'checked': designopt simulate at the final design, "
          f"normalized by its baseline)\n   final design: {head}")
    print(f"{'run':<30} {'wall s':>8} {'it':>3} {'sims':>5} {'objective':>10} {'checked':>10} {'min load N':>10}  "
          f"{'final design':<22} status")
    for r in rows:
        c = r["check"]
        fin = "-" if r["final"] is None else " / ".join(f"{v:.5g}" for v in r["final"])
        print(f"{r['label']:<30} {r['wall_s']:8.1f} {fmt(r.get('iterations'), 'd'):>3} "
              f"{fmt(r.get('simulations'), 'd'):>5} "
              f"{fmt(r['objective'], '.6f'):>10} {fmt(c and c['objective'], '.6f'):>10} "
              f"{fmt(c and c['wheel_load_min_N'], '.1f'):>10}  {fin:<22} {r['status']}")
    d = rows[0]
    if d.get("solve_s") is not None:
        print(f"designopt wall time is the whole optimize() call (symbolic model, baseline, IPOPT); IPOPT alone "
              f"{d['solve_s']:.1f} s. designopt sims: its numeric passes (HybridSystem.simulate); each of its "
              f"Jacobians integrates the graph's sensitivities besides")

    # ---------------------------------------------------------------- aims
    record["aims"] = report_aims(rows, record["gradient"]["ratio"])
    compiled = next((r for r in rows if r["label"] == "designopt (shooting, compiled)"), None)
    if compiled is not None and compiled.get("check") is not None:
        print(f"-- the same aims for {compiled['label']} (its library built beforehand, {record['compile_s']:.0f} s):")
        record["aims_compiled"] = report_aims([compiled] + [r for r in rows if "key" in r], None)
    print(f"load average {os.getloadavg()[0]:.2f} at the end (2 cores shared: wall times are noisy)")
    print(f"written: {write_json(record).relative_to(ROOT)}")


if __name__ == "__main__":
    main()
