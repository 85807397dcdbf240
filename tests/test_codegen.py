"""integration.compile: the phases' integrator DAEs compiled to C give the interpreted results.

The compiled libraries are cached in pytest's cache directory (``.pytest_cache``), so only the
first run compiles (a few seconds for the weapon's five phases; the coupled model's about 20 s).
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from designopt.config import load_config
from designopt.schema import replace_path
from designopt.simulation.weapon_run import WeaponModel

ROOT = Path(__file__).resolve().parents[1]
PATHS = ["weapon.ballistics.burn_coefficient", "weapon.gas_system.discharge_coefficient",
         "weapon.mechanism.spring_preload_N"]
NAMES = ["p_max_Pa", "v_muzzle_m_s", "t_cycle_s", "bolt_v_max_m_s", "bolt_stroke_m"]


@pytest.fixture(scope="module")
def cache_dir():
    """The cache every test worker shares ($DESIGNOPT_CACHE or ~/.cache/designopt): the libraries
    built here serve the other modules' tests of the same structures (a cache of this module's own
    built the coupled and design models' twice in the suite, 41 s of gcc); the tests that need an
    empty or partial cache make one under tmp_path."""
    from designopt.engine import codegen
    cache = codegen._cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    return cache


@pytest.fixture(scope="module")
def cfg():
    return load_config(ROOT / "configs" / "bren2_ss109.yaml")[0]


@pytest.fixture(scope="module")
def interpreted(cfg):
    model = WeaponModel.build(cfg, PATHS)
    return model, model.numeric_metrics(model.simulate(1), 1)[0]


@pytest.fixture(scope="module")
def compiled(cfg, cache_dir):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DESIGNOPT_CACHE", str(cache_dir))
        model = WeaponModel.build(replace_path(cfg, "integration.compile", True), PATHS)
    return model, model.numeric_metrics(model.simulate(1), 1)[0]


@pytest.mark.slow
def test_every_phase_is_compiled(compiled):
    system = compiled[0].mount.system
    assert system.compile and set(system._compiled) == set(system.phases)
    assert all(f is not None for f in system._compiled.values()), system._compiled
    for name in system.phases:   # the integrators run on it
        for F in (system._end[name], system._search[name], *system._short[name]):
            assert F.get_function("dae").name() == system._compiled[name].name()
            assert F.get_function("dae").name().endswith("_compiled")


@pytest.mark.slow
def test_phases_with_one_right_hand_side_share_one_library(compiled):
    """The carrier's return and the lock time move the weapon alike: one library (named by the
    hash of the DAE it was generated from), not one per phase."""
    compiled_daes = compiled[0].mount.system._compiled
    assert compiled_daes["lock"].name() == compiled_daes["return"].name()
    assert len({f.name() for f in compiled_daes.values()}) < len(compiled_daes)


def test_compiled_cycle_metrics_match_the_interpreted_ones(interpreted, compiled):
    (_, m0), (_, m1) = interpreted, compiled
    assert m1.keys() == m0.keys()
    for name, value in m0.items():
        assert m1[name] == pytest.approx(value, rel=1e-6, abs=1e-300), name


def test_compiled_metric_jacobian_matches_the_interpreted_one(interpreted, compiled):
    """Forward sensitivities through CVODES with the compiled DAE's Jacobian and forward derivative."""
    (model0, _), (model1, _) = interpreted, compiled
    J0 = model0.metric_function(NAMES).jacobian_at(model0.theta)
    J1 = model1.metric_function(NAMES).jacobian_at(model1.theta)
    assert np.all(np.isfinite(J1)) and np.count_nonzero(J0) >= 11
    np.testing.assert_allclose(J1, J0, rtol=1e-5, atol=0)


