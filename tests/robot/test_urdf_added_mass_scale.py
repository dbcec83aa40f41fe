"""A link's ``added_mass_scale`` through ``export-urdf`` and ``import-urdf``: written into the
link's ``<uvms_opt>`` element only when it is not 1, read back exactly, so the round trip keeps
the wet model; a plain URDF's links get the default 1."""
from __future__ import annotations

import copy
import re
import xml.etree.ElementTree as ET

import numpy as np
from conftest import assert_close, problem_path, random_state, raw_problem

from uvms_opt.config.problem import parse_problem, parse_problem_text
from uvms_opt.robot import exporter as ex
from uvms_opt.robot import importer
from uvms_opt.robot.exporter import problem_to_urdf

NAME = "bluerov2_heavy_alpha5"


def _scaled(k: int, s: float):
    raw = copy.deepcopy(raw_problem(NAME))
    raw["manipulator"]["links"][k]["added_mass_scale"] = s
    return parse_problem(raw, file=str(problem_path(NAME)))


def _link_extensions(text: str) -> list[dict]:
    root = ET.fromstring(text)
    n = len(raw_problem(NAME)["manipulator"]["links"])
    return [dict(el.attrib) for k in range(1, n + 1)
            for el in root.findall(f"./link[@name='{ex.link_frame_name(k)}']/{ex.EXTENSION}")]


def _imported(text: str, tmp_path, problem):
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(text)
    base = problem.manipulator.base
    return parse_problem_text(importer.import_urdf(str(urdf), base=ex.ARM_BASE, tip=ex.END_EFFECTOR,
                                                   mount=[*base.position.tolist(), *base.rpy.tolist()],
                                                   vehicle=str(problem_path(NAME))), file="round trip")


def test_exported_only_when_not_one_and_read_back(tmp_path):
    problem = _scaled(1, 1.3)
    text = problem_to_urdf(problem)
    attrs = _link_extensions(text)
    assert [a.get("added_mass_scale") for a in attrs] == [None, "1.3", None, None]
    back = _imported(text, tmp_path, problem)
    assert [lk.added_mass_scale for lk in back.manipulator.links] == [1.0, 1.3, 1.0, 1.0]
    rng = np.random.default_rng(5)
    for _ in range(4):
        q, eta, zeta, zeta_dot = random_state(rng, problem.n_joints)
        assert_close(back.model.mass_matrix(q), problem.model.mass_matrix(q), 1e-12, "mass matrix")
        assert_close(back.model.inverse_dynamics(q, eta, zeta, zeta_dot),
                     problem.model.inverse_dynamics(q, eta, zeta, zeta_dot), 1e-12, "inverse dynamics")
    # the nominal problem's URDF has no such attribute (the file stays as it was)
    assert all("added_mass_scale" not in a for a in _link_extensions(problem_to_urdf(_scaled(1, 1.0))))


def test_plain_urdf_links_get_the_default(tmp_path):
    """The same URDF without its ``<uvms_opt>`` elements (a plain robot description): every
    imported link has ``added_mass_scale`` 1."""
    problem = _scaled(1, 1.3)
    plain = re.sub(rf"\s*<{ex.EXTENSION}\b[^>]*/>", "", problem_to_urdf(problem))
    assert "<" + ex.EXTENSION + " " not in plain
    back = _imported(plain, tmp_path, problem)
    assert [lk.added_mass_scale for lk in back.manipulator.links] == [1.0] * problem.n_joints
