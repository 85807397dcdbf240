"""designopt command line: a thin table of subcommands over the library.

Exit status: 0 success, 2 bad input (config, arguments, run directory), 3 a failed computation
(integrator, event search), 4 an optimizer that did not converge; 130 on Ctrl-C (SIGINT), 143 on
SIGTERM.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from designopt.cli.animate_cmd import run_animate_command
from designopt.cli.export_cmd import FORMATS, run_export_command
from designopt.cli.optimize_cmd import resumed_config, run_optimize_command
from designopt.cli.pareto_cmd import run_pareto_command
from designopt.cli.sensitivity_cmd import run_sensitivity_command
from designopt.cli.simulate_cmd import run_simulate_command
from designopt.cli.weapon_cmd import run_calibrate_command, run_weapon_command
from designopt.config import Config, load_config
from designopt.engine import interrupts
from designopt.engine.hybrid import SimulationError
from designopt.errors import CannotStand, CommandFailed
from designopt.io.rundir import RunDir, RunDirError, prepare_run_dir
from designopt.problems.calibration import check_calibration
from designopt.problems.design_config import check_design
from designopt.problems.pareto import check_pareto
from designopt.problems.sensitivity import check_sensitivity
from designopt.schema import MISSING, ConfigError, describe, json_schema, reference_markdown
from designopt.simulation.robot_run import check_report, require_standing
from designopt.version import __version__


def _common(p: argparse.ArgumentParser, *, out=True, json_flag=True, config_optional=False):
    p.add_argument("config", type=Path, help="YAML config file", nargs="?" if config_optional else None)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="override a config value (repeatable), validated like the file")
    if out:
        p.add_argument("--out", type=Path, default=None,
                       help="run directory (default results/<config-stem>-<UTC timestamp>)")
        p.add_argument("--force", action="store_true", help="write into an existing non-empty --out")
    if json_flag:
        p.add_argument("--json", action="store_true", help="print summary.json to stdout and nothing else there")
    loud = p.add_mutually_exclusive_group()
    loud.add_argument("-q", "--quiet", action="store_true",
                      help="no progress lines, progress bar, solver tables or notices (warnings and errors stay)")
    loud.add_argument("-v", "--verbose", action="store_true",
                      help="also the solver's own output on the terminal (IPOPT's iteration table)")


def _prepare(args, check=None):
    """Validate the config (and any command-specific ``check``) and the run directory before anything is written."""
    overrides = list(args.overrides)
    if getattr(args, "rounds", None) is not None:
        overrides.append(f"firing.rounds={args.rounds}")
    if getattr(args, "points", None) is not None:
        overrides.append(f"pareto.points={args.points}")
    cfg, plain = load_config(args.config, overrides)
    if check is not None:
        check(cfg)
    out = prepare_run_dir(args.out, args.config, force=args.force)
    return cfg, plain, RunDir(out)


def _say(args, *lines):
    """Human-readable output: stdout normally, stderr with --json (stdout is then the JSON)."""
    stream = sys.stderr if getattr(args, "json", False) else sys.stdout
    for line in lines:
        print(line, file=stream)


def _run_command(args, run, check=None):
    """Validate, then run ``run(cfg, plain, rundir, args, say)``; print its summary with --json."""
    cfg, plain, rundir = _prepare(args, check=None if check is None else (lambda cfg: check(cfg, str(args.config))))
    summary = run(cfg, plain, rundir, args, say=lambda *l: _say(args, *l))
    if args.json:
        print(json.dumps(summary, indent=2))
    return summary, rundir.path


def _require_success(summary: dict, what: str, artifact, advice: str) -> int:
    """An optimizer's non-success is a failure: exit 4, saying where the last iterate is and what to try."""
    if not summary["success"]:
        raise CommandFailed(f"{what} did not converge (IPOPT: {summary['status']}); the last iterate is in "
                            f"{artifact}. Try {advice}.")
    return 0


def cmd_weapon(args) -> int:
    _run_command(args, run_weapon_command)
    return 0


def cmd_calibrate(args) -> int:
    summary, out = _run_command(args, run_calibrate_command, check_calibration)
    return _require_success(summary, "calibration", out / "calibrated.yaml",
                            "wider bounds, a better start or more calibration.max_iter")