@pytest.mark.slow
def test_a_warm_cache_does_not_compile(cfg, cache_dir, compiled, monkeypatch, tmp_path, capsys):
    """The second build finds every library in the cache: no compiler needed, no warning."""
    monkeypatch.setenv("DESIGNOPT_CACHE", str(cache_dir))
    monkeypatch.setenv("PATH", str(tmp_path))   # no gcc on the PATH
    model = WeaponModel.build(replace_path(cfg, "integration.compile", True), PATHS)
    assert all(f is not None for f in model.mount.system._compiled.values())
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("how", ["no compiler on the PATH", "compiler fails"])
def test_without_a_working_compiler_the_run_falls_back_with_a_warning(cfg, interpreted, how, monkeypatch,
                                                                     tmp_path, capsys):
    monkeypatch.setenv("DESIGNOPT_CACHE", str(tmp_path / "cache"))   # empty: every phase needs gcc
    if how == "no compiler on the PATH":
        monkeypatch.setenv("PATH", str(tmp_path))
    else:
        fake = tmp_path / "bin" / "gcc"
        fake.parent.mkdir()
        fake.write_text("#!/bin/sh\necho 'fake-gcc: internal compiler error' >&2\nexit 1\n")
        fake.chmod(0o755)
        monkeypatch.setenv("PATH", f"{fake.parent}:/usr/bin:/bin")
    model = WeaponModel.build(replace_path(cfg, "integration.compile", True))
    metrics = model.numeric_metrics(model.simulate(1), 1)[0]
    lines = capsys.readouterr().err.splitlines()
    if how == "compiler fails":   # the build's one line (what, how long: failed) first
        assert "compiling" in lines[0] and "failed" in lines[0], lines
        lines = lines[1:]
    assert len(lines) == 1 and "warning" in lines[0] and "interpreted" in lines[0], lines
    assert all(f is None for f in model.mount.system._compiled.values())
    assert metrics["v_muzzle_m_s"] == pytest.approx(interpreted[1]["v_muzzle_m_s"], rel=1e-6)
    cache = tmp_path / "cache"
    left = [f.name for f in cache.iterdir() if f.suffix != ".lock"] if cache.exists() else []
    assert not left, "no library or temporary file is left behind"


def test_casadi_work_stays_on_the_calling_thread_and_a_built_library_is_not_rebuilt(monkeypatch, tmp_path):
    """CasADi is not thread-safe: only gcc runs in the build's threads (code generation and
    casadi.external on the caller's thread; generated in threads, two concurrent builds died of a
    segmentation fault). A second call finds the libraries and generates nothing."""
    import threading

    import casadi as ca

    from designopt.engine import codegen
    threads = []

    def recording(name):
        real = getattr(codegen, name)

        def call(*args, **kwargs):
            threads.append((name, threading.current_thread()))
            return real(*args, **kwargs)
        monkeypatch.setattr(codegen, name, call)
    recording("_dae_source")
    recording("_load_dae")
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p", 2)
    todo = {f"dae_thread_test_{k}": (codegen._dae_function(f"dae_thread_test_{k}",
                                                           {"x": x, "p": p, "ode": ca.vertcat(x[1], -p[k] * x[0])}),
                                     tmp_path / f"dae_thread_test_{k}.so", None) for k in range(2)}
    assert codegen.build_libraries("gcc", todo, workers=2) == dict.fromkeys(todo)
    assert sorted(name for name, _ in threads) == ["_dae_source"] * 2
    assert all(t is threading.main_thread() for _, t in threads)
    f = codegen._load_dae("dae_thread_test_1", todo["dae_thread_test_1"][1])
    assert float(f(0, [1.0, 0.0], [], [0.0, 4.0], [])[0][1]) == pytest.approx(-4.0)
    threads.clear()
    assert codegen.build_libraries("gcc", todo, workers=2) == dict.fromkeys(todo)
    assert [name for name, _ in threads] == ["_load_dae"] * 2, "found, loaded, not generated again"


