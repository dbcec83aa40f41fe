"""Mutation guards of the result-file reader (README "Mutation testing"): files written
with mcap's own writer, read back field by field, and the exact error of every file that is
not a result file (damaged, unfinished, not MCAP, not a regular file)."""
from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from uvms_opt.results.format import MAGIC, ResultFileError
from uvms_opt.results.foxglove_codec import encode, typed_schema
from uvms_opt.results.reader import TopicData, read_run

# --------------------------------------------------------------------------- reader


def _mcap(path, build, *, finish=True, compression=CompressionType.ZSTD, chunk_size=1 << 20):
    """An MCAP file written with mcap's own writer: ``build(writer)`` adds its records."""
    with open(path, "wb") as f:
        w = Writer(f, compression=compression, chunk_size=chunk_size)
        w.start()
        build(w)
        if finish:
            w.finish()
    return path


def test_what_a_file_holds_is_read_as_written(tmp_path):
    def build(w):
        s = w.register_schema("S", "jsonschema", b'{"type": "object"}')
        bad = w.register_schema("B", "jsonschema", b"{not json")
        other = w.register_schema("P", "flatbuffer", b"\x00")
        a = w.register_channel("/a", "json", s)
        w.register_channel("/nothing", "json", s)
        b = w.register_channel("/b", "json", bad)
        c = w.register_channel("/c", "json", 0)  # no schema
        d = w.register_channel("/d", "json", other)
        w.add_metadata("problem", {"toml": "first"})
        w.add_metadata("problem", {"toml": "second"})  # the last of a name wins
        w.add_metadata("summary", {"json": '[1, 2]'})  # not an object: no summary
        msgs = [{"x": 1, "neg": -0, "s": "1.5", "ok": True, "n": {"m": {"k": [1, 2]}, "z": None}, "v": [1.5, None],
                 "flags": [True, False], "names": ["a", "b"]},
                {"x": 2.5, "neg": 0, "s": "x", "ok": False, "n": {"m": {"k": [3, 4]}, "z": 2}, "v": [2.5, 3.5],
                 "later": "only here", "flags": [False, False], "names": ["c", "d"]},
                {"x": None, "neg": 1, "s": "y", "ok": True, "n": {"m": {"k": [5, 6]}, "z": 1}, "v": None,
                 "flags": [True, True], "names": ["e", "f"]}]
        for k, m in enumerate(msgs):
            text = json.dumps(m).replace('"neg": 0', '"neg": -0') if k == 0 else json.dumps(m)
            w.add_message(a, 1_000_000_001 * k + 7, text.encode(), 0)
        for ch in (b, c, d):
            w.add_message(ch, 5, b'{"y": [1, [2]], "w": [[1, 2], [3, 4]]}', 5)

    path = _mcap(tmp_path / "f.mcap", build)
    run = read_run(path)
    assert run.path == path and not run.truncated and run.size == path.stat().st_size
    assert run.topics == ["/a", "/nothing", "/b", "/c", "/d"]
    assert run.problem_text == "second" and run.summary == {}
    assert repr(run) == f"RunData({str(path)!r}, topics={run.topics}, truncated=False)"
    a = run.topic("/a")
    assert run.topic("/a") is a  # decoded once
    assert (a.topic, a.schema_name, a.json_schema, len(a)) == ("/a", "S", {"type": "object"}, 3)
    assert a.t_ns.dtype == np.int64 and a.t_ns.tolist() == [7, 1_000_000_008, 2_000_000_009]
    assert a.t.tolist() == [7e-9, 1.000000008, 2.000000009]
    assert list(a.fields) == ["x", "neg", "s", "ok", "n.m.k", "n.z", "v", "flags", "names", "later"]
    assert a["flags"].dtype == bool and a["flags"].tolist() == [[True, False], [False, False], [True, True]]
    assert a["names"].dtype.kind == "U" and a["names"].tolist() == [["a", "b"], ["c", "d"], ["e", "f"]]
    np.testing.assert_array_equal(a["x"], [1.0, 2.5, np.nan])
    assert a["x"].dtype == np.float64 and a["n.m.k"].dtype == np.float64
    assert np.signbit(a["neg"]).tolist() == [True, False, False]  # "-0" is the float -0.0
    assert a["s"].tolist() == ["1.5", "x", "y"] and a["s"].dtype.kind == "U"  # strings are not numbers
    assert a["ok"].tolist() == [True, False, True] and a["ok"].dtype == bool
    np.testing.assert_array_equal(a["n.m.k"], [[1, 2], [3, 4], [5, 6]])
    np.testing.assert_array_equal(a["n.z"], [np.nan, 2, 1])
    np.testing.assert_array_equal(a["v"], [[1.5, np.nan], [2.5, 3.5], [np.nan, np.nan]])  # no field: NaNs
    assert a["later"].dtype == object and a["later"].tolist() == [None, "only here", None]
    with pytest.raises(KeyError) as e:
        a["nope"]
    assert e.value.args[0] == ("/a has no field 'nope' (fields: ['x', 'neg', 's', 'ok', 'n.m.k', 'n.z', 'v', 'flags', "
                               "'names', 'later'])")
    with pytest.raises(KeyError) as e:
        run.topic("/nope")
    assert e.value.args[0] == f"{path}: no topic '/nope' (topics: {run.topics})"
    nothing = run.topic("/nothing")
    assert len(nothing) == 0 and nothing.fields == {} and nothing.t_ns.dtype == np.int64
    for name, schema_name in (("/b", "B"), ("/c", ""), ("/d", "P")):
        td = run.topic(name)
        assert (td.schema_name, td.json_schema) == (schema_name, None)
        assert td["y"].dtype == object and td["y"][0] == [1, [2]]  # ragged: the JSON values
        assert td["w"].shape == (1, 2, 2) and td["w"][0, 1, 0] == 3.0


