"""Every verb of ``uvms-opt`` on every shipped problem (the default one's main job is also
tested in ``tests/reliability/test_outputs.py`` and ``tests/reliability/test_faults.py``): each
problem ships a ``[scenario]``, a ``[plan]`` and a ``[sweep]``, so nothing a new user tries on
it fails for want of a table.  Short settings
(few knots, short durations) keep the runs small; the C code of each problem is compiled once
(one test class per problem, so the workers share them out)."""
from __future__ import annotations

import json

import pytest
from conftest import SHIPPED

import uvms_opt
from uvms_opt.cli.main import main


def _verbs(name: str, tmp, capsys) -> None:
    def ok(*argv):
        rc = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        assert rc == 0, (argv, err[-1500:])
        return out
    p = uvms_opt.load_problem(name)
    assert p.plan is not None and p.sweep is not None and p.scenario is not None
    ok("check", name)
    s = json.loads(ok("run", name, "--knots", 10, "--duration", 1.0, "--out", tmp / "run", "--json"))
    assert s["plan"]["converged"] is True and set(s["runs"]) == {"fbl", "mpc"}
    assert all(r["status"] == "finished" and r["duration_s"] == 1.0 for r in s["runs"].values())
    ok("plan", name, "--knots", 10, "--horizon", 6.0, "--out", tmp / "plan.mcap")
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