@pytest.mark.parametrize("method", ["idas", "collocation"])
def test_idas_and_collocation_run_on_the_compiled_dae_too(cfg, cache_dir, monkeypatch, method):
    """The same libraries (same DAE, same hash) serve IDAS and the collocation integrator (whose
    Newton iterations evaluate the library's DAE and Jacobian)."""
    monkeypatch.setenv("DESIGNOPT_CACHE", str(cache_dir))
    other = replace_path(cfg, "integration.method", method)
    runs = []
    for compile_ in (False, True):
        model = WeaponModel.build(replace_path(other, "integration.compile", compile_), PATHS)
        runs.append(model.numeric_metrics(model.simulate(1), 1)[0])
    assert all(f is not None for f in model.mount.system._compiled.values())
    for name, value in runs[0].items():
        assert runs[1][name] == pytest.approx(value, rel=1e-6, abs=1e-300), name


def _every_value_moved(cfg):
    """``cfg`` with every model parameter moved by 2 % (alternating sign, tied twins kept equal)
    and the aim turned: values a library built for ``cfg`` has never seen."""
    from designopt.schema import get_path
    from designopt.simulation.parameters import TIED, model_parameters
    for i, path in enumerate(model_parameters(cfg)):
        cfg = replace_path(cfg, path, get_path(cfg, path) * (1 + 0.02 * (-1) ** i))
    for key, twins in TIED.items():
        for twin in twins:
            cfg = replace_path(cfg, twin, get_path(cfg, key))
    return replace_path(replace_path(cfg, "aim.elevation_deg", 40.0), "aim.azimuth_deg", 10.0)


@pytest.fixture(scope="module")
def coupled_cache(cache_dir):
    """The coupled model's libraries, built into this module's cache."""
    from designopt.simulation.robot_run import simulate
    base = replace_path(load_config(ROOT / "configs" / "paper_single_15deg.yaml")[0], "simulation.duration_s", 0.08)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DESIGNOPT_CACHE", str(cache_dir))
        simulate(replace_path(base, "integration.compile", True))
    return base


@pytest.mark.slow
def test_one_library_serves_every_value_of_the_coupled_model(coupled_cache, cache_dir, monkeypatch, tmp_path,
                                                           capsys):
    """A config changed in every numeric model value and in its aim runs on the libraries built for
    another (no compiler on the PATH, no warning) and gives the interpreted run of the same
    value-independent right-hand side bit for bit (1e-12), and the interpreted model with its
    values built in to integration tolerance (the arithmetic differs by round-off, so the steps do)."""
    from designopt.model import coupled
    from designopt.simulation import robot_run
    from designopt.simulation.robot_run import IMPULSES, build_robot_model, model_values, robot_metrics
    moved = _every_value_moved(coupled_cache)
    monkeypatch.setenv("DESIGNOPT_CACHE", str(cache_dir))
    monkeypatch.setenv("PATH", str(tmp_path))   # no gcc on the PATH
    capsys.readouterr()
    compiled = robot_run.simulate(replace_path(moved, "integration.compile", True))
    assert compiled.model.system.values is not None
    assert all(f is not None for f in compiled.model.system._compiled.values())
    assert capsys.readouterr().err == ""

    def interpreted(values):
        model = coupled.build(build_robot_model(moved), moved.weapon, compiled.model.p,
                              duration_s=moved.simulation.duration_s, impulses=IMPULSES, values=values)
        traj = model.system.simulate(np.asarray(model.x0([])).ravel(), [], model.schedule(1))
        return robot_metrics(model, traj, coupled.signals_along(model, traj, []), moved)

    same_rhs, baked = interpreted(model_values(moved)), interpreted(None)
    checked = 0
    for name, value in baked.items():   # every number and list of numbers (the muzzle errors by round)
        if isinstance(value, (float, list)) and np.size(value) and np.all(np.isreal(value)) and np.any(value):
            got = np.asarray(compiled.metrics[name], dtype=float)
            np.testing.assert_allclose(got, np.asarray(same_rhs[name], dtype=float), rtol=1e-12, atol=0, err_msg=name)
            np.testing.assert_allclose(got, np.asarray(value, dtype=float), rtol=1e-6, atol=0, err_msg=name)
            checked += 1
    assert checked >= 15 and baked["pitch_max_rad"] > 0


