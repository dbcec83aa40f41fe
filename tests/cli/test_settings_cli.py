"""Command-line conveniences: settings written into the problem's text (``--seed``,
``--current``, ``--goal``, ``--horizon``, ``--duration``), their one-line errors, progress
lines off a terminal, the compile notice, and ``check``'s tool point and reach."""
from __future__ import annotations

import logging
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import uvms_opt
from uvms_opt.cli.main import main
from uvms_opt.errors import UVMSError
from uvms_opt.jobs.overrides import set_key, with_settings
from uvms_opt.results.reader import read_run

TEXT = """# a comment kept
[scenario]
duration = 2.0   # s, commented
seed = 1

[[scenario.waypoints]]
eta = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]

[plan]
horizon = [
  10.0]
"""


def test_set_key_replaces_adds_and_appends_keeping_the_rest():
    t = set_key(TEXT, "scenario", "seed", 7, "set by test")
    assert "seed = 7   # set by test" in t and "# a comment kept" in t and "# s, commented" in t
    assert tomllib.loads(t)["scenario"]["seed"] == 7
    t = set_key(TEXT, "scenario", "current", [0.1, 0.0, 0.0], "x")
    d = tomllib.loads(t)
    assert d["scenario"]["current"] == [0.1, 0.0, 0.0] and d["scenario"]["waypoints"][0]["eta"][0] == 1.0
    t = set_key(TEXT, "sweep", "duration", 3.0, "x")
    assert tomllib.loads(t)["sweep"] == {"duration": 3.0}


def test_a_value_over_several_lines_is_one_line_error():
    """A multi-line value cannot be replaced line by line (the edit would not parse)."""
    fake = type("P", (), {"text": TEXT, "path": "t.toml"})()
    with pytest.raises(UVMSError, match=r"t.toml: plan.horizon: cannot be set from the command line"):
        with_settings(fake, {"plan.horizon": 5.0}, "x")


def test_with_settings_validates_and_keeps_the_file_name():
    p = uvms_opt.load_problem()
    q = with_settings(p, {"plan.goal.end_effector": [2.3, -0.05, 0.7], "plan.horizon": 8.0}, "by test")
    assert q.path == p.path and q.plan.horizon == 8.0
    np.testing.assert_array_equal(q.plan.goal_end_effector, [2.3, -0.05, 0.7])
    assert q.manipulator.links[0].mass == p.manipulator.links[0].mass
    with pytest.raises(uvms_opt.ProblemError, match="plan.horizon"):
        with_settings(p, {"plan.horizon": -1.0}, "by test")


def test_simulate_seed_and_current_reach_the_run_and_its_stored_problem(tmp_path, capsys):
    out = tmp_path / "s.mcap"
    assert main(["simulate", "single_cylinder", "--duration", "0.2", "--seed", "5", "--current", "0.1", "-0.2",
                 "0.0", "--out", str(out), "--json"]) == 0
    capsys.readouterr()
    run = read_run(out)
    stored = uvms_opt.config.problem.parse_problem_text(run.problem_text, file="stored")
    assert stored.scenario.seed == 5
    np.testing.assert_array_equal(stored.scenario.current, [0.1, -0.2, 0.0])
    np.testing.assert_allclose(run.summary["current_ned_m_s"], [0.1, -0.2, 0.0])
    assert "set by uvms-opt simulate --seed --current" in run.problem_text


@pytest.mark.parametrize("argv, phrase", [
    (["simulate", "--current", "0.1", "nan", "0", "--out", "x.mcap"], "--current: must be finite numbers"),
    (["simulate", "--seed", "-3", "--out", "x.mcap"], "--seed: must be >= 0"),
    (["plan", "--horizon", "-2", "--out", "x.mcap"], "--horizon: must be positive"),
    (["plan", "--goal", "1", "inf", "0", "--out", "x.mcap"], "--goal: must be finite numbers"),
    (["run", "--duration", "0", "--out", "r"], "--duration: must be a positive finite number"),
    (["sweep", "--duration", "-1", "--out", "w"], "--duration: must be a positive finite number"),
])
def test_bad_settings_are_one_line_before_any_work(tmp_path, capsys, argv, phrase):
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        assert main(argv) == 2
    finally:
        os.chdir(cwd)
    err = capsys.readouterr().err.strip()
    assert phrase in err and len(err.splitlines()) == 1
    assert not list(tmp_path.iterdir())  # nothing written


