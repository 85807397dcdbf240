"""The config files' JSON Schema (designopt schema): what editors validate against agrees with bind."""
from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
import yaml

from designopt.config import Config
from designopt.schema import ConfigError, bind, json_schema, load_yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "configs").glob("*.yaml"))
LENIENT, STRICT = json_schema(Config), json_schema(Config, strict=True)


def _errors(schema, doc) -> list:
    return list(jsonschema.Draft202012Validator(schema).iter_errors(doc))


def test_the_schema_is_a_valid_draft_2020_12_schema():
    jsonschema.Draft202012Validator.check_schema(LENIENT)
    jsonschema.Draft202012Validator.check_schema(STRICT)


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_every_shipped_config_validates(path):
    """As written (an overlay may leave out what its base has) and, if complete, merged and strict."""
    assert not _errors(LENIENT, yaml.safe_load(path.read_text())), path.name
    merged = load_yaml(path)
    if "weapon" in merged:
        assert not _errors(STRICT, merged), path.name
    else:
        assert _errors(STRICT, merged)   # a fragment (robot_paper.yaml) is not a whole config


def _set(doc, path, value):
    node = doc
    *head, last = path.split(".")
    for key in head:
        node = node[key]
    node[last] = value
    return doc


@pytest.mark.parametrize("path, value, where", [
    ("robot.mount.stifness_N_m", 3e4, "robot/mount"),                 # a typo: unknown key
    ("robot.mount.stiffness_N_m", -1.0, "robot/mount/stiffness_N_m"),  # out of range
    ("integration.method", "rk4", "integration/method"),              # not a choice
    ("firing.rounds", 2.5, "firing/rounds"),                          # not an integer
    ("robot.mount.mode", True, "robot/mount/mode"),                   # a bool for a choice
], ids=["typo", "range", "choice", "integer", "bool"])
def test_a_mistake_is_refused_by_the_schema_and_by_bind_alike(path, value, where):
    doc = _set(copy.deepcopy(load_yaml(ROOT / "configs" / "paper_single_15deg.yaml")), path, value)
    errors = _errors(STRICT, doc)
    assert errors and any("/".join(map(str, e.absolute_path)).startswith(where) for e in errors), errors
    with pytest.raises(ConfigError):
        bind(Config, doc, file="test")


def test_a_number_pyyaml_reads_as_text_is_accepted_by_both():
    doc = _set(copy.deepcopy(load_yaml(ROOT / "configs" / "paper_single_15deg.yaml")), "robot.mount.stiffness_N_m",
               "3e4")
    assert not _errors(STRICT, doc)
    assert bind(Config, doc, file="test").robot.mount.stiffness_N_m == 3e4


def test_the_schema_command_prints_it():
    r = subprocess.run([sys.executable, "-m", "designopt", "schema"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == json_schema(Config, title="designopt config")


def test_docs_config_md_is_the_current_reference():
    """docs/config.md is generated from the declarations (`designopt keys --markdown`): CI fails when
    a key, unit, range, default or doc changed and the page was not regenerated. Every key has a row,
    under its section."""
    r = subprocess.run([sys.executable, "-m", "designopt.cli", "keys", "--markdown"], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    page = (ROOT / "docs" / "config.md").read_text()
    assert page == r.stdout, "docs/config.md is stale: run `designopt keys --markdown > docs/config.md`"
    from designopt.schema import describe
    keys = [row[0] for row in describe(Config)]
    rows = [line.split("|")[1].strip().strip("`") for line in page.splitlines() if line.startswith("| `")]
    assert rows == keys
    assert "| `robot.mount.damping_N_s_m` | number in [0, 100000] | N s/m | `0.0` |" in page
