"""The fused control period of feedback linearisation: one compiled call per period.

:class:`FusedFBLStep` puts together, in one CasADi function compiled to C
(:func:`build_fused_step`), what the closed loop otherwise calls one after the other:

* the plant's pose ``eta = [p; zyx Euler of the quaternion]`` read from its state ``x``;
* the feedback-linearisation law of :class:`~uvms_opt.control.fbl.FeedbackLinearization`
  (the same symbolic function, inlined) and the rectangle-rule integrator update
  ``integral + dt e``;
* the allocator's unconstrained shortcut (:meth:`~uvms_opt.control.allocation.Allocator.shortcut_expressions`:
  thrusts ``K tau_r``, joint torques clipped, the wrench, the residual, whether every thrust
  lies strictly inside its bounds);
* the plant's RK4 step (:func:`~uvms_opt.sim.plant.build_step_function`, the same substeps)
  under the allocated wrench and joint torques;
* the plant's divergence check of the next state (``|x_next| <= Simulator.bounds``; 0 for
  NaN, then the simulator names the state) and the end-effector position error
  ``|p_e - p_e,ref|`` of the state against the reference (logged at the file's rate).

The period's result is taken from that call when every thrust is inside its bounds, which is
then the exact QP optimum (all multipliers zero).  Otherwise (``inside`` is 0) the loop keeps
the law's outputs, allocates through the exact QP (:meth:`Allocator.allocate
<uvms_opt.control.allocation.Allocator.allocate>`) and steps the plant by its own function:
exactly what the unfused path does.  The law reads the plant's state buffer and the
controller's integrator buffer in place (:meth:`~uvms_opt.dynamics.codegen.FastFunction.bind_input`),
so both paths share one state.  The fused step needs the compiled allocator shortcut (every
thruster working): after a thruster failure the loop runs unfused.
"""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import CASADI as B
from uvms_opt.dynamics.codegen import FastFunction, compile_functions

# outputs of the fused function, in order
OUTPUTS = ("tau", "error", "error_rate", "integral_next", "thrust", "joint_torque", "wrench", "residual",
           "inside", "joint_clipped", "x_next", "in_range", "eta", "end_effector_error")


def build_fused_step(controller, allocator, simulator) -> ca.Function:
    """The fused period as one SX function (see the module docstring).

    Inputs: ``x`` (the plant state), then the law's inputs after ``zeta``
    (``p_d, v_d, a_d`` (6 + N) the reference ``[eta; q]`` and its rates, ``integral`` (nv),
    ``kp, kd, ki``, the controller's current, and ``damping`` for "fbl_task"), then the plant's
    ``current`` (3, NED m/s at this period), ``sigma_c`` (6), ``lift`` (N) and ``h`` (the
    period, s).  Outputs: :data:`OUTPUTS`.
    """
    law, plant = controller.function, simulator.function
    model = controller.model
    n, nv = model.n_joints, model.nv
    x = ca.SX.sym("x", plant.size1_in(0))
    eta = ca.vertcat(x[0:3], sp.quaternion_to_euler(B, x[3:7]))
    q, zeta = x[7:7 + n], x[7 + n:7 + n + nv]
    law_in = [ca.SX.sym(law.name_in(i), law.sparsity_in(i)) for i in range(3, law.n_in())]
    tau, e, edot = law(q, eta, zeta, *law_in)
    integral, pd = law_in[3], law_in[0]
    plant_in = [ca.SX.sym(plant.name_in(i), plant.sparsity_in(i)) for i in range(2, plant.n_in())]
    h = plant_in[-1]
    thrust, joint, wrench, residual, inside, clipped = allocator.shortcut_expressions(tau[0:6], tau[6:])
    x_next, _ = plant(x, ca.vertcat(wrench, joint), *plant_in)
    pe, _ = model.end_effector_pose(q, eta)
    pe_d, _ = model.end_effector_pose(pd[6:], pd[0:6])
    ee = ca.norm_2(pe - pe_d)
    in_range = 1
    for i, b in enumerate(simulator.bounds):
        if np.isfinite(b):
            in_range = in_range * (ca.fabs(x_next[i]) <= b)
    outs = [tau, e, edot, integral + h * e, thrust, joint, wrench, residual, inside, clipped, x_next, in_range, eta,
            ee]
    return ca.Function(f"fused_{law.name()}_{plant.name()}", [x, *law_in, *plant_in], outs,
                       ["x", *(law.name_in(i) for i in range(3, law.n_in())),
                        *(f"plant_{name}" for name in plant.name_in()[2:])], list(OUTPUTS))


class FusedAllocation:
    """The fused call's allocation, read like an :class:`~uvms_opt.control.allocation.Allocation`
    (views into its output buffers, valid until the next call)."""

    __slots__ = ("thrust", "joint_torque", "wrench", "residual", "saturated")

    def __init__(self, thrust, joint_torque, wrench, residual):
        self.thrust, self.joint_torque, self.wrench, self.residual = thrust, joint_torque, wrench, residual
        self.saturated = False