def test_head_is_the_first_messages():
    t_ns = np.array([0, 5, 9], dtype=np.int64)
    td = TopicData("/x", "X", {"type": "object"}, t_ns, t_ns / 1e9, {"a": np.array([1.0, 2.0, 3.0]),
                                                                   "b": np.array([[1, 2], [3, 4], [5, 6]])})
    assert td.head(3) is td and td.head(4) is td
    h = td.head(2)
    assert (h.topic, h.schema_name, h.json_schema) == ("/x", "X", {"type": "object"})
    assert h.t_ns.tolist() == [0, 5] and h.t.tolist() == [0.0, 5e-9]
    assert h["a"].tolist() == [1.0, 2.0] and h["b"].tolist() == [[1, 2], [3, 4]]
    assert len(td.head(0)) == 0 and list(td.head(0).fields) == ["a", "b"]


def test_metadata_summary_and_the_first_channel_of_a_topic(tmp_path):
    def build(w):
        s1 = w.register_schema("S1", "jsonschema", b'{"type": "object", "title": "one"}')
        s2 = w.register_schema("S2", "jsonschema", b'{"type": "object", "title": "two"}')
        a = w.register_channel("/a", "json", s1)
        a2 = w.register_channel("/a", "json", s2)  # a second channel of the topic: its schema is not the topic's
        w.add_message(a, 1, b'{"k": 1}', 1)
        w.add_message(a2, 2, b'{"k": 2}', 2)
        w.add_message(a, 3, b'{"k": 3}', 3)
        w.add_metadata("run", {"kind": "simulation"})
        w.add_metadata("summary", {"json": '{"end_reason": "finished"}'})

    run = read_run(_mcap(tmp_path / "f.mcap", build))
    assert run.topics == ["/a"] and run.metadata["run"] == {"kind": "simulation"}
    assert run.summary == {"end_reason": "finished"} and run.problem_text == ""
    a = run.topic("/a")
    assert a.schema_name == "S1" and a.json_schema["title"] == "one"
    assert a["k"].tolist() == [1.0, 2.0, 3.0] and a.t_ns.tolist() == [1, 2, 3]
    run = read_run(_mcap(tmp_path / "g.mcap", lambda w: w.add_metadata("summary", {"json": "{bad"})))
    assert run.summary == {} and run.topics == [] and run.metadata == {"summary": {"json": "{bad"}}


@pytest.mark.parametrize("payload, encoding, message", [
    (b'{"a": 1', "json", "topic /x: message 1 is not valid JSON"),
    (b"[1, 2]", "json", "topic /x: message 1 is not a JSON object"),
    (b"{}", "cbor", "topic /x: message encoding 'cbor' is not json (nor protobuf with a protobuf schema)"),
    (b"{}", "protobuf", "topic /x: message encoding 'protobuf' is not json (nor protobuf with a protobuf schema)"),
])
def test_messages_that_cannot_be_decoded_are_named(tmp_path, payload, encoding, message):
    def build(w):
        s = w.register_schema("S", "jsonschema", b'{"type": "object"}')
        ch = w.register_channel("/x", encoding, s)
        w.add_message(ch, 0, b"{}", 0)
        w.add_message(ch, 1, payload, 1)

    path = _mcap(tmp_path / "f.mcap", build)
    with pytest.raises(ResultFileError) as e:
        read_run(path).topic("/x")
    assert str(e.value) == f"{path}: {message}"


