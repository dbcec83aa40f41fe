"""``uvms-opt bench --plan``: the planner's figures, with references measured in the same run.

Per solver, number of knots and formulation (:func:`plan_benchmarks`): setup, cold, warm and
re-plan solves of the default plan; fatrop's own linear algebra on a synthetic OCP of the
same stage size (:func:`fatrop_reference`); and, with the optional ``bench`` extra, the dry
default plan by Crocoddyl's BoxFDDP beside uvms_opt's (:mod:`uvms_opt.jobs.bench_crocoddyl`),
as ratios.  Every figure is the median over repeats.
"""
from __future__ import annotations

import time

import numpy as np

from uvms_opt.jobs.bench_crocoddyl import GOAL_WEIGHT, REPLAN_OFFSET, crocoddyl_reference
from uvms_opt.jobs.bench_robust import format_robustness, robustness_benchmarks

__all__ = ["plan_benchmarks", "fatrop_reference", "format_plan_benchmarks", "format_crocoddyl_reference"]


def _cases(knots, solvers, formulations, default_solver):
    """``(key, solver, knots, formulation)``: every solver and number of knots in the body
    form (keys ``"<solver>_N<knots>"``), the other formulations with the default solver at the
    first number of knots (``"<solver>_N<knots>_<formulation>"``)."""
    out = [(f"{solver}_N{n}", solver, n, "body") for n in knots for solver in solvers]
    out += [(f"{default_solver}_N{knots[0]}_{f}", default_solver, knots[0], f) for f in formulations if f != "body"]
    return out


def plan_benchmarks(problem, knots=(50, 100), solvers=("fatrop", "ipopt", "fatrop+ipopt"),
                    formulations=("body", "earth_fixed"), repeats: int = 3, crocoddyl: bool = True,
                    robustness: bool = True, progress=None) -> dict:
    """Per solver and number of knots (body formulation), and per further formulation with
    the problem's solver: setup (NLP construction, compiling or loading the per-knot
    derivatives, the solver's first build), the cold solve (from the Ruckig guess, solver
    built), the warm re-solve of the same problem (previous primal and dual, small barrier
    parameter) and the warm re-plan from a start moved by 2 cm and 0.01 rad (the vehicle has
    drifted).  Medians of ``repeats`` solves each.  With ``crocoddyl``, key ``"crocoddyl"``:
    :func:`~uvms_opt.jobs.bench_crocoddyl.crocoddyl_reference`; with ``robustness``, key
    ``"robustness"``: :func:`~uvms_opt.jobs.bench_robust.robustness_benchmarks`.  Slow: minutes."""
    from dataclasses import replace

    from uvms_opt.planning.plan import PlanFailed
    from uvms_opt.planning.planner import Planner

    say = progress or (lambda s: None)
    s = problem.plan
    out = {}
    for key, solver, n, formulation in _cases(knots, solvers, formulations, s.solver):
        say(f"plan, {solver}, N = {n}, {formulation}")
        t0 = time.perf_counter()
        row = {"formulation": formulation}
        try:
            pl = Planner(problem, settings=replace(s, formulation=formulation), solver=solver, knots=n)
            first = pl.solve()  # builds the solver
            row["first_solve_s"] = time.perf_counter() - t0
            pl.solve(warm_start=first)  # builds the warm solver
            moved = np.r_[s.start_eta + REPLAN_OFFSET, s.start_q, np.zeros(pl.nv)]
            cold = [pl.solve() for _ in range(repeats)]
            warm = [pl.solve(warm_start=cold[-1]) for _ in range(repeats)]
            replan = [pl.solve(warm_start=cold[-1], start_state=moved) for _ in range(repeats)]

            def med(plans, stat):
                return float(np.median([p.stats[stat] for p in plans]))

            row.update(cold_s=med(cold, "solve_time_s"), cold_iterations=int(med(cold, "iterations")),
                       warm_s=med(warm, "solve_time_s"), warm_iterations=int(med(warm, "iterations")),
                       replan_s=med(replan, "solve_time_s"), replan_iterations=int(med(replan, "iterations")),
                       objective=cold[-1].stats["objective"], compiled=pl.compiled, converged=True,
                       warm_solver=warm[-1].stats["solver"])
            if "phases" in cold[-1].stats:
                row["cold_phases"] = cold[-1].stats["phases"]
            last = pl.solve()  # once more cold, for the share of the function evaluations
            st = pl.last_stats
            evals = sum(v for k, v in st.items() if k.startswith("t_wall_nlp"))
            row["cold_ms_per_iteration"] = 1e3 * last.stats["solve_time_s"] / last.stats["iterations"]
            row["cold_eval_ms_per_iteration"] = 1e3 * evals / last.stats["iterations"]
            nw = pl.transcription.nw  # collocation: the states at the collocation points
            if solver == "fatrop" and nw:
                row["fatrop_reference_ms_per_iteration"] = fatrop_reference(pl.nx, pl.nu + nw, nw, n)
        except PlanFailed as e:
            row.update(converged=False, status=e.plan.stats["status"], first_solve_s=time.perf_counter() - t0)
        out[key] = row
    if crocoddyl:
        out["crocoddyl"] = crocoddyl_reference(problem, repeats=repeats, progress=say)
    if robustness:
        out["robustness"] = robustness_benchmarks(problem, progress=say)
    return out


