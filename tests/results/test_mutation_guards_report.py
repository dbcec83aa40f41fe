"""Mutation guards of the plan files and the report's data (README "Mutation testing"):
a plan and a run reduced to a report's arrays compared with the files' topics, the goals
drawn, and the exact error of every file that cannot be reported on.  The checks of
test_format_reference.py and test_report_figures.py are run here on files written or loaded
inside the test, where mutmut sees them (there, module fixtures do it before the checks)."""
from __future__ import annotations

import dataclasses as dc
import json

import numpy as np
import pytest
import test_format_reference as tfr  # tests/results is on the path of its own tests
import test_report_figures as trf
from test_mutation_guards_reader import _mcap
from test_report_figures import keep_out_problem, keep_out_run, mpc_run  # noqa: F401  (fixtures)

import uvms_opt
from uvms_opt.config.problem import parse_problem_text
from uvms_opt.errors import UVMSError
from uvms_opt.results.plan_file import STATS_KEYS, load_plan, write_plan
from uvms_opt.results.reader import read_run
from uvms_opt.results.report import draw_figures
from uvms_opt.results.report_data import ReportError, load_result
from uvms_opt.results.writer import RunLog

# --------------------------------------------------------------------------- plan files


@pytest.fixture(scope="module")
def problem():
    return uvms_opt.load_problem()


def test_the_plan_file_reference_checks_on_a_plan_written_in_the_test(problem, tmp_path):
    """tests/results/test_format_reference.py's checks of a plan file, on a file written inside
    this test: mutmut runs, per mutant, the tests that called the mutated function, and that
    file's plan is written by a module fixture, before its checks run."""
    plan = tfr.synthetic_plan(problem, knots=4)
    write_plan(plan, tmp_path / "plan.mcap", problem)
    files = {"plan": tmp_path / "plan.mcap", "plan_object": plan}
    tfr.test_every_topic_is_as_the_page_says(files, problem, "plan")
    tfr.test_metadata_records_are_as_the_page_says(files, problem, "plan")
    tfr.test_a_plan_written_and_loaded_is_the_same_plan(files)
    run = read_run(files["plan"])
    summary = run.summary
    assert summary["most_violated"] == [["goal", 1e-10]] and summary["phases"] == []
    static = [t for t in run.topics if t.startswith(("/scene/", "/robot_description"))]
    assert static and all(run.topic(t).t.tolist() == [plan.t[0]] for t in static)  # drawn once, at the start
    # the goals drawn are the problem's [plan] goal (not the path's end points)
    (entities,) = run.topic("/scene/path")["entities"]
    goals = next(e for e in entities if e["id"] == "goals")
    drawn = [[s["pose"]["position"][a] for a in "xyz"] for s in goals["spheres"]]
    assert np.allclose(drawn, [problem.plan.goal_eta[:3], problem.plan.goal_end_effector], rtol=0, atol=1e-12)
    # the frame tree at each knot: the vehicle at the knot's eta, every joint frame finite
    tf = run.topic("/tf")
    assert tf.t.tolist() == plan.t.tolist()
    for k, transforms in enumerate(tf["transforms"]):
        base = next(x for x in transforms if x["child_frame_id"] == "base_link")
        assert np.allclose([base["translation"][a] for a in "xyz"], plan.eta[k, :3], rtol=0, atol=1e-12)
        numbers = [x[f][a] for x in transforms for f, axes in (("translation", "xyz"), ("rotation", "xyzw"))
                   for a in axes]
        assert len(transforms) > 3 and np.isfinite(numbers).all()
    phased = dc.replace(plan, stats={**plan.stats, "phases": [{"solver": "ipopt", "iterations": 3}]})
    write_plan(phased, tmp_path / "phased.mcap", problem)
    assert read_run(tmp_path / "phased.mcap").summary["phases"] == [{"solver": "ipopt", "iterations": 3}]
    stats = {k: v for k, v in plan.stats.items() if k not in ("most_violated", "phases")}
    write_plan(dc.replace(plan, stats=stats), tmp_path / "bare.mcap", problem)  # no per-constraint figures
    bare = read_run(tmp_path / "bare.mcap").summary
    assert (bare["most_violated"], bare["phases"]) == ([], [])
    assert {k: bare[k] for k in STATS_KEYS} == {k: stats[k] for k in STATS_KEYS}


