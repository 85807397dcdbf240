"""PNG plots of run outputs (matplotlib, headless)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # headless: run directories are written on machines without a screen
import matplotlib.pyplot as plt  # noqa: E402


def _figure(rows=1, cols=1, height=3.2):
    fig, axes = plt.subplots(rows, cols, figsize=(7.0 * cols if cols > 1 else 7.0, height * rows), squeeze=False)
    return fig, axes.ravel()


def weapon_plots(t, columns: dict, rounds_cycle_end: float):
    """The paper's Figs. 7, 8, 10a, 11a and 5 for a rigid-mount run: {file name: figure}."""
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
    a1.plot(ms, columns["carrier_velocity"])
    a1.set(ylabel="carrier velocity [m/s]", title="Bolt carrier (paper Figs. 10a and 11a)")
    a2.plot(ms, columns["carrier_travel"] * 1e3)
    a2.set(xlabel="time [ms]", ylabel="carrier travel [mm]")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    figs["carrier.png"] = fig

    fig, (a1, a2) = _figure(2, 1)
    cycle = t <= rounds_cycle_end
    a1.plot(ms[cycle], columns["F_sum"][cycle] / 1e3)
    a1.set(ylabel="F_sum [kN]", title="Resultant force on the receiver over the first cycle (paper Fig. 5, eq. 23)")
    late = cycle & (t > 3e-3)
    a2.plot(ms[late], columns["F_sum"][late])
    a2.set(xlabel="time [ms]", ylabel="F_sum after 3 ms [N]")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    figs["force.png"] = fig
    return figs


def close(figs: dict) -> None:
    for fig in figs.values():
        plt.close(fig)