def cmd_simulate(args) -> int:
    _run_command(args, run_simulate_command, require_standing)
    return 0


def cmd_optimize(args) -> int:
    if (args.config is None) == (args.resume is None):
        raise CommandFailed("optimize takes a CONFIG file or --resume RUN_DIR (one of them)", status=2)
    if args.resume is not None:
        # the continuing config, written where the run reads it from (its text is the new run's
        # config_original.yaml); named after the run it continues, which names the default --out
        text, note = resumed_config(args.resume)
        with tempfile.TemporaryDirectory(prefix="designopt-resume-") as work:
            args.config = Path(work) / f"{Path(args.resume).resolve().name}-resumed.yaml"
            args.config.write_text(text)
            if not args.quiet:
                print(f"designopt optimize: {note}", file=sys.stderr)
            summary, out = _run_command(args, run_optimize_command, check_design)
    else:
        summary, out = _run_command(args, run_optimize_command, check_design)
    violated = summary.get("violated_constraints") or {}
    if violated:
        unmet = ", ".join(f"{k} (by {v:.3g})" for k, v in violated.items())
        return _require_success(summary, f"the design optimization (constraints not met: {unmet})",
                                out / "optimized.yaml", "relaxing design.constraints or "
                                "design.wheel_load_margin_N, wider bounds, or more design.multistart.starts")
    return _require_success(summary, "the design optimization", out / "optimized.yaml",
                            f"`designopt optimize --resume {out}` (with --set design.max_iter=N), more "
                            "design.max_iter, a looser design.tol, other starting values "
                            "(design.variables[].initial), more design.multistart.starts or wider bounds")


def cmd_pareto(args) -> int:
    if args.resume:
        if args.out is None:
            raise RunDirError("--resume needs --out DIR, the study to continue")
        args.force = True  # the study's own directory: its finished points are kept, not overwritten
    summary, out = _run_command(args, run_pareto_command, check_pareto)
    if not summary["success"]:
        raise CommandFailed(f"the Pareto study is incomplete ({summary['n_points']} of {summary['n_planned']} points, "
                            f"failed: {summary['failed']}); finished points are in {out / 'points'}. "
                            f"Try `designopt pareto {args.config} --out {out} --resume`, other bounds or more "
                            "design.max_iter.")
    return 0


def cmd_sensitivity(args) -> int:
    _run_command(args, run_sensitivity_command, check_sensitivity)
    return 0


def cmd_export(args) -> int:
    return run_export_command(args)


def cmd_animate(args) -> int:
    return run_animate_command(args)


def cmd_check(args) -> int:
    overrides = list(args.overrides)
    cfg, _ = load_config(args.config, overrides)
    require_standing(cfg, str(args.config))
    # whatever optimize, pareto and sensitivity would refuse of this config's sections, refused here
    file = str(args.config)
    if cfg.design is not None and cfg.design.variables:
        check_design(cfg, file)
    if cfg.pareto is not None:
        check_pareto(cfg, file)
    if cfg.sensitivity is not None:
        check_sensitivity(cfg, file)
    report = check_report(cfg)
    if args.json:
        print(json.dumps({k: v for k, v in report.items() if k != "text"}, indent=2))
    else:
        print(report["text"])
        print("sanity: " + ", ".join(f"{k} = {v}" for k, v in report["sanity"].items()))
    failed = [k for k, v in report["sanity"].items() if v is False]
    if failed:   # a robot outside the paper's envelope is bad input, not a result
        raise CommandFailed(f"{args.config}: sanity check failed: {', '.join(failed)} (see the report above; "
                            "a length in mm or a stiffness in N/mm?)", status=2)
    return 0


def cmd_schema(args) -> int:
    """A JSON Schema of the config files, for editors' completion and validation."""
    print(json.dumps(json_schema(Config, strict=args.strict, title="designopt config"), indent=1))
    return 0


