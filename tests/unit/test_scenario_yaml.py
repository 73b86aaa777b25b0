"""The scenario reader's two YAML loaders: libyaml's (_FastLoader), taken
for a document of plain ASCII without the constructs the two read
differently (_PYYAML_ONLY), reads it exactly as PyYAML's (_Loader) does and
never accepts one that _Loader refuses; a refused document is reported with
_Loader's message."""

import math
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ppcnet import scenario_file
from ppcnet.generate import text as generated
from ppcnet.scenario_file import _PYYAML_ONLY, ScenarioError, _FastLoader, _Loader, _load, parse_raw
from tests.conftest import CONFIGS

pytestmark = pytest.mark.skipif(_FastLoader is None, reason="PyYAML built without libyaml")

BUNDLED = sorted(Path(CONFIGS).glob("*.yaml"))

DOCUMENTS = [
    "horizon: 1e6\nx: 2E-3\ny: .5e1\nz: 1_000\nw: 0x1f\nv: 0o17\nu: 1:30\nt: -.inf\ns: .nan\n",
    "a: &k {p: 1, q: [1, 2, {r: 3}]}\nb: *k\nc: {<<: *k, p: 2}\n",
    "a: yes\nb: No\nc: ~\nd: null\ne: '1e6'\nf: !!float 3\ng: !!str 5\nh: 2001-12-14\n",
    "a: |\n  line\n   more\nb: >-\n  folded\n  text\n",
    "# comment\na: [1, 2, 3]   # trailing\nb: \"\\u00e9t\\u00e9 \\t tab\"\nc: été\n",
    "- 1\n- [a, b]\n- {c: d}\n",
    "a: 1\na: 2\n",                              # a duplicate key
    "a: {b: 1, b: 2}\n",
    "a: [1, 2\n",                               # syntax errors
    "a: b: c\n",
    "\ta: 1\n",
    "a: !!python/object:os.system x\n",
    "a: *undefined\n",
    "--- 1\n--- 2\n",
    "a: " + "9" * 5000 + "\n",                  # too many digits
    "[" * 150 + "]" * 150,                      # deeper than MAX_FLOW_NESTING
    "a: " + "[" * 100 + "]" * 100 + "\nb: " + "{c: " * 101 + "1" + "}" * 101 + "\n",
    "a: " + "[" * 100 + "]" * 100 + "\nb: [" + "{c: " * 99 + "1" + "}" * 99 + "]\n",
    "a: " + "[" * 101 + "]" * 101 + "\n",
    "? [[1]]\n: " + "[" * 99 + "]" * 99 + "\n",
    "a: &x " + "[" * 60 + "]" * 60 + "\nb: " + "[" * 60 + "*x" + "]" * 60 + "\n",   # an alias
    "[" * 20000,
    "a: 1\n\x00",
    "",
    "just a string",
    "a: !\n",                                  # libyaml reads these otherwise: PyYAML's alone
    "a: 1\t# tab\nb:\t[1,\t2]\n",
    "|##\n",
    ">#+|\n",
    "a: b\r\nc: d\r\n",
    "x: [a?]\n",                               # libyaml accepts '?' in flow collections
    "x: {k: v?}\n",
    "{a?}\n",
]


def loaded(loader, text):
    try:
        return "ok", yaml.load(text, Loader=loader)
    except (yaml.YAMLError, RecursionError, MemoryError) as exc:
        return "error", type(exc).__name__


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(map(same, a, b))
    return type(a) is type(b) and a == b


TEXTS = DOCUMENTS + [p.read_text() for p in BUNDLED] + [generated(200, "random", 3, 2, 10.0, None)]


def agree(text) -> None:
    fast, slow = loaded(_FastLoader, text), loaded(_Loader, text)
    if slow[0] == "error":
        assert fast[0] == "error", text        # never accepted where _Loader refuses
    else:
        assert fast[0] == "ok" and same(fast[1], slow[1]), text


@pytest.mark.parametrize("text", [t for t in TEXTS if not _PYYAML_ONLY.search(t)])
def test_libyaml_reads_what_pyyaml_reads(text):
    agree(text)


@pytest.mark.parametrize("text", TEXTS)
def test_the_reader_reads_what_pyyaml_reads(text):
    slow = loaded(_Loader, text)
    try:
        ours = ("ok", _load(text))
    except (yaml.YAMLError, RecursionError, MemoryError) as exc:
        ours = ("error", type(exc).__name__)
    assert ours[0] == slow[0] and (ours[0] == "error" or same(ours[1], slow[1]))


def test_the_generated_and_most_bundled_files_take_libyaml():
    fast = [t for t in TEXTS[len(DOCUMENTS):] if not _PYYAML_ONLY.search(t)]
    assert len(fast) >= len(BUNDLED) // 2 + 1


PLAIN = st.text(alphabet=st.sampled_from(list("[]{}:,-?&*'\"#@`\\ \n\n  ab1e.0x_+~=<;/")),
                max_size=60)
DUMPED = st.recursive(
    st.one_of(st.text(max_size=6), st.floats(), st.integers(), st.none(), st.booleans()),
    lambda c: st.one_of(st.lists(c, max_size=3), st.dictionaries(st.text(max_size=4), c,
                                                                 max_size=3)),
    max_leaves=10).map(lambda d: yaml.safe_dump(d, sort_keys=False, default_flow_style=None))


@settings(max_examples=400, deadline=None, database=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(st.one_of(PLAIN, DUMPED, st.text(max_size=30)))
def test_libyaml_reads_what_pyyaml_reads_fuzzed(text):
    if not _PYYAML_ONLY.search(text):
        agree(text)


def test_the_examples_include_both_outcomes():
    outcomes = {loaded(_Loader, t)[0] for t in DOCUMENTS}
    assert outcomes == {"ok", "error"}


@pytest.mark.parametrize("text", [t for t in DOCUMENTS if loaded(_Loader, t)[0] == "error"])
def test_a_refused_document_has_pyyamls_message(monkeypatch, text):
    with pytest.raises(ScenarioError) as got:
        parse_raw(text, "f.yaml")
    monkeypatch.setattr(scenario_file, "_FastLoader", None)       # _Loader alone
    with pytest.raises(ScenarioError) as alone:
        parse_raw(text, "f.yaml")
    assert str(got.value) == str(alone.value)
