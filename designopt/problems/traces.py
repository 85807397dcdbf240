"""Fitting robot and ground parameters to measured time series (traces) by least squares.

The paper validates its model against the X and Z displacement of the robot tracked by a
high-speed camera (single shot, 0/0 deg, rigid mount: configs/paper_experiment_0deg.yaml).
A trace here is a CSV file of such measurements; ``fit_traces`` fits the parameters at
``calibration.parameters`` (config key paths under robot., ground. or weapon.) by IPOPT on the
Gauss-Newton Hessian (``least_squares.solve_least_squares``), with residuals

    r_i = (y_model(t_i; theta) - y_i) / sigma_c,

y the displacement of column c's quantity from the rest state at time t_i. y_model comes from
``HybridFunction`` with sample times: the states at the t_i are outputs of the event-driven
transient, so the Jacobian dy/dtheta is exact (it carries the shift of the event times and of the
rest state with theta). Standard errors: the Gauss-Newton covariance s^2 (J_r^T J_r)^-1, s^2 =
RSS / (n - p).

CSV format (one file a trace):

* UTF-8, comma-separated; lines starting with ``#`` are comments (say there where the data come
  from); the first other line is the header, every further line a sample.
* Header: ``name_unit`` (``time_s``, ``x_mm``) or ``name [unit]`` (``t [s]``, ``pitch [mrad]``).
  The first column is the time (``t`` or ``time``; s or ms), from the first ignition (the
  simulation's t = 0) after adding the trace's ``time_offset_s``; strictly increasing.
* Other columns: the displacement FROM THE REST STATE (what a camera measures) of a quantity
  (``QUANTITIES``): a robot coordinate (x, z, roll, pitch; y, yaw, recoil, bolt when the model has
  them free) in m, mm, um or rad, mrad, deg, or the muzzle's world position ``muzzle_x``,
  ``muzzle_y``, ``muzzle_z`` (a point tracked on the barrel) in m, mm, um.
* Every value a finite number; each time within [0, simulation.duration_s].
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from designopt.config import Config
from designopt.engine import interrupts
from designopt.engine.hybrid import HybridFunction
from designopt.problems.design import DesignModel
from designopt.problems.least_squares import check_free_parameters, gauss_newton_statistics, solve_least_squares
from designopt.problems.trace_files import _UNITS_OF, QUANTITIES, TIME_UNITS, Trace, load_traces
from designopt.problems.trace_result import TraceFitResult
from designopt.schema import ConfigError
from designopt.simulation.robot_run import build_coupled, build_robot_model, require_standing


def check_trace_calibration(cfg: Config, file: str = "config") -> list[Trace]:
    """Reject a trace fit `calibrate` cannot run, before anything is written (ConfigError)."""
    cal = cfg.calibration
    if cfg.robot is None:
        raise ConfigError(file, "robot", None, "a robot section (and ground)",
                          reason="missing required section; fitting calibration.traces needs robot: and ground:")
    if cal.targets:
        raise ConfigError(file, "calibration.targets", dict(cal.targets), "no targets with traces",
                          reason="give calibration.traces (robot transient) or calibration.targets (weapon metrics), "
                                 "not both")
    check_free_parameters(cfg, file, ("robot.", "ground.", "weapon."))
    require_standing(cfg, file)
    traces = load_traces(cfg, file)
    try:
        free = build_robot_model(cfg).coordinates
    except ValueError as err:
        raise ConfigError(file, "robot", None, "a robot that stands", reason=str(err)) from None
    for i, trace in enumerate(traces):
        for q in trace.columns:
            if not q.startswith("muzzle_") and q not in free:
                raise ConfigError(trace.file, f"column {q}", q, f"a free coordinate of this robot "
                                  f"({', '.join(free)}) or muzzle_x/y/z",
                                  reason=f"{q} is not a free coordinate of this model (calibration.traces[{i}])")
    return traces


@dataclass
class Measurements:
    """All traces' samples as one vector: column c of trace k at sample time index ``time_index``."""

    times_s: np.ndarray          # sorted unique sample times (s)
    values: np.ndarray           # (n,) measured, SI
    quantity: list               # (n,) quantity of each measurement
    time_index: np.ndarray       # (n,) index into times_s
    column: np.ndarray           # (n,) index into ``columns``
    columns: list                # (trace index, quantity) per column

    @classmethod
    def of(cls, traces: list[Trace]) -> "Measurements":
        times = np.unique(np.concatenate([tr.times_s for tr in traces]))
        values, quantity, index, column, columns = [], [], [], [], []
        for k, tr in enumerate(traces):
            where = np.searchsorted(times, tr.times_s)
            for q, v in tr.columns.items():
                column += [len(columns)] * v.size
                columns.append((k, q))
                values.append(v); quantity += [q] * v.size; index.append(where)
        return cls(times, np.concatenate(values), quantity, np.concatenate(index), np.array(column), columns)


