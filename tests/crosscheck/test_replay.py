"""ppcnet replay (issue 9, section 4): a run re-simulated from its event log."""

import json

from ppcnet.cli import main
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")


def virtual_run(tmp_path, capsys, *extra):
    out = tmp_path / "run"
    assert main(["run", PAPER, "--clock", "virtual", "--out", str(out), "--no-progress",
                 "--latency", "0.005,0.002,0.01", "--seed", "4", *extra]) == 0
    capsys.readouterr()
    return out


def replayed(capsys, target, tmp_path):
    out = tmp_path / "replay.json"
    assert main(["replay", str(target), "--json", str(out)]) == 0
    capsys.readouterr()
    return json.loads(out.read_text())


def test_a_virtual_run_replays_exactly(tmp_path, capsys):
    run = virtual_run(tmp_path, capsys, "--set", "horizon=10")
    header = json.loads((run / "events.jsonl").read_text().splitlines()[0])
    assert header["type"] == "header" and header["overrides"] == ["horizon=10"]
    assert header["injected"]["seed"] == 4 and "followers" in header["scenario_yaml"]
    r = replayed(capsys, run, tmp_path)
    assert r["trigger_error_max"] <= 1e-9 and r["value_deviation_max"] <= 1e-9
    assert r["tx_difference"] == 0 and all(v["replayed"] for v in r["nodes"].values())
    # the recorded states on the telemetry grid (0.01 s over 10 s) equal the exact ones
    assert r["state_deviation_max"] <= 1e-9 and r["recording"]
    assert all(r["nodes"][str(i)]["grid_instants"] == 1001 for i in range(1, 7))
    assert 0.005 <= r["network"]["delay_max"] <= 0.007 and r["network"]["losses_max_consecutive"] >= 1


def test_a_broadcast_that_is_not_where_the_protocol_puts_it_is_found(tmp_path, capsys):
    run = virtual_run(tmp_path, capsys, "--set", "horizon=5")
    log = run / "events.jsonl"
    lines = log.read_text().splitlines()
    for k, line in enumerate(lines):                   # follower 2's fifth broadcast, 1 ms late
        rec = json.loads(line)
        if rec["type"] == "broadcast" and rec["node"] == 2 and rec["seq"] == 5:
            rec["t"] += 1e-3
            lines[k] = json.dumps(rec)
    log.write_text("\n".join(lines) + "\n")
    r = replayed(capsys, log, tmp_path)
    assert abs(r["nodes"]["2"]["trigger_error"]["max"] - 1e-3) < 1e-9
    assert r["nodes"]["1"]["trigger_error"]["max"] <= 1e-9


def test_a_log_without_its_header_is_one_line(tmp_path, capsys):
    log = tmp_path / "events.jsonl"
    log.write_text(json.dumps({"type": "broadcast", "t": 0.0, "node": 0, "seq": 0,
                               "value": 0.0}) + "\n")
    assert main(["replay", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no header record" in err
