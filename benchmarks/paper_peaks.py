"""Peaks of the three paper configs by `simulate` (x, z, roll, pitch), as JSON on stdout.

    python benchmarks/paper_peaks.py [key.path=value ...]

Each argument is a --set override for all three configs, e.g.
weapon.mechanism.driven_parts_momentum=inertial or robot.dofs.translation_of=turret_axis_at_ground.
For an earlier version of the model, run it from that commit's checkout (configs/ of the current
directory are used): git worktree add /tmp/old f8b6689^ && cd /tmp/old && PYTHONPATH=. python
/path/to/benchmarks/paper_peaks.py. README's robot-model table comes from these runs.
"""
import json
import sys

from designopt.config import load_config
from designopt.simulation.robot_run import simulate

CONFIGS = ("paper_single_15deg", "paper_burst3_15deg", "paper_experiment_0deg")
PEAKS = ("x_max_m", "z_max_m", "roll_max_rad", "pitch_max_rad")

if __name__ == "__main__":
    out = {}
    for name in CONFIGS:
        metrics = simulate(load_config(f"configs/{name}.yaml", sys.argv[1:])[0]).metrics
        out[name] = {k: metrics[k] for k in PEAKS}
    print(json.dumps(out, indent=1))
