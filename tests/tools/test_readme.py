"""The README says what the code does: its first lines are the two commands,
and the --trace array list names exactly the arrays the file holds."""

from __future__ import annotations

import re

import numpy as np

from ppcnet.cli import main
from tests.conftest import CONFIGS, ROOT

README = (ROOT / "README.md").read_text()


def test_the_readme_starts_with_the_two_commands():
    assert README.startswith("```\ntools/run configs/paper.yaml\ntools/test\n```\n")


def test_the_trace_arrays_are_the_ones_the_readme_names(tmp_path, capsys):
    npz = tmp_path / "t.npz"
    assert main(["simulate", str(CONFIGS / "constant_leader.yaml"), "--set", "horizon=1",
                 "--trace", str(npz)]) == 0
    section = README[README.index("`--trace PATH` writes"):]
    section = section[:section.index("A test checks this list")]
    # every lower-case name in backticks (a group may list several: `z, zhat, s`)
    named = {name.strip() for group in re.findall(r"`([^`]+)`", section)
             for name in group.split(",") if re.fullmatch(r"[a-z][a-z0-9_]*", name.strip())}
    with np.load(npz) as data:
        assert named == set(data.files)
