"""The `export` command: a run's optimized parameter set, for the people who build the robot.

The source is a `designopt optimize` run directory (summary.json, optimized.yaml) or one point
of a Pareto study directory (summary.json, front.csv, points/NNN.yaml, config.yaml). yaml and
json give the optimized config itself (complete, validated, `extends:` resolved; yaml carries
the design table, and for an optimize run what the design achieves against its limits, as
comments), csv one row per design parameter, md Markdown tables of the same. An
interrupted run (summary.json status "interrupted") has nothing to export: the error (exit 2)
names its last_iterate.yaml and the command that continues it.

The design table ({path: {unit, initial, final, lower, upper}}, the shape of summary.json's
"design") and its Markdown rows: designopt.io.reports (shared with the `optimize` report).
"""
from __future__ import annotations

import csv
import io
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from designopt.config import load_config
from designopt.io.reports import DIGITS, at_bound, change_percent, design_table_md, rounded, unit_of
from designopt.io.rundir import RunDirError, command_of, write_new_file
from designopt.schema import ConfigError, get_path, replace_path

FORMATS = ("yaml", "json", "csv", "md")
CSV_HEADER = ("path", "unit", "baseline", "optimized", "change_percent", "lower", "upper", "at_bound")
_SUFFIX_FORMAT = {".yaml": "yaml", ".yml": "yaml", ".json": "json", ".csv": "csv", ".md": "md"}
_RUN_KINDS = "a run directory of `designopt optimize` (summary.json, optimized.yaml) or `designopt pareto` " \
             "(summary.json, front.csv, points/)"


# --------------------------------------------------------------------------- the design table


#: the achieved table (``achieved_table_md``): (label, unit, scale from SI, summary metric, limit:
#: (config key paths, the first one set is the limit; "min" or "max") or None; the mount's stops,
#: robot.mount.travel_m, bound its travel when no tighter constraint is set); per-round metrics by round
ACHIEVED = (
    ("peak pitch", "mrad", 1e3, "pitch_max_rad", None),
    ("peak x", "mm", 1e3, "x_max_m", None),
    ("RMS pitch", "mrad", 1e3, "pitch_rms_rad", None),
    ("RMS x", "mm", 1e3, "x_rms_m", None),
    ("least wheel load", "N", 1.0, "wheel_load_min_N", (("design.wheel_load_margin_N",), "min")),
    ("recoil travel", "mm", 1e3, "recoil_max_m", (("design.constraints.recoil_travel_max_m",), "max")),
    ("mount travel from its free position", "mm", 1e3, "mount_travel_max_m", (("design.constraints.mount_travel_max_m", "robot.mount.travel_m"), "max")),
    ("suspension travel", "mm", 1e3, "suspension_travel_max_m", (("design.constraints.suspension_travel_max_m",), "max")),
    ("static sinkage", "mm", 1e3, "static_sinkage_max_m", (("design.constraints.static_sinkage_max_m",), "max")),
    ("muzzle error", "mrad", 1e3, "muzzle_error_rad", None),
)


def achieved_table_md(summary: dict, config: dict) -> list[str]:
    """Markdown rows of what the exported design achieves, as `simulate` measured it (summary.json's
    metrics_initial and metrics_final, the round trip's re-simulations), in engineering units, beside
    each design limit of the config and the margin to it (negative: violated); the stops it touches.
    [] when the summary holds no simulated metrics (a Pareto point)."""
    before, after = summary.get("metrics_initial"), summary.get("metrics_final")
    if not isinstance(before, dict) or not isinstance(after, dict):
        return []
    rows = ["| achieved (by simulate) | unit | baseline | optimized | change | limit | margin |",
            "|---|---|---:|---:|---:|---:|---:|"]
    for label, unit, scale, key, limit in ACHIEVED:
        a, b = before.get(key), after.get(key)
        if a is None or b is None or (key == "recoil_max_m" and not a and not b):
            continue   # not measured, or a rigid mount (no recoil)
        pairs = list(zip(a, b)) if isinstance(a, list) else [(a, b)]
        for k, (x0, x1) in enumerate(pairs):
            name = f"{label}, round {k + 1}" if isinstance(a, list) else label
            bound, margin = "", ""
            if limit is not None:
                value = next((v for v in (_optional(config, q) for q in limit[0]) if v is not None), None)
                if isinstance(value, (int, float)):
                    bound = f"{'>=' if limit[1] == 'min' else '<='} {value * scale:.4g}"
                    gap = (x1 - value) if limit[1] == "min" else (value - x1)
                    margin = f"{gap * scale:+.4g}" + (" VIOLATED" if gap < 0 else "")
            rows.append(f"| {name} | {unit} | {x0 * scale:.4g} | {x1 * scale:.4g} | "
                        f"{change_percent(x0, x1):+.1f} % | {bound} | {margin} |")
    stops = after.get("stop_contacts") or []
    rows.append(f"| stop contacts | - | {len(before.get('stop_contacts') or [])} | {len(stops)} | | 0 | |")
    return rows


