"""Pareto studies: the front analysis on known fronts, and real studies on a small problem
(serial, worker processes, a Dask LocalCluster, killed and resumed) that must agree."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from designopt.config import load_config
from designopt.problems.pareto import Study, hypervolume_2d, knee_index, nondominated

ROOT = Path(__file__).resolve().parents[1]

# peak pitch against the muzzle's pointing error at the projectile's exit, by the mount damper: more
# damping passes the recoil to the robot sooner (a larger error at exit) and damps the pitch that
# follows, a real trade-off in one variable (measured: pitch 2.65 -> 2.37 mrad, muzzle error
# 4.7 -> 14 urad as c_m goes 300 -> 3000 N s/m)
TINY = f"""extends: {ROOT / 'configs' / 'paper_single_15deg.yaml'}
robot:
  mount: {{mode: elastic, stiffness_N_m: 5.0e+4, damping_N_s_m: 500.0, travel_m: 0.012}}
simulation: {{duration_s: 0.07}}
design:
  variables:
    - {{path: robot.mount.damping_N_s_m, lower: 300.0, upper: 3000.0}}
  max_iter: 25
  tol: 1.0e-3
pareto:
  objectives: [pitch, muzzle]
  points: 3
  chains: 1
"""


# --------------------------------------------------------------------------- analysis


def test_nondominated_hypervolume_and_knee_on_known_fronts():
    F = np.array([[0.0, 1.0], [0.2, 0.3], [1.0, 0.0], [0.5, 0.5], [0.25, 0.35]])
    assert nondominated(F).tolist() == [True, True, True, False, False]
    # three points of a staircase: the union of their boxes up to (1, 1)
    front = np.array([[0.0, 1.0], [0.2, 0.3], [1.0, 0.0]])
    assert hypervolume_2d(front, np.array([1.0, 1.0])) == pytest.approx(0.8 * 0.7)
    ref = np.array([1.5, 1.5])
    assert hypervolume_2d(front, ref) == pytest.approx(1.5 * 0.5 + 1.3 * 0.7 + 0.5 * 0.3)
    # the convex corner is the knee
    assert knee_index(front) == 1
    # on a straight line there is no knee: any point is as far (zero) from the chord
    line = np.array([[0.0, 1.0], [0.5, 0.5], [1.0, 0.0]])
    assert knee_index(line) in (0, 1, 2)


def test_chains_and_epsilons_do_not_depend_on_the_executor():
    """The plan (which point warm-starts from which) is the config's: chains walk in from the
    anchors, the epsilons are evenly spaced between the anchors' values."""
    cfg = load_config(ROOT / "configs" / "burst3_optimize.yaml", ["pareto.points=8", "pareto.chains=2"])[0]
    study = Study(cfg, {"pitch": 1.0, "x": 1.0}, np.array([1.0, 2.0, 3.0, 4.0]), np.ones(4), 10 * np.ones(4), 8)
    anchors = {0: {"objectives": {"pitch": 1.0, "x": 3.0}, "theta": [1, 2, 3, 4]},
               7: {"objectives": {"pitch": 2.0, "x": 1.0}, "theta": [2, 3, 4, 5]}}
    eps = study.epsilons(anchors)
    assert list(eps) == [1, 2, 3, 4, 5, 6]
    assert np.allclose(np.diff([eps[k] for k in range(1, 7)]), -2.0 / 7)
    chains = study.chains(anchors)
    assert chains == [[1, 2, 3], [6, 5, 4]]
    assert np.array_equal(study.chain_start(chains[0], anchors), [1, 2, 3, 4])
    assert np.array_equal(study.chain_start(chains[1], anchors), [2, 3, 4, 5])


# --------------------------------------------------------------------------- studies


def _run(tmp_path, name, extra=(), *, env=None, wait=True):
    cfg_file = tmp_path / "tiny.yaml"
    cfg_file.write_text(TINY)
    cmd = [sys.executable, "-m", "designopt.cli", "pareto", str(cfg_file), "--out", str(tmp_path / name), "--json",
           *extra]
    if not wait:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True, env=env)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=1500, env=env)


def _front(out: Path) -> dict:
    with (out / "front.csv").open() as f:
        rows = list(csv.DictReader(f))
    return {int(r["point"]): (float(r["pitch_rad"]), float(r["muzzle_rad"]),
                              float(r["robot.mount.damping_N_s_m"])) for r in rows}


@pytest.fixture(scope="module")
def serial_study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pareto")
    r = _run(tmp, "serial", ["--set", "pareto.executor.kind=serial"])
    assert r.returncode == 0, r.stderr
    return tmp, tmp / "serial", json.loads(r.stdout)


