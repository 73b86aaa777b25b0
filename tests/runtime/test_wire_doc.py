"""docs/wire.md against the code: struct layouts, sizes, constants, encodings
and the JSON examples (a stale document fails here)."""

import asyncio
import json
import re
import struct
from pathlib import Path

import pytest

from ppcnet import messages
from ppcnet.trace import Broadcast
from ppcnet.runtime.faults import parse_done
from ppcnet.runtime.session import Start

DOC = Path(__file__).resolve().parents[2] / "docs" / "wire.md"
TYPES = {"u8": "B", "u16": "H", "u32": "I", "u64": "Q", "f64": "d"}
STRUCTS = {"broadcast": messages._BCAST, "batch_header": messages._BATCH,
           "telemetry_row": messages._TELEM_ROW, "reception_row": messages._RECEP_ROW}


def doc_text() -> str:
    return DOC.read_text()


def doc_tables() -> dict[str, tuple[int, list[tuple[int, int, str, str]]]]:
    """{name: (stated size, [(offset, size, type, field)])} of every
    ``<!-- struct: NAME SIZE -->`` table."""
    out = {}
    for m in re.finditer(r"<!-- struct: (\w+) (\d+) -->\n((?:\|.*\n)+)", doc_text()):
        rows = []
        for line in m.group(3).splitlines()[2:]:
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows.append((int(cells[0]), int(cells[1]), cells[2], cells[3]))
        out[m.group(1)] = (int(m.group(2)), rows)
    return out


def json_example(name: str) -> dict:
    """The JSON block after ``<!-- json: NAME -->`` in docs/wire.md."""
    m = re.search(rf"<!-- json: {name} -->\n```json\n(.*?)\n```", doc_text(), re.S)
    assert m, f"docs/wire.md has no json example {name!r}"
    return json.loads(m.group(1))


def test_every_struct_is_documented_with_its_exact_layout():
    tables = doc_tables()
    assert set(tables) == set(STRUCTS)
    for name, (size, rows) in tables.items():
        code = STRUCTS[name]
        assert code.format == "<" + "".join(TYPES[t] for _, _, t, _ in rows), name
        assert size == code.size, name
        offset = 0
        for off, n, t, field in rows:
            assert (off, n) == (offset, struct.calcsize("<" + TYPES[t])), (name, field)
            offset += n
        assert offset == code.size, name
    assert tables["broadcast"][0] == messages.BROADCAST_SIZE
    # the module docstring's summary says the same
    assert f"{messages.BROADCAST_SIZE} bytes" in messages.__doc__


def test_the_constants_and_encodings_are_the_codes():
    text = doc_text()
    for name in ("VERSION", "KIND_BROADCAST", "KIND_TELEMETRY", "KIND_RECEPTION", "MAX_BATCH"):
        m = re.search(rf"\| `{name}`\s*\| (\d+)\s*\|", text)
        assert m and int(m.group(1)) == getattr(messages, name), name
    assert f"version (= {messages.VERSION})" in text
    for name in ("ENCODING_BROADCAST", "ENCODING_TELEMETRY", "ENCODING_RECEPTION", "ENCODING_JSON"):
        assert f"`{getattr(messages, name)}`" in text, name
    # the key table names the encoding that put() picks for that key
    keys = 0
    for line in text.splitlines():
        m = re.match(r"\| `(ppcnet/<run>/[^`]+)`.*\((`[^`]+`)\)\s*\|$", line)
        if m:
            key = m.group(1).replace("<run>", "r").replace("<node>", "3")
            assert f"`{messages.encoding_of_key(key)}`" == m.group(2), key
            keys += 1
    assert keys == 8


@pytest.mark.parametrize("name", ["broadcast", "telemetry_row", "reception_row"])
def test_a_message_packed_from_the_document_decodes(name):
    # a client that packs the fields by the document's offsets makes what the code decodes
    tables = doc_tables()
    buf = bytearray(tables[name][0])
    if name == "broadcast":
        values = [messages.VERSION, messages.KIND_BROADCAST, 7, 42, 1.5, -0.25, 3.0, 0]
    elif name == "telemetry_row":
        values = [0.5, 1.0, 0.9, 0.1, 0.2, 0.3, 0.4, 0.0]
    else:
        values = [2.0, 1, 5, 1.9, 1, 0.1, 0.05, 0.2, 0.3, 0.001, 0.0]
    for (off, _, t, _), v in zip(tables[name][1], values):
        struct.pack_into("<" + TYPES[t], buf, off, v)
    if name == "broadcast":
        assert messages.decode_broadcast(bytes(buf)) == (Broadcast(1.5, 7, -0.25, 42), 3.0)
        return
    kind = messages.KIND_TELEMETRY if name == "telemetry_row" else messages.KIND_RECEPTION
    header = bytearray(tables["batch_header"][0])
    for (off, _, t, _), v in zip(tables["batch_header"][1], [messages.VERSION, kind, 4, 1]):
        struct.pack_into("<" + TYPES[t], header, off, v)
    payload = bytes(header + buf)
    if name == "telemetry_row":
        node, rows = messages.decode_telemetry(payload)
        assert node == 4 and rows.tolist() == [values]
    else:
        [rec] = messages.decode_reception(payload)
        assert (rec.node, rec.t, rec.sender, rec.seq, rec.adverse, rec.latency_wall) == \
            (4, 2.0, 1, 5, True, 0.001)


def test_the_json_examples_are_what_the_code_accepts():
    done = json_example("done")
    assert parse_done(json.dumps(done).encode(), done["node"], [0, 1, 2, 3]) == done
    start = json_example("start")

    async def main():
        s = Start(asyncio.get_running_loop())
        s.on_sample("k", json.dumps(start).encode(), 0.0)
        return await asyncio.wait_for(s.future, 5)
    assert asyncio.run(main()) == (start["epoch_unix"], start["time_scale"])
    assert set(json_example("end")) == {"seq"}
    assert json_example("stop") == {}