class FusedFBLStep:
    """One compiled call per control period for a feedback-linearisation loop.

    Parameters
    ----------
    controller : FeedbackLinearization
        Its integrator buffer is read and written in place.
    allocator : Allocator
        Must have its compiled shortcut (``allocator.has_shortcut``).
    simulator : Simulator
        Its state buffer is read in place; the loop advances it with :meth:`Simulator.advance`.

    Attributes
    ----------
    compiled : bool
        Whether the C code compiled (else the interpreted function runs, slowly).
    out : dict of str to ndarray
        The output buffers by name (:data:`OUTPUTS`), overwritten by each :meth:`evaluate`.
    allocated : FusedAllocation
        ``thrust``, ``joint_torque``, ``wrench``, ``residual``, ``saturated`` of the last call.
    allocator : Allocator
        The exact QP, for the periods whose allocation saturates.
    """

    def __init__(self, controller, allocator, simulator):
        if not allocator.has_shortcut:
            raise ValueError("the fused step needs the allocator's compiled shortcut (every thruster working)")
        fn = build_fused_step(controller, allocator, simulator)
        fns, self.compiled, _ = compile_functions([fn], fn.name())
        f = self._f = FastFunction(fns[fn.name()])
        f.bind_input(0, simulator.x)
        f.bind_input(4, controller.integral)
        for buf, value in zip(f.inputs[5:], controller.parameters):
            buf[...] = value
        k = 5 + len(controller.parameters)
        self._current = f.inputs[k]
        sigma_c, lift, h = f.inputs[k + 1:k + 4]
        sigma_c[:], lift[:], h[...] = simulator.sigma_c, simulator.lift, simulator.dt
        self._bound: tuple | None = None  # the reference's own buffers, once read in place
        self._last: tuple | None = None
        self.allocator = allocator
        self._sim = simulator
        self._integral = controller.integral
        self.out = dict(zip(OUTPUTS, f.outputs))
        o = self.out
        self.tau, self.error, self.x_next, self.eta = o["tau"], o["error"], o["x_next"], o["eta"]
        x, n, nv = simulator.x, controller.model.n_joints, controller.model.nv
        # views of the plant's state at the period's start (its buffer, advanced in place)
        self.q, self.nu, self.qdot, self.quat = x[7:7 + n], x[7 + n:13 + n], x[13 + n:7 + n + nv], x[3:7]
        self._inside, self._clipped, self._in_range = o["inside"], o["joint_clipped"], o["in_range"]
        self._integral_next = o["integral_next"]
        self.allocated = FusedAllocation(o["thrust"], o["joint_torque"], o["wrench"], o["residual"])
        self.time_s = 0.0

    def evaluate(self, packed) -> bool:
        """Evaluate the period at the plant's time on its state and the reference
        ``packed`` (``Reference.stacked()``: ``[eta; q]``, its rate, its acceleration);
        update the integrator.  Returns True when the allocation is unsaturated (every thrust
        strictly inside its bounds): then ``out["x_next"]`` is the plant's next state and
        :attr:`allocated` the allocation.  ``time_s``: the wall time of the call."""
        t0 = time.perf_counter()
        if packed is not self._bound:
            self._take(packed)
        sim = self._sim
        self._current[:] = sim.current(sim.t)  # as Simulator.step: the plant's own clock
        self._f.eval()
        self._integral[:] = self._integral_next
        self.time_s = time.perf_counter() - t0
        if self._inside[0] > 0.5:
            self.allocated.saturated = bool(self._clipped[0] > 0.5)
            return True
        return False

    def _take(self, packed: tuple[np.ndarray, ...]) -> None:
        """Copy the reference into the call's inputs; a reference that returns the same
        buffers twice (an online filter updating them in place, as WaypointReference) is
        read in place from then on."""
        if self._bound is not None:  # it returned other arrays after all: back to private copies
            for i, a in enumerate(self._bound):
                self._f.bind_input(1 + i, np.array(a, dtype=float))
            self._bound = None
        same = self._last is not None and packed is self._last
        if same and all(a.dtype == np.float64 and a.flags.c_contiguous for a in packed):
            for i, a in enumerate(packed):
                self._f.bind_input(1 + i, a)
            self._bound = packed
            return
        self._last = packed
        for buf, a in zip(self._f.inputs[1:4], packed):
            buf[:] = a

    def advance(self) -> None:
        """Advance the plant to the last call's ``x_next`` (its divergence check done in C)."""
        self._sim.advance(self.x_next, self._in_range[0] > 0.5)

    @property
    def in_range(self) -> bool:
        """Whether the last call's ``x_next`` passed the plant's divergence check."""
        return bool(self._in_range[0] > 0.5)

    def command_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the last call's ``tau``, ``error`` and ``error_rate`` (nv each)."""
        o = self.out
        return o["tau"].copy(), o["error"].copy(), o["error_rate"].copy()


__all__ = ["FusedFBLStep", "FusedAllocation", "build_fused_step", "OUTPUTS"]