def _plan_topics(path, *, kind="plan", knots=(3, 3, 2), times=None, solver=True, finish=True, run_record=True,
                 problem_text=None, n=1, n_thr=2):
    """A file in the plan file's layout written with mcap's writer: ``knots`` = the number of
    /plan/state, /plan/end_effector and /plan/effort messages, at ``times`` (ns, per topic)."""
    n_st, n_ee, n_ef = knots
    times = times or {}

    def build(w):
        s = w.register_schema("S", "jsonschema", b'{"type": "object"}')
        if run_record:
            w.add_metadata("run", {"kind": kind})
        if problem_text is not None:
            w.add_metadata("problem", {"toml": problem_text})
        w.add_metadata("summary", {"json": json.dumps({"status": "ok", "converged": True})})
        st, ee, ef = (w.register_channel(t, "json", s) for t in ("/plan/state", "/plan/end_effector", "/plan/effort"))
        if solver is not None:
            nlp = w.register_channel("/plan/solver", "json", s)
            if solver:
                w.add_message(nlp, 0, b'{"primal": [1, 2.5, 3], "dual": [-1]}', 0)
        for k in range(max(knots)):
            if k < n_st:
                t = times.get("/plan/state", {}).get(k, k * 10**9)
                w.add_message(st, t, json.dumps({"eta": [k, 0, 0, 0, 0, 0.5], "q": [0.1 * k] * n, "nu": [k] * 6,
                                                 "qdot": [-k] * n}).encode(), t)
            if k < n_ee:
                t = times.get("/plan/end_effector", {}).get(k, k * 10**9)
                w.add_message(ee, t, json.dumps({"position": [k, 1, 2]}).encode(), t)
            if k < n_ef:
                t = times.get("/plan/effort", {}).get(k, k * 10**9)
                effort = {"thrust": [k, -k, *[k] * (n_thr - 2)], "joint_torque": [2 * k] * n, "tau": [k] * (6 + n)}
                w.add_message(ef, t, json.dumps(effort).encode(), t)

    return _mcap(path, build, finish=finish, chunk_size=1)


def test_a_plan_read_from_its_topics_knot_by_knot(tmp_path):
    plan = load_plan(_plan_topics(tmp_path / "p.mcap"))
    assert plan.t.tolist() == [0.0, 1.0, 2.0]
    np.testing.assert_array_equal(plan.eta[:, 0], [0, 1, 2])
    np.testing.assert_array_equal(plan.q, [[0.0], [0.1], [0.2]])
    np.testing.assert_array_equal(plan.zeta, [[k] * 6 + [-k] for k in range(3)])  # [nu; qdot]
    np.testing.assert_array_equal(plan.end_effector, [[k, 1, 2] for k in range(3)])
    np.testing.assert_array_equal(plan.thrust, [[0, 0], [1, -1]])
    np.testing.assert_array_equal(plan.joint_torque, [[0], [2]])
    np.testing.assert_array_equal(plan.tau, [[0] * 7, [1] * 7])
    assert plan.primal.dtype == float and plan.primal.tolist() == [1.0, 2.5, 3.0] and plan.dual.tolist() == [-1.0]
    assert plan.stats == {"status": "ok", "converged": True}
    # two knots are a plan; an empty solver topic or none: no solver vectors
    two = load_plan(_plan_topics(tmp_path / "two.mcap", knots=(2, 2, 1), solver=False))
    assert two.t.tolist() == [0.0, 1.0] and two.primal is None and two.dual is None
    assert load_plan(_plan_topics(tmp_path / "none.mcap", solver=None)).primal is None


