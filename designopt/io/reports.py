"""Tables of report.md shared by the commands that compare designs (optimize, Pareto)."""
from __future__ import annotations

from designopt.units import metric_label

#: the `simulate` metrics of the report's table, in its order
REPORTED = ("pitch_max_rad", "x_max_m", "pitch_rms_rad", "x_rms_m", "z_max_m", "roll_max_rad", "recoil_max_m",
            "mount_travel_max_m", "wheel_load_min_N", "static_sinkage_max_m", "suspension_travel_max_m",
            "settle_time_s", "dispersion_extreme_spread_mm", "dispersion_mean_radius_mm")


def metrics_table_md(start: dict, optimum: dict, reference=None, labels=("start", "optimized")) -> list[str]:
    """Start and optimum (and the reference design, with the optimum's change against it) in every
    reported metric and each round's muzzle error (`simulate`'s metrics, in engineering units; a
    metric the reference has not, such as recoil on a rigid mount: a dash). A settle time the run
    ended before is marked "not settled"; a single shot has no group rows."""
    designs = ([reference["metrics"]] if reference else []) + [start, optimum]

    def text(m, key, value, scale):
        if key == "settle_time_s" and m.get("settled") is False:
            return f"not settled by {scale * value:.6g}"
        return f"{scale * value:.6g}"

    def cells(key, pick=lambda v: v):
        scale = metric_label(key)[2]
        values = [pick(m[key]) if key in m else None for m in designs]
        out = ["-" if v is None else text(m, key, v, scale) for m, v in zip(designs, values)]
        if reference:
            r, o = values[0], values[-1]
            settled = all(m.get("settled", True) for m in (designs[0], designs[-1])) or key != "settle_time_s"
            out.append("-" if r is None or o is None or r == 0 or not settled else f"{100 * (o - r) / abs(r):+.1f} %")
        return out

    single_shot = all(len(m.get("muzzle_error_rad", ())) <= 1 for m in designs)
    head = (["reference", *labels, f"{labels[1]} vs reference"] if reference else list(labels))
    rows = ["| metric | " + " | ".join(head) + " |", "|---|" + "---:|" * len(head)]
    for key in REPORTED:
        if (key in start or key in optimum) and not (single_shot and key.startswith("dispersion_")):
            name, unit, _ = metric_label(key)
            rows.append(f"| {name} [{unit}] | " + " | ".join(cells(key)) + " |")
    for k in range(len(optimum["muzzle_error_rad"])):
        rows.append(f"| muzzle_error, round {k + 1} [mrad] | "
                    + " | ".join(cells("muzzle_error_rad", lambda v, k=k: v[k])) + " |")
    return rows


def comparison_images(names) -> list[str]:
    """report.md's image lines of comparison_plots' files (compare_*.png, or prefixed)."""
    return [line for name in names if name.endswith(".png") and "compare_" in name
            for line in (f"![{name.rsplit('compare_', 1)[1][:-4].replace('_', ' ')}]({name})", "")]
