"""An animation of a simulated transient: the robot in side and front view, its motion on the
tires, suspension and ground exaggerated, the gun recoiling and the bolt cycling to scale.

The drawing is the model's own kinematic chain (``RobotModel.points``, eq. 2's transfer
matrices) evaluated at each frame's coordinates, so a rigid body stays rigid at any scale: the
robot's coordinates are taken ``scale`` times as far from the rest state as they went, the
gun's ``recoil`` and the carrier's ``bolt`` as they are.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from designopt.io.plots import _pyplot
from designopt.model.robot import RobotModel

#: coordinates drawn to scale: the weapon's own strokes are large enough to see
TO_SCALE = ("recoil", "bolt")


@dataclass(frozen=True)
class Frames:
    """The robot at each frame: ``points[name]`` is (frames, 3) in world axes [m]; ``t_s`` the
    simulated time of each frame; ``rounds_out[k]`` how many shots have left the muzzle by then."""

    t_s: np.ndarray
    points: dict
    rounds_out: np.ndarray
    rounds: int
    scale: float


def robot_frames(model: RobotModel, t_s: np.ndarray, q: np.ndarray, t_frames: np.ndarray, *, scale: float,
                 shot_exit_times_s=()) -> Frames:
    """Interpolate the coordinates ``q`` (samples x n, at times ``t_s``; the first sample is the
    rest state) to ``t_frames``, exaggerate the robot's motion by ``scale`` and evaluate the
    drawing points there."""
    q_frames = np.column_stack([np.interp(t_frames, t_s, q[:, j]) for j in range(q.shape[1])])
    q_rest = q[0]
    gain = np.array([1.0 if name in TO_SCALE else scale for name in model.coordinates])
    q_draw = q_rest + gain * (q_frames - q_rest)
    names = list(model.points)
    points = ca.Function("drawing_points", [model.q], [ca.horzcat(*(model.points[n] for n in names))])
    # one call over every frame (map): 3 x (frames * points), frame by frame
    xyz = np.asarray(points.map(len(t_frames))(q_draw.T)).reshape(3, len(t_frames), len(names))
    exits = np.asarray(shot_exit_times_s, dtype=float)
    return Frames(t_s=t_frames, points={n: xyz[:, :, i].T for i, n in enumerate(names)},
                  rounds_out=np.searchsorted(exits, t_frames, side="right"), rounds=len(exits), scale=scale)


#: the outlines drawn in both views: chassis box edges, the turret post, the barrel
_CHASSIS = [("front", "left"), ("rear", "left"), ("rear", "right"), ("front", "right")]


def _polyline(points: dict, names: list, k: int, axes: tuple) -> tuple:
    xyz = np.array([points[n][k] for n in names])
    return xyz[:, axes[0]], xyz[:, axes[1]]


def _chassis_loop(level: str) -> list:
    names = [f"chassis_{fb}_{side}_{level}" for fb, side in _CHASSIS]
    return names + names[:1]


def render(frames: Frames, path, *, fps: int, title: str, wheel_radius_m: float, dpi: int = 90) -> None:
    """Write the animation to ``path``: MP4 through ffmpeg or GIF through Pillow, by its suffix.

    The axes, ticks and ground are drawn once; each frame redraws only the robot over that
    background (blitting): a full redraw of the figure per frame took 4x as long."""
    plt = _pyplot()

    fig, (side, front) = plt.subplots(1, 2, figsize=(10.0, 4.6), dpi=dpi, gridspec_kw={"width_ratios": [1.35, 1.0]})
    views = ((side, (0, 2), "x forward [m]", "side view (from the robot's right)"),
             (front, (1, 2), "y, the robot's left [m]", "front view (from ahead)"))
    P = frames.points
    every = np.concatenate([p for p in P.values()])
    moving, updates = [], []
    for ax, axes, xlabel, name in views:
        lo, hi = every[:, axes].min(axis=0) - wheel_radius_m, every[:, axes].max(axis=0) + wheel_radius_m
        lo[1] = min(lo[1], -0.05)
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), xlabel=xlabel, ylabel="z up [m]", title=name)
        ax.set_aspect("equal")
        ax.axhspan(lo[1], 0.0, color="0.85", zorder=0)
        ax.axhline(0.0, color="0.4", lw=0.8)
        rest = _polyline(P, ["breech", "muzzle"], 0, axes)
        ax.plot(rest[0], rest[1], color="0.5", lw=1, ls="--", label="barrel at rest")
        for names, style in ((_chassis_loop("deck"), dict(color="C0", lw=1.5)),
                             (_chassis_loop("low"), dict(color="C0", lw=1.0)),
                             (["turret_base", "trunnion"], dict(color="C7", lw=3)),
                             (["breech", "muzzle"], dict(color="k", lw=3, solid_capstyle="butt", label="barrel")),
                             (["breech", "carrier"], dict(color="C3", lw=1.2, marker="s", ms=5, markevery=[1],
                                                          label="bolt carrier (behind the breech)")),
                             ([f"{w}_contact" for w in ("front_left", "front_right", "rear_left", "rear_right")],
                              dict(marker="v", color="C2", ms=5, ls="", label="tire contact"))):
            line = ax.plot([], [], animated=True, **style)[0]
            moving.append(line)
            updates.append(lambda k, line=line, names=names, axes=axes: line.set_data(*_polyline(P, names, k, axes)))
        posts = [n for fb, sd in _CHASSIS for n in (f"chassis_{fb}_{sd}_low", f"chassis_{fb}_{sd}_deck")]
        line = ax.plot([], [], color="C0", lw=0.8, animated=True)[0]
        moving.append(line)
        updates.append(lambda k, line=line, axes=axes: line.set_data(*_segments(P, posts, k, axes)))
        for w in ("front_left", "front_right", "rear_left", "rear_right"):
            circle = ax.add_patch(plt.Circle((0, 0), wheel_radius_m, fill=False, color="0.3", lw=1.2, animated=True))
            moving.append(circle)
            updates.append(lambda k, c=circle, w=w, axes=axes: setattr(c, "center", tuple(P[f"{w}_wheel"][k][list(axes)])))
    fig.legend(*side.get_legend_handles_labels(), loc="lower left", fontsize=7, ncol=2, frameon=False)
    clock = fig.text(0.98, 0.03, "", ha="right", family="monospace", animated=True)
    moving.append(clock)
    fig.suptitle(f"{title}: robot displacements x{frames.scale:g} (recoil and bolt to scale)", fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for k in range(len(frames.t_s)):
        canvas.restore_region(background)
        for update in updates:
            update(k)
        clock.set_text(f"t = {1e3 * frames.t_s[k]:7.1f} ms   rounds out of the muzzle: "
                       f"{frames.rounds_out[k]} of {frames.rounds}")
        for artist in moving:
            fig.draw_artist(artist)
        images.append(np.asarray(canvas.buffer_rgba())[:, :, :3].copy())
    plt.close(fig)
    _encode(images, path, fps)


def _segments(points: dict, names: list, k: int, axes: tuple) -> tuple:
    """Separate segments between consecutive pairs of ``names`` (NaN breaks the line)."""
    x, z = _polyline(points, names, k, axes)
    return np.insert(x, range(2, len(x), 2), np.nan), np.insert(z, range(2, len(z), 2), np.nan)


def _encode(images: list, path, fps: int) -> None:
    path = str(path)
    if path.lower().endswith(".mp4"):
        import subprocess

        from matplotlib import rcParams
        height, width, _ = images[0].shape
        cmd = [rcParams["animation.ffmpeg_path"], "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
               "-s", f"{width}x{height}", "-r", str(fps), "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2",
               "-pix_fmt", "yuv420p", "-vcodec", "libx264", path]
        subprocess.run(cmd, input=b"".join(i.tobytes() for i in images), check=True)
        return
    from PIL import Image

    # one palette for every frame (the drawing has few colours): no per-frame dithering flicker
    first = Image.fromarray(images[0]).quantize(colors=64, method=Image.Quantize.MEDIANCUT)
    rest = [Image.fromarray(i).quantize(palette=first, dither=Image.Dither.NONE) for i in images[1:]]
    first.save(path, save_all=True, append_images=rest, duration=round(1000 / fps), loop=0, optimize=False)


def encoder_available(suffix: str) -> bool:
    """Whether this machine can write ``suffix`` (mp4 needs ffmpeg; gif needs only Pillow)."""
    from matplotlib import animation
    return animation.writers.is_available("ffmpeg" if suffix == "mp4" else "pillow")
