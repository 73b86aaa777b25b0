"""ppcnet run from the command line: defaults, JSON, errors."""

import json
import socket

from ppcnet.cli import main
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")


def test_defaults_write_under_runs_and_say_where(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", PAPER, "--clock", "virtual", "--set", "horizon=1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    [run_dir] = (tmp_path / "runs").iterdir()
    assert run_dir.name.startswith("paper-")
    for name in ("summary.json", "events.jsonl", "recording.rrd"):
        assert (run_dir / name).stat().st_size > 0
        assert f"runs/{run_dir.name}/{name}" in out
    assert "all bounds held" in out and "mode virtual" in out


def test_json_to_stdout_has_the_simulate_keys_plus_latency_and_lag(tmp_path, capsys):
    assert main(["run", PAPER, "--clock", "virtual", "--set", "horizon=1", "--out", str(tmp_path),
                 "--json", "-", "--latency", "0.01,0.002"]) == 0
    summary = json.loads(capsys.readouterr().out)
    for key in ("scenario", "mode", "horizon", "wall_time", "transmissions", "min_inter_event",
                "max_normalized", "max_s", "adverse_receptions", "violations", "leader_error",
                "latency", "lag"):
        assert key in summary
    assert summary["mode"] == "virtual"
    assert set(summary["latency"]) == {"p50", "p99", "max"} and set(summary["lag"]) == {"p99", "max"}
    assert summary["injected"] == {"delay": 0.01, "jitter": 0.002, "loss": 0.0, "seed": 0}


def test_bad_run_options_are_one_line(capsys, tmp_path):
    code = main(["run", PAPER, "--latency", "fast", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and err == ("ppcnet: --latency must be DELAY[,JITTER[,LOSS]] with numbers, "
                                 "e.g. 0.02,0.005,0.01 (got 'fast')\n")
    code = main(["run", PAPER, "--latency", "0.1,0,1.5", "--out", str(tmp_path)])
    assert (code, capsys.readouterr().err) == (
        2, "ppcnet: --latency LOSS must be a probability, 0 <= LOSS < 1 (got '0.1,0,1.5')\n")
    code = main(["run", PAPER, "--time-scale", "0", "--out", str(tmp_path)])
    assert (code, capsys.readouterr().err) == (2, "ppcnet: --time-scale must be > 0 (got 0)\n")


def test_a_serve_port_in_use_is_one_line(capsys, tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        code = main(["run", PAPER, "--clock", "virtual", "--serve", str(port), "--out", str(tmp_path)])
    assert (code, capsys.readouterr().err) == (2, f"--serve {port}: port already in use on 127.0.0.1\n")


def test_a_live_server_with_no_viewer_never_blocks(tmp_path, capsys):
    assert main(["run", PAPER, "--clock", "virtual", "--set", "horizon=2", "--serve", "0",
                 "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("live viewer: rerun --connect rerun+http://127.0.0.1:")
    assert (tmp_path / "recording.rrd").stat().st_size > 0


def test_latency_on_one_edge(tmp_path, capsys):
    assert main(["run", PAPER, "--clock", "virtual", "--set", "horizon=2", "--out", str(tmp_path),
                 "--edge-latency", "0-1=0.05", "--json", "-"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["injected"]["edges"] == {"0->1": [0.05, 0.0, 0.0]}
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    delays = {(e["sender"], e["node"]): e["latency_injected"] for e in events if e["type"] == "reception"}
    assert delays[0, 1] == 0.05 and delays[0, 2] == 0.0 and delays[1, 3] == 0.0
    code = main(["run", PAPER, "--edge-latency", "3-1=0.05", "--out", str(tmp_path)])
    assert (code, capsys.readouterr().err) == (2, f"ppcnet: --edge-latency 3-1: no such edge in {PAPER}\n")
