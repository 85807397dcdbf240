"""The `sensitivity` command: exact local sensitivities (and Sobol' indices), then the run directory."""
from __future__ import annotations

from designopt.api import sensitivity
from designopt.config import Config
from designopt.engine import interrupts
from designopt.io import progress
from designopt.io.rundir import RunDir
from designopt.problems.sensitivity_result import SensitivityResult


@interrupts.recorded
def run_sensitivity_command(cfg: Config, plain: dict, rundir: RunDir, args, say) -> dict:
    rundir.write_provenance(plain, args.config.read_text(), args.argv)
    # Sobol' progress (runs done, elapsed, ETA) on stderr, not with -q
    lines = (lambda *_: None) if getattr(args, "quiet", False) else progress.notice
    result = sensitivity(cfg, say=say, notice=lines, on_local=lambda local: SensitivityResult(cfg, local).save_local(rundir))
    return result.save(rundir, say=say, local_saved=True)
