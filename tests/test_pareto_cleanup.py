"""Killed studies leave nothing behind (issue 14): worker processes exit with their parent, and a
point half-written when its study died is repaired or computed again by --resume."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from test_pareto import TINY, _run

LINUX_PROC = pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="finds child processes in /proc")


def _children(pid: int) -> list[int]:
    """The direct children of ``pid`` (every thread's, from /proc)."""
    out = []
    for f in Path(f"/proc/{pid}/task").glob("*/children"):
        try:
            out += [int(x) for x in f.read_text().split()]
        except OSError:
            pass
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    """Running (a zombie, which the init process may be slow to reap, is dead)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def _workers(pid: int) -> list[int]:
    """The multiprocessing (spawn) workers among the children of ``pid`` (not its resource tracker)."""
    return [c for c in _children(pid) if "spawn_main" in _cmdline(c)]


def _wait_for(predicate, timeout: float, proc: subprocess.Popen):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        if proc.poll() is not None:
            pytest.fail(f"the parent ended early: {proc.stderr.read() if proc.stderr else ''}")
        time.sleep(0.2)
    pytest.fail(f"timed out after {timeout} s")


def _kill_and_check(proc: subprocess.Popen, workers: list[int], grace_s: float) -> list[int]:
    """SIGKILL the parent alone; the workers still alive ``grace_s`` later."""
    assert all(_alive(w) for w in workers), "the workers were gone before the parent was killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + grace_s
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.2)
    return [w for w in workers if _alive(w)]


def _kill_group(proc: subprocess.Popen):
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # its own session: whatever survived, and nothing else
    except ProcessLookupError:
        pass


# a parent that starts a pool of two workers busy for minutes, says so, and waits
_PARENT = textwrap.dedent("""
    import os, sys, time
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context
    from designopt.engine.executors import ProcessExecutor
    from designopt.engine.workers import watch_parent
    if sys.argv[1] == "pareto":
        submit = ProcessExecutor(2).submit
    else:  # the watchdog thread alone (the portable fallback), no parent-death signal
        submit = ProcessPoolExecutor(2, mp_context=get_context("spawn"), initializer=watch_parent,
                                     initargs=(os.getpid(), False)).submit
    futures = [submit(time.sleep, 300) for _ in range(2)]
    print("ready", flush=True)
    time.sleep(300)
""")


@LINUX_PROC
@pytest.mark.parametrize("how", ["pareto", "poll"])
def test_pool_workers_exit_when_their_parent_is_killed(tmp_path, how):
    """The process executor's workers (busy in a task) die with their SIGKILLed parent: at once by
    the parent-death signal, within a second by the watchdog thread alone."""
    proc = subprocess.Popen([sys.executable, "-c", _PARENT, how], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, cwd=tmp_path)
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        workers = _wait_for(lambda: (lambda w: w if len(w) == 2 else None)(_workers(proc.pid)), 30, proc)
        time.sleep(1.0)  # started and sleeping in their task
        assert _kill_and_check(proc, workers, 5.0) == []
    finally:
        _kill_group(proc)


@LINUX_PROC
@pytest.mark.slow
def test_a_killed_study_leaves_no_worker_running(tmp_path):
    """SIGKILL of a `pareto` client with two busy workers (the anchors): no worker alive 10 s later."""
    proc = _run(tmp_path, "killed", ["--workers", "2"], wait=False)
    try:
        workers = _wait_for(lambda: (lambda w: w if len(w) == 2 else None)(_workers(proc.pid)), 80, proc)
        time.sleep(2.0)  # each has taken its anchor
        alive = _kill_and_check(proc, workers, 10.0)
        assert alive == [], [_cmdline(w) for w in alive]
    finally:
        _kill_group(proc)


def test_resume_checks_every_finished_point(tmp_path):
    """A record that is not valid JSON or lacks keys is computed again; a point's config that is
    missing, unloadable or of another design is rebuilt from its record; each said once."""
    from designopt.cli.pareto_cmd import _read_records, point_plain, repair_points
    from designopt.config import load_config
    from designopt.io.rundir import RunDir
    cfg_file = tmp_path / "tiny.yaml"
    cfg_file.write_text(TINY)
    cfg = load_config(cfg_file)[0]
    paths = [v.path for v in cfg.design.variables]
    rundir = RunDir(tmp_path / "study")

    def record(k, theta):
        return {"task": {"index": k, "kind": "anchor", "objective": "pitch", "limits": {}, "theta_start": [500.0]},
                "theta": [theta], "status": "Solve_Succeeded", "success": True, "feasible": True, "iterations": 3,
                "wall_time_s": 1.0, "objectives": {"pitch": 1e-3, "muzzle": 1e-5}, "metrics": {"pitch_peak": 1e-3},
                "error": None}
    for k, theta in enumerate([400.0, 900.0, 1500.0, 2000.0, 2500.0]):
        rundir.write_json(f"points/{k:03d}.json", record(k, theta))
        rundir.write_yaml(f"points/{k:03d}.yaml", point_plain(cfg, paths, [theta]))
    (rundir.path / "points" / "001.yaml").unlink()                             # killed between the writes
    (rundir.path / "points" / "002.yaml").write_text("robot: [unclosed\n")      # torn
    rundir.write_yaml("points/003.yaml", point_plain(cfg, paths, [123.0]))     # another design's
    (rundir.path / "points" / "004.json").write_text('{"task": {"index": 4')   # torn record
    rundir.write_json("points/005.json", {"task": {"index": 5}, "theta": [1.0]})  # keys missing
    notes = []
    records = _read_records(rundir, len(paths), notes)
    assert sorted(records) == [0, 1, 2, 3]
    assert len(notes) == 2 and "004.json unreadable" in notes[0] and "point 4 is computed again" in notes[0]
    assert "005.json lacks" in notes[1] and "point 5" in notes[1]
    notes = repair_points(rundir, cfg, paths, records)
    assert [n.split()[0] for n in notes] == ["points/001.yaml", "points/002.yaml", "points/003.yaml"]
    assert "missing" in notes[0] and "unloadable" in notes[1] and "another design" in notes[2]
    for k, theta in enumerate([400.0, 900.0, 1500.0, 2000.0]):
        assert load_config(rundir.path / "points" / f"{k:03d}.yaml")[1]["robot"]["mount"]["damping_N_s_m"] == theta
    assert repair_points(rundir, cfg, paths, records) == []  # now whole
    assert json.loads((rundir.path / "points" / "000.json").read_text())["theta"] == [400.0]
