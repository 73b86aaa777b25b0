"""Numbers valid for the paper but too extreme for floating point: the
integrator's step size underflows. One line naming the file, exit 2, and
nothing left behind (it was a ValueError traceback)."""

import pytest

from ppcnet.cli import main
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")


@pytest.mark.parametrize("override, t", [("defaults.gain=1e308", "0"),
                                         ("defaults.decay=1e308", "2.31442e-309")])
@pytest.mark.parametrize("command", [["simulate"], ["run", "--clock", "virtual"]])
def test_a_flow_too_stiff_to_integrate_is_one_line(command, override, t, tmp_path, capsys,
                                                   monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    extra = ["--out", str(out)] if command[0] == "run" else ["--json", str(out / "s.json")]
    assert main([*command, PAPER, "--set", "horizon=1", "--set", override, *extra]) == 2
    err = capsys.readouterr().err
    assert err == (f"{PAPER}: the integrator cannot step from t = {t} s towards 1 s (the step "
                   "size underflows: the dynamics are too stiff for these numbers)\n")
    assert not out.exists() and list(tmp_path.iterdir()) == []