def displacement_function(dm, meas: Measurements, rounds: int):
    """theta -> the model's displacement from rest of each measurement's quantity at its time
    (a ``HybridFunction`` with sample times: exact Jacobian). ``dm``: a DesignModel."""
    model = dm.model
    sig = model.signals["settle"]  # robot signals are the same expressions in every phase
    quantities = sorted(set(meas.quantity))

    def outputs(x_ends, x_peaks, t_events, p, traj, x_samples):
        x_rest = model.x0(p)
        out = ca.MX(len(meas.quantity), 1)
        for q in quantities:
            rows = [i for i, name in enumerate(meas.quantity) if name == q]
            cols = [int(meas.time_index[i]) for i in rows]
            if q in model.states:
                r = model.index(q)
                value = x_samples[r, cols].T - x_rest[r]
            else:
                r = model.signal_names.index(q)
                value = sig.map(len(cols))(x_samples[:, cols], p)[r, :].T - sig(x_rest, p)[r]
            out[rows] = value
        return out

    return HybridFunction("trace_displacements", model.system, model.x0, model.schedule(rounds), outputs,
                          len(meas.quantity), sample_times=meas.times_s)


def _noisy_objective_options(tol: float) -> dict:
    """IPOPT settings for a least-squares objective accurate only to the integration tolerance.

    IPOPT (monotone barrier) tests for convergence only after it has solved a barrier problem to
    kappa_eps mu = 10 mu: from calibration's mu_init = 1e-6 that is 1e-5, which the integration
    noise of the gradient (about 1e-4 here) does not allow, and its line searches then stall for
    dozens of simulations. mu_init = tol / 10 (IPOPT's own floor for mu) makes the barrier test
    as loose as tol; bound multipliers start at mu / slack (bounds are rarely active here). The
    absolute complementarity test (compl_inf_tol, default 1e-4) is in the objective's own units
    (RSS / 2, about n / 2 at the fit: 35 for 70 samples), where mu alone exceeds 1e-4 (measured:
    8e-4 at mu = 1e-6), so it is relaxed: the scaled test of tol still applies. An "acceptable"
    point (10 tol for 2 iterations) ends any remaining stall.
    """
    return {"mu_init": tol / 10, "bound_mult_init_method": "mu-based", "compl_inf_tol": 1.0,
            "acceptable_tol": 10 * tol, "acceptable_iter": 2}


