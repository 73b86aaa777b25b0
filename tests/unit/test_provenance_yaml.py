"""A run folder's scenario.yaml (provenance.scenario_yaml): written by
libyaml's emitter where its strings are printable ASCII, it is the text
PyYAML's emitter writes, and it reads back into the same scenario."""

import dataclasses
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcnet import generate
from ppcnet.provenance import resolved_scenario, scenario_yaml
from ppcnet.scenario import from_dict, load, loads
from tests.conftest import CONFIGS

pytestmark = pytest.mark.skipif(not yaml.__with_libyaml__, reason="PyYAML built without libyaml")

BUNDLED = sorted(Path(CONFIGS).glob("*.yaml"))


def _pyyaml(raw: dict) -> str:
    return yaml.dump(raw, Dumper=yaml.SafeDumper, sort_keys=False, default_flow_style=None,
                     width=100)


def _body(text: str) -> str:
    """scenario_yaml's text without its comment line."""
    return text.split("\n", 1)[1]


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.stem)
def test_bundled_as_pyyaml_writes_them(path):
    sc = load(path)
    text = scenario_yaml(sc)
    assert _body(text) == _pyyaml(resolved_scenario(sc))
    assert resolved_scenario(from_dict(yaml.safe_load(text))) == resolved_scenario(sc)


def test_generated_fleet_as_pyyaml_writes_it():
    sc = loads(generate.text(120, "random", 3), "gen.yaml")
    assert _body(scenario_yaml(sc)) == _pyyaml(resolved_scenario(sc))


ASCII = st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=200)


@settings(max_examples=400, deadline=None)
@given(name=ASCII, trajectory=ASCII)
def test_libyaml_writes_printable_ascii_as_pyyaml(name, trajectory):
    """The claim the fast path rests on, for any printable-ASCII name and
    trajectory in a resolved scenario's shape (quotes, colons, '#', leading
    and trailing spaces, 'null', '1e5', lines longer than the width...)."""
    raw = resolved_scenario(load(BUNDLED[0]))
    raw["name"], raw["leader"]["trajectory"] = name, trajectory
    assert yaml.dump(raw, Dumper=yaml.CSafeDumper, sort_keys=False, default_flow_style=None,
                     width=100) == _pyyaml(raw)


@pytest.mark.parametrize("name, expect", [("plain-name", "C"), ("été", "Py"), ("tab\there", "Py")])
def test_the_emitter_is_chosen_by_the_strings(monkeypatch, name, expect):
    used = []

    class C(yaml.CSafeDumper):
        def __init__(self, *a, **k):
            used.append("C")
            super().__init__(*a, **k)

    class Py(yaml.SafeDumper):
        def __init__(self, *a, **k):
            used.append("Py")
            super().__init__(*a, **k)

    monkeypatch.setattr(yaml, "CSafeDumper", C)
    monkeypatch.setattr(yaml, "SafeDumper", Py)
    sc = dataclasses.replace(load(BUNDLED[0]), name=name)
    text = scenario_yaml(sc)
    assert used == [expect]
    assert yaml.safe_load(text)["name"] == name