@pytest.mark.slow
def test_rates_at_many_states_come_from_the_library_and_equal_the_interpreted_ones(coupled_cache, cache_dir,
                                                                                   monkeypatch):
    """Output rows and grid states evaluate a phase's right-hand side at thousands of states: on the
    compiled library (HybridSystem._rhs_fn), equal to the interpreted right-hand side at every state
    the run visits in that phase to round-off (1e-12 of each state's largest rate there)."""
    from designopt.simulation.robot_run import simulate
    monkeypatch.setenv("DESIGNOPT_CACHE", str(cache_dir))
    run = simulate(replace_path(coupled_cache, "integration.compile", True))
    system, traj = run.model.system, run.traj
    for k, seg in enumerate(traj.segments):
        cols = np.nonzero(traj.phase_index == k)[0]
        fast = system._rhs_fn(seg.phase)
        assert fast.name().endswith("_compiled"), fast.name()
        got = np.asarray(fast.map(cols.size)(traj.x[:, cols], []))
        want = np.asarray(system.phases[seg.phase].rhs.map(cols.size)(traj.x[:, cols], []))
        size = np.abs(want).max(axis=1, keepdims=True)   # each state's largest rate in the segment
        assert np.all(np.abs(got - want) <= 1e-12 * size), seg.phase


@pytest.mark.slow
def test_signals_along_a_run_come_from_a_library_of_their_own_and_equal_the_interpreted_ones(
        coupled_cache, cache_dir, monkeypatch, tmp_path, capsys):
    """history.csv's signals (wheel loads, forces, pressures: one column per row) are evaluated by
    a compiled library of the structure's signal function, built with the DAE's (the module's
    fixture built it) and found again without a compiler: equal, row by row, to the SX signals
    bound to the run's values, to 1e-12 of each signal's largest value over the run. A single run
    (compile auto) that finds the DAE libraries cached but not the signals' (a cache an optimize
    filled) builds the signals'."""
    from designopt.model import coupled
    from designopt.simulation.robot_run import history, output_rows, simulate
    monkeypatch.setenv("DESIGNOPT_CACHE", str(cache_dir))
    path = os.environ["PATH"]
    monkeypatch.setenv("PATH", str(tmp_path))   # no gcc: the library must be the cached one
    capsys.readouterr()
    run = simulate(replace_path(coupled_cache, "integration.compile", True))
    model = run.model
    fast = model.system.compiled_outputs(model.signals_values)
    assert fast is not None and fast.name().endswith("_compiled") and capsys.readouterr().err == ""
    rows = output_rows(run)
    got = coupled.signals_along(model, rows, [])
    want = np.zeros_like(got)
    for k, seg in enumerate(rows.segments):
        cols = np.nonzero(rows.phase_index == k)[0]
        want[:, cols] = np.asarray(model.signals[seg.phase].map(cols.size)(rows.x[:, cols], []))
    size = np.abs(want).max(axis=1, keepdims=True)
    assert np.count_nonzero(size) >= 20 and np.all(np.abs(got - want) <= 1e-12 * size)
    header, table = history(run, rows)
    column = [h.rsplit(" [", 1)[0] for h in header].index("F_sum")
    np.testing.assert_array_equal(table[:, column], got[model.signal_names.index("F_sum")])
    monkeypatch.setenv("PATH", path)   # a compiler at hand
    monkeypatch.delenv("DESIGNOPT_COMPILE", raising=False)
    daes_only = tmp_path / "daes_only"
    daes_only.mkdir()
    for lib in {f.name().removesuffix("_compiled") for f in run.model.system._compiled.values()}:
        shutil.copy(cache_dir / f"{lib}.so", daes_only / f"{lib}.so")   # this model's DAE libraries only
    monkeypatch.setenv("DESIGNOPT_CACHE", str(daes_only))
    capsys.readouterr()
    single = simulate(replace_path(coupled_cache, "integration.compile", "auto"))
    assert single.model.system.compiled_outputs(single.model.signals_values) is not None
    assert [f.name for f in daes_only.glob("out_*.so")] and "output signals" in capsys.readouterr().err


