"""Every verb of ``uvms-opt`` on every shipped problem (the default one's main job is also
tested in ``tests/reliability/test_outputs.py`` and ``tests/reliability/test_faults.py``): each
problem ships a ``[scenario]``, a ``[plan]`` and a ``[sweep]``, so nothing a new user tries on
it fails for want of a table.  Short settings
(few knots, short durations) keep the runs small; the C code of each problem's controllers and
plant is compiled once (one test class per problem, so the workers share them out).  ``run`` and
``plan`` plan a copy of the shipped file with ``[plan] compile = false``, its one change: their
10-knot NLPs solve in CasADi's virtual machine in under 8 s, the same iterations to the same
optimum, while compiling these problems' collocation functions (which no other test plans)
took 4 to 83 s; the compiled planner is tested on the default problem (``tests/planning``)."""
from __future__ import annotations

import json

import pytest
from conftest import SHIPPED

import uvms_opt
from uvms_opt.cli.main import main
from uvms_opt.jobs.overrides import with_settings


def _verbs(name: str, tmp, capsys) -> None:
    def ok(*argv):
        rc = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        assert rc == 0, (argv, err[-1500:])
        return out
    p = uvms_opt.load_problem(name)
    assert p.plan is not None and p.sweep is not None and p.scenario is not None
    ok("check", name)
    # the shipped file with only [plan] compile changed (with_settings checks that nothing else did)
    planned = tmp / f"{name}.toml"
    planned.write_text(with_settings(p, {"plan.compile": False}, "interpreted NLP: tests/cli/test_every_verb.py").text)
    s = json.loads(ok("run", planned, "--knots", 10, "--duration", 1.0, "--out", tmp / "run", "--json"))
    assert s["plan"]["converged"] is True and set(s["runs"]) == {"fbl", "mpc"}
    assert all(r["status"] == "finished" and r["duration_s"] == 1.0 for r in s["runs"].values())
    ok("plan", planned, "--knots", 10, "--horizon", 6.0, "--out", tmp / "plan.mcap")
    ok("simulate", name, "--duration", 0.5, "--seed", 4, "--current", 0.1, 0.0, 0.0, "--out", tmp / "sim.mcap")
    ok("compare", name, "--duration", 0.3)
    ok("report", tmp / "plan.mcap", tmp / "sim.mcap", "--out", tmp / "report")
    ok("sweep", name, "--samples", 2, "--duration", 0.5, "--workers", 0, "--out", tmp / "sweep")
    ok("export-urdf", name, "--out", tmp / "robot.urdf")


OTHERS = [n for n in [*SHIPPED, "hinsdale_bluerov2_alpha"] if n != "bluerov2_heavy_alpha5"]


@pytest.mark.slow
class TestRov6dofArm:
    def test_every_verb(self, tmp_path, capsys):
        _verbs("rov_6dof_arm", tmp_path, capsys)


@pytest.mark.slow
class TestSingleCylinder:
    def test_every_verb(self, tmp_path, capsys):
        _verbs("single_cylinder", tmp_path, capsys)


@pytest.mark.slow
class TestHinsdale:
    def test_every_verb(self, tmp_path, capsys):
        _verbs("hinsdale_bluerov2_alpha", tmp_path, capsys)


def test_the_classes_cover_every_shipped_problem():
    from uvms_opt.config.problem import shipped_problems

    assert sorted(shipped_problems()) == sorted(["bluerov2_heavy_alpha5", *OTHERS])
    assert len(OTHERS) == 3
