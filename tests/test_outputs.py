"""Outputs that keep the events (issue 17, item 3): history.csv holds every event as the states just
before and after it and every located extremum, its rows resolve the contact pulses, and the
impulses are the integrator's quadratures.

The references are the integrator's own: the quadrature states of F_sum (eq. 23) and of the gas
force on the barrel, a front-stop peak (F_RPP, eq. 33 as a compliant contact, NOTES 6) located by
the hybrid system's extremum search or found by a dense re-integration of the impact, and the event
times of the trajectory. The weapon (rigid mount, in-process, ~2 s) is the fast tier; the robot
(``simulate``, ~10 s) and the command line are slow.
"""
from __future__ import annotations

import csv
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from designopt.config import load_config
from designopt.engine.hybrid import HybridSystem, Peak
from designopt.model import rigid_mount as rm
from designopt.schema import replace_path

ROOT = Path(__file__).resolve().parents[1]
WEAPON = ROOT / "configs" / "bren2_ss109.yaml"
SINGLE = ROOT / "configs" / "paper_single_15deg.yaml"
#: the single shot ends its cycle (the next ignition) at 0.068 s; 0.08 s keeps it closed
DURATION_S = 0.08


def columns(header, table) -> dict:
    """history.csv's columns by name without the unit."""
    return {h.rsplit(" [", 1)[0]: np.asarray(table)[:, i] for i, h in enumerate(header)}


def dense_peak(system: HybridSystem, phase: str, x_start, window_s: float, value: ca.Function, n: int = 20_000):
    """The largest value(x, p) (p empty) over the first ``window_s`` of ``phase`` from ``x_start``: a
    re-integration on n equal output times, 100x tighter tolerances than the run's."""
    ph = system.phases[phase]
    xs, T = ca.SX.sym("x", system.n_x), ca.SX.sym("T")
    scale = ca.DM(system.x_scale)
    dae = {"x": xs, "p": T, "ode": T * ph.rhs(xs * scale, ca.DM.zeros(0, 1)) / scale}
    F = ca.integrator("dense_reference", "cvodes", dae, 0.0, list(np.linspace(0, 1, n + 1)[1:]),
                      {"reltol": system.rtol / 100, "abstol": system.atol / 100, "max_num_steps": 1_000_000})
    x = np.asarray(F(x0=np.asarray(x_start) / system.x_scale, p=window_s)["xf"]) * system.x_scale[:, None]
    return float(np.max(np.asarray(value.map(n)(x, ca.DM.zeros(0, 1)))))


def assert_events_kept(t, rows_kind, event_times):
    """Every event time is two rows of the table, the state before (row_kind 1) and after (2) its
    transition, except the run's end (before only)."""
    for k, te in enumerate(event_times):
        at = np.nonzero(t == te)[0]
        final = k == len(event_times) - 1
        assert at.size >= (1 if final else 2), f"event {k} at t = {te!r} s has {at.size} rows"
        assert 1 in rows_kind[at], f"event {k}: no row with the state before it"
        if not final:
            assert 2 in rows_kind[at], f"event {k}: no row with the state after it"


# --------------------------------------------------------------------------- the weapon (fast)


@pytest.fixture(scope="module")
def weapon():
    from designopt.simulation.weapon_run import WeaponModel, time_history
    cfg = load_config(WEAPON)[0]
    model = WeaponModel.build(cfg)
    traj = model.simulate(1)
    header, table, _ = time_history(model, traj)
    return model, traj, columns(header, table)


def test_weapon_F_sum_trapezoid_over_the_rows_equals_the_quadrature_impulse(weapon):
    """One round is a closed cycle (ignition to the next ignition, the carrier back in battery):
    the trapezoid of F_sum over history.csv's rows equals the integrator's quadrature of it
    (impulse_receiver), and likewise the gas force on the barrel (impulse_barrel). Sampled on the
    numeric pass's grid alone, F_sum gave 8.34 N s against 6.27 (the front-stop impact, ~0.1 ms,
    fell between two samples 0.125 ms apart)."""
    _, _, c = weapon
    assert np.all(np.diff(c["t"]) >= 0)
    for force, quadrature in (("F_sum", "impulse_receiver"), ("F_barrel", "impulse_barrel")):
        impulse = c[quadrature][-1] - c[quadrature][0]
        assert impulse > 5.0   # q v0 + beta omega v0, a real impulse
        assert np.trapezoid(c[force], c["t"]) == pytest.approx(impulse, rel=1e-4), force


