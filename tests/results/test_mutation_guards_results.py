"""Mutation guards of the result files' encoding and writer (README "Mutation testing"):
exact bytes and records (read back with mcap's own reader), the exact error messages, and
the log's behaviour on every exit path, for what mutmut's survivors showed no other test
compared with anything.  The reader's are in test_mutation_guards_reader.py, the plan
files' and the report data's in test_mutation_guards_report.py."""
from __future__ import annotations

import json
import math
import os
import re
import types
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import uvms_opt
from uvms_opt.results.encoding import FLOAT_FORMAT, MessageEncoder, json_ready
from uvms_opt.results.format import ResultFileError, partial_path
from uvms_opt.results.reader import read_run
from uvms_opt.results.writer import DEFAULT_CHUNK_SIZE, RunLog, RunTerminated, array_schema

# --------------------------------------------------------------------------- encoding


def enc(message) -> str:
    return MessageEncoder().encode(message).decode()


def test_message_bytes_are_compact_json_with_17_significant_digits():
    # written by hand: no spaces, ints and integral floats without a point, 0.1 as %.17g
    assert FLOAT_FORMAT == "%.17g"
    assert enc({"a": 1.0, "b": [0.1, 2.0, -0.5], "c": "x", "d": {"e": 3}}) == \
        '{"a":1,"b":[0.10000000000000001,2,-0.5],"c":"x","d":{"e":3}}'
    assert enc({}) == "{}"
    assert enc({"v": np.array([0.1, 1e300, -0.375, 5e-324])}) == \
        '{"v":[0.10000000000000001,1.0000000000000001e+300,-0.375,4.9406564584124654e-324]}'


def test_the_same_encoder_writes_the_same_bytes_again():
    """The field-name and format caches give the bytes of a fresh encoder."""
    e = MessageEncoder()
    msgs = [{"eta": np.arange(6) * 0.1, "q": np.array([0.5, -0.25]), "t": 0.1 * k, "s": "ok"} for k in range(3)]
    for m in msgs * 2:
        assert e.encode(m) == MessageEncoder().encode(m)
        assert json.loads(e.encode(m)) == json_ready(m)


def test_non_finite_numbers_are_null_wherever_they_are():
    assert enc({"a": np.array([1.0, np.nan, np.inf, -np.inf, 2.0])}) == '{"a":[1,null,null,null,2]}'
    assert enc({"a": [math.nan, 0.5], "b": math.inf, "c": np.float64(-math.inf), "d": np.float32("nan"),
                "e": 0.25}) == '{"a":[null,0.5],"b":null,"c":null,"d":null,"e":0.25}'
    assert enc({"a": (0.5, -math.inf)}) == '{"a":[0.5,null]}'


def test_types_each_as_json_writes_them():
    big = 2**62 + 1  # an int that %.17g would round: ints are written exactly
    assert enc({"i": np.array([big, -3])}) == f'{{"i":[{big},-3]}}'
    assert enc({"i": big, "j": np.int32(-7), "k": np.uint8(255)}) == f'{{"i":{big},"j":-7,"k":255}}'
    assert enc({"b": np.array([True, False])}) == '{"b":[true,false]}'
    assert enc({"b": True, "c": False, "d": np.bool_(True), "e": np.bool_(False), "n": None}) == \
        '{"b":true,"c":false,"d":true,"e":false,"n":null}'
    # booleans inside a list of floats are numbers (the class docstring)
    assert enc({"m": [1.5, True, False]}) == '{"m":[1.5,1,0]}'
    assert enc({"m": [True, 1.5]}) == '{"m":[true,1.5]}'  # a list not starting with a float: each as itself
    assert enc({"m": [0.5], "e": [], "z": np.array([])}) == '{"m":[0.5],"e":[],"z":[]}'
    assert enc({"m": [0.5, None, "s", [1.0, 2.0]]}) == '{"m":[0.5,null,"s",[1,2]]}'
    assert enc({"R": np.array([[1.0, 0.5], [0.0, -1.0]])}) == '{"R":[[1,0.5],[0,-1]]}'
    assert enc({"x": np.array(2.5), "y": np.float32(0.5), "z": np.float16(-2.0)}) == '{"x":2.5,"y":0.5,"z":-2}'
    assert enc({"s": np.str_("Ω-1"), "u": "Ω"}) == '{"s":"\\u03a9-1","u":"\\u03a9"}'
    assert enc({"p": types.MappingProxyType({"a": 0.5})}) == '{"p":{"a":0.5}}'
    assert enc(types.MappingProxyType({"k": 1})) == '{"k":1}'
    assert enc({"é": 1}) == '{"\\u00e9":1}'


