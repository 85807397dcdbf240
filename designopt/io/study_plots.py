"""Plots that set designs side by side: baseline against optimum (every DOF, wheel loads, recoil,
muzzle error, the groups at the target) and the Pareto front, in engineering units."""
from __future__ import annotations

import numpy as np

from designopt.io.plots import _SIGN, _figure, _impacts, _target_axes


def overlay_plots(baseline, optimized):
    """Baseline and optimized pitch and x from their rest states, for the burst (RobotRun each)."""
    fig, axes = _figure(2, 1, height=2.6)
    for run, label, style in ((baseline, "baseline", "--"), (optimized, "optimized", "-")):
        model, traj = run.model, run.traj
        rm = model.robot
        for ax, name, scale, unit in ((axes[0], "pitch", 1e3, "mrad"), (axes[1], "x", 1e3, "mm")):
            dev = traj.x[model.index(name)] - run.model.q_rest[rm.index(name)]
            ax.plot(1e3 * traj.t, scale * dev, style, label=label)
            ax.set_ylabel(f"{name} [{unit}]" + (f"\n({_SIGN[name]})" if name in _SIGN else ""))
            ax.grid(alpha=0.3)
    axes[0].legend()
    rounds = baseline.metrics.get("rounds", 1)
    axes[0].set_title("Baseline and optimized design under " + (f"a {rounds}-round burst" if rounds > 1 else "a single shot"))
    axes[1].set_xlabel("time [ms]")
    fig.tight_layout()
    return {"pitch_x.png": fig}


def comparison_files(runs: dict) -> list[str]:
    """The names of the figures ``comparison_plots(runs)`` draws, without drawing them."""
    have_target = all("dispersion_impact_horizontal_m" in run.metrics for run in runs.values())
    return ["compare_dofs.png", "compare_wheel_loads.png", "compare_muzzle.png"] + (
        ["compare_target.png"] if have_target else [])