def cmd_keys(args) -> int:
    """The config reference: every key with its type and range, unit, default and doc (from the
    declarations the configs are validated against, so it cannot drift from them)."""
    rows = [r for r in describe(Config) if not args.pattern or args.pattern in r[0]]
    if not rows:
        raise CommandFailed(f"keys: no config key path contains '{args.pattern}' (try a shorter part, e.g. "
                            "'stiffness')", status=2)
    if args.markdown:
        print(reference_markdown(Config, "designopt config reference", "designopt keys --markdown > docs/config.md"),
              end="")
        return 0
    if args.json:
        print(json.dumps([{"key": key, "type": kind, "unit": unit, "required": default is MISSING,
                           "default": None if default is MISSING else default, "doc": doc}
                          for key, kind, unit, default, doc in rows], indent=2))
        return 0
    for key, kind, unit, default, doc in rows:
        unit_text = f" [{unit}]" if unit not in (None, "", "-") else ""
        default_text = "required" if default is MISSING else f"default {default!r}"
        print(f"{key}: {kind}{unit_text}; {default_text}")
        if doc:
            print(f"    {doc}")
    return 0


#: exceptions `main` turns into one line and an exit status (everything else is a bug)
_ANTICIPATED = (ConfigError, RunDirError, SimulationError, CommandFailed, CannotStand, OSError)

#: the commands that integrate one model many times: integration.compile ``auto`` compiles for them
MANY_SIMULATIONS = ("calibrate", "optimize", "pareto", "sensitivity")

COMMANDS = {
    "weapon": (cmd_weapon, "the weapon's firing cycle on a rigid mount"),
    "calibrate": (cmd_calibrate, "fit weapon parameters to target metrics, or robot and ground parameters to "
                                 "measured traces (calibration.traces), with IPOPT"),
    "simulate": (cmd_simulate, "the robot-weapon transient under a single shot or a burst"),
    "check": (cmd_check, "validate a config; static equilibrium, natural frequencies, mode shapes, damping"),
    "optimize": (cmd_optimize, "IPOPT design of suspension, tire and mount parameters for firing stability"),
    "pareto": (cmd_pareto, "a Pareto front between two design objectives (epsilon-constraint), in parallel"),
    "sensitivity": (cmd_sensitivity, "rank the model parameters: exact local sensitivities d ln J / d ln p of every "
                                     "metric, and Sobol' indices over stated ranges"),
    "export": (cmd_export, "a run's optimized parameter set as a config (yaml, json) or a table (csv, md)"),
    "animate": (cmd_animate, "a simulate run's motion as an MP4 (GIF without ffmpeg): side and front view, the robot's "
                             "displacements exaggerated, the recoil and bolt to scale"),
    "keys": (cmd_keys, "the config reference: every key (or those containing PATTERN) with its type, physical "
                       "range, unit, default and doc"),
    "schema": (cmd_schema, "a JSON Schema of the config files on stdout (editor completion and validation: "
                           "designopt schema > designopt.schema.json)"),
}


def _export_arguments(p: argparse.ArgumentParser):
    p.add_argument("run_dir", type=Path, help="run directory of `designopt optimize` or a Pareto study")
    p.add_argument("--point", type=int, default=None, metavar="N", help="the Pareto point (a Pareto study only)")
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="yaml/json: the optimized config; csv/md: a table of the design parameters "
                        "(default: from --out's suffix, else yaml)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="write to this file, atomically (default stdout)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument("--digits", type=_digits, default=6, metavar="N",
                   help="significant digits of the design values in yaml, csv and md (default 6; json: full precision)")
    p.add_argument("-q", "--quiet", action="store_true", help="no closing line (warnings stay)")