def test_what_cannot_be_written_is_refused_with_its_name():
    with pytest.raises(TypeError, match=r"^a message is a dict, not a list$"):
        MessageEncoder().encode([1.0])
    with pytest.raises(TypeError, match=r"^field names are str, not int \(3\)$"):
        MessageEncoder().encode({3: 1.0})
    with pytest.raises(TypeError, match=r"^field 'a': cannot write a object as JSON$"):
        MessageEncoder().encode({"a": object()})
    with pytest.raises(TypeError, match=r"^field 'a': field 'b': cannot write a set as JSON$"):
        MessageEncoder().encode({"a": {"b": {1.0}}})


def test_json_ready_is_plain_json_data():
    out = json_ready({1: np.array([0.5, np.inf]), "b": [np.bool_(True), np.int16(4), -math.inf, 2.5],
                      "c": {"d": np.float32(0.25)}, "s": "x", "n": None})
    assert out == {"1": [0.5, None], "b": [True, 4, None, 2.5], "c": {"d": 0.25}, "s": "x", "n": None}
    assert [type(v) for v in out["b"]] == [bool, int, type(None), float]
    assert json_ready(np.bool_(False)) is False and json_ready(np.float64(math.nan)) is None


def test_result_file_error_names_the_file_and_the_reason_on_one_line(tmp_path):
    e = ResultFileError(tmp_path / "a\nb.mcap", "bad\tthing")
    assert (e.file, e.reason) == (str(tmp_path / "a\nb.mcap"), "bad\tthing")
    assert str(e) == f"{tmp_path}/a\\nb.mcap: bad\\tthing"
    assert partial_path("runs/run.mcap") == Path("runs/.run.mcap.partial")
    assert partial_path(tmp_path / "p.mcap") == tmp_path / ".p.mcap.partial"


# --------------------------------------------------------------------------- writer


def test_array_schema_is_exactly_this_json_schema():
    s = array_schema({"eta": 6, "q": 0, "n": np.int64(2), "e": None}, "A state",
                     {"eta": "NED m", "q": "rad", "n": "-", "e": "J"})
    arr = {"type": "array", "items": {"type": "number"}}
    assert s == {"$schema": "https://json-schema.org/draft/2020-12/schema", "type": "object",
                 "description": "A state",
                 "properties": {"eta": {**arr, "minItems": 6, "maxItems": 6, "description": "NED m"},
                                "q": {**arr, "minItems": 0, "maxItems": 0, "description": "rad"},
                                "n": {**arr, "minItems": 2, "maxItems": 2, "description": "-"},
                                "e": {"type": "number", "description": "J"}},
                 "required": ["eta", "q", "n", "e"], "additionalProperties": False}
    assert list(s["properties"]) == ["eta", "q", "n", "e"]
    assert type(s["properties"]["n"]["maxItems"]) is int and type(s["properties"]["n"]["minItems"]) is int