def _optional(plain: dict, path: str):
    """The value at ``path`` of a plain config, or None where the key is not there."""
    try:
        return get_path(plain, path)
    except ConfigError:
        return None


# --------------------------------------------------------------------------- reading a run directory


@dataclass(frozen=True)
class ExportSource:
    """What an export shows: the optimized config (plain, validated) and its design table."""

    run_dir: Path
    config_file: Path
    config: dict
    design: dict
    summary: dict
    point: int | None = None
    front_row: dict = field(default_factory=dict)  # the point's front.csv row, less `point` and the design paths


def load_source(run_dir, point: int | None = None) -> ExportSource:
    """Read and check a run directory (and `point` of a Pareto study); RunDirError/ConfigError if unusable."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        what = "not a directory" if run_dir.exists() else "no such directory"
        raise RunDirError(f"{run_dir}: {what}; expected {_RUN_KINDS}")
    summary_file = run_dir / "summary.json"
    if not summary_file.is_file():
        raise RunDirError(f"{run_dir}: not a run directory (no summary.json); expected {_RUN_KINDS}")
    summary = _read_summary(summary_file)
    if summary.get("status") == "interrupted" and not (run_dir / "front.csv").exists():
        raise _interrupted(run_dir, summary)   # (a study interrupted after its front: its points export)
    if (run_dir / "front.csv").exists() or (run_dir / "points").is_dir():
        return _pareto_source(run_dir, summary, point)
    command = command_of(run_dir)
    if command not in (None, "optimize"):
        raise RunDirError(f"{run_dir}: a run of `designopt {command}`, which has no design to export; expected "
                          f"{_RUN_KINDS}")
    if point is not None:
        raise RunDirError(f"{run_dir}: --point {point} given for an optimize run; --point selects a point of a "
                          "Pareto study directory (front.csv, points/), export an optimize run without it")
    return _optimize_source(run_dir, summary)


def _read_summary(file: Path) -> dict:
    try:
        summary = json.loads(file.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise RunDirError(f"{file}: corrupt: invalid JSON at line {err.lineno}, column {err.colno} ({err.msg}); "
                          "expected the summary.json a designopt run writes") from None
    except (OSError, UnicodeDecodeError) as err:
        raise RunDirError(f"{file}: cannot read: {getattr(err, 'strerror', None) or err}") from None
    if not isinstance(summary, dict):
        raise _corrupt(file, "the top level", summary, "a JSON object")
    return summary


def _interrupted(run_dir: Path, summary: dict) -> RunDirError:
    """The error for a run an interrupt stopped (summary.json status "interrupted", designopt.engine.interrupts):
    it has no result to export; where its last iterate is, and the command that continues it."""
    signal = summary.get("signal") if isinstance(summary.get("signal"), str) else "a signal"
    command = summary.get("continue") if isinstance(summary.get("continue"), str) else None
    if (run_dir / "points").is_dir():   # a Pareto study: its finished points are kept, --resume computes the rest
        return RunDirError(f"{run_dir}: the Pareto study was interrupted ({signal}) before its front was written "
                           "(front.csv), so it has no point to export yet; "
                           + (f"finish it with `{command}`" if command else "finish it with `designopt pareto "
                              f"CONFIG --out {run_dir} --resume`") + ", then export a point")
    last = run_dir / "last_iterate.yaml"
    if last.is_file():
        then = f"its last iterate is {last} (a config to start from)"
        then += f": continue with `{command}`" if command else ""
    elif command:
        then = f"continue it with `{command}`"
    else:
        then = "it saved no last iterate (it stopped before its optimizer began): run it again"
    return RunDirError(f"{run_dir}: the run was interrupted ({signal}) before it finished, so it has no optimized "
                       f"config to export; {then}")


def _corrupt(file: Path, where: str, value, expected: str) -> RunDirError:
    text = repr(value)
    text = text if len(text) <= 80 else text[:77] + "..."
    return RunDirError(f"{file}: corrupt: {where}: got {text}; expected {expected}")


def _number(file: Path, where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _corrupt(file, where, value, "a number")
    return float(value)


def _optimized_config(file: Path, missing: str) -> dict:
    """A config file loaded and validated (extends resolved), as plain data without null sections."""
    if not file.is_file():
        raise RunDirError(f"{file}: missing; expected {missing}")
    _, plain = load_config(file)
    return {k: v for k, v in plain.items() if v is not None}


def _value_at(config: dict, path: str, file: Path) -> float:
    value = get_path(config, path, file=str(file))
    return _number(file, path, value)


def _optimize_source(run_dir: Path, summary: dict) -> ExportSource:
    file = run_dir / "summary.json"
    design = summary.get("design")
    if not isinstance(design, dict) or not design:
        raise _corrupt(file, "design", design, "a mapping of design paths to {initial, final, lower, upper, unit}")
    for key in ("objective_initial", "objective_final"):
        _number(file, key, summary.get(key))
    if not isinstance(summary.get("status"), str):
        raise _corrupt(file, "status", summary.get("status"), "the IPOPT status (a string)")
    config_file = run_dir / "optimized.yaml"
    config = _optimized_config(config_file, "the optimized config `designopt optimize` writes (did the run finish?)")
    table = {}
    for path, entry in design.items():
        if not isinstance(entry, dict):
            raise _corrupt(file, f"design.{path}", entry, "a mapping with initial, final, lower, upper")
        initial, lower, upper = (_number(file, f"design.{path}.{k}", entry.get(k)) for k in ("initial", "lower", "upper"))
        table[path] = _row(path, initial, _value_at(config, path, config_file), lower, upper)
    return ExportSource(run_dir, config_file, config, table, summary)


def _row(path: str, initial: float, final: float, lower: float, upper: float) -> dict:
    return {"unit": unit_of(path), "initial": initial, "final": final, "lower": lower, "upper": upper}


def _pareto_source(run_dir: Path, summary: dict, point: int | None) -> ExportSource:
    front_file = run_dir / "front.csv"
    rows = _read_front(front_file)
    numbers = [row["point"] for row in rows]
    if point is None:
        raise RunDirError(f"{run_dir}: a Pareto study with {len(rows)} points; expected --point N with N in "
                          f"{_range_text(numbers)}")
    if point not in numbers:
        raise RunDirError(f"{run_dir}: --point {point} out of range; expected N in {_range_text(numbers)} "
                          f"({len(rows)} points in front.csv)")
    baseline_file = run_dir / "config.yaml"
    if not baseline_file.is_file():
        raise RunDirError(f"{baseline_file}: missing; expected the config the Pareto study ran (its baseline)")
    baseline_cfg, baseline = load_config(baseline_file)
    if baseline_cfg.design is None:
        raise RunDirError(f"{baseline_file}: no design section; expected the study's design.variables")
    point_file = run_dir / "points" / f"{point:03d}.yaml"
    config = _optimized_config(point_file, f"the config of point {point} (front.csv lists it)")
    table = {v.path: _row(v.path, _value_at(baseline, v.path, baseline_file), _value_at(config, v.path, point_file),
                          v.lower, v.upper)
             for v in baseline_cfg.design.variables}
    row = next(r for r in rows if r["point"] == point)
    extra = {k: v for k, v in row.items() if k != "point" and k not in table}
    return ExportSource(run_dir, point_file, config, table, summary, point, extra)


def _read_front(file: Path) -> list[dict]:
    if not file.is_file():
        raise RunDirError(f"{file}: missing; expected the Pareto front (a row per point, column `point`)")
    try:
        rows = list(csv.DictReader(io.StringIO(file.read_text(encoding="utf-8"))))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise RunDirError(f"{file}: cannot read: {getattr(err, 'strerror', None) or err}") from None
    for i, row in enumerate(rows):
        try:
            row["point"] = int(row.get("point") or "")
        except ValueError:
            raise _corrupt(file, f"row {i + 2}, column point", row.get("point"), "a point number") from None
    if not rows:
        raise RunDirError(f"{file}: corrupt: no points; expected a row per point with a column `point`")
    return rows


def _range_text(numbers: list[int]) -> str:
    lo, hi = min(numbers), max(numbers)
    return f"{lo}..{hi}" if sorted(numbers) == list(range(lo, hi + 1)) else ", ".join(map(str, sorted(numbers)))


# --------------------------------------------------------------------------- formats


def render(source: ExportSource, fmt: str, digits: int = DIGITS) -> str:
    """The export in `fmt` (one of FORMATS) as text; the design values to ``digits`` significant
    digits in yaml, csv and md (json keeps full precision)."""
    achieved = achieved_table_md(source.summary, source.config)
    if fmt == "yaml":
        comments = [*_md_header(source), "", *design_table_md(source.design, digits), "", *achieved,
                    *([""] if achieved else []),
                    f"The config below is complete (no extends:); run or load it as is. Its design values are "
                    f"rounded to {digits} significant digits (`designopt export --format json` keeps full precision)."]
        config = source.config
        for path in source.design:
            config = replace_path(config, path, rounded(float(get_path(config, path)), digits))
        return "".join(f"# {line}".rstrip() + "\n" for line in comments) + \
            yaml.safe_dump(config, sort_keys=False, allow_unicode=True)
    if fmt == "json":
        return json.dumps(source.config, indent=2) + "\n"
    if fmt == "csv":
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(CSV_HEADER)
        for p, d in source.design.items():
            numbers = (rounded(d["initial"], digits), rounded(d["final"], digits),
                       rounded(change_percent(d["initial"], d["final"]), 4), d["lower"], d["upper"])
            writer.writerow([p, d["unit"], *map(repr, numbers), at_bound(d)])
        return buffer.getvalue()
    if fmt == "md":
        return "\n".join([*_md_header(source), "", *design_table_md(source.design, digits),
                          *([""] + achieved if achieved else [])]) + "\n"
    raise ValueError(f"unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}")


def _md_header(source: ExportSource) -> list[str]:
    s = source.summary
    what = "" if source.point is None else f", Pareto point {source.point}"
    status = s.get("status") if isinstance(s.get("status"), str) else "n/a"
    objective = " -> ".join(_g(s.get(k)) for k in ("objective_initial", "objective_final"))
    lines = [f"Design parameters of {source.run_dir}{what} ({source.config_file.name}); IPOPT: {status}; "
             f"objective {objective}"]
    if source.front_row:
        lines.append("front.csv: " + ", ".join(f"{k} = {v}" for k, v in source.front_row.items()))
    return [line.replace("\n", " ") for line in lines]


def _g(x) -> str:
    return f"{x:.4g}" if isinstance(x, (int, float)) and not isinstance(x, bool) else "n/a"


# --------------------------------------------------------------------------- the command


def format_for(fmt: str | None, out: Path | None) -> str:
    """--format if given, else the one --out's suffix names, else yaml."""
    if fmt is not None:
        return fmt
    if out is None or out.is_dir():   # a directory: write_new_file refuses it, saying so
        return "yaml"
    if out.suffix.lower() not in _SUFFIX_FORMAT:
        raise RunDirError(f"{out}: cannot tell the format from {out.suffix or 'a name without a suffix'!r}; expected "
                          f"--out ending in {', '.join(_SUFFIX_FORMAT)}, or --format")
    return _SUFFIX_FORMAT[out.suffix.lower()]


def run_export_command(args) -> int:
    source = load_source(args.run_dir, args.point)
    fmt = format_for(args.format, args.out)
    text = render(source, fmt, args.digits)
    success = source.summary.get("success")
    if success is False:
        print(f"designopt export: warning: the optimizer did not converge ({source.summary.get('status')}); "
              f"{source.config_file} is its last iterate", file=sys.stderr)
    if args.out is None:
        print(text, end="")
    else:
        path = write_new_file(args.out, text, force=args.force)
        if not getattr(args, "quiet", False):
            print(f"designopt export: {fmt} of {source.config_file} -> {path}")
    return 0
