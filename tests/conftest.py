"""Test tiers: ``-m "not slow"`` is the fast tier (schema, physics checks on small problems, CLI
errors), ``slow`` marks whole optimizations, Pareto studies, robust designs and the paper burst.

Workers (``-n auto --dist loadgroup``, README's test command): the tests of a module that share a
module- or session-scoped fixture (directly or through another fixture) form one ``xdist_group``, so
that fixture is built once, on one worker; every other test goes to whichever worker is free. (With
``--dist loadfile`` a whole file ran on one worker: test_design.py alone was 13 minutes of one core.)

With $DESIGNOPT_TEST_TIMES set to a file, every test's wall time is appended to it as the test
ends (``nodeid seconds``), so a run stopped by a time limit still tells which tests cost it.
"""
from __future__ import annotations

import os

import pytest

# integration.compile auto: the fast tier runs interpreted (the reference every compiled test compares
# with, and no gcc in a developer's two minutes); the slow tier (whole optimizations, studies,
# bursts) compiles, once per model structure, into the cache the test workers share
os.environ["DESIGNOPT_COMPILE"] = "0"


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """The slow tier compiled, before its fixtures are built (tests that need one mode set it), but
    for tests marked ``interpreted``: one or two runs of a structure no other test has (a library is
    ~20 s of gcc for a 3 s run)."""
    compiled = item.get_closest_marker("slow") and not item.get_closest_marker("interpreted")
    os.environ["DESIGNOPT_COMPILE"] = "1" if compiled else "0"


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: a whole optimization, Pareto study, robust design or burst "
                                       "transient (deselect with -m \"not slow\")")
    config.addinivalue_line("markers", "interpreted: a slow test that runs its models interpreted (a structure "
                                       "simulated once: its C library would cost more than it saves)")


def pytest_collection_modifyitems(config, items):
    """An ``xdist_group`` per module and set of tests linked by the wider-scoped fixtures they use
    (a union-find over each module's fixtures of scope module or session)."""
    parent: dict = {}

    def find(a):
        while parent.setdefault(a, a) != a:
            parent[a] = a = parent[parent[a]]
        return a

    shared = {}
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        module = item.nodeid.split("::")[0]
        wide = [name for name in info.names_closure
                if any(d.scope in ("module", "session") and d.baseid.startswith(module.rsplit("/", 1)[0])
                       and not d.argname.startswith(("tmp_path", "worker_id", "testrun_uid"))
                       for d in info.name2fixturedefs.get(name, ()))
                and name not in _BUILTIN_WIDE]
        if wide:
            keys = [(module, name) for name in wide]
            for k in keys[1:]:
                parent[find(k)] = find(keys[0])
            shared[item] = keys[0]
    for item, key in shared.items():
        root = find(key)
        item.add_marker(pytest.mark.xdist_group(f"{root[0]}::{root[1]}"))


#: wider-scoped fixtures of pytest and its plugins (cheap, or per worker anyway)
_BUILTIN_WIDE = {"tmp_path_factory", "tmpdir_factory", "worker_id", "testrun_uid", "monkeypatch_session",
                 "pytestconfig", "cache", "record_testsuite_property", "_session_faker", "doctest_namespace"}


@pytest.hookimpl(trylast=True)
def pytest_runtest_logreport(report):
    path = os.environ.get("DESIGNOPT_TEST_TIMES")
    if not path or os.environ.get("PYTEST_XDIST_WORKER"):   # xdist: the controller gets every report
        return
    if report.when == "call" or report.duration > 1:   # and the setups of costly fixtures
        with open(path, "a") as f:
            f.write(f"{report.duration:.2f} {report.when} {report.nodeid}\n")
