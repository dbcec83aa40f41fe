"""State constraints shared by the planner and the MPC.

The physical state is ``x = [eta (6, NED m / zyx rad); q (N, rad); nu (6, body FRD); qdot (N,
rad/s)]`` (``12 + 2 N``).  Two kinds of rows constrain it at every knot after the start:

* :class:`BoxBounds`: ``lower <= x[index] <= upper`` row by row (acados' ``idxbx``, ``lbx``,
  ``ubx``), each row labelled: joint positions and velocities, and with a ``[plan]`` its depth
  range and roll/pitch limits (:func:`state_box`);
* nonlinear labelled rows: manipulability and keep-out spheres and boxes
  (:meth:`PathConstraints.nonlinear`).

A labelled row is a :class:`Constraint` ``(label, expr, lower, upper)``: the planner imposes
each as a constraint group (:class:`ConstraintGroups`) and names it in its violation report;
the MPC stacks them into its QP (box rows exactly, nonlinear rows linearised at each iterate).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import CASADI

__all__ = ["Constraint", "BoxBounds", "state_box", "ball", "PathConstraints", "ConstraintGroups"]


class Constraint(NamedTuple):
    """``lower <= expr <= upper`` (element-wise; bounds scalar or of ``expr``'s size)."""

    label: str
    expr: Any
    lower: Any
    upper: Any


@dataclass(frozen=True)
class BoxBounds:
    """``lower[i] <= x[index[i]] <= upper[i]`` for every row ``i``, with ``labels[i]`` its group
    (consecutive rows of one label form one group, e.g. "joint position")."""

    index: np.ndarray  #: (m,) int, state components
    lower: np.ndarray  #: (m,) in the components' units (m, rad, rad/s)
    upper: np.ndarray  #: (m,)
    labels: tuple[str, ...]  #: (m,)

    @classmethod
    def empty(cls) -> BoxBounds:
        return cls(np.zeros(0, dtype=int), np.zeros(0), np.zeros(0), ())

    @classmethod
    def from_groups(cls, groups) -> BoxBounds:
        """From ``[(label, indices, lower, upper)]`` (bounds scalar or per index)."""
        idx, lo, hi, labels = [], [], [], []
        for label, index, a, b in groups:
            index = np.atleast_1d(np.asarray(index, dtype=int))
            idx.append(index)
            lo.append(np.broadcast_to(np.asarray(a, float), index.shape))
            hi.append(np.broadcast_to(np.asarray(b, float), index.shape))
            labels += [label] * len(index)
        if not idx:
            return cls.empty()
        return cls(np.concatenate(idx), np.concatenate(lo), np.concatenate(hi), tuple(labels))

    def __len__(self) -> int:
        return len(self.index)

    def groups(self) -> list[tuple[str, np.ndarray]]:
        """``[(label, rows)]``: the row positions of each run of one label, in order."""
        out: list[tuple[str, np.ndarray]] = []
        start = 0
        for i in range(1, len(self) + 1):
            if i == len(self) or self.labels[i] != self.labels[start]:
                out.append((self.labels[start], np.arange(start, i)))
                start = i
        return out

    def rows(self, x) -> list[Constraint]:
        """One :class:`Constraint` per group on the state ``x`` (SX or MX)."""
        return [Constraint(label, x[self.index[r].tolist()], self.lower[r], self.upper[r])
                for label, r in self.groups()]

    def clipped(self, big: float) -> BoxBounds:
        """The rows with at least one finite side, infinite sides replaced by ``-big`` / ``big``
        (for QP solvers that take no infinite bound)."""
        keep = np.isfinite(self.lower) | np.isfinite(self.upper)
        return BoxBounds(self.index[keep], np.clip(self.lower[keep], -big, big), np.clip(self.upper[keep], -big, big),
                         tuple(lb for lb, k in zip(self.labels, keep) if k))


def state_box(links, settings=None) -> BoxBounds:
    """The box rows on ``x = [eta; q; nu; qdot]``: joint positions ``[lower, upper]`` (rad) and
    velocities ``+-max_velocity`` (rad/s) of the manipulator ``links``; with plan settings
    (:class:`~uvms_opt.config.plan.PlanSettings`) also the depth ``z`` range (NED, m) and
    ``|phi|, |theta| <= roll_pitch_limit`` (rad)."""
    n = len(links)
    qd_max = np.array([lk.joint.max_velocity for lk in links])
    groups: list[tuple[str, Any, Any, Any]] = [("joint position", np.arange(6, 6 + n), [lk.joint.lower for lk in links],
               [lk.joint.upper for lk in links]),
              ("joint velocity", np.arange(12 + n, 12 + 2 * n), -qd_max, qd_max)]
    if settings is not None:
        rp = settings.roll_pitch_limit
        groups += [("depth", [2], settings.depth[0], settings.depth[1]),
                   ("roll and pitch", [3, 4], -rp, rp)]
    return BoxBounds.from_groups(groups)


def ball(p, center, radius) -> tuple[Any, Any, float]:
    """``(expr, lower, upper)``: ``|p - center| <= radius`` (m; a number or an NLP parameter) written smoothly as
    ``(|p - c|^2 - r^2) / (2 r) <= 0``, which is ``|p - c| - r`` to first order at the boundary:
    a violation in metres (the plain squared distance would turn the solver's 1e-8 into 1e-6 m)."""
    return (ca.sumsqr(p - ca.DM(center)) - radius**2) / (2 * radius), -radius / 2, 0.0


class PathConstraints:
    """The bounds at every knot after the start on the physical state ``x = [eta; q; nu; qdot]``.

    ``box`` (:func:`state_box`): joint positions and velocities and, with ``settings``, depth,
    roll and pitch.  With ``settings`` (:class:`~uvms_opt.config.plan.PlanSettings`) also the
    nonlinear rows (:meth:`nonlinear`): manipulability ``det(J_g^T J_g) >= mu^2`` (the arm's
    geometric Jacobian relative to the vehicle; N <= 6) and keep-out spheres and boxes (the
    vehicle origin with ``vehicle_radius``, each link cylinder's ends and centre with its
    radius).

    Parameters
    ----------
    problem : Problem
        Its manipulator's links (joint limits, cylinders).
    model : UVMSModel
        Link poses and Jacobians (SX).
    settings : PlanSettings, optional
    """

    def __init__(self, problem, model, settings=None):
        self.problem, self.model, self.s = problem, model, settings
        n = self.n = model.n_joints
        self.box = state_box(problem.manipulator.links, settings)
        x = ca.SX.sym("x", 12 + 2 * n)
        # J_2 of Eq. (16) at eta = 0 is the body-frame geometric Jacobian J_g of the arm
        Jg = model.jacobians(x[6:6 + n], np.zeros(6))[2]
        self.manip = ca.Function("manipulability", [x], [ca.det(Jg.T @ Jg)])
        pts = [x[0:3]]
        radii = [0.0 if settings is None else settings.vehicle_radius]
        R = sp.rpy_matrix(CASADI, x[3], x[4], x[5])
        poses = model.link_poses(x[6:6 + n])[1:]
        for (Rl, pl), lk in zip(poses, problem.manipulator.links):
            c = lk.cylinder
            for off in (-0.5, 0.0, 0.5):
                pts.append(x[0:3] + R @ (pl + Rl @ ca.DM(c.center + off * c.length * c.axis)))
                radii.append(c.radius)
        #: (3, 1 + 3 N) NED m: the vehicle origin and each link cylinder's ends and centre
        self.points = ca.Function("points", [x], [ca.horzcat(*pts)])
        self.point_radii = np.array(radii)

    def __call__(self, x, nonlinear_only: bool = False) -> list[Constraint]:
        """The box rows (unless ``nonlinear_only``) and then the nonlinear rows on ``x``."""
        return ([] if nonlinear_only else self.box.rows(x)) + self.nonlinear(x)

    def nonlinear(self, x) -> list[Constraint]:
        """Manipulability and keep-out rows on ``x`` (SX or MX); none without plan settings."""
        s, out = self.s, list[Constraint]()
        if s is None:
            return out
        if s.manipulability_min > 0 and self.n <= 6:
            out.append(Constraint("manipulability", self.manip(x), s.manipulability_min**2, np.inf))
        for j, ko in enumerate(s.keep_out):
            d = self.points(x) - ca.DM(ko.center)
            out.append(Constraint(f"keep-out {j}", ca.sum1(d * d).T, (ko.radius + self.point_radii) ** 2, np.inf))
        for j, bx in enumerate(s.keep_out_box):
            out.append(Constraint(f"keep-out box {j}", self.box_measure(x, bx), 1.0, np.inf))
        return out

    def box_measure(self, x, box):
        """Per point (vehicle, link cylinder points): ``(sum_i ((p_i - c_i) / a_i)^8)^(1/8)`` with
        ``a_i = 3^(1/8) (h_i + r)``, ``r`` the point's radius.  The superellipsoid
        ``measure <= 1`` contains the box grown by ``r`` on every side (its corners lie on the
        boundary), so ``measure >= 1`` keeps each point's sphere out of the box; smooth, unlike
        the box's own distance, and at most 15 % conservative (at the face centres)."""
        d = self.points(x) - ca.DM(box.center)
        k = 3.0 ** 0.125
        a = k * (np.asarray(box.half_size)[:, None] + self.point_radii[None, :])
        # the 8-norm itself (homogeneous of degree 1: far better scaled for the solvers than
        # its 8th power: 53 against 412 ipopt iterations on the test plan)
        return (ca.sum1((d / ca.DM(a)) ** 8) ** 0.125).T


class ConstraintGroups:
    """Labelled constraint groups of one :class:`casadi.Opti` NLP: added with :meth:`add`,
    reported by :meth:`violations` (the planner's violation report)."""

    def __init__(self, opti: ca.Opti):
        self.opti = opti
        self.groups: list[tuple[str, ca.MX, Any, Any]] = []

    def add(self, name: str, expr, lo, hi):
        """``lo <= expr <= hi`` (``==`` if equal; bounds scalar or of ``expr``'s size, numbers
        or expressions of the NLP's parameters)."""
        if isinstance(lo, ca.MX) or isinstance(hi, ca.MX):  # parametric bounds
            self.opti.subject_to(self.opti.bounded(lo, expr, hi))
            self.groups.append((name, expr, lo, hi))
            return
        size = (expr.numel(),)
        lo = np.broadcast_to(np.asarray(lo, float), size) if np.ndim(lo) == 0 else np.asarray(lo, float)
        hi = np.broadcast_to(np.asarray(hi, float), size) if np.ndim(hi) == 0 else np.asarray(hi, float)
        if np.array_equal(lo, hi):
            self.opti.subject_to(expr == lo)
        else:
            self.opti.subject_to(self.opti.bounded(lo, expr, hi))
        self.groups.append((name, expr, lo, hi))

    def violations(self, val) -> list[tuple[str, float]]:
        """``[(name, largest violation)]`` at the solution ``val``, largest first."""
        out = []
        for name, expr, lo, hi in self.groups:
            v = np.array(val(expr)).reshape(-1)
            if isinstance(lo, ca.MX):
                lo = np.array(val(lo)).reshape(-1)
            if isinstance(hi, ca.MX):
                hi = np.array(val(hi)).reshape(-1)
            out.append((name, float(max(0.0, np.max(lo - v), np.max(v - hi)))))
        out.sort(key=lambda a: -a[1])
        return out