@pytest.mark.slow
def test_a_single_run_on_auto_takes_a_cached_library_and_builds_a_missing_one(coupled_cache, cache_dir, monkeypatch,
                                                                              tmp_path, capsys):
    """integration.compile auto in a single simulate: the libraries in the cache when there are (no
    compiler on the PATH is needed, nothing printed); an empty cache: the build is started, as by
    compile true (a library serves every later run of the structure). Here gcc fails at once: one
    line says what was compiled and that it failed, one warning that the run is interpreted, the
    metrics are the compiled run's to integration tolerance, and nothing is left in the cache."""
    from designopt.simulation import robot_run
    monkeypatch.delenv("DESIGNOPT_COMPILE", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    auto = replace_path(coupled_cache, "integration.compile", "auto")
    monkeypatch.setenv("DESIGNOPT_CACHE", str(cache_dir))
    capsys.readouterr()
    cached = robot_run.simulate(auto)
    assert cached.model.system.values is not None and all(f is not None for f in cached.model.system._compiled.values())
    assert capsys.readouterr().err == ""
    fake = tmp_path / "bin" / "gcc"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\necho 'fake-gcc: internal compiler error' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake.parent}:/usr/bin:/bin")
    monkeypatch.setenv("DESIGNOPT_CACHE", str(tmp_path / "empty"))
    fresh = robot_run.simulate(auto)
    assert all(f is None for f in fresh.model.system._compiled.values())
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and "compiling" in err[0] and "failed" in err[0], err
    assert "warning" in err[1] and "interpreted" in err[1], err
    assert not [f.name for f in (tmp_path / "empty").iterdir() if f.suffix != ".lock"]
    assert fresh.metrics["pitch_max_rad"] == pytest.approx(cached.metrics["pitch_max_rad"], rel=1e-6)


@pytest.mark.slow
def test_a_compiled_design_model_has_the_interpreted_value_and_jacobian(cache_dir, monkeypatch):
    """The design model's library (design variables as its differentiated parameters, every other
    value a constant input) gives the interpreted metrics and forward sensitivities to
    integration tolerance. For the Jacobian that is a few 1e-3 of a row's largest entry: every
    graph piece restarts CVODES's step sequence at its ends, and moving a peak by 1e-12 s (the
    peak refinement of b0c465b, each path against itself) moved rows by up to 1.3e-3 (x_below
    compiled, rear_compression_min_m interpreted; compiled against interpreted, 1.15e-3)."""
    from designopt.problems.design import DesignModel
    paths = ["robot.suspension.front.stiffness_N_m", "robot.mount.stiffness_N_m"]
    base = replace_path(load_config(ROOT / "configs" / "paper_single_15deg.yaml")[0], "simulation.duration_s", 0.08)
    base = replace_path(base, "robot.mount.mode", "elastic")
    monkeypatch.setenv("DESIGNOPT_CACHE", str(cache_dir))
    out = []
    for compile_ in (False, True):
        dm = DesignModel.build(replace_path(base, "integration.compile", compile_), paths)
        F = dm.metric_function(1)
        out.append((np.asarray(F(dm.theta)).ravel(), F.jacobian_at(dm.theta)))
    assert dm.model.system.values is not None and all(f is not None for f in dm.model.system._compiled.values())
    (v0, J0), (v1, J1) = out
    np.testing.assert_allclose(v1, v0, rtol=1e-5, atol=1e-12)
    scale = np.max(np.abs(J0), axis=1, keepdims=True)
    assert np.count_nonzero(scale) > 10
    assert np.all(np.abs(J1 - J0) <= 3e-3 * scale + 1e-300)


