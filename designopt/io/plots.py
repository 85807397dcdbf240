"""PNG plots of run outputs (matplotlib, headless)."""
from __future__ import annotations

import functools

import numpy as np


@functools.cache
def _pyplot():
    """matplotlib.pyplot, imported on the first plot (about 1 s that a run which plots nothing,
    or plots at its end, should not pay first), headless: run directories are written on
    machines without a screen."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def import_pyplot() -> None:
    """Import matplotlib.pyplot now (a plotting worker's first task, while its run simulates)."""
    _pyplot()


def _figure(rows=1, cols=1, height=3.2):
    fig, axes = _pyplot().subplots(rows, cols, figsize=(7.0 * cols if cols > 1 else 7.0, height * rows), squeeze=False)
    return fig, axes.ravel()


def weapon_plots(t, columns: dict, rounds_cycle_end: float, events=(), measured=None):
    """The paper's Figs. 7, 8, 10a, 11a and 5 for a rigid-mount run: {file name: figure}.

    ``events``: (time s, label) drawn on the carrier plot; ``measured``: the paper's measured
    carrier peaks (``bolt_v_max_m_s``, ``bolt_stroke_m``) drawn beside the model's."""
    ms = 1e3 * t
    figs = {}
    bore = columns["t_bore_mask"]
    fig, (ax,) = _figure()
    ax.plot(ms[bore], columns["p_mean"][bore] / 1e6, label="bore, space-mean")
    ax.plot(ms, columns["p_breech"] / 1e6, "--", label="breech (Lagrange; Bravin after exit)")
    ax.plot(ms, columns["p_chamber"] / 1e6, label="gas chamber")
    ax.set_xlim(0, max(3.0, 1.5 * ms[bore].max()))
    ax.set(xlabel="time [ms]", ylabel="pressure [MPa]", title="Bore and gas-chamber pressure (paper Fig. 7)")
    ax.legend(); ax.grid(alpha=0.3)
    fig.tight_layout()
    figs["pressure.png"] = fig

    fig, (ax,) = _figure()
    ax.plot(columns["projectile_travel"][bore] * 1e3, columns["projectile_velocity"][bore])
    ax.set(xlabel="projectile travel [mm]", ylabel="projectile velocity [m/s]",
           title="Projectile velocity in the bore (paper Fig. 8)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    figs["projectile_velocity.png"] = fig

    fig, (a1, a2) = _figure(2, 1)
    a1.plot(ms, columns["carrier_velocity"], label="model")
    a1.set(ylabel="carrier velocity [m/s]\n(+ rearward)", title="Bolt carrier (paper Figs. 10a and 11a)")
    a2.plot(ms, columns["carrier_travel"] * 1e3, label="model")
    a2.set(xlabel="time [ms]", ylabel="carrier travel [mm]")
    if measured:
        a1.axhline(measured["bolt_v_max_m_s"], color="C3", ls="--", lw=1,
                   label=f"paper, measured peak {measured['bolt_v_max_m_s']:g} m/s")
        a2.axhline(1e3 * measured["bolt_stroke_m"], color="C3", ls="--", lw=1,
                   label=f"paper, measured stroke {1e3 * measured['bolt_stroke_m']:g} mm")
    styles = {"shot exit": ("C2", ":"), "max travel": ("0.4", "-."), "battery": ("C1", "--")}
    drawn = set()
    for time_s, label in events:
        color, ls = styles.get(label, ("0.6", ":"))
        for a in (a1, a2):
            a.axvline(1e3 * time_s, color=color, ls=ls, lw=0.8, label=None if label in drawn or a is a2 else label)
        drawn.add(label)
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    figs["carrier.png"] = fig

    fig, (a1, a2) = _figure(2, 1)
    cycle = t <= rounds_cycle_end
    a1.plot(ms[cycle], columns["F_sum"][cycle] / 1e3)
    a1.set(ylabel="F_sum [kN]", title="Resultant force on the receiver over the first cycle (paper Fig. 5, eq. 23)")
    late = cycle & (t > 3e-3)
    a2.plot(ms[late], columns["F_sum"][late])
    # symmetric log: the spring and buffer forces (~100 N) beside the front-stop impact (tens of kN),
    # which the rows now resolve
    a2.set_yscale("symlog", linthresh=100.0)
    a2.set(xlabel="time [ms]", ylabel="F_sum after 3 ms [N]\n(linear within +-100 N)")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    figs["force.png"] = fig
    return figs


def close(figs: dict) -> None:
    for fig in figs.values():
        _pyplot().close(fig)



#: a DOF whose deviation from rest stays below this (in mm or mrad) is drawn as zero, not autoscaled
#: (roll at 0 deg azimuth is ~1e-16 mrad of round-off, which autoscaling turned into a "signal")
_ZERO_MM_MRAD = 1e-9
#: the sign of each angle, on its axis
_SIGN = {"pitch": "+ nose down", "roll": "+ right side down", "yaw": "+ nose left"}


def robot_plots(t, dofs: dict, rest: dict, loads: dict, force, shot_times, figures_note: str = ""):
    """Every DOF vs time from the equilibrium, wheel loads, force. ``figures_note``: the paper's
    figures the run compares with, for the title (e.g. "cf. paper Figs. 12-13"), or ""."""
    ms = 1e3 * t
    figs = {}
    names = [n for n in dofs if n != "bolt"]
    fig, axes = _figure(len(names) + 1, 1, height=1.9)
    for ax, name in zip(axes, names):
        dev = dofs[name] - rest[name]
        scale, unit = (1e3, "mm") if name in ("x", "y", "z", "recoil") or name.endswith("hub") else (1e3, "mrad")
        ax.plot(ms, scale * dev)
        ax.set_ylabel(f"{name} [{unit}]" + (f"\n({_SIGN[name]})" if name in _SIGN else ""))
        if np.max(np.abs(scale * dev), initial=0.0) < _ZERO_MM_MRAD:
            ax.set_ylim(-1.0, 1.0)
            ax.text(0.01, 0.8, "zero (round-off only)", transform=ax.transAxes, fontsize=8, color="0.4")
        for ts in shot_times:
            ax.axvline(1e3 * ts, color="0.7", lw=0.8)
        ax.grid(alpha=0.3)
    axes[-1].plot(ms, 1e3 * dofs["bolt"])
    axes[-1].set(ylabel="bolt [mm]", xlabel="time [ms]")
    axes[-1].grid(alpha=0.3)
    fig.suptitle("Robot DOFs from the static equilibrium (grey: shot exits)" + (f", {figures_note}" if figures_note
                                                                               else ""), fontsize=10)
    fig.tight_layout()
    figs["dofs.png"] = fig

    fig, (ax,) = _figure()
    # wheels with equal loads (the two rear wheels share the rear beam's) are drawn over each
    # other: a line style each keeps every one visible
    for (name, values), style in zip(loads.items(), ("-", "--", "-.", ":")):
        ax.plot(ms, values, style, label=name)
    ax.axhline(0.0, color="k", lw=0.8, label="lift-off (0 N)")
    ax.set(xlabel="time [ms]", ylabel="wheel load [N]", title="Normal ground force on each wheel")
    ax.legend(); ax.grid(alpha=0.3)
    fig.tight_layout()
    figs["wheel_loads.png"] = fig

    fig, (ax,) = _figure()
    ax.plot(ms, force / 1e3)
    ax.set(xlabel="time [ms]", ylabel="F_sum [kN]", title="Force of the weapon on the robot (eq. 23), rearward positive")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    figs["force.png"] = fig
    return figs


def convergence_plot(rows: list, paths: list, reference: str = "start") -> dict:
    """An optimization's iterations (designopt.io.progress rows): the objective, the
    largest constraint violation, and each design variable over its value at the start."""
    from matplotlib.ticker import MaxNLocator
    fig, axes = _figure(3, 1, height=2.3)
    it = [r["iteration"] for r in rows]
    axes[0].plot(it, [r["objective"] for r in rows], "o-", ms=3)
    axes[0].axhline(1.0, color="0.5", lw=0.8, ls="--", label=f"1 = the {reference}")
    axes[0].set_ylabel("objective [-]")
    axes[0].legend(loc="upper right")
    floor = 1e-12   # a feasible iterate (violation 0) is drawn on the floor
    axes[1].semilogy(it, [max(r["constraint_violation"], floor) for r in rows], "o-", ms=3, color="C3")
    axes[1].set_ylim(bottom=floor / 3)
    axes[1].set_ylabel("violation [scaled]")
    axes[1].text(0.01, 0.04, f"{floor:g}: feasible", transform=axes[1].transAxes, fontsize=7, color="0.4")
    for path in paths:
        start = rows[0][path] if rows[0][path] != 0 else 1.0
        axes[2].plot(it, [r[path] / start for r in rows], "o-", ms=3, label=path.split(".", 1)[-1])
    axes[2].set_ylabel("design / start [-]")
    axes[2].set_xlabel("IPOPT iteration")
    axes[2].legend(fontsize=7, loc="best")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[0].set_title("Convergence (history.csv)")
    fig.tight_layout()
    return {"convergence.png": fig}


def target_plot(horizontal_m, vertical_m, range_m: float, spread_mm: float, radius_mm: float) -> dict:
    """Each round's impact on the target (designopt.model.dispersion), seen from the weapon."""
    fig, (ax,) = _figure(height=5.0)
    _impacts(ax, horizontal_m, vertical_m, "C3", None)
    group = (f"extreme spread {spread_mm:.1f} mm, mean radius {radius_mm:.1f} mm" if len(horizontal_m) > 1
             else "one round: no group spread")
    _target_axes(ax, f"Impacts at {range_m:g} m (flat fire): {group}")
    fig.tight_layout()
    return {"target.png": fig}


def _impacts(ax, horizontal_m, vertical_m, color, label, marker="o"):
    """A group's impacts in mm, each numbered by its round."""
    h, v = [1e3 * x for x in horizontal_m], [1e3 * x for x in vertical_m]
    ax.plot(h, v, marker, color=color, label=label, ls="")
    for k, (x, y) in enumerate(zip(h, v)):
        ax.annotate(str(k + 1), (x, y), textcoords="offset points", xytext=(5, 5), color=color, fontsize=8)


def _target_axes(ax, title):
    # (left, up) as the console and summary.json give them, the left axis reversed so that a round
    # to the left of the aim point is drawn to its left, as the shooter sees it
    ax.plot([0], [0], "+", color="k", ms=14)
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_xaxis()
    ax.set(xlabel="left of the aim point [mm] (seen from the weapon)", ylabel="above the aim point [mm]", title=title)
    ax.grid(alpha=0.3)


def trace_fit_plots(panels: list):
    """Measured vs fitted traces, one row per column (measured dots, the model at the start dashed,
    at the fit solid) with its residual beside it. Each panel: label, unit, factor (SI -> unit),
    t_s, measured, t_model_s, initial, fitted, residual."""
    fig, axes = _pyplot().subplots(len(panels), 2, figsize=(11.0, 2.6 * len(panels)), squeeze=False,
                             gridspec_kw={"width_ratios": [2, 1]})
    for (ax, ax_r), pn in zip(axes, panels):
        k = pn["factor"]
        ax.plot(1e3 * pn["t_model_s"], k * pn["initial"], "--", color="0.6", label="model at the start")
        ax.plot(1e3 * pn["t_model_s"], k * pn["fitted"], "-", color="C0", label="model at the fit")
        ax.plot(1e3 * pn["t_s"], k * pn["measured"], ".", color="C3", ms=4, label="measured")
        ax.set_ylabel(f"{pn['label']}\n[{pn['unit']}] from rest", fontsize=8)
        ax.grid(alpha=0.3)
        ax_r.plot(1e3 * pn["t_s"], k * pn["residual"], ".", color="C3", ms=4)
        ax_r.axhline(0, color="0.5", lw=0.8)
        ax_r.set_ylabel(f"fit - measured [{pn['unit']}]", fontsize=8)
        ax_r.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    axes[0][0].set_title("Measured vs fitted displacement from rest")
    axes[0][1].set_title("Residual at the fit")
    axes[-1][0].set_xlabel("time from the first ignition [ms]")
    axes[-1][1].set_xlabel("time [ms]")
    fig.tight_layout()
    return {"trace_fit.png": fig}


def tornado_plot(rankings: dict, values: dict, change: float = 0.1):
    """Tornado chart per metric: the linearized relative change of J when each parameter moves by
    -change and +change (relative), from the elasticity e: dJ / J = +-change e. Bars sorted by |e|,
    the largest on top; ``rankings``: metric -> [(path, e)], ``values``: metric -> J with its unit (text)."""
    fig, axes = _figure(len(rankings), 1, height=0.35 * max(len(r) for r in rankings.values()) + 1.2)
    for ax, (metric, ranked) in zip(axes, rankings.items()):
        labels = [p.split(".", 1)[-1] for p, _ in ranked][::-1]
        e = [v for _, v in ranked][::-1]
        y = range(len(e))
        ax.barh(y, [100 * change * v for v in e], color="C3", label=f"p +{100 * change:g} %")
        ax.barh(y, [-100 * change * v for v in e], color="C0", label=f"p -{100 * change:g} %")
        ax.set_yticks(list(y), labels, fontsize=7)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_xlabel(f"change of {metric} [%] (J = {values[metric]}; linearized, e = d ln J / d ln p)", fontsize=8)
        ax.grid(alpha=0.3, axis="x")
    axes[0].legend(fontsize=7, loc="lower right")
    axes[0].set_title("Local sensitivities at the design point (exact derivatives)", fontsize=10)
    fig.tight_layout()
    return {"tornado.png": fig}