@pytest.mark.parametrize("fields, units, message", [
    ({"a": 3, "c": 1}, {"b": "m", "c": "s"}, "units must name exactly the fields: missing ['a'], extra ['b']"),
    ({"": 3}, {"": "m"}, "field names are non-empty str, not ''"),
    ({7: 3}, {7: "m"}, "field names are non-empty str, not 7"),
    ({"a": 3}, {"a": 2}, "units['a'] is a str, not int"),
    ({"a": -1}, {"a": "m"}, "fields['a'] is an array length >= 0 or None, not -1"),
    ({"a": True}, {"a": "m"}, "fields['a'] is an array length >= 0 or None, not True"),
    ({"a": 2.0}, {"a": "m"}, "fields['a'] is an array length >= 0 or None, not 2.0"),
])
def test_array_schema_says_what_is_wrong(fields, units, message):
    with pytest.raises(ValueError) as e:
        array_schema(fields, "x", units)
    assert str(e.value) == message


def _records(path):
    """Schemas, channels, messages and metadata as mcap's own reader sees them (not read_run)."""
    with open(path, "rb") as f:
        r = make_reader(f)
        msgs = [(s, c, m) for s, c, m in r.iter_messages(log_time_order=False)]
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        summary = r.get_summary()
    return msgs, meta, summary