def fit_traces(cfg: Config, cfg_file, *, log_file=None, echo: bool = True, progress=None) -> TraceFitResult:
    """Fit ``calibration.parameters`` to ``calibration.traces`` (module docstring).

    sigma per column: ``traces[k].sigma[q]`` where given; otherwise estimated: a first fit weighs
    the column by its measured RMS, then sigma_c = sqrt(RSS_c / n_c) of its residual there, and
    a second fit (from the first's result) uses it. ``log_file``: IPOPT's log (a second pass
    writes ``<stem>_pass2.log`` beside it); ``echo``: also to stdout; ``progress(pass)``: the sinks
    of that pass's iteration rows (``solve_least_squares``), each pass's rows in ``histories``.
    """
    traces = check_trace_calibration(cfg, str(cfg_file))
    cal = cfg.calibration
    meas = Measurements.of(traces)
    paths = [fp.path for fp in cal.parameters]
    lower = np.array([fp.lower for fp in cal.parameters])
    upper = np.array([fp.upper for fp in cal.parameters])
    dm = DesignModel.build(cfg, paths, metrics=False)
    F = displacement_function(dm, meas, cfg.firing.rounds)
    theta0 = dm.theta
    n_col = len(meas.columns)
    given = [cal.traces[k].sigma.get(q) for k, q in meas.columns]
    sigma = np.array([g if g is not None else max(float(np.sqrt(np.mean(meas.values[meas.column == c] ** 2))), 1e-300)
                      for c, g in enumerate(given)])
    model0 = np.asarray(F(theta0)).ravel()
    theta, passes, fits = theta0, 0, []
    try:
        for passes in (1, 2):
            logf = log_file if passes == 1 or log_file is None else Path(log_file).with_name(
                f"{Path(log_file).stem}_pass2.log")
            fit = solve_least_squares(F, theta, lower, upper, meas.values, 1.0 / sigma[meas.column],
                                      name="trace_fit", max_iter=cal.max_iter, tol=cal.tol, log_file=logf, echo=echo,
                                      ipopt_options=_noisy_objective_options(cal.tol), paths=paths,
                                      progress=progress(passes) if progress is not None else ())
            fits.append(fit)
            theta = fit.final
            if all(g is not None for g in given) or passes == 2:
                break
            d = np.asarray(F(theta)).ravel() - meas.values
            for c in range(n_col):
                if given[c] is None:
                    sigma[c] = max(float(np.sqrt(np.mean(d[meas.column == c] ** 2))), 1e-300)
        w = 1.0 / sigma[meas.column]
        model1 = np.asarray(F(theta)).ravel()
        stats = gauss_newton_statistics(F.jacobian_at(theta) * w[:, None], w * (model1 - meas.values))
    except (Exception, KeyboardInterrupt) as err:
        # interrupted: the last iterate of the pass IPOPT was in, else (between the passes, after
        # them) the design the last finished pass reached; the iterations of every pass
        interrupt = interrupts.as_interrupt(err)
        if interrupt is None:
            raise
        done = sum(f.iterations for f in fits)
        if isinstance(interrupt, interrupts.RunInterrupted):
            interrupt.iterations += done
            raise interrupt from None
        raise interrupts.RunInterrupted(interrupt.signum, theta, done, detail=interrupt.detail,
                                        summary=interrupt.summary) from None
    return TraceFitResult(
        paths=paths, lower=lower, upper=upper, initial=theta0, final=theta, status=fits[-1].status,
        success=all(f.success for f in fits), iterations=sum(f.iterations for f in fits),
        wall_time_s=sum(f.wall_time_s for f in fits), objective_initial=fits[0].objective_initial,
        objective=fits[-1].objective, traces=traces, measurements=meas, sigma=sigma.tolist(),
        sigma_source=["given" if g is not None else "estimated" for g in given], model_initial=model0,
        model_final=model1, statistics=stats, passes=passes, histories=[f.history for f in fits],
        design_model=dm, function=F, cfg=cfg, config_file=cfg_file)


def synthetic_trace_csv(cfg: Config, times_s, sigma: dict, *, seed: int, units: dict, note: str) -> str:
    """A SYNTHETIC trace (CSV text, module format): the config's transient sampled at ``times_s``,
    each quantity's displacement from rest plus Gaussian noise N(0, sigma[q]^2) (SI), seeded;
    written in ``units`` (quantity -> unit). ``note`` goes into the comment lines."""
    model = build_coupled(cfg)
    x0 = np.asarray(model.x0([])).ravel()
    traj = model.system.simulate(x0, [], model.schedule(cfg.firing.rounds))
    times_s = np.asarray(times_s, dtype=float)
    xs = model.system.states_at(traj, [], times_s)
    rng = np.random.default_rng(seed)
    cols, header = [times_s / TIME_UNITS["s"]], ["t [s]"]
    for q, s in sigma.items():
        if q in model.states:
            clean = xs[model.index(q)] - x0[model.index(q)]
        else:
            r = model.signal_names.index(q)
            sig = model.signals["settle"]
            clean = np.asarray(sig.map(times_s.size)(xs, [])).reshape(-1, times_s.size)[r] - float(sig(x0, [])[r])
        unit = units[q]
        cols.append((clean + rng.normal(0.0, s, times_s.size)) / _UNITS_OF[QUANTITIES[q]][unit])
        header.append(f"{q} [{unit}]")
    lines = [f"# SYNTHETIC DATA, not a measurement. {note}",
             f"# noise: Gaussian, seed {seed}, sigma (SI) " + ", ".join(f"{q} {s:g}" for q, s in sigma.items()),
             "# displacements from the rest state; time from the first ignition", ",".join(header)]
    lines += [",".join(f"{v:.10g}" for v in row) for row in np.column_stack(cols)]
    return "\n".join(lines) + "\n"
