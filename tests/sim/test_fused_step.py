"""The fused control period (uvms_opt.sim.fused) against the unfused loop: the same run, period
by period, to 1e-9, over a run whose allocation never saturates and one where it often does;
a thruster failure and forced QP failures handled as the unfused loop handles them; the
divergence check computed inside the compiled call."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import PROBLEMS_DIR

import uvms_opt
from uvms_opt.control.qp import ActiveSetPolish, ProxsuiteBoxQP
from uvms_opt.results.reader import read_run
from uvms_opt.sim.closed_loop import simulate
from uvms_opt.sim.plant import DivergenceError

DEFAULT = (PROBLEMS_DIR / "bluerov2_heavy_alpha5.toml").read_text()
TOL = 1e-9
TOPICS = {"/state": ("eta", "q", "nu", "qdot"),
          "/reference": ("eta", "eta_dot", "q", "qdot"),
          "/effort": ("tau_commanded", "thrust", "joint_torque", "wrench_allocated", "residual", "saturated"),
          "/error": ("error", "error_rate", "end_effector_error")}


def variant(tmp_path, *subs, name="p.toml"):
    """The default problem logging every control period (1 kHz), with the substitutions ``subs``."""
    text = DEFAULT.replace("log_rate = 100.0 ", "log_rate = 1000.0 ")
    for old, new in subs:
        assert old in text, old
        text = text.replace(old, new)
    f = tmp_path / name
    f.write_text(text)
    return uvms_opt.load_problem(f)


def both(tmp_path, p, duration):
    """The run fused and unfused: (summary, run file) of each."""
    out = {}
    for fused in (True, False):
        f = tmp_path / f"{'fused' if fused else 'unfused'}.mcap"
        out[fused] = (simulate(p, duration=duration, out=f, fused=fused), read_run(f))
    return out[True], out[False]


def assert_same_run(a, b):
    (sa, ra), (sb, rb) = a, b
    for topic, fields in TOPICS.items():
        ta, tb = ra.topic(topic), rb.topic(topic)
        np.testing.assert_array_equal(ta.t, tb.t)
        for field in fields:
            np.testing.assert_allclose(ta[field], tb[field], rtol=0, atol=TOL, err_msg=f"{topic}.{field}")
    for key in ("rms_position_error_m", "rms_joint_error_rad", "rms_end_effector_error_m", "max_thrust_N",
                "thrust_saturation_fraction", "residual_wrench_max", "thruster_energy_J"):
        assert sa[key] == pytest.approx(sb[key], rel=0, abs=TOL), key


def test_unsaturated_run_equals_the_unfused_loop(tmp_path):
    """The default scenario (model errors, vortex shedding, a varying current): every period logged,
    thrusts never at a bound, the fused and unfused runs agree to 1e-9 in every field."""
    p = variant(tmp_path)
    a, b = both(tmp_path, p, 1.5)
    assert a[0]["thrust_saturation_fraction"] == 0.0
    assert len(a[1].topic("/state").t) == 1500
    assert_same_run(a, b)


def test_saturating_run_equals_the_unfused_loop(tmp_path):
    """Thrusters limited to +-6 N: the allocation saturates in part of the periods (the exact QP
    runs there, the fused call elsewhere) and the runs still agree to 1e-9."""
    p = variant(tmp_path, ("max_thrust = 51.5", "max_thrust = 6.0"), ("min_thrust = -39.9", "min_thrust = -6.0"))
    a, b = both(tmp_path, p, 1.5)
    sat = a[1].topic("/effort")["saturated"]
    assert 0.05 < sat.mean() < 0.95  # both paths exercised
    assert_same_run(a, b)


def test_thruster_failure_is_handled_as_unfused(tmp_path):
    """T1 fails at 0.3 s: from then on the loop runs unfused (no shortcut with a failed thruster);
    T1 gives exactly 0 N and the whole run equals the unfused one."""
    p = variant(tmp_path, ("[controller]", "[[scenario.thruster_failures]]\nindex = 0\ntime = 0.3\n\n[controller]"))
    a, b = both(tmp_path, p, 0.8)
    eff = a[1].topic("/effort")
    after = eff.t >= 0.3 - 1e-9
    assert np.all(eff["thrust"][after, 0] == 0.0) and np.any(eff["thrust"][~after, 0] != 0.0)
    assert_same_run(a, b)


def test_forced_qp_failures_are_handled_as_unfused(tmp_path, monkeypatch):
    """Every QP solve fails and its polish too (status "failed": the clipped unconstrained
    optimum): in the saturated periods both loops apply the same fallback."""
    calls = []

    def failing_solve(self, q):
        calls.append(1)
        return np.full(q.shape, np.nan), False, "forced failure", 0

    monkeypatch.setattr(ProxsuiteBoxQP, "solve", failing_solve)
    monkeypatch.setattr(ActiveSetPolish, "__call__", lambda self, q, x: (x, False))
    p = variant(tmp_path, ("max_thrust = 51.5", "max_thrust = 6.0"), ("min_thrust = -39.9", "min_thrust = -6.0"))
    assert p.allocation.solver == "proxsuite"
    a = simulate(p, duration=0.6, out=tmp_path / "fused.mcap", fused=True), read_run(tmp_path / "fused.mcap")
    n_fused = len(calls)
    b = simulate(p, duration=0.6, out=tmp_path / "unfused.mcap", fused=False), read_run(tmp_path / "unfused.mcap")
    assert n_fused > 0 and len(calls) == 2 * n_fused  # the same saturated periods went to the QP
    assert_same_run(a, b)


def test_divergence_check_inside_the_fused_call():
    """A state beyond the plant's speed bound: the compiled call flags it and the simulator
    raises DivergenceError naming the state, as its own check does."""
    from uvms_opt.sim.closed_loop import _build

    p = uvms_opt.load_problem()
    s = _build(p, None, 0.1, None, True, None, True)
    assert s.fused is not None
    sim, f, n = s.sim, s.fused, p.n_joints
    sim.reset(p.scenario.initial_eta, p.scenario.initial_q)
    ref = s.reference.step()
    f.evaluate(ref.stacked())
    assert f.in_range
    sim.x[7 + n] = 25.0  # u beyond MAX_SPEED (20 m/s)
    f.evaluate(ref.stacked())
    assert not f.in_range
    with pytest.raises(DivergenceError, match=r"u = "):
        sim.advance(f.out["x_next"], f.in_range)


def test_task_space_law_fused_equals_unfused(tmp_path):
    """"fbl_task" (the earth-fixed end-effector law with its damped inverse) fuses too."""
    p = variant(tmp_path, ('type = "fbl"  ', 'type = "fbl_task"  '))
    a, b = both(tmp_path, p, 0.5)
    assert a[0]["controller"] == "fbl_task"
    assert_same_run(a, b)
