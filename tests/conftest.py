"""Shared fixtures: the shipped problems, random states, and problem variants."""
from __future__ import annotations

import copy
import os
import signal
import tomllib
from pathlib import Path

import numpy as np
import pytest

import uvms_opt
from uvms_opt.config.problem import parse_problem

PROBLEMS_DIR = Path(__file__).resolve().parent.parent / "problems"
SHIPPED = ["bluerov2_heavy_alpha5", "rov_6dof_arm", "single_cylinder"]
TEST_DATA = Path(__file__).resolve().parent / "data"
#: the shipped problems and a test problem of general joints (origin + axis: a skewed revolute,
#: a prismatic and a continuous joint, and a DH row): every model property runs on them all
MODEL_PROBLEMS = [*SHIPPED, "general_joints"]


def problem_path(name: str) -> Path:
    """The file of a shipped problem or of a test problem in ``tests/data``."""
    shipped = PROBLEMS_DIR / f"{name}.toml"
    return shipped if shipped.exists() else TEST_DATA / f"{name}.toml"


def load_test_problem(name: str) -> uvms_opt.Problem:
    """A shipped problem or a test problem of ``tests/data`` by name."""
    return uvms_opt.load_problem(problem_path(name))


def without_tables(text: str, *names: str) -> str:
    """A problem file's ``text`` without its top-level tables ``names`` (their comments too)."""
    from uvms_opt.robot.toml_text import split_tables

    pre, sections = split_tables(text)
    return pre + "\n" + "\n".join(t for name, t in sections if name not in names)


@pytest.fixture(autouse=True, scope="session")
def _quiet_progress():
    """Commands run off a terminal print a progress line every UVMS_OPT_PROGRESS_S seconds;
    tests that count the lines of stderr see only what they test (an hour apart: never), and
    tests/cli/test_settings_cli.py checks the progress lines with 0."""
    os.environ.setdefault("UVMS_OPT_PROGRESS_S", "3600")


@pytest.fixture(autouse=True, scope="session")
def _interrupts_delivered():
    """A test run started from a background job inherits SIGINT ignored (so would every
    process it starts); the interruption tests need Ctrl-C delivered as from a terminal.
    A Python handler here is reset to the default in child processes at exec."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def raw_problem(name: str) -> dict:
    """The parsed TOML of a shipped problem (a fresh copy to modify)."""
    return tomllib.loads(problem_path(name).read_text())


def variant(name: str, edit) -> uvms_opt.Problem:
    """A shipped problem modified by ``edit(raw_dict)``."""
    raw = copy.deepcopy(raw_problem(name))
    edit(raw)
    return parse_problem(raw, file=f"{name}(variant)")


@pytest.fixture(scope="session", params=MODEL_PROBLEMS)
def problem(request):
    return load_test_problem(request.param)


def random_state(rng: np.random.Generator, n: int, scale: float = 1.0):
    """(q, eta, zeta, zeta_dot): joints anywhere, attitude away from theta = +-pi/2,
    velocities ~ 1 m/s and 1-2 rad/s, accelerations ~ 2."""
    q = rng.uniform(-np.pi, np.pi, n)
    eta = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-np.pi, np.pi, 1),
                          rng.uniform(-1.2, 1.2, 1), rng.uniform(-np.pi, np.pi, 1)])
    zeta = scale * np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3), rng.uniform(-2, 2, n)])
    zeta_dot = scale * rng.uniform(-2, 2, 6 + n)
    return q, eta, zeta, zeta_dot


def open_loop_end(model, plan, current, dt: float = 1e-3):
    """The simulator's state after the plan's controls ``plan.tau`` applied open loop, each
    held over its interval, from the plan's start, at step ``dt`` s (one RK4 substep)."""
    from uvms_opt.sim.plant import Simulator

    sim = Simulator(model, dt, 1, current=current)
    st = sim.reset(plan.eta[0], plan.q[0])
    steps = int(round((plan.t[1] - plan.t[0]) / dt))
    for k in range(len(plan.t) - 1):
        for _ in range(steps):
            st = sim.step(plan.tau[k])
    return st


def assert_close(a, b, rel, what=""):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.abs(b).max()))
    err = float(np.abs(a - b).max())
    assert err <= rel * scale, f"{what}: max error {err:.3e} > {rel:g} x {scale:.3g}"


# ---- short result files shared by the Foxglove and report tests (written once per session)
SHORT_RUN_S = 0.3  # s of closed loop: 30 logged steps at the default 100 Hz
SHORT_PLAN_KNOTS = 10  # ipopt solves the default [plan] with 10 knots in a few seconds


@pytest.fixture(scope="session")
def short_run_file(tmp_path_factory):
    """A short closed-loop run of the default problem (FBL), as an MCAP file."""
    from uvms_opt.sim.closed_loop import simulate

    out = tmp_path_factory.mktemp("short_run") / "fbl.mcap"
    simulate(uvms_opt.load_problem(), duration=SHORT_RUN_S, out=out)
    return out


@pytest.fixture(scope="session")
def short_plan_file(tmp_path_factory):
    """The default problem's [plan] with few knots (ipopt), as an MCAP plan file."""
    from uvms_opt.planning.planner import Planner
    from uvms_opt.results.plan_file import write_plan

    p = uvms_opt.load_problem()
    plan = Planner(p, solver="ipopt", knots=SHORT_PLAN_KNOTS).solve()
    out = tmp_path_factory.mktemp("short_plan") / "plan.mcap"
    write_plan(plan, out, p)
    return out