def test_the_records_of_a_file_as_mcap_reads_them(tmp_path):
    path = tmp_path / "run.mcap"
    schema = array_schema({"a": None}, "x", {"a": "m"})
    raw = b'{"type": "object",  "title": "verbatim"}'
    with RunLog(path, problem_text="[vehicle]\n", kind="plan", metadata={"controller": "pd", "note": ""}) as log:
        assert log.end_reason is None and not log.closed and log.kind == "plan"
        a = log.channel("/a", "uvms.A", schema)
        b = log.channel("/b", "uvms.A", schema)  # the same schema: registered once
        c = log.channel("/c", "uvms.C", raw)
        d = log.typed_channel("/d", "pkg.D", b"\x01\x02")
        assert log.typed_channel("/d", "pkg.D", b"\x01\x02") is d
        assert (a.topic, a.schema_name, a.json_schema, a.count) == ("/a", "uvms.A", schema, 0)
        assert (a.schema_encoding, a.message_encoding) == ("jsonschema", "json")
        assert a.schema_data == json.dumps(schema, separators=(",", ":")).encode()
        assert (c.schema_data, c.json_schema) == (raw, {"type": "object", "title": "verbatim"})
        assert (d.schema_encoding, d.message_encoding, d.schema_data, d.json_schema) == \
            ("protobuf", "protobuf", b"\x01\x02", None)
        assert len({a.channel_id, b.channel_id, c.channel_id, d.channel_id}) == 4
        assert repr(a) == "Channel('/a', schema='uvms.A', count=0)"
        assert repr(log) == f"RunLog({str(path)!r}, kind='plan', state='open')"
        assert list(log.channels) == ["/a", "/b", "/c", "/d"] and log.channels["/b"] is b
        log.channels.clear()  # a copy
        a.write(0.0, {"a": 0.5})
        a.write(1.25, {"a": 1.0})
        log.write("/b", 2.5e-9, {"a": 2.0})
        c.write_encoded(3.0, b'{"raw": 1}')
        d.write_encoded(4.0, b"\x08\x01")
        assert (a.count, b.count, c.count, d.count) == (2, 1, 1, 1)
        assert repr(a) == "Channel('/a', schema='uvms.A', count=2)"
        log.set_summary({"x": np.float64(0.25), "v": np.array([1.0, np.nan])})
    assert log.closed and log.end_reason == "finished"
    assert repr(log) == f"RunLog({str(path)!r}, kind='plan', state='closed')"
    msgs, meta, summary = _records(path)
    assert [(c.topic, m.log_time, m.publish_time, m.data) for _, c, m in msgs] == [
        ("/a", 0, 0, b'{"a":0.5}'), ("/a", 1_250_000_000, 1_250_000_000, b'{"a":1}'),
        ("/b", 2, 2, b'{"a":2}'), ("/c", 3_000_000_000, 3_000_000_000, b'{"raw": 1}'),
        ("/d", 4_000_000_000, 4_000_000_000, b"\x08\x01")]
    schemas = {c.topic: (s.name, s.encoding, s.data, c.message_encoding) for s, c, _ in msgs}
    assert schemas == {"/a": ("uvms.A", "jsonschema", a.schema_data, "json"),
                       "/b": ("uvms.A", "jsonschema", a.schema_data, "json"),
                       "/c": ("uvms.C", "jsonschema", raw, "json"),
                       "/d": ("pkg.D", "protobuf", b"\x01\x02", "protobuf")}
    assert len(summary.schemas) == 3  # /a and /b share theirs
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    assert set(meta) == {"run", "problem", "summary"}
    run = meta["run"]
    assert set(run) == {"kind", "uvms_opt_version", "created", "controller", "note"}
    assert (run["kind"], run["controller"], run["note"]) == ("plan", "pd", "")
    assert run["uvms_opt_version"] == uvms_opt.__version__
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z", run["created"])
    created = datetime.strptime(run["created"], "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=UTC)
    assert abs((datetime.now(UTC) - created).total_seconds()) < 60
    assert meta["problem"] == {"toml": "[vehicle]\n"}
    assert set(meta["summary"]) == {"json"}
    assert json.loads(meta["summary"]["json"]) == {"x": 0.25, "v": [1.0, None], "complete": "true",
                                                    "end_reason": "finished"}
    assert "NaN" not in meta["summary"]["json"]


def test_chunks_are_as_large_as_asked(tmp_path):
    def chunks(chunk_size):
        path = tmp_path / f"c{chunk_size}.mcap"
        with RunLog(path, problem_text="", chunk_size=chunk_size) as log:
            ch = log.channel("/x", "X", {"type": "object"})
            for k in range(200):
                ch.write(k * 1e-3, {"k": k, "pad": "x" * 40})
        msgs, _, summary = _records(path)
        assert [json.loads(m.data)["k"] for _, _, m in msgs] == list(range(200))
        return len(summary.chunk_indexes)

    assert chunks(1) == 200  # one message per chunk: the smallest chunk_size is allowed
    assert 10 < chunks(1000) < 40
    assert chunks(None) == 1 == chunks(DEFAULT_CHUNK_SIZE)
    assert DEFAULT_CHUNK_SIZE == 2**20


@pytest.mark.parametrize("kwargs, error, message", [
    ({"problem_text": 3}, TypeError, "problem_text is a str, not int"),
    ({"problem_text": "", "kind": "sim"}, ValueError, "kind is one of ('simulation', 'plan'), not 'sim'"),
    ({"problem_text": "", "metadata": {"n": 3}}, TypeError, "metadata maps str to str, not 'n': 3"),
    ({"problem_text": "", "metadata": {4: "x"}}, TypeError, "metadata maps str to str, not 4: 'x'"),
    ({"problem_text": "", "metadata": {"created": "x"}}, ValueError, "metadata key 'created' is set by the log"),
    ({"problem_text": "", "metadata": {"uvms_opt_version": "x"}}, ValueError,
     "metadata key 'uvms_opt_version' is set by the log"),
    ({"problem_text": "", "chunk_size": 0}, ValueError, "chunk_size is a positive int, not 0"),
    ({"problem_text": "", "chunk_size": 2.5}, ValueError, "chunk_size is a positive int, not 2.5"),
])
def test_a_run_log_says_what_is_wrong_with_its_arguments(tmp_path, kwargs, error, message):
    with pytest.raises(error) as e:
        RunLog(tmp_path / "a.mcap", **kwargs)
    assert str(e.value) == message
    assert list(tmp_path.iterdir()) == []


def test_a_run_log_is_simulation_by_default_and_opened_once(tmp_path):
    path = tmp_path / "a.mcap"
    log = RunLog(path, problem_text="")
    assert log.kind == "simulation" and log.partial_path == tmp_path / ".a.mcap.partial"
    assert repr(log) == f"RunLog({str(path)!r}, kind='simulation', state='new')"
    with pytest.raises(ValueError) as e:
        log.channel("/x", "X", {"type": "object"})
    assert str(e.value) == f"{path}: channels are registered while the log is open"
    with log:
        with pytest.raises(ValueError) as e:
            log.open()
        assert str(e.value) == f"{path}: a RunLog is opened once"
        with pytest.raises(ResultFileError) as e:
            RunLog(path, problem_text="").open()  # a second writer of the same file in this process
        assert str(e.value) == f"{path}: another result log of this process is writing it"
    log.close()  # a second close does nothing
    assert read_run(path).metadata["run"]["kind"] == "simulation"
    with pytest.raises(ValueError) as e:
        log.open()
    assert str(e.value) == f"{path}: a RunLog is opened once"
    with pytest.raises(ValueError) as e:
        log.typed_channel("/t", "T", b"")
    assert str(e.value) == f"{path}: channels are registered while the log is open"
    # the lock and the partial file were released: the same path is written again
    with RunLog(path, problem_text="again") as log2:
        pass
    assert log2.end_reason == "finished" and read_run(path).problem_text == "again"


def test_a_failed_open_says_why(tmp_path):
    path = tmp_path / "a.mcap"
    (tmp_path / ".a.mcap.partial").mkdir()  # the partial file cannot be created
    log = RunLog(path, problem_text="")
    with pytest.raises(ResultFileError) as e:
        log.open()
    assert str(e.value) == f"{path}: cannot create the result file: Is a directory"
    assert log.closed and [p.name for p in tmp_path.iterdir()] == [".a.mcap.partial"]
    log.close()  # closed already: nothing to do
    with pytest.raises(ValueError) as e:
        log.channel("/x", "X", {"type": "object"})
    assert str(e.value) == f"{path}: channels are registered while the log is open"
    (tmp_path / ".a.mcap.partial").rmdir()
    with RunLog(path, problem_text="") as log:  # the lock was released
        pass
    assert log.end_reason == "finished"


def test_times_and_channels_are_checked_with_their_names(tmp_path):
    path = tmp_path / "a.mcap"
    with RunLog(path, problem_text="") as log:
        ch = log.channel("/x", "X", {"type": "object"})
        for t, message in [("a", "/x: time t is a finite number of seconds, not 'a'"),
                           (math.nan, "/x: time t is a finite number of seconds, not nan"),
                           (math.inf, "/x: time t is a finite number of seconds, not inf"),
                           (-1e-3, "/x: time t = -0.001 s is outside [0, 1.84e+10] s"),
                           (1.9e10, "/x: time t = 19000000000.0 s is outside [0, 1.84e+10] s")]:
            with pytest.raises(ValueError) as e:
                ch.write(t, {})
            assert str(e.value) == message
        ch.write(-1e-10, {"k": 0})  # rounds to 0 ns
        ch.write(1.8e10, {"k": 1})
        for topic, schema, message in [
                ("", {"type": "object"}, "topic is a non-empty str, not ''"),
                (3, {"type": "object"}, "topic is a non-empty str, not 3"),
                ("/y", b"{not json", "/y: the JSON schema is not valid JSON"),
                ("/y", b'[1]', '/y: the JSON schema of a message is an object schema ({"type": "object", ...})'),
                ("/y", {"type": "array"}, '/y: the JSON schema of a message is an object schema '
                                          '({"type": "object", ...})'),
                ("/x", {"type": "object", "title": "other"}, "topic /x is already registered with another schema")]:
            with pytest.raises(ValueError) as e:
                log.channel(topic, "X", schema)
            assert str(e.value) == message
        with pytest.raises(ValueError, match="^topic /x is already registered with another schema$"):
            log.typed_channel("/x", "X", b"")
        with pytest.raises(ValueError, match="^topic /x is already registered with another schema$"):
            log.channel("/x", "Y", {"type": "object"})
        assert log.channel("/x", "X", {"type": "object"}) is ch
        with pytest.raises(KeyError) as e:
            log.write("/nope", 0.0, {})
        assert e.value.args[0] == "topic '/nope' is not registered (registered: ['/x'])"
        for summary, message in [({"complete": 1}, "summary keys ['complete'] are set by the log"),
                                 ({"end_reason": 1, "complete": 1}, "summary keys ['complete', 'end_reason'] are "
                                                                    "set by the log")]:
            with pytest.raises(ValueError) as e:
                log.set_summary(summary)
            assert str(e.value) == message
        log.set_summary({"first": 1})
        log.set_summary({"second": 2})  # replaces
    with pytest.raises(ValueError) as e:
        ch.write(2.0, {})
    assert str(e.value) == f"/x: the run log {path} is closed"
    msgs, meta, _ = _records(path)
    assert [(m.log_time, json.loads(m.data)) for _, _, m in msgs] == [(0, {"k": 0}), (18_000_000_000_000_000_000,
                                                                                     {"k": 1})]
    assert json.loads(meta["summary"]["json"]) == {"second": 2, "complete": "true", "end_reason": "finished"}


@pytest.mark.parametrize("exc, reason", [
    (ValueError("bad\nline"), "error: ValueError: bad\\nline"),
    (RuntimeError(), "error: RuntimeError"),
    (KeyError("k"), "error: KeyError: 'k'"),
    (ValueError("x" * 2000), "error: ValueError: " + "x" * (1000 - len("error: ValueError: "))),
    (KeyboardInterrupt(), "interrupted"),
    (RunTerminated(), "interrupted"),
])
def test_why_a_run_ended_is_in_its_summary(tmp_path, exc, reason):
    path = tmp_path / "a.mcap"
    with pytest.raises(type(exc)):
        with RunLog(path, problem_text="") as log:
            log.set_summary({"steps": 3})
            raise exc
    assert log.end_reason == reason
    _, meta, _ = _records(path)
    assert json.loads(meta["summary"]["json"]) == {"steps": 3, "complete": "false", "end_reason": reason}


def test_the_message_sink_sees_every_message_as_written(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(RunLog, "message_sink", lambda log, ch, ns, data: seen.append((log, ch, ns, data)))
    with RunLog(tmp_path / "a.mcap", problem_text="") as log:
        ch = log.channel("/x", "X", {"type": "object"})
        ch.write(0.5, {"a": 0.1})
        ch.write_encoded(1.0, b"{}")
    assert seen == [(log, ch, 500_000_000, b'{"a":0.10000000000000001}'), (log, ch, 1_000_000_000, b"{}")]



def test_a_run_log_replaces_only_a_result_of_its_own_kind(tmp_path):
    import fcntl

    from uvms_opt.results.outputs import OutputLock, lock_path

    path = tmp_path / "r.mcap"
    with RunLog(path, problem_text="first"):
        pass
    with RunLog(path, problem_text="second"):  # a previous simulation result: replaced at close
        pass
    assert read_run(path).problem_text == "second"
    with pytest.raises(ResultFileError) as e:
        RunLog(path, problem_text="", kind="plan").open()
    assert str(e.value) == (f"{path}: exists and is a simulation result file (only a previous plan result is "
                            "replaced); choose another --out, or pass --force to replace it")
    other = tmp_path / "notes.mcap"
    other.write_text("mine")
    with pytest.raises(ResultFileError) as e:
        RunLog(other, problem_text="").open()
    assert str(e.value) == (f"{other}: exists and is not a uvms-opt result file (only a previous simulation result "
                            "is replaced); choose another --out, or pass --force to replace it")
    assert other.read_text() == "mine"
    with OutputLock(other, force=True, what="--out"):  # the command holds the output's lock with --force
        with RunLog(other, problem_text="forced"):
            pass
    assert read_run(other).problem_text == "forced"
    # another writer holds the output's lock: refused at open, named by the path alone
    fd = os.open(lock_path(path), os.O_RDWR | os.O_CREAT)
    try:
        os.write(fd, b"4242\n")
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(ResultFileError) as e:
            RunLog(path, problem_text="").open()
        assert str(e.value) == f"{path}: another uvms-opt process is writing it (pid 4242)"
    finally:
        os.close(fd)
    with RunLog(path, problem_text="third"):
        pass
    assert read_run(path).problem_text == "third"


def test_a_failure_after_the_partial_file_was_created_leaves_nothing(tmp_path):
    log = RunLog(tmp_path / "a.mcap", problem_text="\ud800")  # not encodable: fails in the problem record
    with pytest.raises(UnicodeEncodeError):
        log.open()
    assert log.closed and list(tmp_path.iterdir()) == []


def test_a_schema_is_strict_json(tmp_path):
    with RunLog(tmp_path / "a.mcap", problem_text="") as log:
        with pytest.raises(ValueError, match="not JSON compliant"):  # NaN is no JSON: Foxglove could not read it
            log.channel("/n", "N", {"type": "object", "properties": {"x": {"maximum": math.nan}}})
        assert "/n" not in log.channels


def _signal_during(monkeypatch, call):
    """SIGTERM sent to this process inside the ``call``-th check of the output path (1: at open,
    2: at close), where the log holds signals until its record is complete."""
    import signal

    from uvms_opt.results import writer

    calls, real = [], writer.check_output_file

    def check(*args, **kwargs):
        calls.append(1)
        if len(calls) == call:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(*args, **kwargs)

    monkeypatch.setattr(writer, "check_output_file", check)


def test_a_signal_held_while_the_log_opens_closes_it_as_interrupted(tmp_path, monkeypatch):
    _signal_during(monkeypatch, 1)
    log = RunLog(tmp_path / "a.mcap", problem_text="")
    with pytest.raises(RunTerminated):
        log.open()
    assert log.closed and log.end_reason == "interrupted"
    _, meta, _ = _records(tmp_path / "a.mcap")
    assert json.loads(meta["summary"]["json"]) == {"complete": "false", "end_reason": "interrupted"}


def test_a_signal_held_while_the_log_closes_is_raised_after_the_file_is_complete(tmp_path, monkeypatch):
    _signal_during(monkeypatch, 2)
    with pytest.raises(RunTerminated):
        with RunLog(tmp_path / "a.mcap", problem_text="") as log:
            log.channel("/x", "X", {"type": "object"}).write(0.0, {"k": 1})
    assert log.end_reason == "finished" and read_run(tmp_path / "a.mcap").summary["complete"] == "true"
    # the run's own exception wins over a signal held at its close
    _signal_during(monkeypatch, 2)
    with pytest.raises(ZeroDivisionError):
        with RunLog(tmp_path / "b.mcap", problem_text=""):
            1 / 0  # noqa: B018
    assert read_run(tmp_path / "b.mcap").summary["end_reason"] == "error: ZeroDivisionError: division by zero"


def test_a_failed_close_says_why_and_where_the_data_is(tmp_path, monkeypatch):
    import errno

    path = tmp_path / "a.mcap"
    with pytest.raises(ResultFileError) as e:
        with RunLog(path, problem_text=""):
            path.mkdir()
    assert str(e.value) == (f"{path}: cannot finish the result file (is a folder; give the name of a result file); "
                            f"what was written is in {tmp_path / '.a.mcap.partial'}")
    path.rmdir()
    (tmp_path / ".a.mcap.partial").unlink()

    def fsync(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(os, "fsync", fsync)
    with pytest.raises(ResultFileError) as e:
        with RunLog(path, problem_text=""):
            pass
    assert str(e.value) == (f"{path}: cannot finish the result file (Input/output error); "
                            f"what was written is in {tmp_path / '.a.mcap.partial'}")
    assert not path.exists()


