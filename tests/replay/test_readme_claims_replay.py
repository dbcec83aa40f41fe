"""README claims about the replay that no other test backed (issue 20, "claims backed by name").

"Replaying a simulation run": over 10 s of the default scenario, the replay of the run with the
nominal problem is off by RMS roll 1.0 deg, pitch 1.8 deg, position 0.18 m, and coupling off by
13 deg, 6.4 deg, 1.1 m: how far the nominal model is from its perturbed plant (+20 % added
mass, -20 % damping, vortex shedding, current variation).  Measured 2026-12-15: coupled 1.007
deg, 1.789 deg, 0.184 m; coupling off 12.99 deg, 6.38 deg, 1.096 m.  The run and the replay are
deterministic (the scenario's seed fixes the vortex phases), so each is asserted within 5 % of
the README's figure, not within a factor.
"""
from __future__ import annotations

import numpy as np

from uvms_opt.config.problem import load_problem
from uvms_opt.replay.runs import replay_run
from uvms_opt.sim.closed_loop import simulate

#: the README's figures: RMS roll (deg), pitch (deg), position (m)
README_COUPLED = (1.0, 1.8, 0.18)
README_COUPLING_OFF = (13.0, 6.4, 1.1)


def test_the_default_scenario_replayed_with_the_nominal_model(tmp_path):
    p = load_problem()
    run = tmp_path / "run.mcap"
    s = simulate(p, duration=10.0, out=run, compile=False)
    assert s["status"] == "finished"
    r = replay_run(p, run).summary
    assert "plant added mass x 1.2" in r["unmodelled"] and "vortex shedding" in r["unmodelled"]
    c, off = r["coupled"], r["coupling_off"]
    coupled = (np.degrees(c["roll_rms_rad"]), np.degrees(c["pitch_rms_rad"]), c["position_rms_m"])
    uncoupled = (np.degrees(off["roll_rms_rad"]), np.degrees(off["pitch_rms_rad"]), off["position_rms_m"])
    assert np.allclose(coupled, README_COUPLED, rtol=0.05, atol=0), coupled
    assert np.allclose(uncoupled, README_COUPLING_OFF, rtol=0.05, atol=0), uncoupled