def fatrop_reference(nx: int, nw: int, neq: int, knots: int, repeats: int = 3) -> float:
    """ms per iteration of fatrop itself (function evaluations excluded) on a synthetic OCP
    with the planner's stage dimensions: ``nx`` states, ``nw`` stage variables (controls and
    collocation states), ``neq`` stage equalities, box bounds on the controls, ``knots``
    stages; mildly nonlinear dynamics, quadratic cost.  The reference for the planner's own
    time per iteration (median of ``repeats`` solves)."""
    import casadi as ca

    rng = np.random.default_rng(0)
    A = np.eye(nx) + 0.05 * rng.standard_normal((nx, nx))
    Bu = 0.1 * rng.standard_normal((nx, nw))
    C = np.hstack([0.1 * rng.standard_normal((neq, nx)), rng.standard_normal((neq, nw))])
    opti = ca.Opti()
    X, J = [opti.variable(nx)], ca.MX(0)
    for k in range(knots):
        U = opti.variable(nw)
        X.append(opti.variable(nx))
        opti.subject_to(X[k + 1] == A @ X[k] + Bu @ U + 0.01 * ca.sin(X[k]))
        if k == 0:
            opti.subject_to(X[0] == np.ones(nx))
        if neq:
            opti.subject_to(C @ ca.vertcat(X[k], U) + 0.01 * ca.sumsqr(U) == 0)
        opti.subject_to(opti.bounded(-5, U, 5))
        J += ca.sumsqr(U) + ca.sumsqr(X[k])
    opti.minimize(J)
    opti.solver("fatrop", {"expand": True, "structure_detection": "auto", "print_time": False,
                           "fatrop": {"print_level": 0, "tol": 1e-8}})
    times = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        opti.solve_limited()
        wall = time.perf_counter() - t0
        st = opti.stats()
        evals = sum(v for key, v in st.items() if key.startswith("t_wall_nlp"))
        times.append(1e3 * (wall - evals) / max(st["iter_count"], 1))
    return float(np.median(times[1:]))


def format_plan_benchmarks(r: dict) -> str:
    lines = ["planning (default plan), medians: first = setup and first solve; cold = solver built, Ruckig "
             "guess; warm = same problem from the previous primal and dual; re-plan = warm from a start moved "
             "2 cm / 0.01 rad"]
    w = max([18] + [len(k) for k in r])  # the label column
    for k, v in r.items():
        if k in ("crocoddyl", "robustness"):
            continue
        if v.get("converged"):
            lines.append(f"  {k:<{w}} first {v['first_solve_s']:6.1f} s, cold {v['cold_s']:6.3f} s "
                         f"({v['cold_iterations']} it), "
                         f"warm ({v['warm_solver']}) {v['warm_s']:6.3f} s ({v['warm_iterations']} it), "
                         f"re-plan {v['replan_s']:6.3f} s ({v['replan_iterations']} it), "
                         f"objective {v['objective']:.6g}")
            if "cold_phases" in v:
                lines.append(f"  {'':<{w}} cold phases: " + ", ".join(
                    f"{p['solver']} {p['iterations']} it {p['solve_time_s']:.3f} s" for p in v["cold_phases"]))
            else:  # (the evaluation share of a two-phase solve would be its last phase's only)
                lines.append(f"  {'':<{w}} cold: {v['cold_ms_per_iteration']:.1f} ms per iteration, of which "
                             f"{v['cold_eval_ms_per_iteration']:.1f} ms function evaluations"
                             + (f"; fatrop alone on a synthetic OCP of the same stage size: "
                                f"{v['fatrop_reference_ms_per_iteration']:.1f} ms per iteration"
                                if "fatrop_reference_ms_per_iteration" in v else ""))
        else:
            lines.append(f"  {k:<{w}} did not converge ({v['status']}) after {v['first_solve_s']:.1f} s")
    if "crocoddyl" in r:
        lines.append(format_crocoddyl_reference(r["crocoddyl"]))
    if "robustness" in r:
        lines.append(format_robustness(r["robustness"]))
    return "\n".join(lines)


def format_crocoddyl_reference(c: dict) -> str:
    """The lines of :func:`~uvms_opt.jobs.bench_crocoddyl.crocoddyl_reference`."""
    if "skipped" in c:
        return f"  dry default plan vs Crocoddyl: skipped ({c['skipped']})"
    lines = [f"  dry default plan (N = {c['knots']}, {c['horizon_s']:g} s) against Crocoddyl BoxFDDP with RK4 "
             f"(goal as penalties {GOAL_WEIGHT:g}, no state bounds): time ratio uvms_opt / Crocoddyl cold "
             f"{c['ratio']['cold']:.2f}, warm {c['ratio']['warm']:.2f}, re-plan {c['ratio']['replan']:.2f}"]
    for name in ("uvms_opt", "crocoddyl"):
        v = c[name]
        lines.append(f"  {name:<10} cold {v['cold_s']:6.3f} s ({v['cold_iterations']} it), warm {v['warm_s']:6.3f} s "
                     f"({v['warm_iterations']} it), re-plan {v['replan_s']:6.3f} s ({v['replan_iterations']} it); "
                     f"goal errors: vehicle {v['goal_vehicle_error']:.1e}, end effector "
                     f"{v['goal_end_effector_error_m']:.1e} m, final speed {v['final_speed']:.1e}; one interval "
                     f"against a fine integration {v['interval_error_m']:.1e} m / {v['interval_error_rad']:.1e} rad")
    return "\n".join(lines)