def _animate_arguments(p: argparse.ArgumentParser):
    p.add_argument("run_dir", type=Path, help="run directory of `designopt simulate`")
    p.add_argument("--scale", type=float, default=50.0, metavar="K",
                   help="draw the robot's displacements and rotations K times as large (default 50; the recoil "
                        "and the bolt travel are drawn to scale)")
    p.add_argument("--frame-ms", type=float, default=2.0, metavar="MS",
                   help="simulated time between frames in ms (default 2)")
    p.add_argument("--fps", type=int, default=20, help="frames per second of the movie (default 20)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="an .mp4 or .gif file (default RUN_DIR/animation.mp4, or .gif without ffmpeg)")
    p.add_argument("--force", action="store_true", help="overwrite an existing animation file")
    p.add_argument("-q", "--quiet", action="store_true", help="no closing line")


def _digits(text: str) -> int:
    value = int(text) if text.strip().lstrip("-").isdigit() else 0
    if not 1 <= value <= 17:
        raise argparse.ArgumentTypeError(f"expected a whole number of significant digits in 1..17, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="designopt", description="Firing-stability design of a combat robot.")
    parser.add_argument("--version", action="version", version=f"designopt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (_, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == "export":  # takes a run directory, not a config
            _export_arguments(p)
            continue
        if name == "animate":  # takes a run directory, not a config
            _animate_arguments(p)
            continue
        if name == "keys":  # takes no config
            p.add_argument("pattern", nargs="?", default=None, help="show only key paths containing this")
            p.add_argument("--json", action="store_true", help="the reference as JSON")
            p.add_argument("--markdown", action="store_true",
                           help="the whole reference as Markdown (what docs/config.md holds)")
            continue
        if name == "schema":
            p.add_argument("--strict", action="store_true",
                           help="require the required keys (a complete config; without it a file may be an "
                                "overlay on its `extends:` base)")
            continue
        _common(p, out=name != "check", config_optional=name == "optimize")
        if name == "optimize":
            p.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR",
                           help="continue the optimization run RUN_DIR from its last iterate (instead of CONFIG), "
                                "into a new run directory; --set applies on top (e.g. design.max_iter=50)")
        if name in ("weapon", "simulate"):
            p.add_argument("--rounds", type=int, default=None, help="rounds to fire (overrides firing.rounds)")
        if name == "pareto":
            p.add_argument("--points", type=int, default=None, help="points on the front (overrides pareto.points)")
            p.add_argument("--workers", type=int, default=None,
                           help="worker processes (default pareto.executor.workers, else the machine's cores)")
            p.add_argument("--resume", action="store_true",
                           help="continue the study in --out: finished points are kept, the rest computed")
    return parser


def _report_bugs(command, args) -> int:
    """Run a command; an exception no branch of `main` anticipates is a bug in designopt: its
    traceback, then a line asking for a report (exit 1)."""
    try:
        return command(args)
    except _ANTICIPATED:
        raise
    except Exception:
        import traceback
        traceback.print_exc()
        print(f"designopt {__version__}: this is a bug in designopt, not in your input; please report it with the "
              f"command line ({' '.join(args.argv)}) and the config", file=sys.stderr)
        return 1


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = ["designopt", *argv]
    if args.command in MANY_SIMULATIONS:   # integration.compile auto: compiled (and inherited by workers)
        os.environ.setdefault("DESIGNOPT_COMPILE", "1")
    quiet_before = os.environ.get("DESIGNOPT_QUIET")
    if getattr(args, "quiet", False):      # notices off here and in worker processes
        os.environ["DESIGNOPT_QUIET"] = "1"
    try:
        return _run_main(args)
    finally:   # a command run in process (tests, notebooks) leaves the environment as it found it
        if quiet_before is None:
            os.environ.pop("DESIGNOPT_QUIET", None)
        else:
            os.environ["DESIGNOPT_QUIET"] = quiet_before


def _run_main(args) -> int:
    """The command of ``args``, its anticipated failures turned into their exit status and one line."""
    try:
        # SIGINT and SIGTERM stop the command wherever it is (designopt.engine.interrupts)
        return _report_bugs(interrupts.guarded(COMMANDS[args.command][0]), args)
    except (ConfigError, RunDirError) as err:
        print(f"designopt: {err}", file=sys.stderr)
        return 2
    except SimulationError as err:
        print(f"designopt: simulation failed: {err}", file=sys.stderr)
        return 3
    except CommandFailed as err:
        print(f"designopt: {err}", file=sys.stderr)
        return err.status
    except CannotStand as err:   # a rest state lost after the up-front check (e.g. a robust scenario's ground)
        print(f"designopt: {args.config}: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:   # stdout closed by its reader (`designopt keys | head`): not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # no second error at exit
        return 0
    except OSError as err:   # the file system, not the model: one line
        print(f"designopt: file system error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:   # 130 for SIGINT, 143 for SIGTERM; the line says what was saved
        print(f"designopt: {interrupts.message(err)}", file=sys.stderr)
        return interrupts.exit_status(err)


if __name__ == "__main__":
    sys.exit(main())

