"""Nonlinear MPC: real-time iterations of a Gauss-Newton SQP on the full model.

:mod:`~uvms_opt.control.mpc.controller` (the controller, its SQP and observer),
:mod:`~uvms_opt.control.mpc.stage` (the stage functions), :mod:`~uvms_opt.control.mpc.condensing`
(the condensed QP), :mod:`~uvms_opt.control.mpc.state_qp` (its state rows: screened, hard or
softened), :mod:`~uvms_opt.control.mpc.acceptance` (the line search and damping),
:mod:`~uvms_opt.control.mpc.nlp` (the same OCP for fatrop / ipopt).
"""
from uvms_opt.control.mpc.controller import MPCController, MPCStats

__all__ = ["MPCController", "MPCStats"]