def test_serial_study_writes_a_consistent_front(serial_study):
    """No non-dominated point is dominated; the objectives trade off; every point's config
    re-simulated reproduces its objectives to 0.1 %; the outputs are all there."""
    from designopt.robot_run import simulate
    _, out, summary = serial_study
    assert summary["n_points"] == 3 and summary["n_converged"] == 3 and summary["failed"] == []
    front = _front(out)
    F = np.array([front[k][:2] for k in sorted(front)])
    assert nondominated(F).all()
    # a trade-off: the pitch anchor has the larger muzzle error, the muzzle anchor the larger pitch
    assert front[0][0] < front[2][0] and front[0][1] > front[2][1]
    # the epsilon point lies between and meets its bound (the mid value of the muzzle error)
    assert front[0][1] > front[1][1] > front[2][1]
    assert front[1][1] <= 0.5 * (front[0][1] + front[2][1]) * (1 + 1e-4)
    for k in sorted(front):
        metrics = simulate(load_config(out / "points" / f"{k:03d}.yaml")[0]).metrics
        assert metrics["pitch_max_rad"] == pytest.approx(front[k][0], rel=1e-3)
        assert max(metrics["muzzle_error_rad"]) == pytest.approx(front[k][1], rel=1e-3)
    assert summary["knee_index"] in (0, 1, 2) and summary["hypervolume"] > 0
    for name in ("front.png", "design_along_front.png", "report.md", "config.yaml", "computed.log"):
        assert (out / name).exists(), name
    assert sorted(int(x) for x in (out / "computed.log").read_text().split()) == [0, 1, 2]


def test_the_pitch_anchor_is_the_single_objective_optimum(serial_study):
    """Anchor 0 equals `optimize` with the pitch objective alone (same problem, same start)."""
    from designopt.problems.optimize import optimize
    from designopt.schema import replace_path
    tmp, out, _ = serial_study
    cfg = load_config(tmp / "tiny.yaml")[0]
    result = optimize(replace_path(cfg, "design.weights", {"pitch": 1.0}), echo=False)
    assert _front(out)[0][0] == pytest.approx(result.metrics_final["pitch_peak"], rel=1e-3)


def test_dask_executor_gives_the_same_front(serial_study):
    """A real Dask LocalCluster (2 worker processes) computes the serial front (the process
    executor is compared in the kill-and-resume test)."""
    tmp, _, _ = serial_study
    reference = _front(tmp / "serial")
    r = _run(tmp, "dask", ["--workers", "2", "--set", "pareto.executor.kind=dask"])
    assert r.returncode == 0, r.stderr
    front = _front(tmp / "dask")
    assert sorted(front) == sorted(reference)
    for k in reference:
        assert np.allclose(front[k], reference[k], rtol=1e-6), (k, front[k], reference[k])


def test_a_killed_study_resumes_without_recomputing_finished_points(serial_study):
    """SIGKILL the whole study (client and its worker processes) once its anchors are on disk;
    --resume finishes it; every point is computed exactly once overall, and the front (process
    executor, 2 workers) equals the serial one."""
    tmp, _, _ = serial_study
    proc = _run(tmp, "killed", ["--workers", "2"], wait=False)
    points = tmp / "killed" / "points"
    deadline = time.time() + 1200
    while time.time() < deadline and not ((points / "000.json").exists() and (points / "002.json").exists()):
        if proc.poll() is not None:
            pytest.fail(f"the study ended before it could be killed: {proc.stderr.read()}")
        time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {p.name: p.read_bytes() for p in points.glob("*.json")}
    assert {"000.json", "002.json"} <= set(before)
    r = _run(tmp, "killed", ["--workers", "2", "--resume"])
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert set(summary["reused_points"]) >= {0, 2}
    # finished points untouched, and no point computed twice over both runs
    for name, data in before.items():
        assert (points / name).read_bytes() == data
    log = [int(x) for x in (tmp / "killed" / "computed.log").read_text().split()]
    assert sorted(log) == [0, 1, 2]
    reference = _front(tmp / "serial")
    front = _front(tmp / "killed")
    for k in reference:
        assert np.allclose(front[k], reference[k], rtol=1e-6), (k, front[k], reference[k])


def test_pareto_rejects_bad_input_without_writing(tmp_path):
    from designopt.cli import main
    bad = tmp_path / "bad.yaml"
    bad.write_text(TINY.replace("objectives: [pitch, muzzle]", "objectives: [pitch, speed]"))
    assert main(["pareto", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()
    assert main(["pareto", str(bad), "--resume"]) == 2
