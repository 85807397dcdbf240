"""Config values as CasADi symbols: how calibration and design make parameters free."""
from __future__ import annotations

import casadi as ca
import numpy as np

from designopt.schema import ConfigError, get_path, replace_path


def symbolic_config(cfg, paths, file="parameters", prefix="", name="p"):
    """(config with SX symbols at ``paths``, p, their numeric values); each path must hold a number."""
    p = ca.SX.sym(name, len(paths))
    values = []
    for i, path in enumerate(paths):
        if not path.startswith(prefix):
            raise ConfigError(file, path, path, f"a key path under {prefix}")
        value = get_path(cfg, path, file=file)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(file, path, value, "the key path of a number")
        values.append(float(value))
        cfg = replace_path(cfg, path, p[i], file=file)
    return cfg, p, np.array(values)