def test_a_plan_cut_short_is_read_up_to_its_last_complete_knot(tmp_path):
    # the writer killed: 4 states, 3 end-effector positions and 3 efforts survived: 3 knots
    plan = load_plan(_plan_topics(tmp_path / "a.mcap", knots=(4, 3, 3), finish=False))
    assert plan.t.tolist() == [0.0, 1.0, 2.0] and len(plan.thrust) == 2 and len(plan.end_effector) == 3
    assert plan.stats == {"status": "ok", "converged": True, "truncated": True}
    plan = load_plan(_plan_topics(tmp_path / "b.mcap", knots=(5, 5, 2), finish=False))
    assert plan.t.tolist() == [0.0, 1.0, 2.0] and plan.thrust[:, 0].tolist() == [0.0, 1.0]
    plan = load_plan(_plan_topics(tmp_path / "c.mcap", knots=(3, 4, 3), finish=False))
    assert plan.t.tolist() == [0.0, 1.0, 2.0] and plan.zeta.shape == (3, 7)
    assert "truncated" not in load_plan(_plan_topics(tmp_path / "d.mcap")).stats


def test_what_is_not_a_plan_is_named(tmp_path):
    def error(path):
        with pytest.raises(UVMSError) as e:
            load_plan(path)
        return str(e.value)

    p = _plan_topics(tmp_path / "sim.mcap", kind="simulation")
    assert error(p) == f"{p}: not a plan file (kind 'simulation', no /plan/state topic)"
    p = _plan_topics(tmp_path / "norun.mcap", run_record=False)
    assert error(p) == f"{p}: not a plan file (no run metadata, no /plan/state topic)"
    p = _plan_topics(tmp_path / "norun_cut.mcap", run_record=False, finish=False)
    size = p.stat().st_size
    cut = f"{p}: truncated (never finished by its writer, or cut short; {size} bytes): no complete "
    assert error(p) == cut + "metadata record (is it a plan file?) is left"
    p = _plan_topics(tmp_path / "one.mcap", knots=(1, 1, 0))
    assert error(p) == f"{p}: a plan file with fewer than 2 knots (1)"
    p = _plan_topics(tmp_path / "one_cut.mcap", knots=(2, 1, 1), finish=False)
    cut = f"{p}: truncated (never finished by its writer, or cut short; {p.stat().st_size} bytes): no complete "
    assert error(p) == cut + "pair of knots of the plan is left"
    p = _plan_topics(tmp_path / "ee.mcap", times={"/plan/end_effector": {1: 1_500_000_000}})
    assert error(p) == (f"{p}: damaged plan file: /plan/state, /plan/end_effector and /plan/effort are not at the "
                        "same knots")
    p = _plan_topics(tmp_path / "ef.mcap", times={"/plan/effort": {1: 1_500_000_000}})
    assert error(p).endswith("are not at the same knots")
    p = _plan_topics(tmp_path / "ef0.mcap", times={"/plan/effort": {0: 1}})
    assert error(p).endswith("are not at the same knots")
    # the plan's topics missing: a finished file is no plan file, a truncated one says so
    p = tmp_path / "empty.mcap"
    with RunLog(p, problem_text="", kind="plan"):
        pass
    assert error(p) == f"{p}: not a plan file (no /plan/state topic)"

    def no_effort(w):
        w.add_metadata("run", {"kind": "plan"})
        s = w.register_schema("S", "jsonschema", b'{"type": "object"}')
        for t in ("/plan/state", "/plan/end_effector"):
            w.register_channel(t, "json", s)

    p = _mcap(tmp_path / "cut.mcap", no_effort, finish=False, chunk_size=1)
    cut = f"{p}: truncated (never finished by its writer, or cut short; {p.stat().st_size} bytes): no complete "
    assert error(p) == cut + "knot of the plan (/plan/state, /plan/effort, /plan/end_effector) is left"


# --------------------------------------------------------------------------- report data


