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