def test_weapon_front_stop_peak_in_the_rows_equals_the_located_peak(weapon):
    """The largest front-stop force over the rows equals the peak the hybrid system locates
    (a Peak on F_front in the lock phase, refined on d F / dt = 0) to 1e-3, and a dense
    re-integration of the impact agrees; the numeric pass's samples saw 712 N of ~43 kN."""
    model, traj, c = weapon
    mount, system = model.mount, model.mount.system
    row = [name for name, _ in rm.SIGNALS].index("F_front")
    xs, ps = ca.SX.sym("x", system.n_x), ca.SX.sym("p", system.n_p)
    front = ca.Function("F_front", [xs, ps], [mount.signals["lock"](xs, ps)[row]])
    located = HybridSystem(list(system.phases.values()), [Peak("front_stop", front, ("lock",))], system.x_scale,
                           system.n_p, method=system.method, rtol=system.rtol, atol=system.atol)
    peak = located.simulate(np.asarray(mount.x0(model.theta)).ravel(), model.theta, model.schedule(1)).peaks[0]
    assert peak.value > 1e4   # kN-level
    assert np.max(c["F_front"]) == pytest.approx(peak.value, rel=1e-3)
    lock = traj.segments[traj.phase_ends("lock")[0]]
    assert dense_peak(system, "lock", lock.x_start, 1e-3, front) == pytest.approx(peak.value, rel=1e-6)


def test_weapon_rows_hold_every_event_before_and_after_and_every_extremum(weapon):
    """Every event time is in history.csv twice, before and after its transition (the run's end
    once); at shot exit the after-effect constants are frozen in the row after, not the row before;
    every located extremum (p_max, p_chamber_max, bolt_v_max) is a row with its located value."""
    _, traj, c = weapon
    assert_events_kept(c["t"], c["row_kind"], traj.event_times())
    k_exit = traj.phase_ends("bore_open")[0]
    at = np.nonzero(c["t"] == traj.event_times()[k_exit])[0]
    before, after = at[c["row_kind"][at] == 1][0], at[c["row_kind"][at] == 2][0]
    assert c["bravin_b"][before] == 0 and c["bravin_b"][after] > 0
    assert c["F_barrel"][after] != c["F_barrel"][before]   # the bore law gives way to Bravin's
    values = {"p_max": "p_mean", "p_chamber_max": "p_chamber", "bolt_v_max": "carrier_velocity"}
    for pk in traj.peaks:
        at = np.nonzero((c["t"] == pk.t) & (c["row_kind"] == 3))[0]
        assert at.size == 1, pk.name
        assert c[values[pk.name]][at[0]] == pytest.approx(pk.value, rel=1e-12), pk.name


# --------------------------------------------------------------------------- the robot (slow)


@pytest.fixture(scope="module")
def robot():
    from designopt.simulation.robot_run import history, simulate
    cfg = replace_path(load_config(SINGLE)[0], "simulation.duration_s", DURATION_S)
    run = simulate(cfg)
    header, table = history(run)
    return run, columns(header, table)


@pytest.mark.slow
def test_robot_F_sum_trapezoid_over_the_cycle_equals_the_quadrature_impulse(robot):
    """The robot's single shot over its closed cycle (ignition to the end of the lock phase):
    the trapezoid of F_sum over the rows equals its quadrature state (and summary's
    impulse_F_sum_Ns) to 1e-4, and the gas force on the barrel likewise. On the numeric pass's
    grid F_sum gave 8.38 N s against 6.37."""
    run, c = robot
    t_end = run.traj.event_times()[run.traj.phase_ends("lock")[0]]
    cycle = c["t"] <= t_end
    for force in ("F_sum", "F_barrel"):
        quadrature = c[f"impulse_{force}"][cycle][-1]
        assert quadrature == pytest.approx(run.metrics[f"impulse_{force}_Ns"][0], rel=1e-12)
        assert np.trapezoid(c[force][cycle], c["t"][cycle]) == pytest.approx(quadrature, rel=1e-4), force
    assert run.metrics["impulse_F_barrel_Ns"][0] > 5.0


