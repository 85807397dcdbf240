"""The design section of a config: what `optimize` (and `check`, `pareto`) refuse before anything
runs, the design's start, its scenarios and its check cases as configs of their own."""
from __future__ import annotations

import dataclasses

from designopt.config import Config, reference_config, with_overrides
from designopt.design_terms import DISPERSION_TERMS, TERMS
from designopt.model import robot_params
from designopt.schema import ConfigError, get_path, out_of_range, replace_path
from designopt.simulation.parameters import MODEL_SECTIONS, NOT_DIFFERENTIABLE, NUMERICAL
from designopt.simulation.robot_run import require_standing


def check_design(cfg: Config, file: str) -> None:
    """Reject a config `optimize` cannot run, before anything is written."""
    if cfg.design is None:
        raise ConfigError(file, "design", None, "a design section (variables, weights)",
                          reason="missing required section; `designopt optimize` needs design.variables")
    if cfg.robot is None:
        raise ConfigError(file, "robot", None, "a robot section",
                          reason="missing required section; `designopt optimize` needs robot: and ground:")
    if not cfg.design.variables:
        raise ConfigError(file, "design.variables", [], "at least one design variable (path, lower, upper)",
                          reason="nothing to design: design.variables is empty")
    first = {}
    for i, var in enumerate(cfg.design.variables):
        key = f"design.variables[{i}].path"
        try:
            value = get_path(cfg, var.path, file=file)
        except ConfigError as err:
            raise ConfigError(file, key, var.path, "a config key path", reason=err.reason or err.expected) from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(file, key, var.path, "the key path of a number")
        if var.path in first:
            raise ConfigError(file, key, var.path, "each parameter once",
                              reason=f"{var.path} is already design.variables[{first[var.path]}]")
        first[var.path] = i
        _check_model_parameter(var.path, file, key)
        for bound in ("lower", "upper"):   # every design IPOPT may reach must be a valid config
            accepted = out_of_range(cfg, var.path, getattr(var, bound), file=file)
            if accepted is not None:
                raise ConfigError(file, f"design.variables[{i}].{bound}", getattr(var, bound),
                                  f"a bound that {var.path} accepts: {accepted}")
        start = var.initial if var.initial is not None else value
        if not var.lower <= start <= var.upper:
            raise ConfigError(file, f"design.variables[{i}]", float(start),
                              f"the starting value of {var.path} within [{var.lower:g}, {var.upper:g}]")
    limits = cfg.design.constraints
    for key in ("recoil_travel_max_m", "mount_travel_max_m", "mount_return_max_m"):
        if getattr(limits, key) is not None and cfg.robot.mount.mode != "elastic":
            raise ConfigError(file, f"design.constraints.{key}", getattr(limits, key), "null for a rigid mount",
                              reason="the gun does not recoil on a rigid mount (robot.mount.mode)")
    used = [t for t, w in cfg.design.weights.items() if w > 0] + list(cfg.pareto.objectives if cfg.pareto else ())
    if "recoil_travel" in used and cfg.robot.mount.mode != "elastic":
        raise ConfigError(file, "design.weights" if "recoil_travel" in cfg.design.weights else "pareto.objectives",
                          "recoil_travel", "an objective the design can have",
                          reason="the gun does not recoil on a rigid mount (robot.mount.mode: elastic frees it)")
    free = robot_params.coordinates(cfg.robot)
    for t in used:   # a term of a locked coordinate would be identically 0
        locked = [c for c in TERMS[t].signals if c in robot_params.ALL_COORDINATES and c not in free]
        if locked:
            raise ConfigError(file, "design.weights" if t in cfg.design.weights else "pareto.objectives", t,
                              "an objective the design can have",
                              reason=f"{t} measures {', '.join(locked)}, which this robot locks (robot.dofs)")
    check_dispersion_terms(cfg, file, used)
    if cfg.design.transcription == "collocation" and (limits.natural_frequency_min_Hz is not None
                                                     or limits.natural_frequency_max_Hz is not None):
        raise ConfigError(file, "design.transcription", "collocation", "shooting with natural-frequency bounds",
                          reason="natural-frequency bounds are implemented in the shooting transcription only")
    if cfg.design.transcription == "collocation" and limits.mount_return_max_m is not None:
        raise ConfigError(file, "design.constraints.mount_return_max_m", limits.mount_return_max_m,
                          "null with collocation", reason="the mount's return before each round is constrained in "
                                                          "the shooting transcription only")
    if cfg.design.scenarios:
        check_scenarios(cfg, file)
    if cfg.design.checks:   # each check case a valid config, before anything runs
        for i in range(len(cfg.design.checks)):
            check_case_config(cfg, cfg, i, file)
    require_standing(design_start(cfg), file)
    if cfg.design.reference is not None:
        try:
            require_standing(reference_config(cfg, file), file)
        except ConfigError as err:
            if err.key != "robot":
                raise
            raise ConfigError(file, "design.reference", dict(cfg.design.reference.set),
                              reason=f"the reference design {cfg.design.reference.name!r}: {err.reason}") from None


