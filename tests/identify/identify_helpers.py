"""Simulated identification data: a plant whose vehicle differs from the problem file's
(added mass +30 %, linear and quadratic damping -25 %, the CG 1 cm forward, 5 mm to port and
5 mm down, the upper arm's cross-flow C_D 1.5 instead of Table 1's 1.0), closed-loop runs of
it at a 200 Hz control rate logged at 100 Hz, and sensor noise added to the read logs."""
from __future__ import annotations

import dataclasses as dc

import numpy as np

import uvms_opt
from uvms_opt.config.problem import parse_problem_text
from uvms_opt.identify import parameters
from uvms_opt.identify.excite import excitation_text
from uvms_opt.jobs.overrides import with_settings
from uvms_opt.sim.closed_loop import simulate

#: the scenario of every run: no model error of the scenario's own, no disturbance, still water
RUN_SETTINGS = {"scenario.control_rate": 200.0, "scenario.log_rate": 100.0, "scenario.added_mass_error": 0.0,
                "scenario.damping_error": 0.0, "scenario.vortex_shedding": False, "scenario.current_variation": 0.0,
                "scenario.sigma_c": [0.0] * 6, "scenario.current": [0.0, 0.0, 0.0]}
ADDED_MASS, DAMPING = 1.3, 0.75
CG = [0.01, -0.005, 0.005]  #: m, body FRD
#: the link whose cross-flow drag coefficient the plant changes, and its C_D (the file's: Table 1, 1.0)
LINK, LINK_CD = "upper_arm", 1.5
#: sensor noise (1 sigma, white, per sample): position m, angles rad, nu (m/s, rad/s), q rad, qdot rad/s
NOISE = {"position": 0.0025, "angle": 0.001, "linear": 0.005, "angular": 0.0025, "q": 5e-4, "qdot": 0.0025}


def nominal(duration: float | None = None):
    """The default problem with :data:`RUN_SETTINGS` (the problem file identification starts from)."""
    changes = dict(RUN_SETTINGS)
    if duration is not None:
        changes["scenario.duration"] = duration
    return with_settings(uvms_opt.load_problem(), changes, "identification test")


def plant(problem):
    """``problem`` with the plant's vehicle and upper-arm drag (see the module docstring)."""
    v = problem.vehicle
    p = with_settings(problem, {
        "vehicle.added_mass": [float(x) for x in ADDED_MASS * np.diag(v.added_mass)],
        "vehicle.linear_damping": [float(x) for x in DAMPING * np.diag(v.linear_damping)],
        "vehicle.quadratic_damping": [float(x) for x in DAMPING * v.quadratic_damping],
        "vehicle.center_of_gravity": CG}, "identification test plant")
    return parameters.problem_with(p, parameters.select(p, f"link_drag.{LINK}"), [LINK_CD])


def excitation(problem):
    """``problem`` with the scenario of ``uvms-opt excite``."""
    return parse_problem_text(excitation_text(problem), file=problem.path)


def surge_only(problem, distance: float = 1.5, duration: float = 14.0):
    """``problem`` whose scenario moves the vehicle ``distance`` m forward and back (pure surge)."""
    sc = problem.scenario
    eta0, q0 = [float(x) for x in sc.initial_eta], [float(x) for x in sc.initial_q]
    fwd = list(eta0)
    fwd[0] += distance
    text = problem.text.split("[[scenario.waypoints]]")[0]
    text += "".join(f"\n[[scenario.waypoints]]\neta = {e}\nq = {q0}\nhold = 1.0\n" for e in (fwd, eta0))
    p = parse_problem_text(text, file=problem.path)
    return with_settings(p, {"scenario.duration": duration}, "pure surge")


def run(problem, path) -> str:
    """Simulate ``problem``'s scenario into ``path`` (the run's plant is the problem's vehicle)."""
    summary = simulate(problem, out=path)
    assert summary["status"] == "finished"
    return str(path)


def noisy(logs, seed: int, scale: float = 1.0):
    """``logs`` with the white sensor noise :data:`NOISE` (times ``scale``) added."""
    rng = np.random.default_rng(seed)
    n = len(logs.joints.t)
    sd = np.r_[[NOISE["position"]] * 3, [NOISE["angle"]] * 3] * scale
    eta = logs.pose.eta + rng.standard_normal((n, 6)) * sd
    nu = logs.nu + rng.standard_normal((n, 6)) * np.r_[[NOISE["linear"]] * 3, [NOISE["angular"]] * 3] * scale
    q = logs.joints.q + rng.standard_normal(logs.joints.q.shape) * NOISE["q"] * scale
    qdot = logs.qdot + rng.standard_normal(logs.qdot.shape) * NOISE["qdot"] * scale
    return dc.replace(logs, nu=nu, qdot=qdot, pose=dc.replace(logs.pose, eta=eta),
                      joints=dc.replace(logs.joints, q=q))
