"""The ``[mpc]`` table of a problem file: the nonlinear model-predictive controller.

Validated with the rest of the file (one-line errors naming the field).  See
:mod:`uvms_opt.control.mpc.controller` for what the settings mean and ``problems/README.md`` for the table.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Literal, get_args

import numpy as np

from uvms_opt.config.table import Table, field_default

MPCMode = Literal["rti", "converged"]
MPC_MODES: tuple[MPCMode, ...] = get_args(MPCMode)
MPCSolver = Literal["sqp", "fatrop", "ipopt"]
MPC_SOLVERS: tuple[MPCSolver, ...] = get_args(MPCSolver)
MPCQPSolver = Literal["daqp", "proxsuite", "hpipm"]
MPC_QP_SOLVERS: tuple[MPCQPSolver, ...] = get_args(MPCQPSolver)


@dataclass(frozen=True)
class MPCWeights:
    """Least-squares weights (each residual squared times its weight): vehicle pose
    ``eta`` (6: 1/m^2 then 1/rad^2), joints ``q`` (N, 1/rad^2), body velocities ``zeta``
    (6 + N, s^2/m^2, s^2/rad^2), end-effector position ``end_effector`` (1/m^2) and
    orientation ``end_effector_rotation`` (1/rad^2, on the rotation vector of ``R_e R_ref^T``,
    earth frame), and the
    controls' deviation from the reference's feedforward (inverse dynamics, the wrench
    allocated by least squares), each divided by its largest magnitude: ``thrust`` (one
    weight for every thruster) and ``joint_torque`` (N).  The terminal state is weighted
    ``terminal`` times the stage."""

    eta: np.ndarray
    q: np.ndarray
    zeta: np.ndarray
    end_effector: float
    end_effector_rotation: float
    thrust: float
    joint_torque: np.ndarray
    terminal: float


@dataclass(frozen=True)
class MPCSettings:
    """Nonlinear MPC on the body-frame model (see :mod:`uvms_opt.control.mpc.controller`)."""

    mode: MPCMode = "rti"  #: "rti" (one Gauss-Newton SQP step per period) or "converged"
    solver: MPCSolver = "sqp"  #: "sqp" (Gauss-Newton SQP, condensed QP), or "fatrop" / "ipopt" (converged mode)
    #: QP of the SQP: condensed, "daqp" (exact active set) or "proxsuite"; or stage-wise, "hpipm"
    qp_solver: MPCQPSolver = "daqp"
    rate: float = 20.0  #: Hz, how often the OCP is solved (the command is held in between)
    horizon: int = 20  #: shooting intervals
    step: float = 0.0  #: s, interval length; 0 = one control period (1 / rate)
    integrator_steps: int = 1  #: RK4 steps per interval
    max_iterations: int = 20  #: SQP iterations in converged mode
    tolerance: float = 1e-6  #: converged mode: stop when the step's infinity norm is below this
    state_constraints: bool = True  #: joint position/velocity limits (and the plan's depth, roll/pitch bounds)
    observer_gain: float = 0.3  #: disturbance observer's filter gain per update, 0..1 (0: off, no integral action)
    weights: MPCWeights | None = None  #: None: :func:`default_weights`

    @property
    def interval(self) -> float:
        return self.step if self.step > 0 else 1.0 / self.rate


def default_weights(n: int) -> MPCWeights:
    """The default weights for ``n`` joints (``problems/README.md``, ``[mpc.weights]``)."""
    return MPCWeights(eta=np.r_[np.full(3, 1e3), np.full(3, 1e3)], q=np.full(n, 1e2),
                      zeta=np.r_[np.full(6, 10.0), np.full(n, 1.0)], end_effector=1e4,
                      end_effector_rotation=1e2,
                      thrust=1.0, joint_torque=np.full(n, 1.0), terminal=10.0)


def _unit(t: Table, key: str, default: float) -> float:
    v = t.number(key, default, nonneg=True)
    if v > 1.0:
        t.fail(key, f"must be in [0, 1], got {v:g}")
    return v


def _weights(t: Table, n_joints: int) -> MPCWeights:
    """``[mpc.weights]``: each key a number or one value per component, >= 0 (thrust > 0)."""
    d = default_weights(n_joints)
    if not t.has("weights"):
        return d
    wt = t.table("weights")
    w = MPCWeights(eta=wt.vector("eta", 6, d.eta, nonneg=True), q=wt.vector("q", n_joints, d.q, nonneg=True),
                   zeta=wt.vector("zeta", 6 + n_joints, d.zeta, nonneg=True),
                   end_effector=wt.number("end_effector", d.end_effector, nonneg=True),
                   end_effector_rotation=wt.number("end_effector_rotation", d.end_effector_rotation, nonneg=True),
                   thrust=wt.number("thrust", d.thrust, positive=True),
                   joint_torque=wt.vector("joint_torque", n_joints, d.joint_torque, nonneg=True),
                   terminal=wt.number("terminal", d.terminal, nonneg=True))
    wt.finish()
    return w


def parse_mpc(t: Table, n_joints: int, control_rate: float | None = None) -> MPCSettings:
    """Parse a ``[mpc]`` table (an empty table gives the defaults); with the scenario's
    ``control_rate`` (Hz) the MPC period must be a whole number of control periods."""
    d = partial(field_default, MPCSettings)
    mode = t.choice("mode", MPC_MODES, d("mode"))
    solver = t.choice("solver", MPC_SOLVERS, d("solver"))
    if mode == "rti" and solver != "sqp":
        t.fail("solver", f"a real-time iteration is one SQP step: mode = \"rti\" needs solver = \"sqp\", "
                         f"got \"{solver}\" (use mode = \"converged\" with fatrop or ipopt)")
    w = _weights(t, n_joints)
    s = MPCSettings(mode=mode, solver=solver, qp_solver=t.choice("qp_solver", MPC_QP_SOLVERS, d("qp_solver")),
                    rate=t.number("rate", d("rate"), positive=True),
                    horizon=t.integer("horizon", d("horizon"), lo=1, hi=1000),
                    step=t.number("step", d("step"), nonneg=True),
                    integrator_steps=t.integer("integrator_steps", d("integrator_steps"), lo=1, hi=100),
                    max_iterations=t.integer("max_iterations", d("max_iterations"), lo=1, hi=10000),
                    tolerance=t.number("tolerance", d("tolerance"), positive=True),
                    state_constraints=t.boolean("state_constraints", d("state_constraints")),
                    observer_gain=_unit(t, "observer_gain", d("observer_gain")), weights=w)
    if control_rate is not None:
        ratio = control_rate / s.rate
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            t.fail("rate", f"the MPC period 1/{s.rate:g} s must be a whole number of control periods "
                           f"(scenario.control_rate = {control_rate:g} Hz)")
    t.finish()
    return s
