"""Direct collocation of the robot with the weapon's motion prescribed (designopt.problems.collocation).

The case: one shot at 15 deg elevation and azimuth on an elastic mount, 0.08 s (the carrier is
back in battery at 64 ms). The design is the mount spring, bounded by a recoil-travel limit:
a softer mount lowers peak pitch and x and lengthens the recoil, so the optimum sits on the
limit (a vertex, set by a value, well inside the mount's stops).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from designopt.config import load_config
from designopt.problems import collocation as col
from designopt.schema import get_path, replace_path
from designopt.simulation.robot_run import simulate
from designopt.study_config import Design, DesignConstraints, DesignVariable

ROOT = Path(__file__).resolve().parents[1]
MOUNT, DAMPER = "robot.mount.stiffness_N_m", "robot.suspension.front.damping_N_s_m"
DURATION = 0.08
ALL_TERMS = {"pitch": 1.0, "x": 1.0, "pitch_rms": 1.0, "x_rms": 1.0, "muzzle": 1.0}


def _config(**design):
    cfg = load_config(ROOT / "configs" / "paper_single_15deg.yaml")[0]
    cfg = replace_path(cfg, "simulation.duration_s", DURATION)
    cfg = replace_path(cfg, "robot.mount.mode", "elastic")
    cfg = replace_path(cfg, MOUNT, 2.5e4)
    spec = dict(variables=(DesignVariable(path=MOUNT, lower=1e4, upper=5e4),), weights={"pitch": 1.0, "x": 1.0},
                constraints=DesignConstraints(recoil_travel_max_m=7.0e-3))
    spec.update(design)
    return replace_path(cfg, "design", Design(**spec))


@pytest.fixture(scope="module")
def baseline():
    """The reduced robot (design: the mount spring) and the full simulation it is taken from."""
    cfg = _config()
    theta = np.array([get_path(cfg, MOUNT)])
    return cfg, col.ReducedRobot(cfg, [MOUNT]), col.reference(cfg, [MOUNT], theta)


def _reduced_run(cfg, red, ref, theta, weights=ALL_TERMS):
    """The collocated reduced model at a fixed design, with ``ref``'s forcing: its states and metrics."""
    scale = ref.theta
    scales = col.Scales.of(red, ref)
    tr = col.Transcription(red, col.point_functions(red, scales, scale), scales, ref, cfg, scale=scale, lower=theta,
                           upper=theta, norm=col.full_metrics(red, ref, DURATION), weights=weights)
    solver = tr.nlp.solver(tr.objective, {"ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-9, "mu_init": 1e-6},
                                          "print_time": False})[0]
    z0 = tr.start()
    z0[tr.layout["s"]] = theta / scale
    sol = solver(x0=z0, lbx=tr.lbx, ubx=tr.ubx, lbg=tr.nlp.lbg, ubg=tr.nlp.ubg)
    assert solver.stats()["success"], solver.stats()["return_status"]
    th, q, qdot, q_rest = tr.decode(np.asarray(sol["x"]).ravel())
    return q, q_rest, col.point_metrics(red, ref, q, qdot, q_rest, th, DURATION)


@pytest.mark.slow
def test_the_carrier_force_is_internal_and_the_reduced_model_reproduces_the_full_one(baseline):
    """F_carrier does no work on the free rows. At the reference design the collocated reduced
    model (forcing re-integrated from the full simulation) follows the full trajectory: pitch and
    x within 1 % of their peaks anywhere on the run, every design metric within 2e-3."""
    cfg, red, ref = baseline
    assert red.carrier_force_on_free_rows(ref.q_rest, ref.theta) < 1e-12
    q, q_rest, reduced = _reduced_run(cfg, red, ref, ref.theta)
    rm = red.robot
    for dof in ("pitch", "x"):
        i = rm.index(dof)
        peak = np.max(np.abs(ref.q[i] - ref.q_rest[i]))
        error = np.max(np.abs((q[i] - q_rest[i]) - (ref.q[i] - ref.q_rest[i])))
        print(f"{dof}: largest trajectory error {error / peak:.2e} of its peak {peak:.4g}")
        assert error < 1e-2 * peak
    full = col.full_metrics(red, ref, DURATION)
    for name, value in full.items():
        print(f"{name}: reduced {reduced[name]:.6g}, full {value:.6g}")
        assert reduced[name] == pytest.approx(value, rel=2e-3), name


