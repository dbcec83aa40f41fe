"""Feedback linearisation, Section 3 of the paper, as ``controller.step(t, state, reference)``.

``FeedbackLinearization`` (type "fbl"): ``tau = M(q) [a_nu; v] + n(q, eta, zeta)`` with
``a_nu = J_R^-1 (a_eta - Jdot_R nu)`` (the paper's ``J_R^-1 eta`` read as ``nu``),
``a_eta = eta_ddot_d - K_pr e - K_dr e_dot - K_ir int e`` and
``v = q_ddot_d - K_pm q~ - K_dm q~_dot - K_im int q~``.  The paper's two laws evaluated
together (docs/model.md, "Feedback linearisation"): with the plant equal to the model and no
saturation every DOF obeys ``e''' + K_d e'' + K_p e' + K_i e = 0``.

Type "fbl_task": the same on ``xi = [eta; x_e]`` with the earth-fixed model of Eq. (19):
``zeta_dot_cmd = J^-1 (a_xi - Jdot zeta)``, ``tau = M zeta_dot_cmd + n``, where ``x_e`` are the
task rows of the end-effector pose (position NED; orientation error as the rotation vector of
``R_e R_d^T``).  ``J^-1`` is the damped least-squares inverse ``(J^T J + lam^2 I)^-1 J^T``
with ``lam = controller.task_damping`` (0 gives the exact law; a small value keeps joint
rates bounded when model errors drift the arm towards a task singularity).

The law is one compiled CasADi function per controller; ``M a + n`` is evaluated as one
inverse-dynamics pass (recursive Newton-Euler at the commanded acceleration ``a``: the same
force, in 40 % of the operations of forming ``M`` and ``n``).  The integrators are updated in
numpy (rectangle rule at the control period).
"""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from uvms_opt.control.types import Command, Reference
from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import CASADI as B
from uvms_opt.dynamics.codegen import FastFunction, compile_functions


class _LawSymbols:
    """The symbolic inputs shared by the control laws."""

    def __init__(self, model):
        n, nv = model.n_joints, model.nv
        S = ca.SX.sym
        self.q, self.eta, self.zeta = S("q", n), S("eta", 6), S("zeta", nv)
        # desired [eta; q] and its first and second derivatives
        self.pd, self.vd, self.ad = S("p_d", 6 + n), S("v_d", 6 + n), S("a_d", 6 + n)
        self.integ, self.kp, self.kd, self.ki = S("integral", nv), S("kp", nv), S("kd", nv), S("ki", nv)
        self.cur = S("current", 3)

    def inputs(self):
        return [self.q, self.eta, self.zeta, self.pd, self.vd, self.ad, self.integ, self.kp, self.kd, self.ki,
                self.cur]

    def unpack(self):
        pd, vd, ad = self.pd, self.vd, self.ad
        return (self.q, self.eta, self.zeta, pd[0:6], vd[0:6], ad[0:6], pd[6:], vd[6:], ad[6:], self.integ, self.kp,
                self.kd, self.ki, self.cur)


def build_joint_law(model) -> ca.Function:
    sym = _LawSymbols(model)
    q, eta, zeta, ed, edd, eddd, qd_, qdd_, qddd_, integ, kp, kd, ki, cur = sym.unpack()
    JRi, JRd_nu, eta_dot = sp.jr_inv_and_bias(B, eta, zeta[0:6])
    e = ca.vertcat(eta[0:3] - ed[0:3], sp.wrap_angle(B, eta[3:6] - ed[3:6]), q - qd_)
    edot = ca.vertcat(eta_dot - edd, zeta[6:] - qdd_)
    a = ca.vertcat(eddd, qddd_) - kp * e - kd * edot - ki * integ
    a_nu = JRi @ (a[0:6] - JRd_nu)
    tau = model.inverse_dynamics(q, eta, zeta, ca.vertcat(a_nu, a[6:]), cur)  # = M [a_nu; v] + n
    return ca.Function("fbl_joint_law", sym.inputs(),
                       [tau, e, edot])


