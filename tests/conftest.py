"""Shared fixtures: the shipped problems, random states, and problem variants."""
from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

import uvms_opt
from uvms_opt.problem import parse_problem

PROBLEMS_DIR = Path(__file__).resolve().parent.parent / "problems"
SHIPPED = ["bluerov2_heavy_alpha5", "rov_6dof_arm", "single_cylinder"]


def raw_problem(name: str) -> dict:
    """The parsed TOML of a shipped problem (a fresh copy to modify)."""
    return tomllib.loads((PROBLEMS_DIR / f"{name}.toml").read_text())


def variant(name: str, edit) -> "uvms_opt.Problem":
    """A shipped problem modified by ``edit(raw_dict)``."""
    raw = copy.deepcopy(raw_problem(name))
    edit(raw)
    return parse_problem(raw, file=f"{name}(variant)")


@pytest.fixture(scope="session", params=SHIPPED)
def problem(request):
    return uvms_opt.load_problem(PROBLEMS_DIR / f"{request.param}.toml")


def random_state(rng: np.random.Generator, n: int, scale: float = 1.0):
    """(q, eta, zeta, zeta_dot): joints anywhere, attitude away from theta = +-pi/2,
    velocities ~ 1 m/s and 1-2 rad/s, accelerations ~ 2."""
    q = rng.uniform(-np.pi, np.pi, n)
    eta = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-np.pi, np.pi, 1),
                          rng.uniform(-1.2, 1.2, 1), rng.uniform(-np.pi, np.pi, 1)])
    zeta = scale * np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3), rng.uniform(-2, 2, n)])
    zeta_dot = scale * rng.uniform(-2, 2, 6 + n)
    return q, eta, zeta, zeta_dot


def assert_close(a, b, rel, what=""):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.abs(b).max()))
    err = float(np.abs(a - b).max())
    assert err <= rel * scale, f"{what}: max error {err:.3e} > {rel:g} x {scale:.3g}"
