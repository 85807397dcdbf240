"""The robot under fire: the coupled model's physics, two integrators, and the CLI commands."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from designopt.config import load_config
from designopt.schema import replace_path
from designopt.simulation.robot_run import build_coupled, simulate

ROOT = Path(__file__).resolve().parents[1]
BURST = ROOT / "configs" / "paper_burst3_15deg.yaml"
SINGLE = ROOT / "configs" / "paper_single_15deg.yaml"
PEAKS = ("x_max_m", "z_max_m", "roll_max_rad", "pitch_max_rad", "bolt_stroke_m")


def _cfg(path, **overrides):
    cfg = load_config(path)[0]
    for key, value in overrides.items():
        cfg = replace_path(cfg, key.replace("__", "."), value)
    return cfg


@pytest.fixture(scope="module")
def burst_cvodes():
    # the burst ends at 0.204 s; 0.3 s keeps the first settling peaks
    return simulate(_cfg(BURST, simulation__duration_s=0.3))


def test_at_rest_without_firing_the_robot_stays_at_rest():
    """The static equilibrium (gravity, supports, return spring on the carrier) is a rest state."""
    cfg = _cfg(SINGLE, simulation__duration_s=1.0)
    model = build_coupled(cfg)
    x0 = np.asarray(model.x0([])).ravel()
    traj = model.system.simulate(x0, [], ["settle"])
    rm = model.robot
    v = traj.x[[model.index(f"{c}_dot") for c in rm.coordinates]]
    assert np.max(np.abs(v)) < 1e-9
    q = traj.x[[model.index(c) for c in rm.coordinates]]
    assert np.max(np.abs(q - model.q_rest[:, None])) < 1e-10


def _momentum_change_and_impulse(cfg):
    """(change of the total x momentum over the run, x impulse of the external forces) of a config."""
    model = build_coupled(cfg)
    rm = model.robot
    x0 = np.asarray(model.x0([])).ravel()
    traj = model.system.simulate(x0, [], model.schedule(1))
    momentum = ca.Function("p", [rm.q, rm.qdot], [rm.linear_momentum[0]])
    q_rows = [model.index(c) for c in rm.coordinates]
    v_rows = [model.index(f"{c}_dot") for c in rm.coordinates]
    end = traj.x_final
    dp = float(momentum(end[q_rows], end[v_rows])) - float(momentum(x0[q_rows], x0[v_rows]))
    assert end[model.index("impulse_ground_x")] == 0.0
    v0 = traj.x_ends()[model.index("projectile_velocity"), traj.phase_ends("bore_open")[0]]
    return dp, end[model.index("impulse_gas_x")] + end[model.index("impulse_ground_x")], v0


@pytest.mark.slow
@pytest.mark.interpreted   # its structure (no x spring) is the driven-parts test's: a build (6-21 s) for 1 s of runs
def test_momentum_balance_over_a_shot_without_horizontal_ground():
    """k_x = c_x = 0: the change of the total x momentum equals the x impulse of the gas force.

    The firing forces between gun and carrier (piston, spring, buffer, stops) are internal pairs;
    the gas force on the barrel is the only external force along X0 (gravity and the wheels'
    normal forces are vertical)."""
    cfg = _cfg(SINGLE, ground__k_x_N_m=0.0, ground__c_x_N_s_m=0.0, simulation__duration_s=0.08)
    assert cfg.weapon.mechanism.driven_parts_momentum == "inertial"     # the default
    dp, impulse, v0 = _momentum_change_and_impulse(cfg)
    assert dp == pytest.approx(impulse, rel=5e-3)
    # the closed cycle's gas momentum, along the bore at rest (issue 17's acceptance: 0.1 %)
    ib, beta = cfg.weapon.ballistics, cfg.weapon.after_effect.gas_velocity_coefficient
    aim = math.cos(math.radians(cfg.aim.elevation_deg)) * math.cos(math.radians(cfg.aim.azimuth_deg))
    assert -dp == pytest.approx((ib.projectile_mass_kg + beta * ib.charge_mass_kg) * v0 * aim, rel=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("rounds, duration_s", [(1, 0.08), (3, 0.25)])
def test_reported_recoil_impulse_is_the_momentum_the_robot_gains(rounds, duration_s):
    """k_x = c_x = 0 (issue 13's acceptance): the robot's x momentum after 1 and 3 rounds equals
    the reported impulse of F_sum (every round's, `simulate`'s quadrature) times cos(el) cos(az),
    within 0.5 %. Eq. 23 summed with the reduced-mass reaction reported 3.7 % more (6.270 against
    6.04 N s per round) than the momentum the robot takes."""
    cfg = _cfg(SINGLE, ground__k_x_N_m=0.0, ground__c_x_N_s_m=0.0, simulation__duration_s=duration_s,
               firing__rounds=rounds)
    run = simulate(cfg)
    model, rm = run.model, run.model.robot
    momentum = ca.Function("p", [rm.q, rm.qdot], [rm.linear_momentum[0]])
    q_rows = [model.index(c) for c in rm.coordinates]
    v_rows = [model.index(f"{c}_dot") for c in rm.coordinates]
    end, x0 = run.traj.x_final, run.traj.segments[0].x_start
    # F_sum is positive rearward, x forward: the robot gains -impulse along x
    dp = float(momentum(x0[q_rows], x0[v_rows])) - float(momentum(end[q_rows], end[v_rows]))
    per_round = run.metrics["impulse_F_sum_Ns"]
    assert len(per_round) == rounds and all(5.9 < i < 6.2 for i in per_round), per_round
    aim = math.cos(math.radians(cfg.aim.elevation_deg)) * math.cos(math.radians(cfg.aim.azimuth_deg))
    assert dp == pytest.approx(run.metrics["impulse_F_sum_run_Ns"] * aim, rel=5e-3)
    assert dp == pytest.approx(sum(per_round) * aim, rel=5e-3)


@pytest.mark.slow
@pytest.mark.interpreted   # the impulses' quadrature states: a structure of its own, one 0.08 s run (4 s
#                            interpreted against 21 s with its library's build, measured 2026-12-24)
def test_firing_forces_are_internal_except_the_gas_force():
    """A weaker return spring changes the carrier's motion but not the momentum balance:
    internal forces cannot move the system's momentum."""
    dp, impulse, _ = _momentum_change_and_impulse(
        _cfg(SINGLE, ground__k_x_N_m=0.0, ground__c_x_N_s_m=0.0, simulation__duration_s=0.08,
             weapon__mechanism__spring_preload_N=30.0))
    assert dp == pytest.approx(impulse, rel=5e-3)


@pytest.mark.slow
@pytest.mark.interpreted   # its structure (no x spring) is run by one other test, also interpreted: a build for 1 s
def test_momentum_balance_holds_during_the_stroke_with_the_driven_parts():
    """k_x = c_x = 0: at every instant of a shot, bodies' x momentum plus the driven parts'
    (m_i K_i times the carrier's velocity relative to the gun, while engaged) changes by the gas
    force's x impulse. The parts move with the robot in the inertial frame: a model that gave
    them only their relative energy (M(X) - m_5) V^2 / 2 (``relative``) misses ~0.4 N s of ~4 in
    mid-stroke."""
    from designopt.model import mechanism as mech_model
    cfg = _cfg(SINGLE, ground__k_x_N_m=0.0, ground__c_x_N_s_m=0.0, simulation__duration_s=0.08,
               weapon__mechanism__driven_parts_momentum="inertial")
    model = build_coupled(cfg)
    rm = model.robot
    x0 = np.asarray(model.x0([])).ravel()
    traj = model.system.simulate(x0, [], model.schedule(1))
    X = rm.q[rm.index("bolt")]
    v_gun = rm.gun_point_jacobian_at_carrier @ rm.qdot
    v_rel = ca.jacobian(rm.carrier_point, rm.q) @ rm.qdot - v_gun
    parts = mech_model.driven_momentum_ratio(X, cfg.weapon.mechanism) * v_rel[0]
    momentum = ca.Function("p", [rm.q, rm.qdot], [rm.linear_momentum[0], parts])
    q_rows = [model.index(c) for c in rm.coordinates]
    v_rows = [model.index(f"{c}_dot") for c in rm.coordinates]
    bodies, driven = (np.asarray(v).ravel() for v in momentum.map(traj.t.size)(traj.x[q_rows], traj.x[v_rows]))
    total = bodies + driven
    impulse = traj.x[model.index("impulse_gas_x")]
    assert np.max(np.abs(driven)) > 0.05 * np.max(np.abs(impulse))   # the parts carry real momentum
    np.testing.assert_allclose(total - total[0], impulse, atol=1e-3 * np.max(np.abs(impulse)))


@pytest.mark.parametrize("momentum", ["inertial", "relative"])
def test_with_the_robot_locked_the_carrier_row_is_the_rigid_mounts_blagonravov_equation(momentum):
    """Every robot coordinate held at rest (velocities and accelerations zero): the bolt row of
    the coupled Lagrange equations is the rigid mount's M(X) dV/dt + M'(X) V^2 / 2 = F
    (designopt.model.mechanism.blagonravov_acceleration), at carrier travels across every
    driven part's engagement window, with the driven parts in either frame: so the weapon's
    rigid-mount cycle, and its calibration, hold as they are. The inertial parts couple the
    carrier to the robot's rows (their momentum's cross term), the relative ones do not beyond
    the carrier's own mass."""
    from designopt.model import mechanism as mech_model
    from designopt.model.coupled import driven_parts_energy
    from designopt.simulation.robot_run import build_robot_model
    cfg = _cfg(SINGLE, weapon__mechanism__driven_parts_momentum=momentum)
    mech = cfg.weapon.mechanism
    rm = build_robot_model(cfg)
    F_carrier = ca.SX.sym("F_carrier")
    eom = rm.eom(rm.generalized_force(0, F_carrier), T_extra=driven_parts_energy(rm, mech))
    b = rm.index("bolt")
    # at rest but for the carrier: the bolt row less gravity (the bench's carrier equation has none)
    row = ca.Function("row", [rm.q, rm.qdot, F_carrier],
                      [eom.M[b, b], eom.C_times_qdot[b] + eom.damping[b], ca.jacobian(eom.Q[b], F_carrier),
                       eom.M[b, :]])
    X, V = ca.SX.sym("X"), ca.SX.sym("V")
    bench = ca.Function("bench", [X, V], [mech_model.reduced_mass(X, mech),
                                          0.5 * mech_model.reduced_mass_slope(X, mech) * V ** 2])
    q0 = np.zeros(rm.n)
    coupled_rows = []
    for travel in np.linspace(-1e-4, 0.11, 23):
        for speed in (-5.0, 0.7, 6.3):
            q, qdot = q0.copy(), np.zeros(rm.n)
            q[b], qdot[b] = travel, speed
            M_bb, bias, dQ_dF, M_row = (np.asarray(v, dtype=float).ravel() for v in row(q, qdot, 1.0))
            M_ref, bias_ref = (float(v) for v in bench(travel, speed))
            assert M_bb[0] == pytest.approx(M_ref, rel=1e-12), travel
            assert bias[0] == pytest.approx(bias_ref, rel=1e-9, abs=1e-12), (travel, speed)
            assert dQ_dF[0] == pytest.approx(1.0, rel=1e-12)
            coupled_rows.append(np.delete(M_row, b))
    # the robot rows' coupling to the carrier: the carrier alone (relative) or with the sliding parts
    ratio = np.array([float(mech_model.driven_momentum_ratio(t, mech)) for t in np.linspace(-1e-4, 0.11, 23)])
    coupling = np.array([np.max(np.abs(r)) for r in coupled_rows]).reshape(23, 3)[:, 0]
    if momentum == "inertial":
        assert np.ptp(coupling) > 0.5 * np.ptp(ratio) > 0.01   # follows the engaged parts' m K
    else:
        assert np.ptp(coupling) < 1e-12 * np.max(coupling)      # the carrier's mass only


@pytest.mark.slow
def test_idas_and_collocation_agree_with_cvodes_on_the_burst(burst_cvodes):
    """Acceptance: IDAS and collocation give the same peaks within 1 % for the paper burst. Each
    segment ends where the next begins in the time state too: the collocation search once carried
    states of failed Newton iterations through the front-stop impact, and the lock phase lasted
    3.37 ms of integration for 3 ms of time (roll 1.3 % off in round 3)."""
    for method in ("idas", "collocation"):
        other = simulate(_cfg(BURST, simulation__duration_s=0.3, integration__method=method))
        segments = other.traj.segments
        for seg, nxt in zip(segments[:-1], segments[1:]):
            assert nxt.t_start - seg.t_start == pytest.approx(seg.duration, rel=1e-9, abs=1e-12), (method, seg.phase)
        for name in PEAKS:
            assert other.metrics[name] == pytest.approx(burst_cvodes.metrics[name], rel=1e-2), (method, name)
        np.testing.assert_allclose(other.metrics["muzzle_elevation_error_rad"],
                                   burst_cvodes.metrics["muzzle_elevation_error_rad"], rtol=1e-2, atol=1e-6)


@pytest.mark.slow
def test_halving_tolerances_changes_peaks_by_less_than_half_a_percent(burst_cvodes):
    tight = simulate(_cfg(BURST, simulation__duration_s=0.3, integration__rtol=5e-9, integration__atol=5e-10))
    for name in PEAKS + ("wheel_load_min_N",):
        assert tight.metrics[name] == pytest.approx(burst_cvodes.metrics[name], rel=5e-3), name


@pytest.mark.slow
def test_burst_rounds_fire_at_return_to_battery(burst_cvodes):
    m = burst_cvodes.metrics
    assert m["rounds"] == 3 and len(m["muzzle_elevation_error_rad"]) == 3
    gaps = np.diff(m["shot_exit_times_s"])
    assert np.allclose(gaps, 0.0685, rtol=0.02)  # the calibrated cycle, now on the moving robot
    # the robot is still pitching when rounds 2 and 3 leave: they go elsewhere
    assert abs(m["muzzle_elevation_error_rad"][1]) > 5 * abs(m["muzzle_elevation_error_rad"][0])


def test_every_wheel_stays_loaded_and_peaks_are_physical(burst_cvodes):
    m = burst_cvodes.metrics
    assert m["wheel_load_min_N"] > 0
    assert 0 < m["x_max_m"] < 5e-3 and 0 < m["pitch_max_rad"] < 0.05
    assert m["bolt_stroke_m"] == pytest.approx(0.1127, rel=0.02)


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "designopt.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)


@pytest.mark.slow
def test_simulate_cli_writes_its_run_dir(tmp_path):
    out = tmp_path / "run"
    r = run_cli("simulate", SINGLE, "--json", "--out", out, "--set", "simulation.duration_s=0.2")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary == json.loads((out / "summary.json").read_text())
    for key in ("x_max_m", "z_max_m", "roll_max_rad", "pitch_max_rad", "recoil_max_m", "bolt_stroke_m",
                "wheel_load_min_N", "muzzle_elevation_error_rad", "muzzle_azimuth_error_rad", "settle_time_s",
                "rounds", "method", "config_sha256", "designopt_version"):
        assert key in summary, key
    header = (out / "history.csv").read_text().splitlines()[0].split(",")
    assert all("[" in h and h.endswith("]") for h in header)
    for name in ("front_left_load [N]", "pitch [rad]", "pitch_dot [rad/s]", "F_sum [N]", "rear_force [N]"):
        assert name in header, name
    for png in ("dofs.png", "wheel_loads.png", "force.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({png})" in (out / "report.md").read_text()
    # report.md: the peaks in engineering units, the same numbers as summary.json
    report = (out / "report.md").read_text()
    assert f"| peak pitch | {1e3 * summary['pitch_max_rad']:.4g} | mrad |" in report
    assert f"| least wheel load | {summary['wheel_load_min_N']:.4g} | N |" in report
    assert "recoil" not in report and "group at" not in report   # rigid mount, one round: no such rows
    # the run animates: a frame every 2 ms of its 0.2 s, into the run directory
    r = run_cli("animate", out, "--out", out / "animation.gif")   # (the default is .mp4 where ffmpeg is)
    assert r.returncode == 0 and "101 frames" in r.stdout, r.stderr
    from PIL import Image
    with Image.open(out / "animation.gif") as movie:
        assert movie.n_frames == 101


def test_simulate_rejects_a_weapon_only_config(tmp_path):
    r = run_cli("simulate", ROOT / "configs" / "bren2_ss109.yaml", "--out", tmp_path / "run")
    assert r.returncode == 2 and "robot" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_a_run_shorter_than_its_burst_says_so(tmp_path):
    """duration_s ends before the 3-round burst (about 0.2 s): the settle phase would start with
    its time guard already passed; the error says which setting to change, at once, no traceback."""
    r = run_cli("simulate", BURST, "--set", "simulation.duration_s=0.1", "--out", tmp_path / "run")
    assert r.returncode == 3, r.stderr
    assert "simulation.duration_s = 0.1 s" in r.stderr and "phase 'settle' starts at t = 0.2" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.slow
def test_check_prints_rest_state_and_sane_paper_baseline():
    """Acceptance: static sinkage < 20 mm, bounce and pitch modes in 1-40 Hz, every wheel loaded."""
    r = run_cli("check", ROOT / "configs" / "paper_experiment_0deg.yaml", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["sanity"]["static_sinkage_below_20mm"]
    assert report["sanity"]["bounce_and_pitch_modes_within_1_40Hz"]
    assert report["sanity"]["every_wheel_loaded_at_rest"]
    labels = {m["label"] for m in report["modes"]}
    assert {"z", "pitch", "roll", "x"} <= labels
    text = run_cli("check", ROOT / "configs" / "paper_experiment_0deg.yaml")
    assert "ground sinkage" in text.stdout and "Hz" in text.stdout


def test_check_rejects_a_robot_that_cannot_stand():
    # a front unit far too soft: beyond its travel at rest, or (with the hubs carved out of the
    # platform) no equilibrium the solver finds from its first guess
    r = run_cli("check", SINGLE, "--set", "robot.suspension.front.stiffness_N_m=7000")
    assert r.returncode == 2 and "cannot stand" in r.stderr and "Traceback" not in r.stderr
    assert "travel" in r.stderr or "no static equilibrium" in r.stderr, r.stderr


@pytest.mark.slow
@pytest.mark.interpreted
def test_lateral_and_yaw_dofs_are_a_config_change():
    """NOTES 9: y and yaw are locked in the paper; freeing them is a config switch, no rewrite.
    At 15 deg azimuth the firing force has a sideways component, so both move."""
    run = simulate(_cfg(SINGLE, robot__dofs__lateral=True, robot__dofs__yaw=True, simulation__duration_s=0.1))
    assert {"y", "yaw"} <= set(run.model.robot.coordinates)
    assert run.metrics["y_max_m"] > 1e-7 and run.metrics["yaw_max_rad"] > 1e-7
    assert run.metrics["wheel_load_min_N"] > 0


def test_a_config_of_one_structure_reuses_its_derived_equations(monkeypatch):
    """The coupled model's equations are derived once per structure in a process and bound to each
    config's numbers (robot_run.build_coupled): a config with other values (suspension, ground,
    weapon, aim) binds the cached structure and simulates exactly as with its equations derived
    anew, and differently from the first; a change of structure (an elastic mount, one DOF more)
    derives its own."""
    from designopt.model import coupled
    from designopt.schema import get_path
    from designopt.simulation import robot_run
    derived = []
    real = coupled.derive
    monkeypatch.setattr(coupled, "derive", lambda *a, **k: derived.append(1) or real(*a, **k))
    monkeypatch.setattr(robot_run, "_STRUCTURES", {})
    base = _cfg(SINGLE, simulation__duration_s=0.08)
    moved = base
    for path, factor in (("robot.suspension.front.stiffness_N_m", 1.5), ("ground.k_x_N_m", 0.7),
                         ("weapon.mechanism.spring_rate_N_m", 1.2)):
        moved = replace_path(moved, path, get_path(moved, path) * factor)
    moved = replace_path(moved, "aim.elevation_deg", 40.0)
    first = simulate(base)
    cached = simulate(moved)
    assert len(derived) == 1, "the second config's structure was derived again"
    robot_run._STRUCTURES.clear()
    fresh = simulate(moved)
    assert len(derived) == 2
    for name in PEAKS + ("wheel_load_min_N", "muzzle_error_rad"):
        assert cached.metrics[name] == pytest.approx(fresh.metrics[name], rel=1e-12, abs=1e-300), name
    assert abs(cached.metrics["pitch_max_rad"] / first.metrics["pitch_max_rad"] - 1) > 1e-2
    elastic = simulate(replace_path(moved, "robot.mount.mode", "elastic"))
    assert len(derived) == 3 and "recoil" in elastic.model.robot.coordinates


def test_a_symbolic_config_gets_a_robot_model_of_its_own_symbols():
    """robot_run.build_robot_model keeps a numeric config's model (`check` asks for it several
    times) but builds a config holding symbols (a design's, the collocation's reduced robot) from
    its own symbols: a kept model of other symbols with the same names would leave them free."""
    from designopt.simulation.robot_run import build_robot_model
    from designopt.symbolic import symbolic_config
    cfg = _cfg(SINGLE)
    assert build_robot_model(cfg) is build_robot_model(replace_path(cfg, "simulation.duration_s", 0.2))
    for _ in range(2):
        cfg_sym, p, _ = symbolic_config(cfg, ["robot.suspension.front.stiffness_N_m"], file="design")
        rm = build_robot_model(cfg_sym)
        ca.Function("potential", [rm.q, p], [rm.Pi])   # fails on a free symbol
