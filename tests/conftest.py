"""Test tiers: ``-m "not slow"`` is the fast tier (schema, physics checks on small problems, CLI
errors), ``slow`` marks whole optimizations, Pareto studies, robust designs and the paper burst.

With $DESIGNOPT_TEST_TIMES set to a file, every test's wall time is appended to it as the test
ends (``nodeid seconds``), so a run stopped by a time limit still tells which tests cost it.
"""
from __future__ import annotations

import os

import pytest

# integration.compile auto runs interpreted in the suite (the reference every compiled test compares
# with; a library per test structure would cost minutes of gcc): tests that compile say so
os.environ["DESIGNOPT_COMPILE"] = "0"


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: a whole optimization, Pareto study, robust design or burst "
                                       "transient (deselect with -m \"not slow\")")


@pytest.hookimpl(trylast=True)
def pytest_runtest_logreport(report):
    path = os.environ.get("DESIGNOPT_TEST_TIMES")
    if not path or os.environ.get("PYTEST_XDIST_WORKER"):   # xdist: the controller gets every report
        return
    if report.when == "call" or report.duration > 1:   # and the setups of costly fixtures
        with open(path, "a") as f:
            f.write(f"{report.duration:.2f} {report.when} {report.nodeid}\n")