@pytest.mark.slow
def test_robot_front_stop_peak_in_the_rows_equals_a_dense_reintegration(robot):
    """The front-stop force (F_RPP, eq. 33) peaks at ~42 kN when the carrier returns to battery:
    the rows' largest value equals a dense re-integration of the impact's first millisecond to 1e-3."""
    run, c = robot
    model = run.model
    xs = ca.SX.sym("x", model.system.n_x)
    front = ca.Function("F_front", [xs, ca.SX.sym("p", 0)],
                        [model.signals["lock"](xs, [])[model.signal_names.index("F_front")]])
    lock = run.traj.segments[run.traj.phase_ends("lock")[0]]
    reference = dense_peak(model.system, "lock", lock.x_start, 1e-3, front)
    assert reference > 1e4
    assert np.max(c["F_front"]) == pytest.approx(reference, rel=1e-3)


@pytest.mark.slow
def test_robot_rows_hold_every_event_before_and_after_and_every_extremum(robot):
    """Every event (shot exit, the rear buffer's maximum travel, battery, the next ignition, the
    run's end) is in history.csv before and after; the located carrier-velocity peak is a row."""
    run, c = robot
    assert np.all(np.diff(c["t"]) >= 0)
    assert_events_kept(c["t"], c["row_kind"], run.traj.event_times())
    for pk in run.traj.peaks:
        at = np.nonzero((c["t"] == pk.t) & (c["row_kind"] == 3))[0]
        assert at.size == 1, pk.name
    v_max = next(pk for pk in run.traj.peaks if pk.name == "bolt_v_max")
    assert c["bolt_dot"][(c["t"] == v_max.t) & (c["row_kind"] == 3)][0] == pytest.approx(v_max.value, rel=1e-12)


@pytest.mark.slow
def test_simulate_writes_events_csv_that_points_at_history_rows(tmp_path):
    """`designopt simulate`: events.csv names every event and extremum with the history.csv rows
    that hold it (data rows from 0), summary.json the quadrature impulses, and the plots exist."""
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "designopt.cli", "simulate", str(SINGLE), "--out", str(out),
                        "--set", f"simulation.duration_s={DURATION_S}"], capture_output=True, text=True, cwd=ROOT,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    header = (out / "history.csv").read_text().splitlines()[0].split(",")
    table = np.loadtxt(out / "history.csv", delimiter=",", skiprows=1)
    c = columns(header, table)
    with open(out / "events.csv", newline="") as f:
        events = list(csv.DictReader(f))
    names = [e["event"] for e in events]
    for name in ("shot exit", "carrier at maximum travel (rear buffer)", "carrier in battery (front stop)",
                 "next ignition (lock time after battery)", "end of run", "bolt_v_max"):
        assert name in names, name
    for e in events:
        t = float(e["t [s]"])
        before, after = int(e["row_before"]), int(e["row_after"])
        assert c["t"][before] == t and c["t"][after] == t, e
        if e["kind"] == "extremum":
            assert before == after and c["row_kind"][before] == 3
        elif e["event"] != "end of run":
            assert after == before + 1 and (c["row_kind"][before], c["row_kind"][after]) == (1, 2), e
    summary = json.loads((out / "summary.json").read_text())
    cycle = c["t"] <= float(events[names.index("next ignition (lock time after battery)")]["t [s]"])
    assert summary["impulse_F_sum_Ns"][0] == pytest.approx(np.trapezoid(c["F_sum"][cycle], c["t"][cycle]), rel=1e-4)
    for png in ("dofs.png", "wheel_loads.png", "force.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_a_mount_that_hits_its_stop_is_reported_and_warned(tmp_path):
    """The elastic mount (50 kN/m) recoils about 4.3 mm in one shot: with 2 mm of free travel it
    meets its rear stop, the summary lists the contact (and the droop stop of the wheel it
    unloads) and `simulate` warns on stderr; with the shipped 12 mm nothing engages. The mount's
    travel is from its free position: the sag under gravity along the bore counts."""
    from designopt.simulation.robot_run import simulate
    base = ["firing.rounds=1", f"simulation.duration_s={DURATION_S}", "integration.compile=false"]
    flagship = ROOT / "configs" / "burst3_optimize.yaml"
    free = simulate(load_config(flagship, base)[0]).metrics
    assert free["stop_contacts"] == [] and 1e-3 < free["mount_travel_max_m"] < 0.012
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "designopt", "simulate", str(flagship), "--out", str(out),
                        *(a for s in base + ["robot.mount.travel_m=0.002"] for a in ("--set", s))],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    contacts = {c["stop"]: c for c in json.loads((out / "summary.json").read_text())["stop_contacts"]}
    rear = contacts["mount_rear_stop"]
    # the stop's Hertz contact holds the gun: less beyond the 2 mm than the free mount travels
    assert 0 < rear["first_s"] < 0.01 and 0 < rear["max_excess_m"] < free["mount_travel_max_m"] - 0.002
    assert "WARNING: mount rear stop engaged" in r.stdout + r.stderr


