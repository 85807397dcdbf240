"""Which config values are model parameters: the numeric leaves of robot, ground and weapon that
the coupled model is built from, less numerical settings, non-differentiable ones and tied twins.
One rule for what `sensitivity` ranks and what `optimize` may design.
"""
from __future__ import annotations

import dataclasses

from designopt.config import Config
from designopt.schema import replace_path

#: the config sections the coupled model is built from
MODEL_SECTIONS = ("robot", "ground", "weapon")
#: leaf names that are numerical settings or validity limits, not physics
NUMERICAL = ("smoothing_m", "contact_gate_width_m", "friction_speed_m_s", "max_static_sinkage_m")
#: leaf name (index dropped) -> why the model's derivative by it is not available yet. Found by
#: evaluating each parameter's symbolic model of configs/paper_single_15deg.yaml (values and
#: derivatives at the initial state): math.* turns a CasADi symbol into NaN without an error
#: (SX.__float__ of a symbol is nan); a contact's power-law exponent e gives d(d^e)/de = d^e ln d,
#: 0 * inf while the contact is open (d = 0)
NOT_DIFFERENTIABLE = {"exponent": "the power of an open contact's d^e: its derivative 0 * ln 0 is NaN"}
#: key path -> key paths holding the same physical quantity (kept equal by Config.check)
TIED = {"weapon.mechanism.carrier_mass_kg": ("robot.bodies.bolt_carrier.mass_kg",)}


def numeric_leaves(obj, prefix: str):
    """(key path, value) of every float leaf below a bound section (ints, flags, strings, nulls skipped)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            yield from numeric_leaves(getattr(obj, f.name), f"{prefix}.{f.name}")
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from numeric_leaves(v, f"{prefix}[{i}]")
    elif isinstance(obj, float):
        yield prefix, obj


def model_parameters(cfg: Config) -> list[str]:
    """The numeric model parameters of a config (the module docstring's rule), tied twins left out."""
    twins = {t for ts in TIED.values() for t in ts}
    out = []
    for section in MODEL_SECTIONS:
        node = getattr(cfg, section)
        if node is None:
            continue
        for path, _ in numeric_leaves(node, section):
            leaf = path.rsplit(".", 1)[-1]
            if leaf in NUMERICAL or leaf.split("[")[0] in NOT_DIFFERENTIABLE or path in twins:
                continue
            out.append(path)
    return out


def with_value(cfg: Config, path: str, value: float) -> Config:
    """``cfg`` with ``path`` (and its tied twins) set to ``value``, unvalidated (may be symbolic)."""
    for p in (path, *TIED.get(path, ())):
        cfg = replace_path(cfg, p, value)
    return cfg
