"""README claims about sweeps that no other test backed (issue 20, "claims backed by name").

"Monte Carlo sweeps": the unknown payload dominates the end-effector error of the default
campaign, which grows from ~1 cm without payload to ~14 cm with 1 kg (the top of the default
``payload_mass`` range), because the controller's nominal model does not know the payload.
Checked on the default scenario for the campaign's 10 s per run, the plant not compiled (as a
campaign's samples run): measured 2026-12-15 end-effector RMS 1.23 cm bare, 14.3 cm with 1 kg
(max 2.3 cm and 34.5 cm).  Deterministic (the scenario's seed), so the bounds are the README's
"~" figures, not a factor.
"""
from __future__ import annotations

import dataclasses as dc

import pytest

import uvms_opt
from uvms_opt.config.scenario import Payload
from uvms_opt.sim.closed_loop import simulate


@pytest.mark.slow  # 7 s: two 10 s closed-loop runs, the plant interpreted
def test_a_1kg_payload_takes_the_end_effector_error_from_1cm_to_14cm():
    p = uvms_opt.load_problem()
    assert p.sweep is not None and p.sweep.payload_mass.high == 1.0 and p.sweep.duration == 10.0
    runs = {}
    for mass in (0.0, 1.0):
        sc = dc.replace(p.scenario, payload=Payload(mass, 0.0) if mass else None, duration=p.sweep.duration)
        runs[mass] = simulate(dc.replace(p, scenario=sc), compile=False)
        assert runs[mass]["status"] == "finished"
    bare, loaded = (runs[m]["rms_end_effector_error_m"] for m in (0.0, 1.0))
    assert 0.008 < bare < 0.015, bare
    assert 0.12 < loaded < 0.16, loaded