@pytest.mark.slow
def test_reduction_error_when_the_design_moves(baseline):
    """With the baseline's forcing, the reduced model predicts the full model at a moved design.
    Doubling the front dampers moves the carrier by micrometres: the error stays at the
    discretization's level (below 1e-3), and the change it predicts in the lowest wheel load
    matches the full model's to 10 %. The mount spring 1.2x moves the carrier by most of a
    millimetre, so the reduction is coarser there, though still within 1 %."""
    cfg, _, ref = baseline
    errors = {}
    for path, factor in ((DAMPER, 2.0), (MOUNT, 1.2)):
        theta0 = np.array([get_path(cfg, path)])
        red = col.ReducedRobot(cfg, [path])
        ref0 = dataclasses.replace(ref, theta=theta0)      # the same simulation, its design seen from `path`
        theta1 = factor * theta0
        _, _, reduced = _reduced_run(cfg, red, ref0, theta1)
        ref1 = col.reference(cfg, [path], theta1)
        full0, full1 = col.full_metrics(red, ref0, DURATION), col.full_metrics(red, ref1, DURATION)
        errors[path] = {k: abs(reduced[k] - full1[k]) / full1[k] for k in full1}
        carrier = np.max(np.abs(np.interp(ref0.times, ref1.times, ref1.q[red.bolt]) - ref0.q[red.bolt]))
        print(f"{path} x{factor}: carrier travel moved {1e3 * carrier:.3g} mm; relative errors "
              + ", ".join(f"{k} {v:.1e}" for k, v in errors[path].items()))
        if path == DAMPER:
            assert carrier < 1e-5
            assert max(errors[path].values()) < 1e-3
            change_full = full1["wheel_load_min_N"] - full0["wheel_load_min_N"]
            change_reduced = reduced["wheel_load_min_N"] - full0["wheel_load_min_N"]
            assert abs(change_full) > 10 * errors[path]["wheel_load_min_N"] * full1["wheel_load_min_N"]
            assert change_reduced == pytest.approx(change_full, rel=0.1)
        else:
            assert carrier > 1e-4
            assert max(errors[path].values()) < 1e-2
    assert max(errors[MOUNT].values()) > max(errors[DAMPER].values())


@pytest.mark.slow
def test_jacobian_and_hessian_are_the_exact_ones(baseline):
    """The block-assembled derivatives that IPOPT receives equal CasADi's AD of the NLP's
    constraints, with every kind of block present (coarse mesh, two design variables)."""
    cfg, _, ref = baseline
    cfg = _config(weights=dict(ALL_TERMS, suspension_travel=1.0),
                  constraints=DesignConstraints(recoil_travel_max_m=7.0e-3, suspension_travel_max_m=5e-3,
                                                static_sinkage_max_m=0.02))
    cfg = replace_path(cfg, "design.collocation.element_s", 0.02)
    cfg = replace_path(cfg, "design.collocation.shot_element_s", 2e-3)
    paths = [MOUNT, DAMPER]
    theta = np.array([get_path(cfg, p) for p in paths])
    red = col.ReducedRobot(cfg, paths)
    coarse = col.reference(cfg, paths, theta)
    norm = col.full_metrics(red, coarse, DURATION)
    scales = col.Scales.of(red, coarse)
    derivs = col.point_functions(red, scales, theta, travel=5e-3, sinkage_max=0.02)
    tr = col.Transcription(red, derivs, scales, coarse, cfg, scale=theta, lower=0.5 * theta, upper=2 * theta,
                           norm=norm, weights=dict(ALL_TERMS, suspension_travel=1.0))
    _, nlp, mine = tr.nlp.solver(tr.objective, {"ipopt": {"print_level": 0, "sb": "yes"}, "print_time": False})
    z0 = tr.start() * (1 + 1e-3 * np.random.default_rng(0).standard_normal(tr.n_z))
    lam = np.random.default_rng(1).standard_normal(tr.nlp.n_g)
    z, g = nlp["x"], nlp["g"]
    l = ca.MX.sym("lam", g.numel())
    J_ad = ca.Function("J", [z], [ca.jacobian(g, z)])(z0)
    H_ad = ca.Function("H", [z, l], [ca.triu(ca.hessian(ca.dot(l, g), z)[0])])(z0, lam)
    J, H = mine["jac_g"](z0, [])[1], mine["hess_lag"](z0, [], 1.0, lam)
    assert float(ca.mmax(ca.fabs(J - J_ad))) <= 1e-12 * float(ca.mmax(ca.fabs(J_ad)))
    assert float(ca.mmax(ca.fabs(H - H_ad))) <= 1e-9 * float(ca.mmax(ca.fabs(H_ad)))
    assert J.nnz() <= J_ad.nnz() and H.nnz() <= H_ad.nnz()