def test_the_report_figures_checks_on_results_loaded_in_the_test(short_plan_file, keep_out_run, mpc_run):  # noqa: F811
    """tests/results/test_report_figures.py's checks of the curves against the files' topics,
    with the files loaded inside this test (there, a module fixture loads them: mutmut would not
    run those checks on the mutants of the loading)."""
    files = [short_plan_file, keep_out_run, mpc_run]
    figures = dict(draw_figures([load_result(f) for f in files]))
    trf.test_path_figures_plot_the_files_topics(figures, files)
    trf.test_error_effort_and_joint_figures_plot_the_files_topics(figures, files)
    trf.test_timing_separates_an_mpc_runs_solve_and_hold_steps(figures, files)


def _same(a, b):
    return np.array_equal(np.asarray(a), np.asarray(b))


def test_a_runs_result_holds_its_files_topics(keep_out_run, keep_out_problem, mpc_run):  # noqa: F811
    for path in (keep_out_run, mpc_run):
        r, run = load_result(path), read_run(path)
        problem = parse_problem_text(run.problem_text)
        st, ref, ef, er, tm = (run.topic(t) for t in ("/state", "/reference", "/effort", "/error", "/timing"))
        assert (r.path, r.kind, r.truncated) == (path, "simulation", False)
        assert r.label == f"{run.summary['controller']} ({path.name})" and r.summary == run.summary
        assert r.problem.text == run.problem_text
        for a, b in ((r.t, st.t), (r.eta, st["eta"]), (r.eta_ref, ref["eta"]), (r.q, st["q"]), (r.q_ref, ref["q"]),
                     (r.t_effort, ef.t), (r.thrust, ef["thrust"]), (r.joint_torque, ef["joint_torque"])):
            assert _same(a, b)
        assert _same(r.ee, trf._ee(problem, st["q"], st["eta"])) and r.ee.shape == (len(st), 3)
        assert _same(r.ee_ref, trf._ee(problem, ref["q"], ref["eta"]))
        e = er["error"]
        assert list(r.errors) == ["position", "attitude", "joints", "end_effector"]
        assert _same(r.errors["position"], np.linalg.norm(e[:, 0:3], axis=1))
        assert _same(r.errors["attitude"], np.linalg.norm(e[:, 3:6], axis=1))
        assert _same(r.errors["joints"], np.linalg.norm(st["q"] - ref["q"], axis=1))
        assert _same(r.errors["end_effector"], er["end_effector_error"])
        assert set(r.timing) == {k for k, v in tm.fields.items() if v.dtype == np.float64} and r.timing
        assert all(_same(v, tm[k]) for k, v in r.timing.items())
    fbl, mpc = load_result(keep_out_run), load_result(mpc_run)
    assert fbl.solves is None and fbl.solve_step is None
    veh = np.array([w.eta[:3] for w in keep_out_problem.scenario.waypoints])
    assert len(veh) > 0 and _same(fbl.vehicle_goals, veh)
    assert _same(fbl.end_effector_goals, trf._ee(keep_out_problem, [w.q for w in keep_out_problem.scenario.waypoints],
                                                 [w.eta for w in keep_out_problem.scenario.waypoints]))
    m, tm = read_run(mpc_run).topic("/mpc"), read_run(mpc_run).topic("/timing")
    assert _same(mpc.solves[0], m.t) and _same(mpc.solves[1], m["solve_ms"])
    assert mpc.solve_step.dtype == bool and _same(mpc.solve_step, [t in set(m.t_ns) for t in tm.t_ns])
    assert 0 < mpc.solve_step.sum() < len(mpc.solve_step)


