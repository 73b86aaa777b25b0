"""The .rrd files written by runs are read back with rerun.chunk.RrdReader."""

from collections import defaultdict

import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from ppcnet.cli import main
from tests.conftest import CONFIGS


def rows_per_entity(path):
    rows = defaultdict(int)
    times = defaultdict(list)
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        rows[chunk.entity_path] += batch.num_rows
        if "sim_time" in batch.schema.names:
            col = batch.column("sim_time").cast(pa.int64())
            times[chunk.entity_path] += col.to_pylist()
    return rows, times


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("rrd")
    paper = str(CONFIGS / "paper.yaml")
    assert main(["run", paper, "--clock", "virtual", "--set", "horizon=3", "--out", str(d / "v"),
                 "--no-progress", "--json", str(d / "v.json")]) == 0
    assert main(["simulate", paper, "--set", "horizon=3", "--rrd", str(d / "ref.rrd"),
                 "--grid", "0.01"]) == 0
    import json
    return d / "v" / "recording.rrd", d / "ref.rrd", json.loads((d / "v.json").read_text())


EXPECTED = {"/states/leader", "/normalized/sampled_max", "/normalized/continuous_max",
            "/normalized/bound", "/leader_error/norm", "/leader_error/bound",
            *(f"/{kind}/follower_{i}" for kind in ("states", "inputs", "correction")
              for i in range(1, 7)),
            *(f"/envelope/follower_{i}/{p}" for i in range(1, 7) for p in ("e", "ehat", "upper", "lower")),
            *(f"/events/node_{q}" for q in range(7))}


def test_the_emulator_recording_holds_every_entity_with_its_rows(recordings):
    emu, _, summary = recordings
    rows, times = rows_per_entity(emu)
    assert EXPECTED <= set(rows)
    # 3 s at 100 Hz: 301 telemetry instants per grid signal (plus one static style row)
    for entity in ("/states/follower_4", "/normalized/sampled_max", "/envelope/follower_4/upper"):
        assert len(times[entity]) == 301
        assert sorted(times[entity]) == [round(k * 1e7) for k in range(301)]
    for q, n in summary["transmissions"]["per_node"].items():
        assert len(times[f"/events/node_{q}"]) == n + 1      # t = 0 broadcast included


def test_the_reference_recording_has_the_same_layout(recordings):
    emu, ref, _ = recordings
    emu_rows, _ = rows_per_entity(emu)
    ref_rows, ref_times = rows_per_entity(ref)
    grid = {e for e in EXPECTED if not e.startswith("/events")}
    assert grid <= set(ref_rows)
    assert {e for e in emu_rows if e.startswith("/events")} == \
        {e for e in ref_rows if e.startswith("/events")}
    assert len(ref_times["/states/follower_1"]) == 301


# -- issue 11 section 6: what a recording carries -------------------------------------------

def readme_snippet() -> str:
    """The README's snippet (section "Figures and recordings in numpy"), as
    written there, without its last line (which names a run folder)."""
    import re
    from pathlib import Path
    readme = (Path(__file__).parents[2] / "README.md").read_text()
    section = readme[readme.index("### Figures and recordings in numpy"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    return code[:code.index("t, e4 = read_series(")]


def test_the_readme_snippet_reads_a_series_as_the_trace_holds_it(tmp_path):
    import numpy as np
    rrd, npz = tmp_path / "ref.rrd", tmp_path / "ref.npz"
    assert main(["simulate", str(CONFIGS / "paper.yaml"), "--set", "horizon=2", "--grid", "0.01",
                 "--rrd", str(rrd), "--trace", str(npz)]) == 0
    scope: dict = {}
    exec(readme_snippet(), scope)                             # noqa: S102 - the README's text
    t, z4 = scope["read_series"](rrd, "/states/follower_4")
    with np.load(npz) as d:
        assert np.array_equal(np.round(t * 1e9), np.round(d["t"] * 1e9))
        assert np.array_equal(z4, d["z"][list(d["ids"]).index(4)])       # bit for bit
        t, e4 = scope["read_series"](rrd, "/envelope/follower_4/e")
        assert np.array_equal(e4, d["e"][list(d["ids"]).index(4)])
    from ppcnet.recording import read_rrd
    series = read_rrd(rrd)
    assert np.array_equal(series["/states/follower_4"][1], z4)


def _store_ids(path):
    return [s.recording_id for s in RrdReader(str(path)).recordings()]


def test_recordings_are_named_and_two_of_one_scenario_never_share_an_id(recordings, tmp_path):
    from ppcnet.recording import recording_name
    emu, ref, _ = recordings
    assert recording_name(ref) == "reference · paper"
    assert recording_name(emu) == "virtual clock · paper"      # no wall latency arrived
    again = tmp_path / "again.rrd"
    assert main(["simulate", str(CONFIGS / "paper.yaml"), "--set", "horizon=3", "--rrd",
                 str(again), "--grid", "0.01"]) == 0
    ids = _store_ids(ref) + _store_ids(again) + _store_ids(emu)
    assert len(ids) == 3 and len(set(ids)) == 3
    assert all(i.startswith("paper-reference-") for i in ids[:2])


def test_the_recording_carries_the_scenario_and_the_graph(recordings):
    from ppcnet.certificate import certify
    from ppcnet.recording import read_texts
    from ppcnet.scenario import load
    _, ref, _ = recordings
    sc = load(CONFIGS / "paper.yaml", ["horizon=3"])
    cert = certify(sc)
    doc = read_texts(ref)["/scenario"]
    assert doc.startswith("# Scenario `paper`") and "Horizon 3 s" in doc
    f4 = sc.follower[4]
    sbar4 = {f.id: f.sbar for f in cert.followers}[4]
    assert f"| 4 | {f4.z0:.6g} | {f4.rho0:.6g} |" in doc and f"| {sbar4:.6g} |" in doc
    nodes = edges = None
    for chunk in RrdReader(str(ref)).stream():
        if chunk.entity_path == "/graph":
            b = chunk.to_record_batch()
            nodes = b.column("GraphNodes:node_ids").to_pylist()[0]
            edges = b.column("GraphEdges:edges").to_pylist()[0]
    assert nodes == [str(q) for q in (0, *sc.graph.ids)]
    assert sorted(tuple(e.values()) if isinstance(e, dict) else tuple(e) for e in edges) == \
        sorted((str(q), str(i)) for q, i, _ in sc.graph.edges)


def test_an_emulation_has_a_wall_timeline_beside_sim_time(tmp_path):
    import time
    before = time.time()
    out = tmp_path / "v"
    assert main(["run", str(CONFIGS / "paper.yaml"), "--clock", "virtual", "--set", "horizon=2",
                 "--out", str(out), "--no-progress"]) == 0
    after = time.time()
    walls, sims = [], []
    for chunk in RrdReader(str(out / "recording.rrd")).stream():
        if chunk.entity_path == "/states/follower_4":
            b = chunk.to_record_batch()
            if "sim_time" in b.schema.names:
                assert "wall_time" in b.schema.names
                walls += b.column("wall_time").cast(pa.int64()).to_pylist()
                sims += b.column("sim_time").cast(pa.int64()).to_pylist()
    assert len(sims) == 201
    assert all(before * 1e9 <= w <= after * 1e9 for w in walls)
    order = sorted(range(len(sims)), key=sims.__getitem__)
    assert [walls[k] for k in order] == sorted(walls)       # later instants: later or same wall


def test_the_reference_has_no_wall_timeline(recordings):
    _, ref, _ = recordings
    for chunk in RrdReader(str(ref)).stream():
        names = chunk.to_record_batch().schema.names
        assert "wall_time" not in names
