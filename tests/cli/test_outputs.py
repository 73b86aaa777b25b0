"""simulate --json / --trace and certify --json, as later tools read them."""

import json

import numpy as np
import pytest

from ppcnet.cli import main
from tests.conftest import CONFIGS

KEYS = ["scenario", "mode", "horizon", "wall_time", "transmissions", "min_inter_event",
        "max_normalized", "max_s", "adverse_receptions", "violations", "leader_error", "provenance"]


def test_simulate_writes_the_summary_and_trace(tmp_path, capsys):
    js, npz = tmp_path / "out" / "s.json", tmp_path / "t.npz"
    assert main(["simulate", str(CONFIGS / "constant_leader.yaml"), "--json", str(js),
                 "--trace", str(npz)]) == 0
    out = capsys.readouterr().out
    assert "all bounds held" in out
    summary = json.loads(js.read_text())
    assert list(summary) == KEYS
    assert summary["mode"] == "reference"
    assert set(summary["transmissions"]) == {"total", "per_node"}
    assert set(summary["transmissions"]["per_node"]) == {"0", "1", "2", "3"}
    assert summary["transmissions"]["total"] == sum(summary["transmissions"]["per_node"].values())
    assert set(summary["min_inter_event"]) == {"overall", "per_node"}
    assert set(summary["max_normalized"]) == {"sampled", "continuous"}
    assert set(summary["max_s"]) == set(summary["adverse_receptions"]) == {"1", "2", "3"}
    assert set(summary["violations"]) == {"sampled", "continuous", "s_bound", "leader_bound"}
    assert set(summary["leader_error"]) == {"max", "final"}
    assert f"{summary['transmissions']['total']}" in out

    data = np.load(npz)
    n, T = data["z"].shape
    assert n == 3 and T == data["t"].size
    for key in ("zhat", "s", "ehat", "e", "u", "rho"):
        assert data[key].shape == (3, T)
    assert data["bcast_t"].size == summary["transmissions"]["total"] + 4
    assert np.all(np.diff(data["t"]) >= 0)
    # the trace's own samples and jumps reproduce the audit
    norm = np.abs(data["ehat"]) / (data["rho"] + data["s"])
    ids = list(data["ids"])
    k = [ids.index(i) for i in data["update_node"]]
    rho_at = data["rho"][k, np.searchsorted(data["t"], data["update_t"])]
    before = np.abs(data["update_ehat_before"]) / (rho_at + data["update_s_before"])
    assert norm.max() <= summary["max_normalized"]["sampled"]
    assert max(norm.max(), before.max()) == pytest.approx(summary["max_normalized"]["sampled"],
                                                          abs=1e-3)


def test_json_to_stdout_is_pure_json(capsys):
    assert main(["certify", str(CONFIGS / "paper.yaml"), "--json", "-"]) == 0
    cert = json.loads(capsys.readouterr().out)
    assert cert["D"] == 4.0 and cert["leader"]["tau0"] == 0.02
    assert set(cert["followers"]) == {"1", "2", "3", "4", "5", "6"}


def test_certify_prints_a_table(capsys):
    assert main(["certify", str(CONFIGS / "paper.yaml")]) == 0
    out = capsys.readouterr().out
    assert "sigma_min(W) = 0.5176381" in out and "D = 4" in out and "tau_0 = 0.02 s" in out


def test_the_table_shows_how_close_s_comes_to_its_bound(paper, paper_trace):
    from ppcnet.certificate import certify
    from ppcnet.metrics import summarize
    from ppcnet.report import format_summary
    from ppcnet.trace import sample_reference
    cert = certify(paper)
    summary = summarize(paper, cert, sample_reference(paper_trace), paper_trace.broadcasts,
                        paper_trace.updates, "reference", 0.0)
    table = format_summary(summary, cert).splitlines()
    assert any(line.split()[-2:] == ["s/sbar", "adverse"] for line in table if line.strip())
    # node, tx, min gap, tau_q, max s_i, sbar_i, s/sbar, adverse
    rows = {line.split()[0]: line.split() for line in table if line.strip()[:1].isdigit()}
    col = 6
    for i in ("1", "2"):         # the followers that hear the leader: a 0.1 % margin
        ratio = summary["max_s"][i] / cert.sbar[int(i)]
        assert 0.998 < ratio < 1.0 and rows[i][col] == f"{ratio:.4g}"
    assert rows["0"][col] == "-"


def test_a_trace_is_written_under_the_name_given_and_checked_first(tmp_path, capsys):
    paper = str(CONFIGS / "paper.yaml")
    # numpy appends .npz to a name without it: the file must be the one named (and reported)
    for argv in (["simulate", paper], ["run", paper, "--clock", "virtual", "--no-progress",
                                       "--out", str(tmp_path / "r")]):
        target = tmp_path / f"{argv[0]}.dat"
        assert main([*argv, "--set", "horizon=1", "--trace", str(target)]) == 0
        assert str(target) in capsys.readouterr().out
        assert target.is_file() and not (tmp_path / f"{argv[0]}.dat.npz").exists()
        assert np.load(target)["z"].shape[0] == 6
    # '-' is no file for binary data: one line, exit 2, before anything is made
    for argv in (["simulate", paper], ["run", paper, "--clock", "virtual"]):
        assert main([*argv, "--trace", "-"]) == 2
        assert capsys.readouterr().err == ("ppcnet: --trace must be a file; '-' (stdout) is not "
                                           "one for binary .npz data (got '-')\n")
    # a trace that cannot be written at the end: one line, exit 2, the run's folder discarded
    (tmp_path / "a_dir").mkdir()
    assert main(["run", paper, "--clock", "virtual", "--set", "horizon=1", "--no-progress",
                 "--out", str(tmp_path / "gone"), "--trace", str(tmp_path / "a_dir")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{tmp_path / 'a_dir'}: cannot write") and err.count("\n") == 1
    assert not (tmp_path / "gone").exists()


def test_a_baseline_is_held_to_the_whole_grid_limit(capsys):
    # a baseline keeps every signal whole: 2.1e7 grid rows pass without it, not with it
    assert main(["simulate", str(CONFIGS / "paper.yaml"), "--grid", "1e-5", "--baseline",
                 "periodic"]) == 2
    assert "at most 1e+07" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["simulate", "PAPER", "--json", "{d}/same", "--trace", "{d}/same"],
    ["simulate", "PAPER", "--json", "{d}/same", "--rrd", "{d}/x/../same"],
    ["run", "PAPER", "--clock", "virtual", "--out", "{d}/r", "--json", "{d}/r/events.jsonl",
     "--no-progress"],
])
def test_one_file_named_for_two_outputs_is_refused(tmp_path, capsys, argv):
    """Two outputs on one file (explicitly, through '..', or an explicit one
    on a default one) would overwrite one with the other: one line, exit 2,
    nothing made."""
    (tmp_path / "x").mkdir()
    argv = [a.replace("PAPER", str(CONFIGS / "paper.yaml")).format(d=tmp_path) for a in argv]
    assert main([*argv, "--set", "horizon=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "named for two outputs" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"] and not any((tmp_path / "x").iterdir())
