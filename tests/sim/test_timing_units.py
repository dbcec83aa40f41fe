"""The ``/timing`` topic is in microseconds, checked against the wall clock: the logged
controller times of a run add up to a plausible part of the time the run took, and the run
summary's median equals the file's
(the audit's "timing logged in ms" bug divides them by 1000)."""
from __future__ import annotations

import time

import numpy as np

import uvms_opt
from uvms_opt.results.reader import read_run
from uvms_opt.sim.closed_loop import simulate


def test_timing_is_in_microseconds_of_the_wall_clock(tmp_path):
    p = uvms_opt.load_problem("single_cylinder")
    simulate(p, duration=0.2, out=tmp_path / "warm.mcap")  # compile and warm up first
    out = tmp_path / "run.mcap"
    t0 = time.perf_counter()
    s = simulate(p, duration=2.0, out=out)
    wall = time.perf_counter() - t0
    tm = read_run(out).topic("/timing")
    controller_us = np.asarray(tm["controller_us"])
    # the summary's median is the same figure (in-memory microseconds against the file's):
    # a unit slip in the writer is a factor 1000 here
    assert abs(s["controller_step_us_median"] - np.median(controller_us)) <= 0.5 * s["controller_step_us_median"]
    steps = 2.0 * p.scenario.control_rate
    spent = np.median(controller_us) * 1e-6 * steps  # the controller's share of the run, s
    # never more than the whole run, and not a thousandth of it: measured 0.02-0.05 of the
    # wall time (load stretches the wall time, not the per-step median), while the same
    # times logged in ms would give ~3e-5; a wide band either side so load cannot flip it
    assert 1e-3 * wall < spent < wall, (spent, wall)
