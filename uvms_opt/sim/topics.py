"""The JSON topics of a closed-loop run (:mod:`uvms_opt.sim.closed_loop`): their schemas, with
units and frames, and the layout encoder of each (:class:`~uvms_opt.results.layout.LayoutEncoder`:
one formatting per message); :class:`MPCLog` writes ``/mpc``, one message per OCP solve.
"""
from __future__ import annotations

from uvms_opt.control.types import AllocatingController
from uvms_opt.results.format import EFFORT_TOPIC, ERROR_TOPIC, MPC_TOPIC, REFERENCE_TOPIC, STATE_TOPIC, TIMING_TOPIC
from uvms_opt.results.layout import LayoutEncoder
from uvms_opt.results.writer import array_schema


def run_channels(log, n: int, n_thr: int) -> dict:
    """The run's JSON topics on ``log`` for ``n`` joints and ``n_thr`` thrusters: name
    ("state", "reference", "effort", "error", "timing") -> (channel, its :class:`LayoutEncoder`)."""
    topics: dict[str, tuple[str, str, dict[str, int | None], str, dict[str, str]]] = {
        "state": (STATE_TOPIC, "uvms.State", {"eta": 6, "q": n, "nu": 6, "qdot": n}, "Plant state",
                  {"eta": "NED m, zyx Euler rad", "q": "rad", "nu": "body FRD m/s, rad/s", "qdot": "rad/s"}),
        "reference": (REFERENCE_TOPIC, "uvms.Reference", {"eta": 6, "eta_dot": 6, "q": n, "qdot": n},
                      "Smoothed reference (Ruckig)",
                      {"eta": "NED m, zyx Euler rad", "eta_dot": "m/s, rad/s", "q": "rad", "qdot": "rad/s"}),
        "effort": (EFFORT_TOPIC, "uvms.Effort", {"tau_commanded": 6 + n, "thrust": n_thr, "joint_torque": n,
                                                 "wrench_allocated": 6, "residual": 6, "saturated": None},
                   "Commanded and allocated efforts",
                   {"tau_commanded": "body wrench at CO [N, N m] then joint torques N m", "thrust": "N per thruster",
                    "joint_torque": "N m", "wrench_allocated": "body [N, N m]", "residual": "body [N, N m]",
                    "saturated": "1 if any thruster or joint torque at its limit"}),
        "error": (ERROR_TOPIC, "uvms.TrackingError", {"error": 6 + n, "error_rate": 6 + n, "end_effector_error": None},
                  "Tracking errors", {"error": "eta error (m, rad) then joint or task errors",
                                      "error_rate": "per second", "end_effector_error": "m, |p_e - p_e,ref|"}),
        "timing": (TIMING_TOPIC, "uvms.Timing", {"controller_us": None, "allocation_us": None}, "Solver timing",
                   {"controller_us": "us", "allocation_us": "us"}),
    }
    return {name: (log.channel(topic, schema, array_schema(fields, what, units)), LayoutEncoder(fields))
            for name, (topic, schema, fields, what, units) in topics.items()}


class MPCLog:
    """``/mpc``: one message per OCP solve, written at the first period after it."""

    def __init__(self, log, nv):
        self.logged = 0  # solves written so far
        self.channel = log.channel(MPC_TOPIC, "uvms.MPCSolve", array_schema(
            {"solve_ms": None, "iterations": None, "cost": None, "failed": None, "disturbance": nv, "qp_rows": None},
            "One MPC update",
            {"solve_ms": "ms, wall time of the update", "iterations": "SQP (or NLP) iterations",
             "cost": "1/2 sum of squared residuals at the last linearisation", "failed": "1 if the solve failed "
             "(the shifted previous solution was applied)", "disturbance": "observer estimate, body wrench at CO "
             "[N, N m] then joint torques N m", "qp_rows": "state-constraint rows in the last QP"}))

    def write(self, t: float, ctrl: AllocatingController) -> None:
        st = ctrl.stats
        if len(st.solve_time_s) > self.logged:
            self.logged = len(st.solve_time_s)
            self.channel.write(t, {"solve_ms": st.solve_time_s[-1] * 1e3, "iterations": float(st.iterations[-1]),
                                   "cost": st.cost[-1], "failed": float(st.failed[-1]),
                                   "disturbance": ctrl.d_hat, "qp_rows": float(ctrl.qp_rows)})


__all__ = ["run_channels", "MPCLog"]