def test_compile_auto_is_decided_by_the_command_or_the_environment(monkeypatch):
    """integration.compile auto: compiled where the caller's library pays for its build (``many``:
    a design model, the robot's every run), not otherwise (the weapon alone); $DESIGNOPT_COMPILE
    (set to 1 by optimize, pareto, sensitivity and calibrate, to 0 by this suite) decides it
    everywhere; true and false stand."""
    from designopt.engine.hybrid import compiles
    monkeypatch.delenv("DESIGNOPT_COMPILE", raising=False)
    assert compiles("auto", many=True) is True and compiles("auto", many=False) is False
    for env, want in (("1", True), ("0", False)):
        monkeypatch.setenv("DESIGNOPT_COMPILE", env)
        assert compiles("auto", many=True) is want and compiles("auto", many=False) is want
        assert compiles(True, many=False) and not compiles(False, many=True)


@pytest.mark.slow
def test_the_implicit_jacobian_is_the_derivative_through_the_solve(cache_dir, monkeypatch):
    """The integrators' Jacobian of a design model's DAE with the accelerations differentiated
    implicitly (eq. 11: da = -M^-1 dr, ``PhaseIntegrators._implicit_jacobian``) equals CasADi's
    derivative through the symbolic solve (``codegen._blockwise_jacobian``), by the state and by
    the design parameters and the duration, at the end state of every segment of a run: to 1e-8
    of each row's largest entry (round-off: the two differ only in the order of operations)."""
    from designopt.engine.codegen import _blockwise_jacobian, _dae_function
    from designopt.problems.design import DesignModel
    paths = ["robot.suspension.front.stiffness_N_m", "robot.mount.stiffness_N_m"]
    base = replace_path(load_config(ROOT / "configs" / "paper_single_15deg.yaml")[0], "simulation.duration_s", 0.08)
    base = replace_path(replace_path(base, "robot.mount.mode", "elastic"), "integration.compile", True)
    monkeypatch.setenv("DESIGNOPT_CACHE", str(cache_dir))
    dm = DesignModel.build(base, paths)
    system = dm.model.system
    assert system.values is not None
    traj = system.simulate(np.asarray(dm.model.x0(dm.theta)).ravel(), dm.theta, dm.model.schedule(1))
    n_diff = system.n_p + 1
    checked = set()
    for k, seg in enumerate(traj.segments):
        ph = system.phases[seg.phase]
        fd = _dae_function("dae", system._scaled_dae(ph, values=True)[1])
        ins = fd.sx_in()
        implicit = system._implicit_jacobian(ph, fd, n_diff)
        through = _blockwise_jacobian(fd, ins, fd.call(ins), n_diff)
        x = traj.x[:, np.nonzero(traj.phase_index == k)[0][-1]] / system.x_scale
        pf = np.concatenate([dm.theta, [1e-3], system.values, ph.values_tail, system.x_scale])
        args = [0.0, x, np.zeros(0), pf, np.zeros(0)] + [np.zeros(fd.sparsity_out(i).shape) for i in range(fd.n_out())]
        got_all, want_all = implicit(*args), through(*args)
        for block in ("jac_ode_x", "jac_ode_p"):
            want = np.asarray(want_all[through.name_out().index(block)])
            got = np.asarray(got_all[implicit.name_out().index(block)])
            size = np.abs(want).max(axis=1, keepdims=True)
            assert np.count_nonzero(size) > 2 and np.all(np.abs(got - want) <= 1e-8 * size), (seg.phase, block)
        checked.add(seg.phase)
    assert checked >= {"bore_closed", "bore_open", "rearward", "return", "settle"}, checked
