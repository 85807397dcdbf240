"""Run directories: lazy creation, no collisions, atomic writes, provenance."""

import hashlib
import json
from datetime import datetime, timezone

import numpy as np
import pytest
import yaml

import designopt
from designopt.io import rundir
from designopt.io.rundir import RunDir, RunDirError, default_run_dir, prepare_run_dir

NOON = datetime(2024, 3, 5, 12, 0, 7, tzinfo=timezone.utc)


def test_default_run_dir_is_stem_and_utc_stamp_and_never_collides(tmp_path):
    first = default_run_dir("configs/heavy.yaml", tmp_path, now=NOON)
    assert first == tmp_path / "heavy-20240305T120007Z" and not first.exists()
    first.mkdir()
    second = default_run_dir("configs/heavy.yaml", tmp_path, now=NOON)
    assert second.name == "heavy-20240305T120007Z-2"
    second.mkdir()
    assert default_run_dir("configs/heavy.yaml", tmp_path, now=NOON).name == "heavy-20240305T120007Z-3"


def test_prepare_without_out_uses_results_and_creates_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = prepare_run_dir(None, "configs/light.yaml", force=False)
    assert path.parent.name == "results" and path.name.startswith("light-")
    assert list(tmp_path.iterdir()) == []


def test_prepare_refuses_non_empty_out_without_force(tmp_path):
    (tmp_path / "old.txt").write_text("previous run")
    with pytest.raises(RunDirError) as info:
        prepare_run_dir(tmp_path, "c.yaml", force=False)
    assert str(info.value) == (
        f"refusing to write into non-empty {tmp_path}; pass --force to overwrite or choose another --out"
    )
    assert prepare_run_dir(tmp_path, "c.yaml", force=True) == tmp_path


def test_prepare_accepts_empty_or_missing_out_and_rejects_a_file(tmp_path):
    assert prepare_run_dir(tmp_path, "c.yaml", force=False) == tmp_path
    assert prepare_run_dir(tmp_path / "new" / "run", "c.yaml", force=False) == tmp_path / "new" / "run"
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunDirError, match="exists and is not a directory"):
        prepare_run_dir(tmp_path / "file", "c.yaml", force=True)


def test_directory_appears_only_at_first_write(tmp_path):
    run = RunDir(tmp_path / "results" / "run")
    assert not (tmp_path / "results").exists()
    assert run.write_text("notes/a.txt", "hello") == run.path / "notes" / "a.txt"
    assert (run.path / "notes" / "a.txt").read_text() == "hello"


def test_log_path_creates_the_directory(tmp_path):
    log = RunDir(tmp_path / "run").log_path("solve.log")
    assert log == tmp_path / "run" / "solve.log" and log.parent.is_dir() and not log.exists()


def test_overwrite_is_atomic_and_leaves_no_temporary_files(tmp_path):
    run = RunDir(tmp_path)
    run.write_text("a.txt", "one")
    run.write_text("a.txt", "two")
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]
    assert (tmp_path / "a.txt").read_text() == "two"


@pytest.mark.parametrize("failing", ["fsync", "replace"])
def test_interrupted_write_keeps_the_old_file(tmp_path, monkeypatch, failing):
    run = RunDir(tmp_path)
    run.write_text("a.txt", "old")

    def interrupt(*args):
        raise KeyboardInterrupt  # BaseException: cleanup must not rely on `except Exception`

    monkeypatch.setattr(rundir.os, failing, interrupt)
    with pytest.raises(KeyboardInterrupt):
        run.write_text("a.txt", "new " * 10_000)
    monkeypatch.undo()
    assert (tmp_path / "a.txt").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_names_cannot_escape_the_run_directory(tmp_path):
    run = RunDir(tmp_path / "run")
    for name in ("../x.txt", str(tmp_path / "abs.txt")):
        with pytest.raises(ValueError):
            run.write_text(name, "x")
    assert not (tmp_path / "x.txt").exists() and not (tmp_path / "abs.txt").exists()


