"""The result-file reference (``docs/results.md``) against real files: every topic, schema
name, field, field length and unit the page lists is what a simulation run, an MPC run and a
plan actually carry (read with mcap's own reader, independent of ``read_run``), and a plan
written and loaded back is the plan, exactly.  A renamed field, a changed unit string or a
missing topic in the writers fails here (mutation testing found the schemas' names and
descriptions unchecked by every other test)."""
from __future__ import annotations

import dataclasses as dc
import json
import re
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import uvms_opt
from uvms_opt.dynamics.actuation import ThrusterActuation
from uvms_opt.planning.plan import Plan
from uvms_opt.results.plan_file import STATS_KEYS, load_plan, write_plan
from uvms_opt.results.reader import read_run
from uvms_opt.sim.closed_loop import simulate

DOC = Path(__file__).resolve().parents[2] / "docs" / "results.md"


def doc_tables() -> tuple[dict[str, dict], dict[str, tuple[str, str]]]:
    """From the page: JSON topics -> {"schema": name, "fields": [(field, length, unit)]} and
    Foxglove topics -> (schema, encoding)."""
    json_topics: dict[str, dict] = {}
    foxglove: dict[str, tuple[str, str]] = {}
    current = None
    for line in DOC.read_text().splitlines():
        if not line.startswith("| "):
            continue
        cells = [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        cells = [c.strip("`") if c.startswith("`") and c.endswith("`") else c for c in cells]
        if len(cells) == 5 and cells[2] not in ("field", "---"):
            topic, schema, fld, length, unit = cells
            if topic:
                current = json_topics.setdefault(topic, {"schema": schema, "fields": []})
            assert current is not None, line
            current["fields"].append((fld, length, unit))
        elif len(cells) == 4 and cells[0].startswith("/") and cells[2] in ("protobuf", "JSON"):
            foxglove[cells[0]] = (cells[1], cells[2].lower())
    return json_topics, foxglove


def doc_descriptions() -> dict[str, str]:
    """From the page's "What each message is": schema name -> its description."""
    out = {}
    for line in DOC.read_text().splitlines():
        cells = [c.strip().strip("`") for c in line.split("|")[1:-1]] if line.startswith("| `uvms.") else []
        if len(cells) == 2:
            out[cells[0]] = cells[1]
    return out


def file_channels(path) -> dict[str, tuple[str, str, str, bytes]]:
    """topic -> (schema name, message encoding, schema encoding, schema data), by mcap's reader."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    out = {}
    for ch in summary.channels.values():
        sc = summary.schemas[ch.schema_id]
        out[ch.topic] = (sc.name, ch.message_encoding, sc.encoding, sc.data)
    return out


def length_of(text: str, n: int, n_thr: int) -> int | None:
    """A length cell of the page as a number (None: a scalar; -1: not a fixed figure)."""
    table = {"scalar": None, "n": n, "n_thr": n_thr, "6 + n": 6 + n}
    if text in table:
        return table[text]
    return int(text) if text.isdigit() else -1


@pytest.fixture(scope="module")
def problem():
    return uvms_opt.load_problem()


@pytest.fixture(scope="module")
def files(problem, tmp_path_factory):
    d = tmp_path_factory.mktemp("format")
    simulate(problem, duration=0.05, out=d / "fbl.mcap")
    simulate(problem, controller="mpc", duration=0.1, out=d / "mpc.mcap")
    plan = synthetic_plan(problem, knots=4)
    write_plan(plan, d / "plan.mcap", problem)
    return {"fbl": d / "fbl.mcap", "mpc": d / "mpc.mcap", "plan": d / "plan.mcap", "plan_object": plan}


def synthetic_plan(problem, knots: int) -> Plan:
    """A plan of ``knots`` knots with distinct random numbers in every field (no solve)."""
    rng = np.random.default_rng(7)
    n, n_thr = problem.model.n_joints, ThrusterActuation.from_problem(problem).n_thrusters
    N = knots - 1
    stats = {"status": "Solve_Succeeded", "converged": True, "solver": "fatrop", "iterations": 12,
             "solve_time_s": 0.25, "objective": 3.5, "horizon_s": 6.0, "max_constraint_violation": 1e-10,
             "final_end_effector_error_m": 2e-9, "most_violated": [["goal", 1e-10]], "phases": []}
    return Plan(np.linspace(0.0, 6.0, knots), rng.normal(size=(knots, 6)), rng.normal(size=(knots, n)),
                rng.normal(size=(knots, 6 + n)), rng.normal(size=(knots, 3)), rng.normal(size=(N, n_thr)),
                rng.normal(size=(N, n)), rng.normal(size=(N, 6 + n)), stats, rng.normal(size=17), rng.normal(size=9))


def check_json_topic(channels, topic: str, spec: dict, n: int, n_thr: int):
    assert topic in channels, f"{topic} listed in docs/results.md is not in the file"
    name, msg_enc, sc_enc, data = channels[topic]
    assert (name, msg_enc, sc_enc) == (spec["schema"], "json", "jsonschema"), topic
    schema = json.loads(data)
    assert schema["description"] == doc_descriptions()[spec["schema"]], topic
    assert schema["required"] == [f for f, _, _ in spec["fields"]], topic  # the same fields, in order
    for fld, length, unit in spec["fields"]:
        prop = schema["properties"][fld]
        assert prop["description"] == unit, (topic, fld)
        want = length_of(length, n, n_thr)
        if want is None:
            assert prop["type"] == "number", (topic, fld)
        elif want >= 0:
            assert prop["type"] == "array" and prop["minItems"] == prop["maxItems"] == want, (topic, fld)


def test_the_page_lists_every_topic_it_should():
    json_topics, foxglove = doc_tables()
    assert set(doc_descriptions()) == {spec["schema"] for spec in json_topics.values()}
    assert set(json_topics) == {"/state", "/reference", "/effort", "/error", "/timing", "/mpc", "/plan/state",
                                "/plan/effort", "/plan/end_effector", "/plan/solver"}
    assert set(foxglove) == {"/tf", "/scene/robot", "/scene/path", "/robot_description"}


@pytest.mark.parametrize("kind", ["fbl", "mpc", "plan"])
def test_every_topic_is_as_the_page_says(files, problem, kind):
    json_topics, foxglove = doc_tables()
    channels = file_channels(files[kind])
    n, n_thr = problem.model.n_joints, ThrusterActuation.from_problem(problem).n_thrusters
    plan_topics = {t for t in json_topics if t.startswith("/plan/")}
    want = plan_topics if kind == "plan" else set(json_topics) - plan_topics - ({"/mpc"} if kind == "fbl" else set())
    for topic in want:
        check_json_topic(channels, topic, json_topics[topic], n, n_thr)
    for topic, (schema, enc) in foxglove.items():
        name, msg_enc, sc_enc, _ = channels[topic]
        assert name == schema and msg_enc == enc, (topic, name, msg_enc)
        assert sc_enc == ("protobuf" if enc == "protobuf" else "jsonschema"), topic
    # nothing the page does not list
    assert set(channels) == want | set(foxglove), set(channels) ^ (want | set(foxglove))


@pytest.mark.parametrize("kind", ["fbl", "plan"])
def test_metadata_records_are_as_the_page_says(files, problem, kind):
    with open(files[kind], "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert set(meta) == {"run", "problem", "summary"}
    assert set(meta["run"]) == {"kind", "uvms_opt_version", "created"}
    assert meta["run"]["kind"] == ("plan" if kind == "plan" else "simulation")
    assert meta["run"]["uvms_opt_version"] == uvms_opt.__version__
    assert meta["problem"]["toml"] == problem.text
    summary = json.loads(meta["summary"]["json"])
    assert (summary["complete"], summary["end_reason"]) == ("true", "finished")
    if kind == "plan":
        assert set(summary) == set(STATS_KEYS) | {"most_violated", "phases", "complete", "end_reason"}
        for k in STATS_KEYS:
            assert summary[k] == files["plan_object"].stats[k], k


def test_a_plan_written_and_loaded_is_the_same_plan(files):
    """Every array of the plan, bit for bit (JSON's %.17g round-trips a float64), at the same
    knots; the solver's vectors too; the statistics as written."""
    plan, back = files["plan_object"], load_plan(files["plan"])
    for f in dc.fields(Plan):
        a, b = getattr(plan, f.name), getattr(back, f.name)
        if f.name == "stats":
            assert {k: b[k] for k in STATS_KEYS} == {k: a[k] for k in STATS_KEYS}
            assert b["most_violated"] == a["most_violated"] and b["phases"] == a["phases"]
        else:
            assert np.array_equal(np.asarray(a), np.asarray(b)), f.name
    run = read_run(files["plan"])
    st = run.topic("/plan/state")
    assert np.array_equal(st.t, plan.t) and len(run.topic("/plan/effort")) == len(plan.t) - 1
    # nu and qdot are the two halves of zeta, in that order
    assert np.array_equal(st["nu"], plan.zeta[:, :6]) and np.array_equal(st["qdot"], plan.zeta[:, 6:])
    assert len(run.topic("/plan/solver")) == 1 and run.topic("/plan/solver").t[0] == plan.t[0]
    # one /tf message per knot, at the knots
    assert np.array_equal(run.topic("/tf").t, plan.t)


def test_a_plan_without_the_solvers_vectors_has_no_solver_topic(problem, tmp_path):
    plan = dc.replace(synthetic_plan(problem, knots=3), primal=None)
    write_plan(plan, tmp_path / "p.mcap", problem)
    assert "/plan/solver" not in file_channels(tmp_path / "p.mcap")
    assert load_plan(tmp_path / "p.mcap").primal is None