def test_progress_lines_off_a_terminal(tmp_path):
    """stderr a pipe: plain progress lines (every UVMS_OPT_PROGRESS_S seconds; 0 here), no
    terminal control characters, and the summary alone on stdout."""
    exe = Path(sys.executable).parent / "uvms-opt"
    env = {**os.environ, "UVMS_OPT_PROGRESS_S": "0"}
    argv = [str(exe), "simulate", "single_cylinder", "--duration", "0.3", "--out", str(tmp_path / "s.mcap")]
    r = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("simulate: ")]
    assert len(lines) >= 2 and "%" in lines[-1] and "\r" not in r.stderr
    assert r.stdout.startswith("simulated 0.30 s of single_cylinder") and "%" not in r.stdout


def test_the_compile_notice_is_shown_as_one_line(capsys):
    from uvms_opt.cli.progress import hide_log, show_log

    h = show_log()
    try:
        logging.getLogger("uvms_opt").info("compiling %s (C code of the model, first run only; cached in %s)", "f", "d")
        logging.getLogger("uvms_opt").warning("a fallback")
    finally:
        hide_log(h)
    err = capsys.readouterr().err.splitlines()
    assert err == ["uvms-opt: compiling f (C code of the model, first run only; cached in d)",
                   "uvms-opt: warning: a fallback"]


def test_a_build_says_it_is_compiling(tmp_path, monkeypatch, caplog):
    import casadi as ca

    from uvms_opt.dynamics import codegen

    monkeypatch.setenv("UVMS_OPT_CACHE", str(tmp_path))
    x = ca.SX.sym("x")
    with caplog.at_level(logging.INFO, logger="uvms_opt"):
        _, compiled, _ = codegen.compile_functions([ca.Function("twice", [x], [2 * x])], "notice_test")
        assert compiled
        assert any("compiling notice_test" in r.getMessage() for r in caplog.records)
        caplog.clear()
        codegen.compile_functions([ca.Function("twice", [x], [2 * x])], "notice_test")  # cached: silent
        assert not [r for r in caplog.records if "compiling" in r.getMessage()]


def test_check_reports_the_reach_and_the_start_tool_point(capsys):
    """single_cylinder: one 0.5 m link turning about an axis through the base origin, the tool
    point at its tip: the reach is 0.5 m; at the start (q = 0, vehicle at the origin) the tool
    point is 0.5 m ahead of the base."""
    from uvms_opt.jobs.check import arm_geometry

    p = uvms_opt.load_problem("single_cylinder")
    g = arm_geometry(p)
    assert g["reach_m"] == pytest.approx(0.5, abs=1e-9)
    base = p.model.link_poses(np.zeros(1))[0][1]
    np.testing.assert_allclose(np.asarray(g["start_end_effector_ned_m"]) - base, [0.5, 0.0, 0.0], atol=1e-12)
    assert main(["check", "single_cylinder"]) == 0
    assert "reach 0.500 m" in capsys.readouterr().out


@pytest.mark.parametrize("argv, key, expected", [
    (["plan", "--goal", "2.3", "-0.05", "0.7", "--horizon", "8"], "plan", (8.0, [2.3, -0.05, 0.7])),
    (["sweep", "--duration", "3.5", "--seed", "9"], "sweep", 3.5),
    (["compare", "--seed", "2", "--current", "0", "0.3", "0"], "scenario", (2, [0.0, 0.3, 0.0])),
])
def test_each_flag_reaches_the_problem(argv, key, expected):
    """The parsed flags of each verb, applied as the verb applies them (sweep's --seed is the
    campaign's, not the scenario's)."""
    from uvms_opt.cli.main import build_parser
    from uvms_opt.cli.settings import with_args

    args = build_parser().parse_args(argv)
    p = with_args(uvms_opt.load_problem(), args, argv[0])
    if key == "plan":
        assert p.plan.horizon == expected[0] and p.plan.goal_end_effector.tolist() == expected[1]
    elif key == "sweep":
        assert p.sweep.duration == expected and p.scenario.seed == uvms_opt.load_problem().scenario.seed
    else:
        assert p.scenario.seed == expected[0] and p.scenario.current.tolist() == expected[1]


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"uvms-opt {uvms_opt.__version__}"


def test_named_steps_are_shown_off_a_terminal(capsys, monkeypatch):
    """bench's and identify's steps (``status_line``) off a terminal: plain ``label: step``
    lines on stderr (every UVMS_OPT_PROGRESS_S seconds), nothing on stdout; throttled by the
    period."""
    from uvms_opt.cli.progress import status_line

    monkeypatch.setenv("UVMS_OPT_PROGRESS_S", "0")
    say = status_line("bench")
    say("model")
    say("plan, fatrop, N = 50, body")
    out = capsys.readouterr()
    assert out.err.splitlines() == ["bench: model", "bench: plan, fatrop, N = 50, body"] and out.out == ""
    monkeypatch.setenv("UVMS_OPT_PROGRESS_S", "3600")
    say = status_line("bench")
    say("model")
    assert capsys.readouterr().err == ""  # the first line comes one period after the start