def test_a_plans_result_holds_its_knots_and_holds_the_last_effort(short_plan_file):
    r, plan = load_result(short_plan_file), load_plan(short_plan_file)
    problem = parse_problem_text(read_run(short_plan_file).problem_text)
    assert (r.kind, r.label, r.truncated) == ("plan", f"plan ({short_plan_file.name})", False)
    assert r.summary == read_run(short_plan_file).summary
    for a, b in ((r.t, plan.t), (r.eta, plan.eta), (r.q, plan.q), (r.ee, plan.end_effector), (r.t_effort, plan.t),
                 (r.thrust, np.vstack([plan.thrust, plan.thrust[-1:]])),
                 (r.joint_torque, np.vstack([plan.joint_torque, plan.joint_torque[-1:]]))):
        assert _same(a, b)
    assert (r.eta_ref, r.q_ref, r.ee_ref, r.errors, r.timing, r.solves, r.solve_step) == (None,) * 7
    goal = problem.plan
    want_veh = np.reshape(goal.goal_eta[:3], (1, 3)) if goal.goal_eta is not None else np.zeros((0, 3))
    want_ee = np.reshape(goal.goal_end_effector, (1, 3)) if goal.goal_end_effector is not None else np.zeros((0, 3))
    assert _same(r.vehicle_goals, want_veh) and _same(r.end_effector_goals, want_ee)
    assert len(want_veh) + len(want_ee) > 0


def test_a_run_cut_short_is_reported_up_to_its_last_complete_sample(problem, tmp_path):
    whole = load_result(_sim_file(tmp_path / "whole.mcap", problem.text, n=5))
    data = _sim_file(tmp_path / "killed.mcap", problem.text, n=5, finish=False).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:-40])  # the last sample's /timing message lost: its other topics are dropped too
    r = load_result(cut)
    assert r.truncated and not whole.truncated and len(whole.t) == 5
    assert len(r.t) == len(r.t_effort) == len(r.errors["joints"]) == len(r.timing["controller_us"]) == 4
    assert _same(r.eta, whole.eta[:4]) and _same(r.t, whole.t[:4])
    assert load_result(tmp_path / "killed.mcap").truncated and len(load_result(tmp_path / "killed.mcap").t) == 5


def _sim_file(path, problem_text, *, kind="simulation", topics=None, n=3, q_cols=4, thr_cols=8, finish=True,
              run_record=True, problem_record=True, summary=None, ragged=False, mpc=None, ref_q_cols=4, jt_cols=4,
              drop=None):
    """A file in a simulation run's layout (written with mcap's writer): ``n`` samples of the
    topics ``topics`` (default: all five of a run)."""
    topics = ("/state", "/reference", "/effort", "/error", "/timing") if topics is None else topics
    topics = (*topics, "/mpc") if mpc is not None else topics
    rows = {"/state": lambda k: {"eta": [k, 0, 0, 0, 0, 0],
                                 "q": 0.0 if q_cols is None else [0.0] * (q_cols + (k % 2 if ragged else 0)),
                                 "nu": [0.0] * 6,
                                 "qdot": [0.0] * (q_cols or 0)},
            "/reference": lambda k: {"eta": [k, 1, 0, 0, 0, 0], "q": [0.0] * ref_q_cols},
            "/effort": lambda k: {"thrust": [0.0] * thr_cols, "joint_torque": [0.0] * jt_cols},
            "/error": lambda k: {"error": [0.0] * 10, "end_effector_error": 0.0},
            "/timing": lambda k: {"controller_us": 1.0, "allocation_us": 2.0},
            "/replay/measured": lambda k: {"eta": [0.0] * 6}, "/mpc": lambda k: {"solve_ms": 1.5 * k}}

    def build(w):
        if run_record:
            w.add_metadata("run", {"kind": kind})
        if problem_record:
            w.add_metadata("problem", {"toml": problem_text})
        if summary is not None:
            w.add_metadata("summary", {"json": json.dumps(summary)})
        s = w.register_schema("S", "jsonschema", b'{"type": "object"}')
        chans = {t: w.register_channel(t, "json", s) for t in topics}
        for k in range(n):
            for t, ch in chans.items():
                if t != "/mpc" or k in (mpc or ()):
                    row = {f: v for f, v in rows[t](k).items() if (t, f) != drop}
                    w.add_message(ch, k * 10**8, json.dumps(row).encode(), k * 10**8)

    return _mcap(path, build, finish=finish, chunk_size=1)


