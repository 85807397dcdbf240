"""One presentation convention: SI in summary.json, the CSV files and the configs (the unit in
every key and column name); engineering units in the console, report.md and plot axes (mrad, mm,
MPa, kN where a force is thousands of newtons), the same everywhere.
"""
from __future__ import annotations

import re

#: SI unit -> (engineering unit, factor): engineering value = factor * SI value
ENGINEERING = {"rad": ("mrad", 1e3), "m": ("mm", 1e3), "Pa": ("MPa", 1e-6)}

#: the SI unit a metric's name ends in (summary.json's keys: pitch_max_rad, wheel_load_min_N, ...)
_SUFFIXES = (("_m_s", "m/s"), ("_Ns", "N s"), ("_rad", "rad"), ("_mm", "mm"), ("_mil", "mil"), ("_Pa", "Pa"),
             ("_m", "m"), ("_N", "N"), ("_s", "s"))


def engineering(unit: str) -> tuple[str, float]:
    """(the unit a person reads, factor from SI) for an SI unit; units without one stay as they are."""
    return ENGINEERING.get(unit, (unit, 1.0))


def si_unit(key: str):
    """(name, SI unit) of a key that ends in its unit (``wheel_load_min_N`` -> ("wheel_load_min", "N")),
    or in its unit and a round's index (``muzzle_error_rad_2``), else (key, None)."""
    key = re.sub(r"_\d+$", "", key)
    for suffix, unit in _SUFFIXES:
        if key.endswith(suffix):
            return key[: -len(suffix)], unit
    return key, None


def metric_label(key: str) -> tuple[str, str, float]:
    """(name, engineering unit, factor from SI) of a metric key that ends in its SI unit:
    ``pitch_max_rad`` -> ("pitch_max", "mrad", 1e3); a key without a unit suffix -> (key, "-", 1)."""
    name, unit = si_unit(key)
    return (name, *engineering(unit)) if unit else (key, "-", 1.0)