def test_write_json_keeps_order_and_converts_numpy(tmp_path):
    run = RunDir(tmp_path)
    run.write_json("r.json", {"z": np.float32(0.5), "a": np.arange(3), "m": np.eye(2), "ok": np.bool_(True)})
    text = (tmp_path / "r.json").read_text()
    assert list(json.loads(text)) == ["z", "a", "m", "ok"]
    assert json.loads(text) == {"z": 0.5, "a": [0, 1, 2], "m": [[1.0, 0.0], [0.0, 1.0]], "ok": True}
    assert text.startswith('{\n  "z": 0.5,') and text.endswith("}\n")


def test_write_yaml_keeps_order(tmp_path):
    RunDir(tmp_path).write_yaml("r.yaml", {"z": 1, "a": {"y": np.float64(2.0), "b": (1, 2)}})
    assert (tmp_path / "r.yaml").read_text() == "z: 1\na:\n  y: 2.0\n  b:\n  - 1\n  - 2\n"


def test_write_csv_round_trips_exactly(tmp_path):
    rows = np.column_stack([np.linspace(0, 1, 7), np.sin(np.linspace(0, 1, 7)) * 1e-9])
    RunDir(tmp_path).write_csv("traj.csv", ["t_s", "x_m"], rows)
    lines = (tmp_path / "traj.csv").read_text().splitlines()
    assert lines[0] == "t_s,x_m" and len(lines) == 8
    np.testing.assert_array_equal(np.loadtxt(tmp_path / "traj.csv", delimiter=",", skiprows=1), rows)


@pytest.mark.parametrize("header, rows", [(["t_s"], np.zeros((3, 2))), (["t_s", "x_m"], np.zeros(2))])
def test_write_csv_rejects_shape_mismatch(tmp_path, header, rows):
    with pytest.raises(ValueError, match="header columns"):
        RunDir(tmp_path / "run").write_csv("bad.csv", header, rows)
    assert not (tmp_path / "run").exists()


def test_save_figure_writes_png(tmp_path):
    figure_module = pytest.importorskip("matplotlib.figure")
    fig = figure_module.Figure(figsize=(1, 1))
    fig.add_subplot().plot([0, 1], [1, 0])
    path = RunDir(tmp_path).save_figure("fig.png", fig, dpi=20)
    assert path.read_bytes().startswith(b"\x89PNG")


def test_write_provenance(tmp_path):
    started = datetime(2024, 3, 5, 12, 0, 7, tzinfo=timezone.utc)
    run = RunDir(tmp_path, started=started)
    plain = {"weapon": {"mass_kg": 12.5, "grid": [0.0, 0.1]}, "name": "light"}
    original = "extends: base.yaml\nweapon: {mass_kg: 12.5}\n"
    digest = run.write_provenance(plain, original, ["designopt", "solve", "light.yaml"])

    resolved = (tmp_path / "config.yaml").read_bytes()
    assert digest == hashlib.sha256(resolved).hexdigest()
    assert yaml.safe_load(resolved) == plain and list(yaml.safe_load(resolved)) == ["weapon", "name"]
    assert (tmp_path / "config_original.yaml").read_text() == original
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["designopt_version"] == designopt.__version__
    assert manifest["started_utc"] == "2024-03-05T12:00:07Z"
    assert manifest["argv"] == ["designopt", "solve", "light.yaml"]
    assert manifest["config_sha256"] == digest
    assert manifest["numpy_version"] == np.__version__
    assert {"python_version", "casadi_version"} <= set(manifest)


def test_force_overwrites_file_by_file_without_clearing(tmp_path):
    (tmp_path / "config.yaml").write_text("old: 1\n")
    (tmp_path / "stale.png").write_bytes(b"old figure")
    run = RunDir(prepare_run_dir(tmp_path, "c.yaml", force=True))
    run.write_yaml("config.yaml", {"new": 2})
    assert (tmp_path / "config.yaml").read_text() == "new: 2\n"
    assert (tmp_path / "stale.png").read_bytes() == b"old figure"
