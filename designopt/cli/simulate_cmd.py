"""The `simulate` command: run the transient, then write the run directory."""
from __future__ import annotations

from designopt.api import simulate
from designopt.config import Config
from designopt.engine import interrupts
from designopt.io.rundir import RunDir
from designopt.io.simulation_outputs import figure_worker


@interrupts.recorded
def run_simulate_command(cfg: Config, plain: dict, rundir: RunDir, args, say) -> dict:
    with figure_worker() as figures:   # matplotlib imported and the plots drawn beside the run
        result = simulate(cfg)
        rundir.write_provenance(plain, args.config.read_text(), args.argv)
        return result.save(rundir, say=say, config_name=str(args.config), figures=figures)
