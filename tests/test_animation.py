"""`designopt animate`: the drawing is the model's kinematic chain (rigid bodies stay rigid at any
exaggeration, the weapon's strokes are drawn to scale), and the command writes a movie of one frame
per --frame-ms, refusing what it must not overwrite or cannot read."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from designopt.cli import main
from designopt.config import load_config
from designopt.io.animation import robot_frames
from designopt.simulation.robot_run import build_robot_model

ROOT = Path(__file__).resolve().parents[1]
SINGLE = ROOT / "configs" / "paper_single_15deg.yaml"


@pytest.fixture(scope="module")
def paper():
    cfg, plain = load_config(SINGLE)
    return cfg, plain, build_robot_model(cfg)


def history(model, t, amplitude: dict):
    """Coordinates that start at rest (0) and swing in the named ones: sin(2 pi 20 t) * amplitude."""
    q = np.zeros((len(t), model.n))
    for name, a in amplitude.items():
        q[:, model.index(name)] = a * np.sin(2 * np.pi * 20 * t)
    return q


def distance(frames, a, b):
    return np.linalg.norm(frames.points[a] - frames.points[b], axis=1)


def test_exaggerated_bodies_stay_rigid_and_the_weapon_strokes_stay_to_scale(paper):
    cfg, _, model = paper
    geo = cfg.robot.geometry
    t = np.linspace(0, 0.1, 41)
    swing = {"x": 1e-3, "z": -2e-4, "roll": 1e-3, "pitch": 3e-3, "bolt": 0.1, "front_left_hub": 1e-3}
    q = history(model, t, swing)
    true, big = (robot_frames(model, t, q, t, scale=k) for k in (1.0, 50.0))
    for f in (true, big):
        # the barrel, body 4: its length; the chassis box, body 1: every edge
        assert distance(f, "breech", "muzzle") == pytest.approx(geo.muzzle_x_m - geo.breech_x_m, abs=1e-12)
        for a, b in (("chassis_front_left_low", "chassis_rear_left_low"), ("chassis_front_left_low", "chassis_front_right_deck"),
                     ("chassis_rear_right_deck", "turret_base")):
            assert np.ptp(distance(f, a, b)) < 1e-12, (a, b)
        # the carrier moves on the barrel axis by bolt from its in-battery station, unexaggerated
        station = cfg.robot.bodies.bolt_carrier.cg_m[0] - geo.breech_x_m
        assert distance(f, "carrier", "breech") == pytest.approx(np.abs(station - q[:, model.index("bolt")]), abs=1e-12)
        # a front wheel's centre is its hub, a wheel radius above the contact point
        assert distance(f, "front_left_wheel", "front_left_contact") == pytest.approx(geo.wheel_radius_m, abs=1e-12)
    # the robot's rotations are exaggerated: the deck's pitch is 50 times the true one
    def pitch(f):
        d = f.points["chassis_front_left_deck"] - f.points["chassis_rear_left_deck"]
        return np.arctan2(-d[:, 2], d[:, 0])
    assert pitch(big) == pytest.approx(50 * pitch(true), rel=1e-9, abs=1e-12)


def test_a_translation_is_drawn_scale_times_as_far_and_rounds_are_counted(paper):
    _, _, model = paper
    t = np.linspace(0, 0.05, 11)
    q = history(model, t, {"x": 1e-3})
    t_frames = np.linspace(0, 0.05, 7)   # between the samples: interpolated
    frames = robot_frames(model, t, q, t_frames, scale=30.0, shot_exit_times_s=[0.001, 0.02])
    moved = frames.points["turret_base"] - frames.points["turret_base"][0]
    x_true = np.interp(t_frames, t, q[:, model.index("x")])
    assert moved[:, 0] == pytest.approx(30 * x_true, abs=1e-12) and np.abs(moved[:, 1:]).max() < 1e-12
    assert frames.rounds == 2 and list(frames.rounds_out) == [0, 1, 1, 2, 2, 2, 2]


@pytest.fixture
def run_dir(paper, tmp_path):
    """A simulate-like run directory: config.yaml, a history.csv of swinging coordinates, summary.json."""
    _, plain, model = paper
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(yaml.safe_dump(plain, sort_keys=False))
    t = np.linspace(0, 0.06, 61)
    q = history(model, t, {"pitch": 2e-3, "z": 2e-4, "bolt": 0.1})
    header = ["t [s]", *(f"{c} [-]" for c in model.coordinates)]
    (run / "history.csv").write_text(",".join(header) + "\n" +
                                     "\n".join(",".join(map(repr, row)) for row in np.column_stack([t, q]).tolist()))
    (run / "summary.json").write_text(json.dumps({"shot_exit_times_s": [0.0007]}))
    (run / "manifest.json").write_text(json.dumps({"argv": ["designopt", "simulate", str(SINGLE)]}))
    return run


def test_animate_writes_a_frame_per_frame_ms_and_refuses_to_overwrite(run_dir, capsys):
    from PIL import Image
    out = run_dir / "motion.gif"
    assert main(["animate", str(run_dir), "--frame-ms", "10", "--out", str(out)]) == 0
    assert "7 frames (10 ms of the run each" in capsys.readouterr().out
    with Image.open(out) as movie:
        assert movie.n_frames == 7 and movie.size[0] > movie.size[1] > 200
    before = out.read_bytes()
    assert main(["animate", str(run_dir), "--frame-ms", "20", "--out", str(out)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err and out.read_bytes() == before
    assert main(["animate", str(run_dir), "--frame-ms", "20", "--out", str(out), "--force", "-q"]) == 0
    with Image.open(out) as movie:
        assert movie.n_frames == 4
    assert capsys.readouterr().out == ""
    assert sorted(p.name for p in run_dir.iterdir()) == ["config.yaml", "history.csv", "manifest.json", "motion.gif",
                                                         "summary.json"]   # no temporary file left


@pytest.mark.parametrize("case, needles", [
    ("optimize", ["a run of `designopt optimize`", "designopt simulate", "optimized.yaml"]),
    ("missing", ["not a simulate run directory", "history.csv"]),
    ("suffix", ["cannot write an animation as '.avi'", ".mp4, .gif"]),
    ("scale", ["--scale, --frame-ms and --fps must be positive"]),
])
def test_animate_refuses_what_it_cannot_draw_or_write(run_dir, tmp_path, capsys, case, needles):
    args = ["animate", str(run_dir)]
    if case == "optimize":
        (run_dir / "history.csv").unlink()
        (run_dir / "manifest.json").write_text(json.dumps({"argv": ["designopt", "optimize", "x.yaml"]}))
    elif case == "missing":
        args = ["animate", str(tmp_path / "nowhere")]
    elif case == "suffix":
        args += ["--out", str(tmp_path / "motion.avi")]
    else:
        args += ["--scale", "0"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert all(n in err for n in needles), err
    assert "Traceback" not in err and not list(tmp_path.glob("**/*.gif")) and not list(tmp_path.glob("**/*.avi"))


def test_the_drawing_points_build_when_the_geometry_is_symbolic(paper):
    """A compiled model's values are symbols (robot_run.model_values): the drawing points must not
    branch on them (a Python max() did)."""
    import casadi as ca

    from designopt.simulation.robot_run import model_values
    cfg, _, numeric = paper
    robot, _, c, values = model_values(cfg)
    f = ca.Function("points", [robot.q, c], [robot.points["turret_base"], robot.points["muzzle"]])
    q = np.zeros(robot.n)
    for got, name in zip(f(q, values), ("turret_base", "muzzle")):
        want = ca.Function("p", [numeric.q], [numeric.points[name]])(q)
        assert np.allclose(np.asarray(got), np.asarray(want), atol=1e-12), name