def comparison_plots(runs: dict, *, wheel_load_margin_N=None, recoil_limit_m=None) -> dict:
    """Designs side by side (label -> RobotRun; the first dashed): every DOF from its own rest
    state with each design's peak marked, the wheel loads with the required margin, the
    muzzle error of every round and the groups at the target."""
    styles = ["--", "-", ":", "-."]
    first = next(iter(runs.values()))
    # every design's DOFs (a rigid reference has no recoil coordinate; the elastic designs do)
    names = list(dict.fromkeys(c for run in runs.values() for c in run.model.robot.coordinates
                               if c != "bolt" and not c.endswith("_hub")))
    figs = {}
    fig, axes = _figure(len(names), 1, height=1.9)
    for ax, name in zip(axes, names):
        scale, unit = (1e3, "mm") if name in ("x", "y", "z", "recoil") else (1e3, "mrad")
        for j, ((label, run), style) in enumerate(zip(runs.items(), styles)):
            model, traj = run.model, run.traj
            if name not in model.robot.coordinates:
                continue
            dev = scale * (traj.x[model.index(name)] - model.q_rest[model.robot.index(name)])
            line, = ax.plot(1e3 * traj.t, dev, style, label=label, color=f"C{j}")   # a design's colour in every panel
            k = int(np.argmax(np.abs(dev)))
            ax.plot([1e3 * traj.t[k]], [dev[k]], "o", ms=4, color=line.get_color())
            # each design's label a line higher, so that peaks at one place stay readable
            ax.annotate(f"{abs(dev[k]):.3g}", (1e3 * traj.t[k], dev[k]), fontsize=7, color=line.get_color(),
                        xytext=(4, 2 + 8 * j), textcoords="offset points")
        if name == "recoil" and recoil_limit_m is not None:
            for sign in (1, -1):
                ax.axhline(sign * scale * recoil_limit_m, color="C3", lw=0.8, ls="--",
                           label="travel limit" if sign > 0 else None)
        ax.set_ylabel(f"{name} [{unit}]" + (f"\n({_SIGN[name]})" if name in _SIGN else ""))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("time [ms]")
    fig.suptitle("Every DOF from its rest state, " + " vs ".join(runs) + " (dots: peaks)", fontsize=10)
    fig.tight_layout()
    figs["compare_dofs.png"] = fig

    wheels = [n.removesuffix("_load") for n in first.model.signal_names if n.endswith("_load")]
    fig, axes = _figure(2, 2, height=2.6)
    for ax, wheel in zip(axes, wheels):
        for (label, run), style in zip(runs.items(), styles):
            load = run.signals[list(run.model.signal_names).index(f"{wheel}_load")]
            ax.plot(1e3 * run.traj.t, load, style, label=f"{label} (least {np.min(load):.0f} N)")
        if wheel_load_margin_N is not None:
            ax.axhline(wheel_load_margin_N, color="C3", lw=0.8, ls="--", label=f"margin {wheel_load_margin_N:g} N")
        ax.set(title=wheel, xlabel="time [ms]", ylabel="load [N]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    figs["compare_wheel_loads.png"] = fig

    fig, (ax,) = _figure(height=3.0)
    width, top = 0.8 / len(runs), 0.0
    for j, (label, run) in enumerate(runs.items()):
        errors = 1e3 * np.atleast_1d(run.metrics["muzzle_error_rad"])
        bars = ax.bar(np.arange(errors.size) + 1 + (j - (len(runs) - 1) / 2) * width, errors, width, label=label)
        ax.bar_label(bars, fmt="%.3g", fontsize=7)
        top = max(top, float(np.max(errors, initial=0.0)))
    ax.set_ylim(0, 1.35 * top if top > 0 else 1.0)   # room for the labels and the legend
    ax.set(xlabel="round", ylabel="muzzle error at shot exit [mrad]",
           title="Pointing error of each round against the aim at rest")
    ax.set_xticks(np.arange(np.atleast_1d(first.metrics["muzzle_error_rad"]).size) + 1)
    ax.grid(alpha=0.3, axis="y")
    ax.legend()
    fig.tight_layout()
    figs["compare_muzzle.png"] = fig
    figs.update(groups_plot(runs))
    return figs


def pareto_plots(records: dict, front: list, knee, objectives, shown: dict, baseline: dict, paths, unit_of):
    """The front (non-dominated points, the dominated ones faint, the baseline and the knee
    marked) and each design variable along it, against the first objective. ``shown``: each
    objective's (unit, factor from SI) on the axes (designopt.units.engineering)."""
    o1, o2 = objectives[:2]
    done = {k: r for k, r in records.items() if r["objectives"]}
    pts = sorted(front, key=lambda k: done[k]["objectives"][o1])

    def v(keys, o):
        return [shown[o][1] * (baseline[o] if k == "baseline" else done[k]["objectives"][o]) for k in keys]

    def label(o):
        return f"{o} [{shown[o][0]}]"

    along = _design_along(done, pts, v(pts, o1), f"{label(o1)} along the front", paths, unit_of)
    if len(objectives) == 3:
        return {"front.png": _front_projections(done, front, knee, objectives, v, label), "design_along_front.png": along}
    fig, axes = _figure(1, 1, height=4.0)
    ax = axes[0]
    ax.plot(v(pts, o1), v(pts, o2), "o-", label="front")
    others = [k for k in done if k not in front]
    if others:
        ax.plot(v(others, o1), v(others, o2), "x", color="0.6", label="dominated / infeasible")
    ax.plot(v(["baseline"], o1), v(["baseline"], o2), "s", color="k", label="baseline")
    if knee is not None:
        ax.plot(v([knee], o1), v([knee], o2), "*", ms=14, color="C3", label=f"knee (point {knee})")
    ax.set(xlabel=label(o1), ylabel=label(o2), title=f"Pareto front: {o1} vs {o2}")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return {"front.png": fig, "design_along_front.png": along}


def _design_along(done, pts, first, xlabel, paths, unit_of):
    """Each design variable along the front, against the first objective (``first``, drawn)."""
    fig, axes = _figure(len(paths), 1, height=2.2)
    for j, (ax, path) in enumerate(zip(axes, paths)):
        ax.plot(first, [done[k]["theta"][j] for k in pts], "o-")
        ax.set_ylabel(f"{path.rsplit('.', 2)[-2]}.{path.rsplit('.', 1)[-1]}\n[{unit_of(path)}]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(xlabel)
    fig.tight_layout()
    return fig


def _front_projections(done, front, knee, objectives, v, label):
    """A three-objective front as its three pairwise projections, coloured by the third objective."""
    fig, axes = _figure(1, 3, height=4.0)
    fig.set_size_inches(15.0, 4.4)
    others = [k for k in done if k not in front]
    for ax, (a, b, c) in zip(axes, [(0, 1, 2), (0, 2, 1), (1, 2, 0)]):
        oa, ob, oc = objectives[a], objectives[b], objectives[c]
        sc = ax.scatter(v(front, oa), v(front, ob), c=v(front, oc), cmap="viridis", label="front")
        fig.colorbar(sc, ax=ax, label=label(oc))
        if others:
            ax.plot(v(others, oa), v(others, ob), "x", color="0.6", label="dominated / infeasible")
        ax.plot(v(["baseline"], oa), v(["baseline"], ob), "s", color="k", label="baseline")
        if knee is not None:
            ax.plot(v([knee], oa), v([knee], ob), "*", ms=14, color="C3", label=f"knee (point {knee})")
        ax.set(xlabel=label(oa), ylabel=label(ob))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Pareto front: {' vs '.join(objectives)} (pairwise projections)")
    fig.tight_layout()
    return fig


def groups_plot(runs: dict) -> dict:
    """Each design's group at the target (label -> RobotRun), the rounds numbered, the group sizes
    in the legend; {} when the runs have no target."""
    if not all("dispersion_impact_horizontal_m" in run.metrics for run in runs.values()):
        return {}
    fig, (ax,) = _figure(height=5.0)
    for j, (label, run) in enumerate(runs.items()):
        m = run.metrics
        size = (f": spread {m['dispersion_extreme_spread_mm']:.1f} mm, mean radius {m['dispersion_mean_radius_mm']:.1f} mm"
                if len(m["dispersion_impact_horizontal_m"]) > 1 else "")
        _impacts(ax, m["dispersion_impact_horizontal_m"], m["dispersion_impact_vertical_m"], f"C{j}", label + size,
                 marker="osD^"[j % 4])
    _target_axes(ax, f"Groups at {next(iter(runs.values())).metrics['dispersion_range_m']:g} m (flat fire)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return {"compare_target.png": fig}
