"""The `optimize` command: IPOPT design, then the run directory (optimized config, report, plots)."""
from __future__ import annotations

import json
from pathlib import Path

import yaml

from designopt.api import optimize
from designopt.config import Config, load_config
from designopt.engine import interrupts
from designopt.io import progress
from designopt.io.reports import unit_of
from designopt.io.rundir import RunDir, RunDirError
from designopt.schema import ConfigError, get_path, load_yaml, replace_path, to_plain


@interrupts.recorded
def run_optimize_command(cfg: Config, plain: dict, rundir: RunDir, args, say) -> dict:
    rundir.write_provenance(plain, args.config.read_text(), args.argv)
    result = None
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
    # every iteration: history.csv (kept if the run stops) and, unless -q, a line on stderr;
    # IPOPT's own table goes to ipopt.log, and to the terminal with -v
    sinks = progress.command_sinks(rundir.path / "history.csv", quiet)
    in_workers = progress.WorkerProgress(lines=not quiet, history_dir=rundir.path)
    notice = (lambda line: None) if quiet else progress.notice
    try:
        notice(f"designopt optimize: building the design model and the reference ({len(cfg.design.variables)} "
               f"design variables); IPOPT's log: {rundir.path / 'ipopt.log'}")
        result = optimize(cfg, log_file=rundir.log_path("ipopt.log"), echo=verbose and not args.json, say=say,
                          progress=sinks, notice=notice, worker_progress=in_workers)
        notice("designopt optimize: re-simulating the start and the optimum for the report")
        return result.save(rundir, say=say)
    except (Exception, KeyboardInterrupt) as err:
        interrupt = interrupts.as_interrupt(err)
        if interrupt is None:
            raise
        raise save_last_iterate(cfg, rundir, interrupt, result) from None


def save_last_iterate(cfg: Config, rundir: RunDir, err: interrupts.Interrupted, result=None) -> interrupts.Interrupted:
    """An interrupted optimization's last iterate as the config to continue from, last_iterate.yaml
    (each design variable's ``initial`` set to it): the optimum if only the report was left, else
    the iterate IPOPT had reached, else (stopped before IPOPT began) the start. Returns ``err``
    with the line's detail and the summary's fields."""
    start = [v.initial if v.initial is not None else get_path(cfg, v.path) for v in cfg.design.variables]
    if result is not None:
        theta, iterations = result.final, result.iterations
        what = f"the optimization had finished ({result.status}), its report had not; its design"
    elif isinstance(err, interrupts.RunInterrupted):
        theta, iterations = err.last_iterate, err.iterations
        what = f"IPOPT stopped after {iterations} iteration{'s' if iterations != 1 else ''}; the last iterate"
    else:
        theta, iterations, what = start, 0, "stopped before IPOPT had an iterate; the start"
    resumed = cfg
    for i, value in enumerate(theta):
        resumed = replace_path(resumed, f"design.variables[{i}].initial", float(value))
    return interrupts.save_last_iterate(err, rundir, to_plain(resumed), "optimize",
                                        f"{what} (the design variables' initial values)", {
        "stage": "report" if result is not None else "optimization", "iterations": iterations,
        "design": {v.path: {"initial": float(start[i]), "final": float(theta[i]), "lower": v.lower, "upper": v.upper,
                            "unit": unit_of(v.path)} for i, v in enumerate(cfg.design.variables)}},
        continue_with=f"designopt optimize --resume {rundir.path}")


def resumed_config(run_dir: Path) -> tuple[str, str]:
    """(YAML text, one line saying what it continues) of the config that continues the optimization
    run ``run_dir`` (``designopt optimize --resume RUN_DIR``): the exact config it ran (config.yaml)
    with each design variable's ``initial`` at the run's last iterate, which is last_iterate.yaml's
    (the run was interrupted) or summary.json's final design (it ended: at design.max_iter,
    unconverged or converged). One start: multi-start continues its best start's iterate. Where the
    run's objective was relative to its start (no design.reference), that start becomes the
    reference, so the objective keeps its scale: 1 is still the first run's start (as `simulate`
    measures it, which the design model matches to the round trip's 1e-3). IPOPT itself starts
    afresh there (its multipliers and barrier parameter are not kept). RunDirError when
    ``run_dir`` holds no optimize run to continue."""
    run_dir = Path(run_dir)
    config_file = run_dir / "config.yaml"
    if not config_file.is_file():
        raise RunDirError(f"--resume {run_dir}: no config.yaml there; expected the run directory of a "
                          "`designopt optimize` run")
    try:
        plain = load_yaml(config_file)
        cfg = load_config(config_file)[0]
    except ConfigError as err:
        raise RunDirError(f"--resume {run_dir}: its config.yaml does not load: {err}") from None
    if cfg.design is None or not cfg.design.variables:
        raise RunDirError(f"--resume {run_dir}: its config has no design section: not an optimize run")
    paths = [v.path for v in cfg.design.variables]
    start = [v.initial if v.initial is not None else get_path(cfg, v.path) for v in cfg.design.variables]
    last_file, summary_file = run_dir / "last_iterate.yaml", run_dir / "summary.json"
    if last_file.is_file():
        variables = (load_yaml(last_file).get("design") or {}).get("variables") or []
        theta = [var.get("initial") for var in variables]
        source = f"the last iterate of the interrupted run {run_dir} (last_iterate.yaml)"
    elif summary_file.is_file():
        try:
            design = json.loads(summary_file.read_text()).get("design") or {}
        except (OSError, ValueError) as err:
            raise RunDirError(f"--resume {run_dir}: summary.json is unreadable ({err})") from None
        theta = [(design.get(p) or {}).get("final") if isinstance(design.get(p), dict) else None for p in paths]
        source = f"the final design of the run {run_dir} (summary.json)"
    else:
        raise RunDirError(f"--resume {run_dir}: neither last_iterate.yaml (an interrupted run) nor summary.json "
                          "(a finished one) is there: nothing to continue from")
    if len(theta) != len(paths) or any(not isinstance(v, (int, float)) for v in theta):
        raise RunDirError(f"--resume {run_dir}: {source} does not give a value for each of the design "
                          f"variables {', '.join(paths)}")
    design_plain = plain["design"]
    for var, value in zip(design_plain["variables"], theta):
        var["initial"] = float(value)
    if design_plain.get("reference") is None:
        design_plain["reference"] = {"name": "first_start",
                                     "set": {p: float(v) for p, v in zip(paths, start)}}
    design_plain["multistart"] = dict(design_plain.get("multistart") or {}, starts=1)
    note = f"continues from {source}"
    header = (f"# designopt optimize --resume: {note}.\n# The design variables' initial values are that "
              "iterate; design.reference is the first run's start (the objective's 1), one start.\n")
    return header + yaml.safe_dump({k: v for k, v in plain.items() if v is not None}, sort_keys=False), note
