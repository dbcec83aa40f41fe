"""The robustness rows of ``uvms-opt bench --plan``: the default plan made hard four ways, each
solved cold from the planner's default guess.

The cases (:data:`CASES`, also the scenarios of ``tests/planning/test_robustness.py``): goal
tolerances of 1e-5 instead of the default 1e-2 m / rad and 5 mm; a keep-out box across the
whole straight path from start to goal; free final time; the energy objective.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from uvms_opt.config.plan import KeepOutBox

__all__ = ["BOX", "CASES", "case_settings", "robustness_benchmarks", "format_robustness"]

#: a box on the straight path of the default plan, from 0.7 m to 1.3 m of its 2 m (NED centre
#: and half sizes, m)
BOX = KeepOutBox(np.array([1.0, 0.0, 0.3]), np.array([0.3, 0.3, 0.3]))
#: case name -> what it changes in the default plan
CASES = {
    "tight_tolerances": "goal tolerances 1e-5 (vehicle pose, m and rad; end effector, m)",
    "box_across_path": "keep-out box across the whole straight path",
    "free_time": "free final time in [1, 20] s, time weight 0.05",
    "energy": "energy objective (exact |power|)",
}


def case_settings(settings, name: str):
    """The plan settings of robustness case ``name`` (a key of :data:`CASES`) made from the
    default plan's ``settings``."""
    if name == "tight_tolerances":
        return replace(settings, goal_eta_tolerance=np.full(6, 1e-5), goal_end_effector_tolerance=1e-5)
    if name == "box_across_path":
        return replace(settings, keep_out_box=(BOX,))
    if name == "free_time":
        return replace(settings, free_time=True, min_horizon=1.0, max_horizon=20.0,
                       weights={"effort": 1.0, "energy": 0.0, "time": 0.05})
    if name == "energy":
        return replace(settings, objective="energy", weights=None)
    raise KeyError(f"no robustness case {name!r}; cases: {', '.join(CASES)}")


def robustness_benchmarks(problem, progress=None) -> dict:
    """Per case of :data:`CASES`: one cold solve from the default guess after the solver is
    built (its iterations per phase, wall time, objective, whether each phase converged), and
    the default plan's cold iterations for the ratio."""
    from uvms_opt.planning.plan import PlanFailed
    from uvms_opt.planning.planner import Planner

    say = progress or (lambda s: None)
    out: dict = {}
    for name in ("default", *CASES):
        say(f"plan robustness, {name}")
        s = problem.plan if name == "default" else case_settings(problem.plan, name)
        pl = Planner(problem, settings=s)
        try:
            pl.solve()  # builds the solvers
            plan = pl.solve()
            ok, st = True, plan.stats
        except PlanFailed as e:
            ok, st = False, e.plan.stats
        out[name] = {"converged": ok, "iterations": int(st["iterations"]), "solve_time_s": float(st["solve_time_s"]),
                     "objective": float(st["objective"]), "status": st["status"],
                     "phases": [{k: p[k] for k in ("solver", "iterations", "converged")} for p in st.get("phases", [])]}
    return out


def format_robustness(r: dict) -> str:
    """The report lines of :func:`robustness_benchmarks`."""
    base = r["default"]["iterations"]
    lines = [f"  robustness, cold from the default guess (default plan: {base} it, "
             f"{r['default']['solve_time_s']:.2f} s):"]
    for name, what in CASES.items():
        v = r[name]
        phases = " + ".join(f"{p['solver']} {p['iterations']}{'' if p['converged'] else ' (failed)'}"
                            for p in v["phases"])
        state = "converged" if v["converged"] else f"did not converge ({v['status']})"
        lines.append(f"    {what}: {v['iterations']} it ({phases}; {v['iterations'] / base:.1f}x the default), "
                     f"{v['solve_time_s']:.2f} s, {state}, objective {v['objective']:.6g}")
    return "\n".join(lines)