@pytest.mark.slow
def test_a_run_too_short_to_settle_says_so():
    """settle_time_s is the run's length when x, z or pitch is still outside the settle band at
    its end; `settled` says which: false for a shot cut at 0.08 s (the robot rings for ~0.25 s),
    true for the paper's 0.5 s."""
    from designopt.simulation.robot_run import simulate
    short = simulate(load_config(SINGLE, [f"simulation.duration_s={DURATION_S}"])[0]).metrics
    assert not short["settled"] and short["settle_time_s"] == pytest.approx(DURATION_S, rel=1e-9)
    full = simulate(load_config(SINGLE)[0]).metrics
    assert full["settled"] and full["settle_time_s"] < 0.5


def test_robot_plots_mark_zero_dofs_signs_and_equal_wheel_loads():
    """dofs.png: a DOF that is zero to round-off is drawn as zero (not autoscaled into a signal),
    the angles carry their sign convention, the paper's figures are named only when asked;
    wheel_loads.png: equal loads keep distinct line styles, and the lift-off line is drawn."""
    from designopt.io import plots
    t = np.linspace(0, 0.1, 50)
    dofs = {"x": 1e-3 * np.sin(40 * t), "roll": 1e-19 * np.cos(40 * t), "pitch": 2e-3 * np.sin(30 * t),
            "bolt": 0.1 * t}
    rest = {"x": 0.0, "roll": 0.0, "pitch": 0.0, "bolt": 0.0}
    loads = {"front_left": 80 + t, "front_right": 81 + t, "rear_left": 90 + t, "rear_right": 90 + t}
    figs = plots.robot_plots(t, dofs, rest, loads, 1e3 * t, [0.01])
    ax_x, ax_roll, ax_pitch = figs["dofs.png"].axes[:3]
    assert ax_roll.get_ylim() == (-1.0, 1.0) and any("round-off" in tx.get_text() for tx in ax_roll.texts)
    assert ax_x.get_ylim() != (-1.0, 1.0) and not ax_x.texts
    assert "nose down" in ax_pitch.get_ylabel() and "right side down" in ax_roll.get_ylabel()
    assert "Figs. 12-13" not in figs["dofs.png"]._suptitle.get_text()
    assert "Figs. 12-13" in plots.robot_plots(t, dofs, rest, loads, t, [], figures_note="cf. paper Figs. 12-13"
                                              )["dofs.png"]._suptitle.get_text()
    lines = figs["wheel_loads.png"].axes[0].get_lines()
    styles = {ln.get_label(): ln.get_linestyle() for ln in lines}
    assert styles["rear_left"] != styles["rear_right"] and "lift-off (0 N)" in styles
    plots.close(figs)


# --------------------------------------------------------------------------- the plots' worker


@pytest.fixture(scope="module")
def single_shot():
    """The library API's simulation of the single shot (designopt.api.Simulation)."""
    from designopt.api import simulate
    return simulate(replace_path(load_config(SINGLE)[0], "simulation.duration_s", DURATION_S))


def test_the_figure_worker_writes_what_this_process_writes(single_shot, tmp_path):
    """`designopt simulate` draws its plots in a worker process while it writes history.csv
    (designopt.io.simulation_outputs.figure_worker): the run directory holds the same files, byte
    for byte (plots included; the manifest apart), as one whose plots this process drew."""
    from designopt.io.simulation_outputs import figure_worker
    single_shot.save(tmp_path / "here")
    with figure_worker() as figures:
        single_shot.save(tmp_path / "worker", figures=figures)
    here = sorted(p.name for p in (tmp_path / "here").iterdir())
    assert {"dofs.png", "wheel_loads.png", "force.png", "target.png", "history.csv", "report.md"} <= set(here)
    assert sorted(p.name for p in (tmp_path / "worker").iterdir()) == here
    for name in set(here) - {"manifest.json"}:   # the manifest holds the time each run started
        assert (tmp_path / "worker" / name).read_bytes() == (tmp_path / "here" / name).read_bytes(), name


