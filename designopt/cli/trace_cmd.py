"""`designopt calibrate` with calibration.traces: fit the robot transient to measured traces."""
from __future__ import annotations

from designopt.api import calibrate
from designopt.config import Config
from designopt.engine import interrupts
from designopt.io import progress
from designopt.io.rundir import RunDir
from designopt.problems.trace_result import trace_copies


def run_trace_fit_command(cfg: Config, plain: dict, rundir: RunDir, args, say) -> dict:
    rundir.write_provenance(plain, args.config.read_text(), args.argv)
    # the measured data beside the results; calibrated.yaml and last_iterate.yaml refer to these
    # copies (run-dir relative)
    copies, calibration = trace_copies(cfg, args.config, plain)
    for name, text in copies.items():
        rundir.write_text(name, text)
    # a progress line per IPOPT iteration on stderr, history.csv (history_pass2.csv for a second
    # pass, beside ipopt_pass2.log); IPOPT's own log in the run directory, on the terminal with -v
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)

    def sinks(k: int) -> list:
        return progress.command_sinks(rundir.path / ("history.csv" if k == 1 else f"history_pass{k}.csv"), quiet,
                                      prefix=f"pass {k}: ")
    try:
        result = calibrate(cfg, args.config, log_file=rundir.log_path("ipopt.log"), echo=verbose and not args.json,
                           progress=sinks)
    except interrupts.RunInterrupted as err:   # the config at the last iterate, to continue from
        raise interrupts.save_calibration_iterate(cfg, dict(plain, calibration=calibration), rundir, err) from None
    return result.save(rundir, say=say)
