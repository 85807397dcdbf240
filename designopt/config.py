"""The top-level config: one YAML file (optionally ``extends:`` another) bound to typed sections.

``load_config(path, overrides)`` reads, merges, applies ``--set`` overrides and validates; it
returns the bound ``Config`` and the resolved plain data (what a run directory records).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

from designopt.model.robot import GroundParams, RobotParams
from designopt.model.weapon import Weapon
from designopt.schema import (ConfigError, apply_overrides, bind, get_path, load_yaml, param, replace_path,
                              section_field, to_plain)
from designopt.study_config import REFERENCE_SECTIONS, Calibration, Design, FreeParameter, Pareto, Sensitivity


@dataclass(frozen=True, kw_only=True)
class Firing:
    rounds: int = param(doc="rounds fired (1: single shot; N: an N-round burst)", default=1, ge=1, le=50)
    mode: Literal["automatic", "fixed_interval"] = param(
        doc="automatic: the next round fires when the carrier is back in battery; "
            "fixed_interval: every interval_s", default="automatic")
    interval_s: Optional[float] = param(unit="s", doc="time between rounds in fixed_interval mode", default=None,
                                        gt=0, le=10)

    def check(self) -> None:
        if self.mode == "fixed_interval" and self.interval_s is None:
            raise ValueError("interval_s", "a number > 0 [s] when mode is fixed_interval")


@dataclass(frozen=True, kw_only=True)
class Aim:
    azimuth_deg: float = param(unit="deg", doc="azimuth alpha of the weapon (positive turns the gun left)", default=0.0,
                               ge=-180, le=180)
    elevation_deg: float = param(unit="deg", doc="elevation phi (positive raises the muzzle)", default=0.0,
                                 ge=-30, le=60)


@dataclass(frozen=True, kw_only=True)
class Target:
    range_m: float = param(
        unit="m", doc="range R from the rest muzzle to the target plane (normal to the rest line of sight) on which "
                      "each round's impact is found by flat fire without drag (designopt.model.dispersion). "
                      "Default [A]: 100 m, the usual distance of rifle group tests (3- and 5-shot groups at 100 yd, "
                      "shootingillustrated.com 'Testing Rifle Accuracy'; 0.1 mil = 1 cm at 100 m)",
        default=100.0, gt=0, le=1000)


@dataclass(frozen=True, kw_only=True)
class Simulation:
    duration_s: float = param(unit="s", doc="simulated time from the first ignition (the burst, then settling)",
                              default=0.5, gt=0, le=10)
    settle_band: float = param(unit="-", doc="settle time: when x, z and pitch stay within this fraction of their "
                                              "peaks from the equilibrium", default=0.05, gt=0, lt=1)


@dataclass(frozen=True, kw_only=True)
class Integration:
    method: Literal["cvodes", "idas", "collocation"] = param(
        doc="cvodes / idas: SUNDIALS BDF with error control; collocation: Radau IIA (order 5) on a fixed mesh "
            "whose elements are no longer than each phase's step bound (casadi.integrator plugins)", default="cvodes")
    rtol: float = param(unit="-", doc="relative tolerance", default=1e-8, gt=0, le=1e-2)
    atol: float = param(unit="-", doc="absolute tolerance on the scaled states (each state / its nominal size)",
                        default=1e-9, gt=0, le=1e-2)
    max_step_scale: float = param(unit="-", doc="multiplier on the per-phase bound of the integrator step", default=1.0,
                                  gt=0, le=100)
    compile: Literal[True, False, "auto"] = param(
        doc="compile the phases' right-hand side and its derivatives to C (gcc -Og, $DESIGNOPT_OPT to "
            "change) and integrate on it (cvodes, idas or collocation), 2-4x faster than interpreted with "
            "cvodes, 18x with collocation on the paper burst (measured). One "
            "library per model structure, cached in $DESIGNOPT_CACHE or ~/.cache/designopt by a hash of the "
            "DAE, which holds no value of the config: every design, soil, aim and Pareto, robust or Sobol' "
            "point of the same model reuses it; building it takes 6-10 s idle (longer on a busy machine), "
            "once. auto: compiled for every robot command (the first simulate of a structure builds its "
            "library: 6-10 s once, then each run is about 4x faster); weapon runs interpreted "
            "($DESIGNOPT_COMPILE=1 or 0 decides auto everywhere). Without a working gcc: "
            "interpreted, with a warning", default="auto")


@dataclass(frozen=True, kw_only=True)
class Config:
    weapon: Weapon = section_field(doc="the rifle: ballistics, gas system, automatic mechanism")
    firing: Firing = section_field(doc="firing mode", default=Firing())
    integration: Integration = section_field(doc="integrator settings", default=Integration())
    calibration: Optional[Calibration] = section_field(doc="what `designopt calibrate` fits", default=None)
    robot: Optional[RobotParams] = section_field(doc="the robot: bodies, geometry, suspension, tires, mount, DOFs",
                                                 default=None)
    ground: Optional[GroundParams] = section_field(doc="the ground under the wheels", default=None)
    aim: Aim = section_field(doc="azimuth and elevation of the weapon", default=Aim())
    simulation: Simulation = section_field(doc="the transient of the robot under fire", default=Simulation())
    target: Target = section_field(doc="the target on which the burst's group is measured", default=Target())
    design: Optional[Design] = section_field(doc="what `designopt optimize` chooses, and how", default=None)
    pareto: Optional[Pareto] = section_field(doc="what `designopt pareto` trades off", default=None)
    sensitivity: Optional[Sensitivity] = section_field(doc="what `designopt sensitivity` ranks", default=None)

    def check(self) -> None:
        if (self.robot is None) != (self.ground is None):
            raise ValueError("ground" if self.ground is None else "robot",
                             "robot and ground sections together (a robot needs its ground)")
        if self.robot is not None:
            m_robot = self.robot.bodies.bolt_carrier.mass_kg
            m_weapon = self.weapon.mechanism.carrier_mass_kg
            if abs(m_robot - m_weapon) > 1e-12 * m_weapon:
                raise ValueError("robot.bodies.bolt_carrier.mass_kg",
                                 f"the carrier mass of weapon.mechanism.carrier_mass_kg ({m_weapon} kg)")
            mech = self.weapon.mechanism
            sliding = sum(p.mass_kg for p in mech.driven_parts if p.motion == "translation")
            if mech.driven_parts_momentum == "inertial" and self.robot.bodies.gun_body.mass_kg < sliding:
                # the parts' mass is in body 4: a lighter gun body leaves the rest of it a negative
                # mass, and the kinetic energy indefinite (designopt.model.coupled.driven_parts_energy)
                raise ValueError("robot.bodies.gun_body.mass_kg",
                                 f"at least the sliding driven parts' mass, {sliding:.4g} kg: with "
                                 "weapon.mechanism.driven_parts_momentum: inertial they are part of the gun body "
                                 "(Table 2's body 4)")


def with_overrides(cfg: Config, overrides: dict, *, where: str, what: str, sections, file: str = "config",
                   forbidden: dict = None) -> Config:
    """``cfg`` with ``overrides`` (key path -> value) applied to its plain data and bound again, so
    every value is checked as in a config file (a scenario's or a reference design's ``set``).
    ``where``: the key of the overrides in the config (for messages); ``what``: who sets them
    ("scenario 'soft'"); ``sections``: the top-level sections they may change; ``forbidden``: key
    path -> why it may not be set."""
    forbidden = forbidden or {}
    plain = to_plain(cfg)
    for path, value in overrides.items():
        key = f"{where}.{path}"
        if path.split(".")[0].split("[")[0] not in sections:
            raise ConfigError(file, key, value, f"a key path under {', '.join(sections)}",
                              reason=f"{what} may not change {path!r}: only {', '.join(sections)}")
        if path in forbidden:
            raise ConfigError(file, key, value, "a key path that is not a design variable",
                              reason=f"{what} sets {path!r}: {forbidden[path]}")
        try:
            get_path(plain, path, file=file)
            plain = replace_path(plain, path, value, file=file)
        except ConfigError as err:
            raise ConfigError(file, key, value, "the key path of a config value",
                              reason=f"{what}: {err.reason or err.expected}") from None
    try:
        return bind(Config, plain, file=file)
    except ConfigError as err:
        detail = err.reason or f"got {err.value!r}; expected {err.expected}"
        raise ConfigError(file, where, dict(overrides), err.expected,
                          reason=f"{what} makes {err.key} invalid: {detail}") from None


def reference_config(cfg: Config, file: str = "config") -> Config:
    """The reference design of ``cfg.design.reference``, in the config's own case, without a design
    section (it is simulated, not optimized); the config itself at its values when none is given."""
    ref = cfg.design.reference
    base = dataclasses.replace(cfg, design=None, pareto=None)
    return base if ref is None else with_overrides(base, ref.set, where="design.reference.set",
                                                   what=f"reference {ref.name!r}", sections=REFERENCE_SECTIONS,
                                                   file=file)


def load_config(path, overrides=()) -> tuple[Config, dict]:
    """Read, merge (``extends:``), override (``--set``) and validate a config file."""
    path = Path(path)
    data = load_yaml(path)
    if overrides:
        data = apply_overrides(data, list(overrides))
    try:
        cfg = bind(Config, data, file=str(path))
    except ConfigError as err:
        # a value an override set (or one under it, or the section it names) is the override's
        # mistake, not the file's
        for text in reversed(list(overrides)):
            key = text.partition("=")[0].strip()
            if err.key and (err.key == key or err.key.startswith(key + ".") or key.startswith(err.key + ".")):
                raise ConfigError(f"{path} with --set {text}", err.key, err.value, err.expected, err.reason) from None
        raise
    return cfg, to_plain(cfg)


__all__ = ["Aim", "Config", "ConfigError", "Firing", "Integration", "Calibration", "FreeParameter", "Simulation",
           "load_config"]