def test_a_killed_figure_worker_leaves_the_plots_to_this_process(single_shot, tmp_path):
    """A plotting worker killed from outside (the OOM killer) breaks its pool: the run draws the
    plots itself and its run directory is complete."""
    from designopt.io.simulation_outputs import figure_worker
    with figure_worker() as figures:
        for proc in list(figures.pool._processes.values()):
            proc.kill()
            proc.join(10)
        single_shot.save(tmp_path / "run", figures=figures)
    for png in ("dofs.png", "wheel_loads.png", "force.png", "target.png"):
        assert (tmp_path / "run" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "dofs.png" in (tmp_path / "run" / "report.md").read_text()


def test_on_one_core_this_process_draws_the_plots(monkeypatch):
    """With one core there is no plotting worker (it would only take turns with the run)."""
    import os

    from designopt.io.simulation_outputs import figure_worker
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    with figure_worker() as figures:
        assert figures is None
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    with figure_worker() as figures:
        assert figures is not None and figures.workers == 1


def test_a_run_that_fails_kills_its_figure_worker_and_no_other_process():
    """An exception inside ``figure_worker`` kills the plotting worker (its plots would be of a run
    that did not finish) and signals no other child of this process."""
    import multiprocessing
    import time

    from designopt.io.simulation_outputs import figure_worker
    bystander = multiprocessing.get_context("spawn").Process(target=time.sleep, args=(30,))
    bystander.start()
    try:
        with pytest.raises(RuntimeError, match="the run failed"):
            with figure_worker() as figures:
                figures.submit(time.sleep, 0).result(timeout=60)   # the worker is up
                workers = list(figures.pool._processes.values())
                raise RuntimeError("the run failed")
        # the pool's own thread reaps its workers too: exitcode can read None for a moment while it
        # does (a waitpid that finds the child reaped), so the test waits for it rather than joins
        deadline = time.monotonic() + 30
        while any(proc.exitcode is None for proc in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert all(proc.exitcode is not None for proc in workers)
        assert bystander.is_alive()
    finally:
        bystander.kill()
        bystander.join(10)


_EXIT_RACE = textwrap.dedent("""
    import sys, time
    from concurrent.futures import process
    from designopt.engine.executors import ProcessExecutor

    # the race made certain: the manager thread is slow to close the pipe, and the exit hook's
    # wakeup slow between its check and its write
    close, wakeup = process._ThreadWakeup.close, process._ThreadWakeup.wakeup
    def slow_close(self):
        time.sleep(0.2)
        close(self)
    def slow_wakeup(self):
        if not self._closed:
            time.sleep(0.5)
            self._writer.send_bytes(b"")
    process._ThreadWakeup.close, process._ThreadWakeup.wakeup = slow_close, slow_wakeup
    if __name__ == "__main__":
        executor = ProcessExecutor(1)
        executor.submit(time.sleep, 0).result(timeout=60)
        executor.STOP()
        print("the run failed: its reason", file=sys.stderr)
""")


@pytest.mark.parametrize("stop", ["kill", "close"])
def test_a_process_that_stops_its_pool_and_exits_prints_no_traceback(tmp_path, stop):
    """A process that stops its pool (``kill``: a failed run's figure worker; ``close``) and exits
    at once prints its own message and nothing else. In CPython 3.11 the exit hook wakes the pool's
    manager thread through a pipe the thread closes as it ends, nothing ordering the two; a failed
    `designopt simulate` printed "Bad file descriptor" with a traceback after its reason once, under
    load. Here both sides are slowed, so that the race is certain where the pool does not wait for
    its thread (the code before failed both cases with "OSError: handle is closed")."""
    script = tmp_path / "race.py"
    script.write_text(_EXIT_RACE.replace("STOP", stop))
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip() == "the run failed: its reason", r.stderr