def build_task_law(model) -> ca.Function:
    n, nv = model.n_joints, model.nv
    S = ca.SX.sym
    sym = _LawSymbols(model)
    q, eta, zeta, ed, edd, eddd, qd_, qdd_, qddd_, integ, kp, kd, ki, cur = sym.unpack()
    lam = S("damping")
    Sel = B.asmat(model.task_selection())
    # desired generalized motion from the reference
    JRi_d, JRd_nu_d, _ = sp.jr_inv_and_bias(B, ed, ca.DM.zeros(6))
    nu_d = JRi_d @ edd
    JRi_d, JRd_nu_d, _ = sp.jr_inv_and_bias(B, ed, nu_d)
    nud_d = JRi_d @ (eddd - JRd_nu_d)
    zeta_d, zetad_d = ca.vertcat(nu_d, qdd_), ca.vertcat(nud_d, qddd_)

    def full_j(q_, eta_, z_):
        JR, J1, J2, JRd, J1d, J2d = model.jacobians(q_, eta_, z_)
        Z = ca.DM.zeros(6, n)
        J = ca.vertcat(ca.horzcat(JR, Z), ca.horzcat(Sel @ J1, Sel @ J2))
        Jd = ca.vertcat(ca.horzcat(JRd, Z), ca.horzcat(Sel @ J1d, Sel @ J2d))
        return J, Jd

    J, Jd = full_j(q, eta, zeta)
    Jdes, Jdes_d = full_j(qd_, ed, zeta_d)
    pe, Re = model.end_effector_pose(q, eta)
    pe_d, Rd = model.end_effector_pose(qd_, ed)
    e_task = Sel @ ca.vertcat(pe - pe_d, sp.rotvec_error(B, Re, Rd))
    e = ca.vertcat(eta[0:3] - ed[0:3], sp.wrap_angle(B, eta[3:6] - ed[3:6]), e_task)
    xi_dot_d = Jdes @ zeta_d
    xi_ddot_d = Jdes @ zetad_d + Jdes_d @ zeta_d
    edot = J @ zeta - xi_dot_d
    a = xi_ddot_d - kp * e - kd * edot - ki * integ
    # damped least squares (J^T J + lam^2 I)^-1 J^T: the exact inverse for lam = 0
    zdot_cmd = ca.solve(J.T @ J + lam**2 * ca.DM.eye(nv), J.T @ (a - Jd @ zeta))
    tau = model.inverse_dynamics(q, eta, zeta, zdot_cmd, cur)  # = M zeta_dot_cmd + n
    return ca.Function("fbl_task_law", sym.inputs() + [lam],
                       [tau, e, edot])


class FeedbackLinearization:
    """The paper's controller (see the module docstring).

    Parameters
    ----------
    model : UVMSModel
        The controller's model (may differ from the plant's).
    settings : ControllerSettings
        Gains (``vehicle``, ``joints`` or ``task``) and ``type`` ("fbl" or "fbl_task").
    dt : float
        Control period (s), for the integrators.
    current : (3,) NED m/s
        The current the controller assumes (its model's estimate).
    """

    def __init__(self, model, settings, dt: float, current=None, compile: bool = True):
        self.model, self.dt = model, float(dt)
        self.kind = settings.type
        if self.kind == "fbl_task" and model.n_joints > 6:
            raise ValueError("controller.type: fbl_task needs at most 6 joints (no redundancy resolution yet)")
        second = settings.task if self.kind == "fbl_task" else settings.joints
        g1 = settings.vehicle
        self.kp = np.r_[g1.kp, second.kp]
        self.kd = np.r_[g1.kd, second.kd]
        self.ki = np.r_[g1.ki, second.ki]
        self.current = np.zeros(3) if current is None else np.asarray(current, float)
        law = build_task_law(model) if self.kind == "fbl_task" else build_joint_law(model)
        self.function = law  # the symbolic law (the fused loop step of uvms_opt.sim.fused inlines it)
        if compile:
            fns, _, _ = compile_functions([law], law.name())
            law = fns[law.name()]
        self._law = FastFunction(law)
        ins = self._law.inputs
        self.integral = ins[6]  # the integrator state lives in the law's input buffer
        ins[7][:], ins[8][:], ins[9][:], ins[10][:] = self.kp, self.kd, self.ki, self.current
        if self.kind == "fbl_task":
            ins[11][...] = settings.task_damping

    @property
    def parameters(self) -> list[np.ndarray]:
        """The law's constant inputs after the integral, in the order of :attr:`function`'s
        inputs: ``kp``, ``kd``, ``ki`` (nv each), the assumed current (3, NED m/s) and, for
        "fbl_task", the damping ``lam`` (1)."""
        return self._law.inputs[7:]

    def reset(self):
        self.integral[:] = 0.0

    def step(self, t: float, state, reference: Reference) -> Command:
        """The generalized force (nv) that makes the modelled plant follow ``reference``."""
        t0 = time.perf_counter()
        ins = self._law.inputs
        ins[0][:], ins[1][:], ins[2][:6] = state.q, state.eta, state.nu
        ins[2][6:] = state.qdot
        ins[3][:], ins[4][:], ins[5][:] = reference.stacked()
        self._law.eval()
        o = self._law.outputs
        tau, e, ed = o[0].copy(), o[1].copy(), o[2].copy()
        self.integral += self.dt * e
        return Command(tau, e, ed, time.perf_counter() - t0)
