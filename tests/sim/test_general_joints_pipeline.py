"""Every downstream piece on an arm of general joints (origin + axis: a skewed revolute, a
prismatic and a continuous joint, and a DH row; ``tests/data/general_joints.toml``): the
planner, feedback linearisation and MPC tracking the plan through the QP allocation, the
Foxglove frame tree and the report, through the main job, unchanged."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import TEST_DATA

import uvms_opt
from uvms_opt.jobs.run import run
from uvms_opt.results.reader import read_run

# a shorter plan (4 s, 10 intervals) to a nearer goal pose, without an end-effector goal, its NLP
# in CasADi's virtual machine (``compile = false``: 10 s of solve against 28 s of compiling this
# arm's collocation functions, which no other test uses; the same iterates to rounding)
SHORT = [
    ("knots = 50", "knots = 10\ncompile = false"), ("horizon = 10.0 ", "horizon = 4.0 "),
    ("eta = [2.0, 0.0, 0.3, 0.0, 0.0, 0.0]", "eta = [0.5, 0.0, 0.2, 0.0, 0.0, 0.0]"),
    ("end_effector = [2.40, -0.08, 0.70]", ""), ("end_effector_tolerance = 0.005", "")]


def _short_problem(tmp_path):
    text = (TEST_DATA / "general_joints.toml").read_text()
    for old, new in SHORT:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    f = tmp_path / "general_joints_short.toml"
    f.write_text(text)
    return uvms_opt.load_problem(f)


@pytest.mark.slow
def test_plan_track_and_report_on_general_joints(tmp_path):
    p = _short_problem(tmp_path)
    assert [lk.placement.type for lk in p.manipulator.links] == ["revolute", "prismatic", "revolute", "revolute"]
    assert p.manipulator.links[2].joint.type == "continuous" and p.manipulator.links[3].dh is not None
    out = tmp_path / "job"
    out.mkdir()
    job = run(p, out, controllers=["fbl", "mpc"])
    plan = read_run(out / "plan.mcap")
    st = plan.topic("/plan/state")
    # the plan reached its goal pose within the [plan.goal] tolerance
    tol = np.array([0.01, 0.01, 0.01, 0.02, 0.02, 0.02]) + 1e-6  # the file's eta_tolerance
    assert np.all(np.abs(st["eta"][-1] - [0.5, 0.0, 0.2, 0.0, 0.0, 0.0]) <= tol), st["eta"][-1]
    for c in ("fbl", "mpc"):
        s = job.summaries[c]
        assert s["status"] == "finished", s
        # both follow the plan to centimetres at the vehicle and the tool point (measured: FBL
        # 2.7 mm and 11.5 mm, MPC 20 mm and 4.5 mm; the MPC trades wrist error for tool error)
        assert s["rms_position_error_m"] < 0.05 and s["rms_end_effector_error_m"] < 0.02, (c, s)
        q = read_run(out / f"{c}.mcap").topic("/state")["q"]
        assert np.ptp(q[:, 1]) > 0.01  # the prismatic joint moved (metres)
    assert (out / "report" / "joints.png").stat().st_size > 0
    assert "fbl" in (out / "report" / "summary.md").read_text()
