"""The `animate` command: a simulate run's transient as an MP4 (GIF where no ffmpeg is found)."""
from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from designopt.config import load_config
from designopt.errors import CommandFailed
from designopt.io import animation
from designopt.io.rundir import RunDirError, command_of, write_new_file
from designopt.simulation.robot_run import build_robot_model

#: the suffixes `--out` may name
SUFFIXES = ("mp4", "gif")


def default_suffix() -> str:
    return "mp4" if animation.encoder_available("mp4") else "gif"


def read_history(run_dir: Path, coordinates) -> tuple[np.ndarray, np.ndarray]:
    """(t [s], q [samples x n]) of the model's coordinates from history.csv (columns 'name [unit]')."""
    file = run_dir / "history.csv"
    with open(file, encoding="utf-8") as f:
        header = [h.rsplit(" [", 1)[0] for h in f.readline().strip().split(",")]
    missing = [c for c in ("t", *coordinates) if c not in header]
    if missing:
        raise RunDirError(f"{file}: no column for {', '.join(missing)}; was this run made with its config.yaml?")
    table = np.loadtxt(file, delimiter=",", skiprows=1, ndmin=2)
    return table[:, header.index("t")], table[:, [header.index(c) for c in coordinates]]


def output_path(run_dir: Path, out) -> Path:
    if out is None:
        return run_dir / f"animation.{default_suffix()}"
    out = Path(out)
    suffix = out.suffix.lower().lstrip(".")
    if suffix not in SUFFIXES:
        raise RunDirError(f"{out}: cannot write an animation as {out.suffix or 'a name without a suffix'!r}; "
                          f"expected --out ending in {', '.join('.' + s for s in SUFFIXES)}")
    if not animation.encoder_available(suffix):
        raise RunDirError(f"{out}: writing .mp4 needs ffmpeg, which this machine does not have; use --out "
                          f"{out.with_suffix('.gif')} (Pillow)")
    return out


def run_animate_command(args) -> int:
    run_dir = Path(args.run_dir)
    if not (run_dir / "history.csv").is_file() or not (run_dir / "config.yaml").is_file():
        kind = command_of(run_dir) if run_dir.is_dir() else None
        hint = (f" (a run of `designopt {kind}`, which keeps no time history" +
                (f": simulate its design first, `designopt simulate {run_dir / 'optimized.yaml'}`)" if kind == "optimize" else ")")
                if kind and kind != "simulate" else "")
        raise RunDirError(f"{run_dir}: not a simulate run directory{hint}; expected a directory with history.csv "
                          "and config.yaml, written by `designopt simulate CONFIG`")
    if args.scale <= 0 or args.frame_ms <= 0 or args.fps <= 0:
        raise CommandFailed("animate: --scale, --frame-ms and --fps must be positive", status=2)
    out = output_path(run_dir, args.out)
    if out.exists() and not args.force:
        raise RunDirError(f"{out}: exists; pass --force to overwrite it or choose another --out")
    cfg, _ = load_config(run_dir / "config.yaml")
    model = build_robot_model(cfg)
    t, q = read_history(run_dir, model.coordinates)
    summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8")) if (run_dir / "summary.json").is_file() else {}
    t_frames = np.arange(t[0], t[-1] + 1e-12, 1e-3 * args.frame_ms)
    frames = animation.robot_frames(model, t, q, t_frames, scale=args.scale,
                                    shot_exit_times_s=summary.get("shot_exit_times_s", ()))
    title = f"{run_dir.name}: {cfg.aim.elevation_deg:g} deg elevation, {cfg.aim.azimuth_deg:g} deg azimuth"
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="designopt-animate-") as work:
        draft = Path(work) / f"animation{out.suffix}"
        animation.render(frames, draft, fps=args.fps, title=title, wheel_radius_m=cfg.robot.geometry.wheel_radius_m)
        path = write_new_file(out, draft.read_bytes(), force=args.force)
    if not args.quiet:
        print(f"designopt animate: {len(t_frames)} frames ({args.frame_ms:g} ms of the run each, {args.fps} per "
              f"second), displacements x{args.scale:g}, {time.perf_counter() - start:.1f} s -> {path}")
    return 0
