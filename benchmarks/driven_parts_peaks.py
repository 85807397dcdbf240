"""What each driven part's momentum is worth in the paper's single-shot peaks (README, robot model).

    python benchmarks/driven_parts_peaks.py

Simulates configs/paper_single_15deg.yaml with every part in the inertial frame (the default),
then once per sliding part with that part alone given no linear momentum (``motion: rotation``),
and prints each peak's relative change as JSON.
"""
import json

from designopt.config import load_config
from designopt.simulation.robot_run import simulate

CONFIG = "configs/paper_single_15deg.yaml"
PEAKS = ("x_max_m", "z_max_m", "roll_max_rad", "pitch_max_rad")

if __name__ == "__main__":
    cfg = load_config(CONFIG)[0]
    base = simulate(cfg).metrics
    out = {}
    for i, part in enumerate(cfg.weapon.mechanism.driven_parts):
        if part.motion != "translation":
            continue
        m = simulate(load_config(CONFIG, [f"weapon.mechanism.driven_parts[{i}].motion=rotation"])[0]).metrics
        out[part.name] = {k: round(m[k] / base[k] - 1, 4) for k in PEAKS}
    print(json.dumps({"peaks": {k: base[k] for k in PEAKS}, "change_without_the_part": out}, indent=1))
