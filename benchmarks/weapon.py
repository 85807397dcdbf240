"""Wall time of `designopt weapon` and of one calibration (medians of several runs).

Run: python benchmarks/weapon.py [--repeats N]
Aim (issue 2): a weapon cycle under 2 s, a calibration under 30 s on a 2-core machine.
The calibration starts from the shipped values perturbed by +8 % (or half-way to the upper
bound, if nearer), so IPOPT has real work to do.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from designopt.config import load_config  # noqa: E402
from designopt.problems.calibration import calibrate  # noqa: E402
from designopt.schema import get_path, replace_path  # noqa: E402
from designopt.simulation.weapon_run import WeaponModel  # noqa: E402


def timed(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cfg, _ = load_config(ROOT / "configs" / "bren2_ss109.yaml")

    def build_and_simulate():
        model = WeaponModel.build(cfg)
        model.numeric_metrics(model.simulate(1), 1)

    def cli():
        with tempfile.TemporaryDirectory() as d:
            subprocess.run([sys.executable, "-m", "designopt.cli", "weapon", str(ROOT / "configs" / "bren2_ss109.yaml"),
                            "--out", str(Path(d) / "run"), "--json"], check=True, capture_output=True)

    cal_cfg, _ = load_config(ROOT / "configs" / "calibrate_bren2.yaml")
    for fp in cal_cfg.calibration.parameters:
        value = get_path(cal_cfg, fp.path)
        cal_cfg = replace_path(cal_cfg, fp.path, min(1.08 * value, 0.5 * (value + fp.upper)))

    def calibration():
        result = calibrate(cal_cfg, echo=False)
        assert result.success, result.status
        calibration.iterations = result.iterations

    rows = [("weapon model build + 1 cycle (in process)", *timed(build_and_simulate, args.repeats)),
            ("`designopt weapon` CLI, whole process", *timed(cli, args.repeats)),
            ("calibration, 5 parameters from +8 %", *timed(calibration, max(1, args.repeats // 2)))]
    print(f"{'what':<45} {'median s':>9}  runs")
    for name, med, times in rows:
        print(f"{name:<45} {med:>9.3f}  {', '.join(f'{t:.2f}' for t in times)}")
    print(f"calibration IPOPT iterations: {calibration.iterations}")


if __name__ == "__main__":
    main()
