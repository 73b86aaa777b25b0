"""ppcnet example: the bundled scenarios (package data), copied out."""

import os
from importlib.resources import files

import pytest

from ppcnet.cli import main
from tests.conftest import CONFIGS, ROOT


def bundled():
    return sorted(f.name[:-5] for f in (files("ppcnet") / "configs").iterdir()
                  if f.name.endswith(".yaml"))


def test_the_top_level_configs_is_the_package_data():
    assert os.path.islink(ROOT / "configs")
    assert os.readlink(ROOT / "configs") == "src/ppcnet/configs"           # relative: survives a move
    assert bundled() == sorted(p.stem for p in CONFIGS.glob("*.yaml"))
    assert "paper" in bundled()
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert '[tool.setuptools.package-data]\n' in pyproject and 'ppcnet = ["configs/*.yaml", "py.typed"]' in pyproject


def test_no_name_lists_them(capsys):
    assert main(["example"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "bundled scenarios ('ppcnet example NAME' writes NAME.yaml here):"
    assert [line.split()[0] for line in lines[1:]] == bundled()
    assert "  paper            The nominal simulation of the paper (section Simulations)" in lines[1 + bundled().index("paper")]


def test_an_unknown_name_lists_them_in_one_line(capsys):
    assert main(["example", "papr"]) == 2
    assert capsys.readouterr().err == (f"ppcnet example: no example 'papr'; the examples are "
                                       f"{', '.join(bundled())}\n")


def test_copy_then_validate(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["example", "paper", "--out", "tmp/x.yaml"]) == 0
    assert capsys.readouterr().out == ("wrote tmp/x.yaml (scenario 'paper'); next: ppcnet validate "
                                       "tmp/x.yaml\n")
    assert (tmp_path / "tmp" / "x.yaml").read_text() == (files("ppcnet") / "configs" / "paper.yaml").read_text()
    assert main(["validate", "tmp/x.yaml"]) == 0
    assert capsys.readouterr().out.startswith("tmp/x.yaml: OK: scenario 'paper', 6 followers")


def test_the_default_is_name_yaml_here_and_never_overwritten(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["example", "cycle.yaml"]) == 0       # the file name works as well
    assert (tmp_path / "cycle.yaml").is_file()
    (tmp_path / "cycle.yaml").write_text("mine\n")
    capsys.readouterr()
    assert main(["example", "cycle"]) == 2
    assert capsys.readouterr().err == ("ppcnet example: cycle.yaml: already exists; not overwritten "
                                       "(remove it or choose another --out)\n")
    assert (tmp_path / "cycle.yaml").read_text() == "mine\n"
    (tmp_path / "d").mkdir()
    assert main(["example", "hetero", "--out", "d"]) == 0    # a folder: NAME.yaml inside it
    assert (tmp_path / "d" / "hetero.yaml").is_file()


def test_to_stdout(capsys):
    assert main(["example", "silent", "--out", "-"]) == 0
    assert capsys.readouterr().out == (files("ppcnet") / "configs" / "silent.yaml").read_text()


def test_an_unwritable_out_is_one_line_and_leaves_nothing(tmp_path, capsys):
    blocker = tmp_path / "f"
    blocker.write_text("")
    assert main(["example", "paper", "--out", str(blocker / "a" / "x.yaml")]) == 2
    assert capsys.readouterr().err == f"{blocker / 'a' / 'x.yaml'}: cannot write: {blocker} is not a folder\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


@pytest.mark.parametrize("name", bundled())
def test_every_example_validates(tmp_path, capsys, name):
    out = tmp_path / f"{name}.yaml"
    assert main(["example", name, "--out", str(out)]) == 0
    assert main(["validate", str(out)]) == 0
    assert ": OK: scenario" in capsys.readouterr().out
