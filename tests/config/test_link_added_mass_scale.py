"""``[[manipulator.links]] added_mass_scale``: the per-link factor on the link's added mass,
optional (1.0), a positive number (the bad values are cases of test_problem_errors.py)."""
from __future__ import annotations

import copy

import pytest
from conftest import PROBLEMS_DIR, SHIPPED, raw_problem

import uvms_opt
from uvms_opt.config.problem import parse_problem
from uvms_opt.config.system import Link
from uvms_opt.config.table import field_default


@pytest.mark.parametrize("name", SHIPPED)
def test_default_is_one(name):
    assert field_default(Link, "added_mass_scale") == 1.0
    p = uvms_opt.load_problem(PROBLEMS_DIR / f"{name}.toml")
    assert all("added_mass_scale" not in lk for lk in raw_problem(name)["manipulator"]["links"])
    assert [lk.added_mass_scale for lk in p.manipulator.links] == [1.0] * p.n_joints


@pytest.mark.parametrize("value", [1.3, 0.25, 2])
def test_explicit_value_is_read(value):
    """A value (a TOML float or integer) reaches its link only, as a float."""
    raw = copy.deepcopy(raw_problem("bluerov2_heavy_alpha5"))
    raw["manipulator"]["links"][2]["added_mass_scale"] = value
    p = parse_problem(raw, file="scaled.toml")
    scales = [lk.added_mass_scale for lk in p.manipulator.links]
    assert scales == [1.0, 1.0, float(value), 1.0] and isinstance(scales[2], float)