def test_what_cannot_be_reported_is_named(problem, tmp_path):
    text = problem.text

    def error(path):
        with pytest.raises(ReportError) as e:
            load_result(path)
        return str(e.value)

    def cut_prefix(p):
        return f"{p}: truncated (never finished by its writer, or cut short; {p.stat().st_size} bytes): no complete "

    ok = load_result(_sim_file(tmp_path / "ok.mcap", text, summary={"controller": "pd"}))
    assert ok.label == "pd (ok.mcap)" and ok.t.tolist() == [0.0, 0.1, 0.2]
    assert load_result(_sim_file(tmp_path / "anon.mcap", text)).label == "run (anon.mcap)"
    p = _sim_file(tmp_path / "replay.mcap", text, topics=("/state", "/replay/measured"))
    assert error(p) == (f"{p}: a replay of a logged trial (uvms-opt replay): its figures are written by 'uvms-opt "
                        "replay --all DIR'; open the file itself in Foxglove")
    p = _sim_file(tmp_path / "kind.mcap", text, kind="sweep")
    assert error(p) == (f"{p}: not a uvms_opt result file of a known kind (kind 'sweep', expected one of "
                        "simulation, plan)")
    p = _sim_file(tmp_path / "norun.mcap", text, run_record=False)
    assert error(p) == (f"{p}: not a uvms_opt result file of a known kind (no run metadata record, expected one of "
                        "simulation, plan)")
    p = _sim_file(tmp_path / "norun_cut.mcap", text, run_record=False, finish=False)
    assert error(p) == cut_prefix(p) + "metadata record is left"
    p = _sim_file(tmp_path / "noproblem_cut.mcap", text, problem_record=False, finish=False)
    assert error(p) == cut_prefix(p) + "problem record is left"
    p = _sim_file(tmp_path / "badproblem.mcap", "[vehicle\n")
    assert error(p).startswith(f"{p}: the problem stored in the file cannot be read: {p}[problem]")
    p = _sim_file(tmp_path / "noeffort_cut.mcap", text, topics=("/state", "/reference"), finish=False)
    assert error(p) == cut_prefix(p) + "/effort record is left"
    p = _sim_file(tmp_path / "notiming_cut.mcap", text, topics=("/state", "/reference", "/effort", "/error"),
                  finish=False)
    assert error(p) == cut_prefix(p) + "/timing record is left"
    p = _sim_file(tmp_path / "notiming.mcap", text, topics=("/state", "/reference", "/effort", "/error"))
    assert error(p) == (f"{p}: a simulation file without the topic it needs ({p}: no topic '/timing' (topics: "
                        "['/state', '/reference', '/effort', '/error']))")
    p = _sim_file(tmp_path / "empty.mcap", text, n=0)
    assert error(p) == f"{p}: a simulation file without samples"
    p = _sim_file(tmp_path / "q.mcap", text, q_cols=3)
    assert error(p) == f"{p}: /state.q has 3 columns, the problem stored in the file 4"
    p = _sim_file(tmp_path / "thr.mcap", text, thr_cols=7)
    assert error(p) == f"{p}: /effort.thrust has 7 columns, the problem stored in the file 8"
    assert error(tmp_path / "none.mcap") == f"{tmp_path / 'none.mcap'}: no such file"
    p = _sim_file(tmp_path / "field.mcap", text, drop=("/error", "end_effector_error"))
    assert error(p) == (f"{p}: a simulation file without the topic it needs (/error has no field "
                        "'end_effector_error' (fields: ['error']))")
    p = _sim_file(tmp_path / "field_cut.mcap", text, drop=("/error", "end_effector_error"), finish=False)
    assert error(p) == cut_prefix(p) + ("simulation data (/error has no field 'end_effector_error' (fields: "
                                        "['error'])) is left")
    p = _sim_file(tmp_path / "q1.mcap", text, q_cols=None)
    assert error(p) == f"{p}: /state.q has shape (3,), the problem stored in the file 4"
    p = _sim_file(tmp_path / "jt.mcap", text, jt_cols=3)
    assert error(p) == f"{p}: /effort.joint_torque has 3 columns, the problem stored in the file 4"
    p = _sim_file(tmp_path / "ref_q.mcap", text, ref_q_cols=5)
    assert error(p) == f"{p}: /reference.q has 5 columns, the problem stored in the file 4"
    p = _sim_file(tmp_path / "ragged.mcap", text, ragged=True)
    assert error(p) == f"{p}: /state.q has shape (3,), the problem stored in the file 4"
    p = _plan_topics(tmp_path / "plan_q.mcap", problem_text=text)
    assert error(p) == f"{p}: /plan/state.q has 1 columns, the problem stored in the file 4"
    p = _plan_topics(tmp_path / "plan_thr.mcap", problem_text=text, n=4, n_thr=3)
    assert error(p) == f"{p}: /plan/effort.thrust has 3 columns, the problem stored in the file 8"
    p = _plan_topics(tmp_path / "plan_cut.mcap", problem_text=text, knots=(1, 1, 0), finish=False)
    assert error(p) == (f"{p}: truncated (never finished by its writer, or cut short; {p.stat().st_size} bytes): "
                        "no complete pair of knots of the plan is left")