def test_natural_frequency_bounds_are_refused():
    cfg = _config(constraints=DesignConstraints(natural_frequency_min_Hz=2.0))
    with pytest.raises(ValueError, match="natural_frequency.*collocation"):
        col.solve_collocation(cfg, [MOUNT], theta0=np.array([2.5e4]), scale=np.array([2.5e4]),
                              lower=np.array([1e4]), upper=np.array([5e4]), norm={"pitch": 1.0, "x": 1.0},
                              weights={"pitch": 1.0, "x": 1.0})


@pytest.mark.slow
def test_collocation_optimum_is_the_shooting_optimum():
    """Both transcriptions end on the recoil limit at the same mount spring: the objectives (each
    design simulated by the full model) within 1 %, the designs within 1 % (a vertex optimum: the
    limit fixes the design, the flat objective does not have to), and the reduced model's metrics
    within 2e-3 of the full simulation at the final design. Integrated at rtol 1e-6 (atol 1e-7),
    not the default 1e-8, which cost ~15 % less CPU (89 s against 105 s, measured with the
    driven parts relative) and moved nothing that is asked. With them inertial (2026-12-21):
    shooting 22613.4 N/m, objective 0.996413; collocation 22613.5 N/m in 4 passes, 0.996406 by
    the full model (the fourth pass's step is below refresh_tol: a fixed point, though the full
    model's merit of it, within rtol's noise, was not lower). SPRAL without scaling
    (design.collocation.kkt_scaling: none): on this problem the collocation took 66 s against
    91 s with IPOPT's matching (both 3 passes, 2026-12-24, after a full-model violation within
    the feasibility tolerance stopped rejecting passes; 116 s and 4 passes before)."""
    from designopt.problems.solve import optimize
    cfg = replace_path(replace_path(_config(), "integration.rtol", 1e-6), "integration.atol", 1e-7)
    cfg = replace_path(cfg, "design.collocation.kkt_scaling", "none")
    shooting = optimize(cfg, echo=False)
    assert shooting.success, shooting.status
    # the collocation through optimize(), as `designopt optimize` runs it (design.transcription)
    res = optimize(replace_path(cfg, "design.transcription", "collocation"), echo=False)
    assert res.transcription == "collocation" and res.collocation is not None
    norm = shooting.normalization
    print(f"shooting: {shooting.final} in {shooting.iterations} iterations, {shooting.wall_time_s:.0f} s; "
          f"collocation: {res.final} in {res.collocation['passes']} passes ({res.iterations} iterations, "
          f"{res.collocation['n_variables']} variables), {res.wall_time_s:.0f} s")
    for h in res.collocation["history"]:
        print("  pass:", {k: (round(v, 6) if isinstance(v, float) else v) for k, v in h.items()})
    # optimize() re-evaluates the collocation design on the full model: the same yardstick
    assert res.objective_final == pytest.approx(shooting.objective_final, rel=1e-2)
    assert res.success, res.status
    metrics = simulate(replace_path(cfg, MOUNT, float(res.final[0]))).metrics
    w = shooting.weights   # relative: 0.5 and 0.5
    objective = w["pitch"] * metrics["pitch_max_rad"] / norm["pitch"] + w["x"] * metrics["x_max_m"] / norm["x"]
    print(f"objective: shooting {shooting.objective_final:.6f}, collocation {objective:.6f} (full model)")
    assert objective == pytest.approx(shooting.objective_final, rel=1e-2)
    assert res.final[0] == pytest.approx(shooting.final[0], rel=1e-2)
    assert metrics["recoil_max_m"] == pytest.approx(cfg.design.constraints.recoil_travel_max_m, rel=1e-3)
    for name, err in res.collocation["reduction_error"].items():
        print(f"  reduction error {name}: {err['relative']:.2e}")
        assert err["relative"] < 2e-3, name