def design_start(cfg: Config) -> Config:
    """The config at the design's starting point (each variable's ``initial`` where given)."""
    for var in cfg.design.variables:
        if var.initial is not None:
            cfg = replace_path(cfg, var.path, var.initial)
    return cfg


def _check_model_parameter(path: str, file: str, key: str) -> None:
    """A design variable must be a physical parameter the design model is built from: robot,
    ground and weapon are; aim, firing, simulation and the rest are read from the plain config,
    so IPOPT would leave such a variable at its start and report it as without influence."""
    section, leaf = path.split(".", 1)[0], path.rsplit(".", 1)[-1].split("[")[0]
    if section == "target" or path == "robot.gravity_m_s2":
        raise ConfigError(file, key, path, "a parameter of the robot, ground or weapon",
                          reason=f"{path} is a constant of the design model (the target range and gravity "
                                 "are not design variables)")
    if section not in MODEL_SECTIONS:
        raise ConfigError(file, key, path, "a parameter under " + ", ".join(MODEL_SECTIONS),
                          reason=f"{path} is not a parameter of the design model (it is built from "
                                 f"{', '.join(MODEL_SECTIONS)}; {section} is a setting of the run)")
    if leaf in NUMERICAL:
        raise ConfigError(file, key, path, "a physical parameter",
                          reason=f"{path} is a numerical setting or a validity limit, not a design parameter")
    if leaf in NOT_DIFFERENTIABLE:
        raise ConfigError(file, key, path, "a differentiable parameter",
                          reason=f"{path} is not differentiable yet: {NOT_DIFFERENTIABLE[leaf]}")


def check_dispersion_terms(cfg: Config, file: str, used) -> None:
    """The dispersion terms need a group (two rounds or more) and the shooting transcription."""
    for t in DISPERSION_TERMS:
        if t not in used:
            continue
        key = "design.weights" if t in cfg.design.weights else "pareto.objectives"
        if cfg.firing.rounds < 2:
            raise ConfigError(file, key, t, "an objective the design can have",
                              reason=f"a single round has no group (its spread is 0): set firing.rounds >= 2 "
                                     f"(firing.rounds is {cfg.firing.rounds})")
        if cfg.design.transcription != "shooting":
            raise ConfigError(file, "design.transcription", cfg.design.transcription, f"shooting with {t}",
                              reason="the dispersion terms are implemented in the shooting transcription only")


#: the sections a scenario may change (the robot, its ground, aim, firing, transient and weapon);


#: not design, pareto, calibration or integration: those are the problem, not the case
SCENARIO_SECTIONS = ("robot", "ground", "aim", "firing", "simulation", "weapon")


def without_scenarios(cfg: Config) -> Config:
    """The nominal design config: the same problem on the config's own ground and aim only."""
    return dataclasses.replace(cfg, design=dataclasses.replace(cfg.design, scenarios=()))


def scenario_config(cfg: Config, index: int, file: str = "config") -> Config:
    """The config of ``cfg.design.scenarios[index]``: its overrides applied to the nominal
    config's plain data and bound again, so every value is checked as in a config file."""
    scenario = cfg.design.scenarios[index]
    why = "a design variable (design.variables): the optimizer chooses it in every scenario"
    return with_overrides(without_scenarios(cfg), scenario.set, where=f"design.scenarios[{index}].set",
                          what=f"scenario {scenario.name!r}", sections=SCENARIO_SECTIONS, file=file,
                          forbidden={v.path: why for v in cfg.design.variables})


def check_scenarios(cfg: Config, file: str) -> None:
    """Reject scenarios `optimize` cannot run (called by check_design when there are any)."""
    design = cfg.design
    if design.transcription == "collocation":
        raise ConfigError(file, "design.transcription", "collocation", "shooting with design.scenarios",
                          reason="robust design over scenarios is implemented in the shooting transcription only")
    for i in range(len(design.scenarios)):
        scenario_config(cfg, i, file)


def check_case_config(cfg: Config, design_cfg: Config, index: int, file: str = "config") -> Config:
    """``design_cfg`` (a design of ``cfg``'s study) in the case of ``cfg.design.checks[index]``."""
    check = cfg.design.checks[index]
    return with_overrides(design_cfg, check.set, where=f"design.checks[{index}].set", what=f"check {check.name!r}",
                          sections=SCENARIO_SECTIONS, file=file)
