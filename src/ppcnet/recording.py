"""Reading a Rerun recording back into numpy (the entity layout is
viewer.py's): the scalar series and the text documents. Without pandas:
sim_time is a duration column, cast to int64 nanoseconds first."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

TIMELINE = "sim_time"


def read_rrd(path, prefix: str = "/") -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar entity of an .rrd under ``prefix``: entity path ->
    (sim_time [s], values), in time order (the README's snippet, for every
    entity). sim_time is a duration column: cast to int64 (nanoseconds)
    before converting; no pandas needed."""
    import pyarrow as pa
    import pyarrow.compute as pc
    from rerun.chunk import RrdReader
    parts: dict[str, tuple[list, list]] = defaultdict(lambda: ([], []))
    for chunk in RrdReader(str(path)).stream():
        if not chunk.entity_path.startswith(prefix):
            continue
        batch = chunk.to_record_batch()
        if TIMELINE not in batch.schema.names or "Scalars:scalars" not in batch.schema.names:
            continue                     # static rows (styles, texts) and other archetypes
        ts, vs = parts[chunk.entity_path]
        ts.append(batch.column(TIMELINE).cast(pa.int64()).to_numpy())
        vs.append(pc.list_flatten(batch.column("Scalars:scalars")).to_numpy(zero_copy_only=False))
    out = {}
    for entity, (ts, vs) in parts.items():
        t, v = np.concatenate(ts) / 1e9, np.concatenate(vs)
        order = np.argsort(t, kind="stable")
        out[entity] = (t[order], v[order])
    return out


def read_texts(path) -> dict[str, str]:
    """The latest text document of every entity that has one (static texts:
    /certificate, /scenario, /fleet/worst). Latest by row id, as the viewer
    takes it: the file's chunk order is not the order they were logged in
    (a placeholder logged first can come after the final text)."""
    from rerun.chunk import RrdReader
    out: dict[str, tuple[bytes, str]] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        if "TextDocument:text" in batch.schema.names:
            ids = batch.column("rerun.controls.RowId").to_pylist()
            for row, v in zip(ids, batch.column("TextDocument:text").to_pylist()):
                if v and (chunk.entity_path not in out or row > out[chunk.entity_path][0]):
                    out[chunk.entity_path] = (row, v[0] if isinstance(v, list) else v)
    return {entity: text for entity, (_, text) in out.items()}


def recording_name(path) -> str | None:
    """The recording's name (RecordingInfo:name, as the viewer shows it), if set."""
    from rerun.chunk import RrdReader
    name = None
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path == "/__properties":
            batch = chunk.to_record_batch()
            if "RecordingInfo:name" in batch.schema.names:
                for v in batch.column("RecordingInfo:name").to_pylist():
                    if v:
                        name = v[0] if isinstance(v, list) else v
    return name
