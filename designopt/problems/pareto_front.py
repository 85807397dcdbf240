"""A Pareto front's analysis: which points are non-dominated, the hypervolume they dominate (two
or three objectives, exact) and the knee (the point farthest from the line or plane through the
extremes, objectives rescaled to [0, 1])."""
from __future__ import annotations

import numpy as np


def nondominated(F: np.ndarray) -> np.ndarray:
    """Mask of the rows of F (minimized objectives) that no other row dominates."""
    keep = np.ones(len(F), bool)
    for i in range(len(F)):
        others = np.delete(F, i, axis=0)
        dominated = np.any(np.all(others <= F[i], axis=1) & np.any(others < F[i], axis=1))
        keep[i] = not dominated
    return keep


def hypervolume_2d(F: np.ndarray, ref) -> float:
    """Area dominated by the points F (n x 2, minimized) and bounded by ``ref``."""
    pts = np.array([f for f in F if np.all(f < ref)])
    if pts.size == 0:
        return 0.0
    pts = pts[np.argsort(pts[:, 0])]
    area, f2_prev = 0.0, ref[1]
    for f1, f2 in pts:
        if f2 < f2_prev:
            area += (ref[0] - f1) * (f2_prev - f2)
            f2_prev = f2
    return float(area)


def hypervolume(F: np.ndarray, ref) -> float:
    """Volume dominated by the points F (n x 2 or n x 3, minimized) and bounded by ``ref``.

    Exact: two objectives by the staircase, three by slicing along f3 (between consecutive f3
    values the dominated region is the 2-D staircase of the points below the slice)."""
    F, ref = np.atleast_2d(np.asarray(F, float)), np.asarray(ref, float)
    if F.shape[1] == 2:
        return hypervolume_2d(F, ref)
    pts = F[np.all(F < ref, axis=1)]
    pts = pts[np.argsort(pts[:, 2])]
    volume = 0.0
    for i in range(len(pts)):
        top = pts[i + 1, 2] if i + 1 < len(pts) else ref[2]
        if top > pts[i, 2]:
            volume += hypervolume_2d(pts[:i + 1, :2], ref[:2]) * (top - pts[i, 2])
    return float(volume)


def knee_index(F: np.ndarray) -> int:
    """The point farthest from the line (two objectives) or plane (three) through the extreme
    points (each minimizing one objective), on the side of the origin, in objectives rescaled to
    [0, 1] by the front's range (row index into F)."""
    lo, hi = F.min(axis=0), F.max(axis=0)
    G = (F - lo) / np.where(hi > lo, hi - lo, 1.0)
    ext = np.array([G[np.argmin(G[:, j])] for j in range(G.shape[1])])
    # the normal of the hyperplane through the extreme points: the null space of their differences
    _, sv, vt = np.linalg.svd(ext[1:] - ext[0])
    if len(sv) < G.shape[1] - 1 or sv[-1] <= 1e-12 * max(sv[0], 1e-300):
        return int(np.argmin(G.sum(axis=1)))  # the extremes do not span a hyperplane (e.g. one point)
    normal = vt[-1]
    if normal.sum() > 0:
        normal = -normal  # positive towards the origin (below the chord/plane of a convex front)
    return int(np.argmax((G - ext[0]) @ normal))