def test_a_protobuf_topic_decodes_with_its_schema_and_names_a_bad_schema_or_message(tmp_path):
    name = "foxglove.Vector3"
    schema = typed_schema(name)

    def build(w):
        good = w.register_channel("/v", "protobuf", w.register_schema(name, "protobuf", schema))
        w.add_message(good, 0, encode(name, {"x": 1.5, "y": -2.0, "z": 0.25}), 0)
        w.add_message(good, 1, b"\xff\xff\xff", 1)
        bad = w.register_channel("/b", "protobuf", w.register_schema(name, "protobuf", b"\x0a\x02\x08"))
        w.add_message(bad, 0, b"", 0)

    path = _mcap(tmp_path / "f.mcap", build)
    run = read_run(path)
    with pytest.raises(ResultFileError) as e:
        run.topic("/v")
    assert str(e.value) == f"{path}: topic /v: message 1 is not valid foxglove.Vector3 protobuf message"
    with pytest.raises(ResultFileError) as e:
        run.topic("/b")
    assert str(e.value).startswith(f"{path}: topic /b: schema 'foxglove.Vector3': not a protobuf FileDescriptorSet")

    def one(w):
        good = w.register_channel("/v", "protobuf", w.register_schema(name, "protobuf", schema))
        w.add_message(good, 3, encode(name, {"x": 1.5, "y": -2.0, "z": 0.25}), 3)

    v = read_run(_mcap(tmp_path / "g.mcap", one)).topic("/v")
    assert (v.schema_name, v.json_schema, v.t_ns.tolist()) == (name, None, [3])
    assert (v["x"].tolist(), v["y"].tolist(), v["z"].tolist()) == ([1.5], [-2.0], [0.25])


def test_topics_sampled_together_are_cut_to_the_samples_they_all_hold(tmp_path):
    def build(times):
        def b(w):
            s = w.register_schema("S", "jsonschema", b'{"type": "object"}')
            for topic, ts in times.items():
                ch = w.register_channel(topic, "json", s)
                for t in ts:
                    w.add_message(ch, t, json.dumps({"t": t}).encode(), t)
        return b

    run = read_run(_mcap(tmp_path / "a.mcap", build({"/a": [0, 10, 20], "/b": [0, 10], "/c": [0, 10, 20]})))
    a, b, c = run.sampled_together(["/a", "/b", "/c"])
    assert (a.topic, b.topic, c.topic) == ("/a", "/b", "/c")
    assert a.t_ns.tolist() == b.t_ns.tolist() == c.t_ns.tolist() == [0, 10] and c["t"].tolist() == [0.0, 10.0]
    path = _mcap(tmp_path / "b.mcap", build({"/a": [0, 10], "/b": [0, 11], "/c": [0, 10]}))
    with pytest.raises(ResultFileError) as e:
        read_run(path).sampled_together(["/a", "/b", "/c"])
    assert str(e.value) == f"{path}: topics /a and /b are not sampled together"
    path = _mcap(tmp_path / "c.mcap", build({"/a": [0, 10], "/b": [0, 10], "/c": [0, 12]}))
    with pytest.raises(ResultFileError) as e:
        read_run(path).sampled_together(["/a", "/b", "/c"])
    assert str(e.value) == f"{path}: topics /a and /c are not sampled together"
    empty = read_run(_mcap(tmp_path / "d.mcap", build({"/a": [], "/b": [5]})))
    assert [len(td) for td in empty.sampled_together(["/a", "/b"])] == [0, 0]  # finished: nothing is missing
    one = read_run(_mcap(tmp_path / "e.mcap", build({"/a": [5], "/b": [5]}), finish=False, chunk_size=1))
    assert one.truncated and [len(td) for td in one.sampled_together(["/a", "/b"])] == [1, 1]
    cut = read_run(_mcap(tmp_path / "f.mcap", build({"/a": [], "/b": [5]}), finish=False, chunk_size=1))
    with pytest.raises(ResultFileError) as e:
        cut.sampled_together(["/a", "/b"])
    assert str(e.value) == (f"{tmp_path / 'f.mcap'}: truncated (never finished by its writer, or cut short; "
                            f"{cut.size} bytes): no complete sample of /a, /b is left")
    assert str(empty.missing("/state topic")) == f"{tmp_path / 'd.mcap'}: no /state topic"


