"""The command line: one thin module per command over the library (designopt.cli.main)."""
from designopt.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
