"""designopt: firing-stability design of a weapon-carrying combat robot.

A model is data (a YAML config bound to typed parameter sets with units) plus pure
functions that build CasADi expressions; problems compose models; the CLI is thin.
"""

from designopt.version import __version__

__all__ = ["__version__"]