def test_files_that_are_not_result_files_are_named_as_such(tmp_path):
    cases = {"empty.mcap": (b"", "not an MCAP file (empty)"),
             "text.mcap": (b"hello, not MCAP at all", "not an MCAP file"),
             "one.mcap": (b"\x89", "truncated (1 bytes): cut short inside the MCAP magic, no record is left"),
             "magic.mcap": (b"\x89MCAP0\r", "truncated (7 bytes): cut short inside the MCAP magic, no record is left"),
             "other.mcap": (b"\x89MCAP1\r\n", "not an MCAP file")}
    for name, (data, reason) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ResultFileError) as e:
            read_run(tmp_path / name)
        assert str(e.value) == f"{tmp_path / name}: {reason}", name
    with pytest.raises(ResultFileError) as e:
        read_run(tmp_path)
    assert str(e.value) == f"{tmp_path}: cannot open: Is a directory"
    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    with pytest.raises(ResultFileError) as e:
        read_run(fifo)
    assert str(e.value) == f"{fifo}: not a regular file (a result file is an MCAP file)"
    with pytest.raises(ResultFileError) as e:
        read_run(tmp_path / "none.mcap")
    assert str(e.value) == f"{tmp_path / 'none.mcap'}: no such file"
    (tmp_path / ".none.mcap.partial").write_bytes(b"")
    with pytest.raises(ResultFileError) as e:
        read_run(str(tmp_path / "none.mcap"))
    assert str(e.value) == (f"{tmp_path / 'none.mcap'}: no such file (an unfinished run left .none.mcap.partial "
                            f"beside it; 'uvms-opt report {tmp_path / '.none.mcap.partial'}' reads what it holds)")
    with pytest.raises(ResultFileError) as e:
        read_run(tmp_path / "empty.mcap" / "x")
    assert str(e.value) == f"{tmp_path / 'empty.mcap' / 'x'}: cannot open: Not a directory"


def test_finished_and_unfinished_files_are_told_apart_by_their_footer(tmp_path):
    def build(w):
        s = w.register_schema("S", "jsonschema", b'{"type": "object"}')
        ch = w.register_channel("/x", "json", s)
        for k in range(50):
            w.add_message(ch, k, json.dumps({"k": k}).encode(), k)

    done = _mcap(tmp_path / "done.mcap", build, compression=CompressionType.NONE, chunk_size=200)
    run = read_run(done)
    assert not run.truncated and run.topic("/x")["k"].tolist() == list(range(50))
    data = done.read_bytes()
    for cut in (len(data) - 1, len(data) - 8, len(data) - 9, 2 * 8 + 29 - 1, 40, 30, 20, 9):
        (tmp_path / "cut.mcap").write_bytes(data[:cut])
        assert read_run(tmp_path / "cut.mcap").truncated, cut
    small = tmp_path / "small.mcap"
    small.write_bytes(MAGIC + bytes([0x02]) + struct.pack("<Q", 20) + bytes(20) + MAGIC)  # footer alone: 45 bytes
    assert not read_run(small).truncated and read_run(small).topics == []
    # a message payload changed inside an uncompressed chunk: the CRC says the finished file is damaged
    i = data.index(b'{"k": 25}')
    bad = bytearray(data)
    bad[i + 6] = ord("7")
    (tmp_path / "bad.mcap").write_bytes(bytes(bad))
    with pytest.raises(ResultFileError) as e:
        read_run(tmp_path / "bad.mcap")
    assert str(e.value).startswith(f"{tmp_path / 'bad.mcap'}: damaged MCAP file: CRCValidationError: crc ")
    # the closing magic alone is no footer: a file whose footer record is gone is unfinished
    no_footer = bytearray(data)
    no_footer[len(data) - 8 - 29] = 0x7F  # the footer's opcode
    (tmp_path / "no_footer.mcap").write_bytes(bytes(no_footer))
    run = read_run(tmp_path / "no_footer.mcap")
    assert run.truncated and run.topic("/x")["k"].tolist() == list(range(50))



def test_a_fifo_swapped_in_after_the_check_is_refused_without_blocking(tmp_path, monkeypatch):
    """The file is opened non-blocking and checked again: a FIFO put in place of a regular
    file between the check and the open would block a plain open until a writer comes."""
    import signal
    import stat as stat_mod

    fifo = tmp_path / "swapped.mcap"
    os.mkfifo(fifo)
    real_stat = os.stat

    def stat_before_the_swap(path, *args, **kwargs):
        st = real_stat(path, *args, **kwargs)
        if Path(path) == fifo:  # what the check saw: still a regular file
            return os.stat_result((stat_mod.S_IFREG | 0o644, *tuple(st)[1:]))
        return st

    class Blocked(Exception):
        """The open blocked on the FIFO (not an OSError, which the reader words as its own)."""

    def blocked(signum, frame):
        raise Blocked

    monkeypatch.setattr(os, "stat", stat_before_the_swap)
    previous = signal.signal(signal.SIGALRM, blocked)
    signal.alarm(5)
    try:
        with pytest.raises(ResultFileError) as e:
            read_run(fifo)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert str(e.value) == f"{fifo}: not a regular file (a result file is an MCAP file)"


