"""viewer.log_static: the static styles of many entities, each field's batch
built once, give the recording what one archetype per entity gives (read
back with rerun.chunk.RrdReader): the same entities with the same
components, value for value, and the same field metadata."""

import pytest
import rerun as rr
from rerun.chunk import RrdReader

from ppcnet import generate
from ppcnet.scenario import from_dict
from ppcnet.viewer import log_static
from ppcnet.viewer_layout import style_rows
from tests.runtime.test_viewer_flush import content


def static_contents(path) -> dict[str, dict[str, list]]:
    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(str(path)).stream():
        if not chunk.is_static or chunk.entity_path.startswith("/__"):   # (the start time)
            continue
        batch = chunk.to_record_batch()
        cols = {f.name: batch.column(k).to_pylist() for k, f in enumerate(batch.schema)
                if (f.metadata or {}).get(b"rerun:kind") == b"data"}
        if cols:
            out.setdefault(chunk.entity_path, {}).update(cols)
    return out


def record(path, log) -> dict:
    rec = rr.RecordingStream("ppcnet-test", recording_id="static")
    rec.set_sinks(rr.FileSink(str(path)))
    log(rec)
    rec.flush()
    rec.disconnect()
    return static_contents(path)


@pytest.mark.parametrize("followers", [6, 25])
def test_batched_styles_are_the_archetypes_styles(tmp_path, paper, followers):
    sc = paper if followers == 6 else from_dict(generate.scenario(followers, "random", seed=3), "gen")
    rows = style_rows(sc)
    batched = record(tmp_path / "batched.rrd", lambda rec: log_static(rec, rows))

    def one_by_one(rec):
        for entity, arch, fields in rows:
            rec.log(entity, arch(**{f: [v] for f, v in fields.items()}), static=True)
    plain = record(tmp_path / "plain.rrd", one_by_one)
    assert len(plain) == len(rows) >= 7 * followers        # every entity, every follower's 7
    assert batched == plain
    # and row for row, with every field's metadata (tests/runtime/test_viewer_flush.py)
    assert content(tmp_path / "batched.rrd")[0] == content(tmp_path / "plain.rrd")[0]
    assert plain[f"/states/follower_{sc.graph.ids[-1]}"]["SeriesLines:names"] == \
        [[f"z_{sc.graph.ids[-1]}"]]
    assert plain["/states/leader"]["SeriesLines:widths"] == [[2.0]]
