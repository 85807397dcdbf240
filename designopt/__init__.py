"""designopt: firing-stability design of a weapon-carrying combat robot.

A model is data (a YAML config bound to typed parameter sets with units) plus pure
functions that build CasADi expressions; problems compose models; the CLI is thin.
"""

__version__ = "0.1.0"
