"""The MPC's per-solve records (:class:`MPCStats`)."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class MPCStats:
    """Per-solve records (one entry per OCP solve): ``solve_time_s`` wall time (s),
    ``iterations`` (SQP or NLP), ``failed`` (the shifted previous solution was applied),
    ``cost`` at the last linearisation, ``softened`` (a QP of the solve was the softened one
    of :mod:`uvms_opt.control.mpc.state_qp`) and ``slack`` (its largest slack, in the state row's
    units: rad, rad/s, m, or relative to a nonlinear row's bound; 0 if none), ``step_size`` (of
    the last SQP iteration, from :func:`uvms_opt.control.mpc.acceptance.accept_step`).  Summarised by
    :func:`uvms_opt.sim.metrics.solver_summary`."""

    solve_time_s: list = field(default_factory=list)
    iterations: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    cost: list = field(default_factory=list)
    softened: list = field(default_factory=list)
    slack: list = field(default_factory=list)
    step_size: list = field(default_factory=list)
