"""Measured traces (calibration.traces): the CSV format (a header naming each column's quantity and
unit, ``t [s],x [mm],pitch [mrad]``), reading it into SI, and locating the files a config names."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from designopt.config import Config
from designopt.schema import ConfigError

#: time units -> factor to s
TIME_UNITS = {"s": 1.0, "ms": 1e-3}
#: length and angle units -> factor to m or rad
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "um": 1e-6}
ANGLE_UNITS = {"rad": 1.0, "mrad": 1e-3, "deg": math.pi / 180}
#: quantities a trace column may hold, and the kind of unit each takes
ANGLES = ("roll", "pitch", "yaw")
QUANTITIES = {**{c: "length" for c in ("x", "y", "z", "recoil", "bolt")}, **{c: "angle" for c in ANGLES},
              **{f"muzzle_{a}": "length" for a in "xyz"}}
_UNITS_OF = {"length": LENGTH_UNITS, "angle": ANGLE_UNITS}
_HEADER = (re.compile(r"^\s*(?P<name>[A-Za-z][\w]*?)\s*\[\s*(?P<unit>\w+)\s*\]\s*$"),
           re.compile(r"^\s*(?P<name>[A-Za-z][A-Za-z0-9]*(?:_[A-Za-z][A-Za-z0-9]*)*?)_(?P<unit>[A-Za-z]+)\s*$"))


@dataclass
class Trace:
    """One CSV file in SI: times (s, model time) and each quantity's displacement from rest."""

    file: str
    times_s: np.ndarray
    columns: dict               # quantity -> values (m or rad)
    units: dict                 # quantity -> the unit the file used (for reports)
    header: list = field(default_factory=list)


def _parse_header_cell(cell: str):
    for pattern in _HEADER:
        m = pattern.match(cell)
        if m:
            return m["name"], m["unit"]
    return None


def read_trace(path, *, time_offset_s: float = 0.0, duration_s: float | None = None, file_label=None) -> Trace:
    """Parse a trace CSV (module docstring); ConfigError naming the file, line, column and value."""
    path = Path(path)
    label = str(file_label or path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(label, "", None, "a readable CSV file", reason=f"cannot read trace file: {err}") from None
    rows = [(n, line) for n, line in enumerate(lines, start=1) if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise ConfigError(label, "", None, "a header line and samples", reason="the trace file has no header")
    n_head, head = rows[0]
    cells = [c.strip() for c in head.split(",")]
    quantities, factors, units = [], [], {}
    for j, cell in enumerate(cells):
        where = f"line {n_head}, column {j + 1}"
        parsed = _parse_header_cell(cell)
        if parsed is None:
            raise ConfigError(label, where, cell, "a header cell 'name_unit' or 'name [unit]', e.g. time_s, z [mm]")
        name, unit = parsed
        if j == 0:
            if name not in ("t", "time") or unit not in TIME_UNITS:
                raise ConfigError(label, where, cell, f"the time first: t or time in {', '.join(TIME_UNITS)}")
            factors.append(TIME_UNITS[unit])
            continue
        if name not in QUANTITIES:
            raise ConfigError(label, where, cell, f"a quantity among {', '.join(QUANTITIES)}",
                              reason=f"unknown quantity {name!r}; supported: {', '.join(QUANTITIES)}")
        if name in quantities:
            raise ConfigError(label, where, cell, "each quantity once", reason=f"quantity {name!r} appears twice")
        table = _UNITS_OF[QUANTITIES[name]]
        if unit not in table:
            raise ConfigError(label, where, cell, f"{name} in one of {', '.join(table)}",
                              reason=f"unit {unit!r} not supported for {name} ({QUANTITIES[name]}); "
                                     f"supported: {', '.join(table)}")
        quantities.append(name)
        factors.append(table[unit])
        units[name] = unit
    if not quantities:
        raise ConfigError(label, f"line {n_head}", head, "a time column and at least one quantity column")
    data = []
    for n, line in rows[1:]:
        values = [c.strip() for c in line.split(",")]
        if len(values) != len(cells):
            raise ConfigError(label, f"line {n}", line, f"{len(cells)} comma-separated values (as the header)")
        row = []
        for j, text in enumerate(values):
            try:
                v = float(text)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise ConfigError(label, f"line {n}, column {j + 1} ({cells[j]})", text, "a finite number")
            row.append(v * factors[j])
        data.append((n, row))
    if len(data) < 1:
        raise ConfigError(label, "", None, "at least one sample line", reason="the trace file has no samples")
    table = np.array([r for _, r in data])
    t = table[:, 0] + time_offset_s
    for i in range(1, t.size):
        if not t[i] > t[i - 1]:
            raise ConfigError(label, f"line {data[i][0]}, column 1 ({cells[0]})", lines[data[i][0] - 1].split(",")[0],
                              f"a time after the previous sample's ({t[i - 1]:.9g} s): times strictly increasing")
    for i, ti in enumerate(t):
        if ti < 0 or (duration_s is not None and ti > duration_s * (1 + 1e-12)):
            raise ConfigError(label, f"line {data[i][0]}, column 1 ({cells[0]})", lines[data[i][0] - 1].split(",")[0],
                              f"a time within the simulated [0, {duration_s:g}] s (simulation.duration_s) after "
                              f"time_offset_s = {time_offset_s:g} s")
    return Trace(label, t, {q: table[:, j + 1] for j, q in enumerate(quantities)}, units, cells)


def trace_path(cfg_file, trace_file: str) -> Path:
    """A trace file's path: as given if absolute, else relative to the config file named on the command line."""
    p = Path(trace_file)
    return p if p.is_absolute() else Path(cfg_file).resolve().parent / p


def load_traces(cfg: Config, cfg_file) -> list[Trace]:
    """Every ``calibration.traces`` file parsed and checked against the config (ConfigError)."""
    out = []
    for i, tr in enumerate(cfg.calibration.traces):
        path = trace_path(cfg_file, tr.file)
        if not path.is_file():
            raise ConfigError(str(cfg_file), f"calibration.traces[{i}].file", tr.file,
                              "a trace CSV file (relative to the config file, or absolute)",
                              reason=f"trace file not found: {path}")
        trace = read_trace(path, time_offset_s=tr.time_offset_s, duration_s=cfg.simulation.duration_s)
        for q in tr.sigma:
            if q not in trace.columns:
                raise ConfigError(str(cfg_file), f"calibration.traces[{i}].sigma.{q}", tr.sigma[q],
                                  f"a column of {path.name} ({', '.join(trace.columns)})")
        out.append(trace)
    return out