def test_an_mpc_runs_solves_are_its_mpc_messages(problem, tmp_path):
    r = load_result(_sim_file(tmp_path / "m.mcap", problem.text, n=4, mpc=(0, 2)))
    assert r.solves[0].tolist() == [0.0, 0.2] and r.solves[1].tolist() == [0.0, 3.0]
    assert r.solve_step.tolist() == [True, False, True, False]
    r = load_result(_sim_file(tmp_path / "none.mcap", problem.text, n=4, mpc=()))  # an /mpc topic, no solve
    assert r.solves is None and r.solve_step is None



def test_the_goals_drawn_are_the_plans_when_a_run_tracks_one_else_the_waypoints(problem, tmp_path):
    from conftest import without_tables

    goal = problem.plan
    plan_veh, plan_ee = np.reshape(goal.goal_eta[:3], (1, 3)), np.reshape(goal.goal_end_effector, (1, 3))
    waypoints = problem.scenario.waypoints
    wp_veh = np.array([w.eta[:3] for w in waypoints])
    wp_ee = trf._ee(problem, [w.q for w in waypoints], [w.eta for w in waypoints])
    assert len(wp_veh) > 0 and not np.array_equal(wp_veh[:1], plan_veh)
    tracking = load_result(_sim_file(tmp_path / "t.mcap", problem.text, summary={"reference": "plan"}))
    assert _same(tracking.vehicle_goals, plan_veh) and _same(tracking.end_effector_goals, plan_ee)
    for name, summary in (("w.mcap", {"reference": "waypoints"}), ("n.mcap", None)):
        r = load_result(_sim_file(tmp_path / name, problem.text, summary=summary))
        assert _same(r.vehicle_goals, wp_veh) and _same(r.end_effector_goals, wp_ee)
    bare = without_tables(problem.text, "plan")  # no [plan]: a run said to track one draws the waypoints
    r = load_result(_sim_file(tmp_path / "b.mcap", bare, summary={"reference": "plan"}))
    assert _same(r.vehicle_goals, wp_veh) and _same(r.end_effector_goals, wp_ee)
    # a plan file of a problem without [plan]: no goals; with one: the plan's goal
    path = _plan_topics(tmp_path / "p.mcap", problem_text=bare, n=4, n_thr=8)
    r = load_result(path)
    assert r.path == path and r.kind == "plan" and not r.truncated
    assert r.vehicle_goals.shape == r.end_effector_goals.shape == (0, 3)
    r = load_result(_plan_topics(tmp_path / "g.mcap", problem_text=problem.text, n=4, n_thr=8, knots=(3, 3, 3),
                                 finish=False))
    assert r.truncated and _same(r.vehicle_goals, plan_veh) and _same(r.end_effector_goals, plan_ee)
    assert r.t.tolist() == [0.0, 1.0, 2.0] and r.thrust.shape == (3, 8)
