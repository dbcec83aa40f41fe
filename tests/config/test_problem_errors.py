"""Malformed problem files: each must raise one ProblemError naming the exact field.

Every case writes a TOML file to ``tmp_path`` -- mostly the default problem
``bluerov2_heavy_alpha5.toml`` with exact-text substitutions (each target must occur
exactly once), a few by serialising an edited ``raw_problem`` dict -- and loads it with
:func:`uvms_opt.load_problem`.  The error must carry the expected ``.field``, a reason
containing a key phrase, and a one-line ``str`` that starts with the file path.
"""
from __future__ import annotations

import json
import math
import tomllib

import pytest
from conftest import PROBLEMS_DIR, SHIPPED, raw_problem

import uvms_opt
from uvms_opt import ProblemError

BASE_NAME = "bluerov2_heavy_alpha5"
BASE = (PROBLEMS_DIR / f"{BASE_NAME}.toml").read_text()
HUGE = "1" + "0" * 400  # a TOML integer too large for a float
DH1 = "dh = { a = 0.02, alpha = 1.5707963267948966, d = 0.0462, theta_offset = 3.141592653589793 }"  # link 1
L0_VOLUME = "displaced_volume = 1.8e-5"  # link 1 (links[0])


# --------------------------------------------------------------------------- file makers
def _toml(v) -> str:
    """A value as inline TOML."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(map(_toml, v)) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"


def dump(doc: dict) -> str:
    """A TOML document: one ``key = inline value`` line per top-level key."""
    return "".join(f"{json.dumps(k)} = {_toml(v)}\n" for k, v in doc.items())


def sub(*pairs):
    """The default problem with exact substitutions ``(old, new)``, each old text unique."""
    def make():
        text = BASE
        for old, new in pairs:
            assert text.count(old) == 1, f"substitution target occurs {text.count(old)} times: {old!r}"
            text = text.replace(old, new)
        return text
    return make


def edit(fn):
    """The default problem as a dict, changed by ``fn(doc)``, serialised."""
    def make():
        doc = raw_problem(BASE_NAME)
        fn(doc)
        return dump(doc)
    return make


def raw(content):
    return lambda: content


def mat6(diag, extra=()):
    """A 6x6 TOML matrix: ``diag`` on the diagonal plus symmetric entries ``(i, j, v)``."""
    m = [[float(diag[i]) if i == j else 0.0 for j in range(6)] for i in range(6)]
    for i, j, v in extra:
        m[i][j] = m[j][i] = v
    return _toml(m)


VEH_INERTIA = "inertia = [0.26, 0.23, 0.37]"
T4_POSITION = "position = [-0.156, -0.111, 0.085]"
T4_DIRECTION = "direction = [-0.707, 0.707, 0.0]"
T6_LIMITS = "position = [0.12, -0.218, 0.0]\ndirection = [0.0, 0.0, -1.0]\nmax_thrust = 51.5\nmin_thrust = -39.9"
L1_JOINT = "cylinder holds 0.182 L\njoint = { lower = 0.0, upper = 3.49"
TASK = 'task = ["x", "y", "z", "wx"]'
DRAG = 'drag_model = "lumped"'
EE_COMMENT = "# [manipulator.end_effector] omitted: tool frame = DH frame {4}."
DAMPING_ERROR = "damping_error = -0.2"  # [scenario]


def _no_links(doc):
    doc["manipulator"]["links"] = []


def _no_thrusters(doc):
    doc["thrusters"] = []


CASES = [
    # whole-file problems
    pytest.param(sub(("version = 1\n", "version = = 1\n")), "", "not valid TOML", id="invalid-toml"),
    pytest.param(None, "", "cannot read file", id="file-missing"),
    pytest.param(raw(b"version = 1\nname = \"\xff\"\n"), "", "not a UTF-8 text file", id="not-utf8"),
    pytest.param(sub(("version = 1\n", "version = 2\n")), "version", "unsupported format version 2",
                 id="version-2"),
    # required fields, types, shapes
    pytest.param(sub(("mass = 13.5", "# mass = 13.5")), "vehicle.mass", "missing required field",
                 id="missing-vehicle-mass"),
    pytest.param(sub(("mass = 13.5", 'mass = "13.5"')), "vehicle.mass", "expected a number, got string",
                 id="mass-is-string"),
    pytest.param(sub(("hydrodynamics = true", 'hydrodynamics = "yes"')), "environment.hydrodynamics",
                 "expected true or false", id="hydrodynamics-is-string"),
    pytest.param(sub((T4_POSITION, "position = [-0.156, -0.111]")), "thrusters[3].position",
                 "expected shape 3 numbers, got 2 numbers", id="thruster-position-2-vector"),
    pytest.param(sub((VEH_INERTIA, "inertia = [0.26, 0.23, 0.37, 0.1]")), "vehicle.inertia",
                 "expected shape 3 numbers or 3x3", id="inertia-4-values"),
    # unknown / misspelt keys
    pytest.param(sub(("center_of_gravity = ", "centre_of_gravity = ")), "vehicle.centre_of_gravity",
                 "did you mean 'center_of_gravity'?", id="misspelt-centre-of-gravity"),
    pytest.param(sub(("[environment]", "[enviroment]")), "enviroment", "did you mean 'environment'?",
                 id="misspelt-table-enviroment"),
    pytest.param(sub(("current = [0.0, 0.0, 0.0]", "curent = [0.0, 0.0, 0.0]")), "environment.curent",
                 "did you mean 'current'?", id="misspelt-optional-current"),
    pytest.param(sub((EE_COMMENT, "[manipulator.end_efector]\nposition = [0.0, 0.0, 0.1]")),
                 "manipulator.end_efector", "did you mean 'end_effector'?", id="misspelt-table-end-efector"),
    pytest.param(sub(("d = 0.0462, theta_offset", "d = 0.0462, theta_ofset")), "manipulator.links[0].dh.theta_ofset",
                 "did you mean 'theta_offset'?", id="misspelt-dh-theta-offset"),
    pytest.param(sub(("version = 1\n", 'version = 1\n"ver\\nsion" = 1\n')), "ver\nsion",
                 "unknown field", id="unknown-key-with-newline"),
    # signs and physical consistency
    pytest.param(sub(("mass = 13.5", "mass = 0.0")), "vehicle.mass", "must be positive", id="vehicle-mass-zero"),
    pytest.param(sub(("displaced_volume = 0.0134", "displaced_volume = -0.0134")), "vehicle.displaced_volume",
                 "must be positive", id="vehicle-volume-negative"),
    pytest.param(sub(("mass = 0.4045", "mass = -0.4045")), "manipulator.links[1].mass", "must be positive",
                 id="link-mass-negative"),
    pytest.param(sub((VEH_INERTIA, "inertia = [[0.26, 0.01, 0.0], [0.0, 0.23, 0.0], [0.0, 0.0, 0.37]]")),
                 "vehicle.inertia", "must be symmetric", id="inertia-not-symmetric"),
    pytest.param(sub(("inertia = [2.57e-5, 2.45114e-5,", "inertia = [2.57e-5, -2.45114e-5,")),
                 "manipulator.links[2].inertia", "positive definite", id="link-inertia-not-pd"),
    pytest.param(sub((VEH_INERTIA, "inertia = [0.1, 0.1, 0.37]")), "vehicle.inertia", "triangle inequality",
                 id="inertia-triangle-inequality"),
    pytest.param(sub(("added_mass = [6.36,", "added_mass = [-6.36,")), "vehicle.added_mass",
                 "negative entries are not allowed", id="added-mass-negative"),
    pytest.param(sub(("quadratic_damping = [141.0, 217.0, 190.0, 1.19, 0.47, 1.5]",
                      "quadratic_damping = " + mat6([141, 217, 190, 1.19, 0.47, 1.5], [(0, 4, 2.0)]))),
                 "vehicle.quadratic_damping", "must be diagonal", id="quadratic-damping-not-diagonal"),
    pytest.param(sub(("linear_damping = [13.7, 0.0, 33.0, 0.0, 0.8, 0.0]",
                      "linear_damping = " + mat6([13.7, 1, 33, 1, 0.8, 1], [(0, 2, 30.0)]))),
                 "vehicle.linear_damping", "positive semi-definite", id="linear-damping-not-psd"),
    pytest.param(sub((T4_DIRECTION, "direction = [0.0, 0.0, 0.0]")), "thrusters[3].direction",
                 "must be a nonzero vector", id="thruster-direction-zero"),
    pytest.param(sub(("axis = [1.0, 0.0, 0.0], center = [-0.07535", "axis = [0, 0, 0], center = [-0.07535")),
                 "manipulator.links[1].cylinder.axis", "must be a nonzero vector", id="cylinder-axis-zero"),
    pytest.param(sub((T6_LIMITS, T6_LIMITS.replace("-39.9", "51.5"))), "thrusters[5].min_thrust",
                 "must be below max_thrust", id="min-thrust-equals-max"),
    pytest.param(sub((L1_JOINT, L1_JOINT.replace("lower = 0.0", "lower = 3.5"))), "manipulator.links[1].joint.lower",
                 "must be below upper limit", id="joint-lower-above-upper"),
    # non-finite and out-of-range numbers
    pytest.param(sub(("current = [0.0, 0.0, 0.0]", "current = [0.0, nan, 0.0]")), "environment.current",
                 "must be finite", id="nan-in-vector"),
    pytest.param(sub((DAMPING_ERROR, DAMPING_ERROR + "\nmass_error = 1.0")), "scenario.mass_error",
                 "must be a fraction in (-1, 1), got 1", id="mass-error-one"),
    pytest.param(sub((DAMPING_ERROR, DAMPING_ERROR + "\nmass_error = -1.5")), "scenario.mass_error",
                 "must be a fraction in (-1, 1), got -1.5", id="mass-error-below"),
    pytest.param(sub((DAMPING_ERROR, DAMPING_ERROR + '\nmass_error = "5 %"')), "scenario.mass_error",
                 "expected a number, got string", id="mass-error-string"),
    pytest.param(sub((DAMPING_ERROR, DAMPING_ERROR + "\nmass_error = nan")), "scenario.mass_error",
                 "must be finite", id="mass-error-nan"),
    pytest.param(sub(("center_of_buoyancy = [0.0, 0.0, -0.01]", "center_of_buoyancy = [0.0, 0.0, -inf]")),
                 "vehicle.center_of_buoyancy", "must be finite", id="inf-in-vector"),
    pytest.param(sub(("water_density = 1000.0", "water_density = nan")), "environment.water_density",
                 "must be finite", id="nan-scalar"),
    pytest.param(sub(("max_torque = 0.6", "max_torque = inf")), "manipulator.links[3].joint.max_torque",
                 "must be finite", id="inf-scalar"),
    pytest.param(sub(("mass = 13.5", f"mass = {HUGE}")), "vehicle.mass", "finite", id="huge-int-scalar"),
    pytest.param(sub(("center_of_gravity = [0.0, 0.0, 0.0]", f"center_of_gravity = [{HUGE}, 0.0, 0.0]")),
                 "vehicle.center_of_gravity", "finite", id="huge-int-in-vector"),
    # manipulator structure
    pytest.param(sub((TASK, 'task = ["x", "y", "z", "yaw"]')), "manipulator.task", "unknown task component 'yaw'",
                 id="task-bad-name"),
    pytest.param(sub((TASK, 'task = ["x", "y", "z"]')), "manipulator.task", "needs exactly 4 distinct components",
                 id="task-too-few"),
    pytest.param(sub((TASK, 'task = ["x", "y", "z", "z"]')), "manipulator.task",
                 "needs exactly 4 distinct components", id="task-duplicate"),
    pytest.param(sub((DRAG, 'drag_model = "strips"')), "manipulator.drag_model", "must be one of 'lumped', 'strip'",
                 id="drag-model-bad-choice"),
    pytest.param(sub((DRAG, DRAG + "\nstrip_points = 0")), "manipulator.strip_points", "must be between 1 and 8",
                 id="strip-points-zero"),
    pytest.param(edit(_no_links), "manipulator.links", "need between 1 and 8 links, got 0", id="zero-links"),
    pytest.param(sub(('name = "elbow"', 'name = "upper_arm"')), "manipulator.links", "link names must be unique",
                 id="duplicate-link-names"),
    pytest.param(edit(_no_thrusters), "thrusters", "at least one [[thrusters]] entry", id="zero-thrusters"),
    # general joints (origin + axis)
    pytest.param(sub((DH1, DH1 + "\naxis = [0.0, 0.0, 1.0]")), "manipulator.links[0].axis",
                 "either dh or origin/axis", id="dh-and-axis"),
    pytest.param(sub((DH1, "axis = [0.0, 0.0, 0.0]")), "manipulator.links[0].axis", "nonzero",
                 id="zero-axis"),
    pytest.param(sub((DH1, "origin = { xyz = [0.0, 0.0], rpy = [0.0, 0.0, 0.0] }")),
                 "manipulator.links[0].origin.xyz", "3", id="origin-xyz-short"),
    pytest.param(sub((DH1, "origin = { xzy = [0.0, 0.0, 0.1] }")), "manipulator.links[0].origin.xzy",
                 "did you mean 'xyz'?", id="origin-misspelt"),
    pytest.param(sub((DH1, "")), "manipulator.links[0].dh", "joint placement", id="no-placement"),
    pytest.param(sub(("joint = { lower = -3.05,", 'joint = { type = "spherical", lower = -3.05,')),
                 "manipulator.links[0].joint.type", "continuous", id="unknown-joint-type"),
    pytest.param(sub(("joint = { lower = -3.05,", 'joint = { type = "continuous", lower = -3.05,')),
                 "manipulator.links[0].joint.lower", "no position limits", id="continuous-with-limits"),
    pytest.param(sub((L0_VOLUME, L0_VOLUME + "\nadded_mass_scale = 0.0")), "manipulator.links[0].added_mass_scale",
                 "must be positive, got 0", id="link-added-mass-scale-zero"),
    pytest.param(sub((L0_VOLUME, L0_VOLUME + "\nadded_mass_scale = -0.5")), "manipulator.links[0].added_mass_scale",
                 "must be positive, got -0.5", id="link-added-mass-scale-negative"),
    pytest.param(sub((L0_VOLUME, L0_VOLUME + '\nadded_mass_scale = "1.3"')), "manipulator.links[0].added_mass_scale",
                 "expected a number, got string", id="link-added-mass-scale-string"),
    pytest.param(sub((L0_VOLUME, L0_VOLUME + "\nadded_mass_scale = inf")), "manipulator.links[0].added_mass_scale",
                 "must be finite", id="link-added-mass-scale-inf"),
]


@pytest.mark.parametrize(("make", "field", "phrase"), CASES)
def test_malformed_problem(tmp_path, make, field, phrase):
    path = tmp_path / "problem.toml"
    if make is not None:
        content = make()
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(ProblemError) as info:
        uvms_opt.load_problem(path)
    err = info.value
    assert isinstance(err, ValueError)
    assert (err.file, err.field) == (str(path), field), str(err)
    assert phrase in err.reason, str(err)
    msg = str(err)
    assert msg.startswith(str(path) + ": "), msg
    assert "\n" not in msg and "\r" not in msg, msg


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_problem_loads(name):
    p = uvms_opt.load_problem(PROBLEMS_DIR / f"{name}.toml")
    assert isinstance(p, uvms_opt.Problem) and p.name == name
    assert p.n_joints == len(raw_problem(name)["manipulator"]["links"])


@pytest.mark.parametrize("name", SHIPPED)
def test_serialiser_round_trip(tmp_path, name):
    """The dict serialiser used above is faithful: a dumped shipped problem loads unchanged."""
    text = dump(raw_problem(name))
    assert tomllib.loads(text) == raw_problem(name)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    assert uvms_opt.load_problem(path).n_joints == uvms_opt.load_problem(PROBLEMS_DIR / f"{name}.toml").n_joints


@pytest.mark.parametrize("make", [
    pytest.param(sub(("gravity = 9.82", "gravity = 0.0")), id="zero-gravity"),  # README: gravity >= 0
    pytest.param(sub(("mass = 13.5", "mass = 13")), id="integer-for-float"),
    pytest.param(sub((VEH_INERTIA, "inertia = [[0.26, 0.01, 0.0], [0.01, 0.23, 0.0], [0.0, 0.0, 0.37]]")),
                 id="inertia-3x3"),
    pytest.param(sub(("linear_damping = [13.7, 0.0, 33.0, 0.0, 0.8, 0.0]",
                      "linear_damping = " + mat6([13.7, 1, 33, 1, 0.8, 1], [(0, 2, 1.0)]))), id="linear-damping-6x6"),
    pytest.param(sub((EE_COMMENT, "[manipulator.end_effector]\nposition = [0.0, 0.0, 0.1]")), id="end-effector"),
    pytest.param(sub((DH1, "origin = { xyz = [0.02, 0.0, 0.0462] }\naxis = [0.0, 0.0, 1.0]")), id="origin-axis"),
    pytest.param(sub((DH1, "axis = [0.0, 0.0, 2.0]"),
                     ("joint = { lower = -3.05,", 'joint = { type = "prismatic", lower = -3.05,')), id="prismatic"),
    pytest.param(sub(("joint = { lower = -3.05, upper = 3.05,", 'joint = { type = "continuous",')), id="continuous"),
    pytest.param(sub((DAMPING_ERROR, DAMPING_ERROR + "\nmass_error = -0.05")), id="mass-error"),
])
def test_valid_variant_loads(tmp_path, make):
    path = tmp_path / "problem.toml"
    path.write_text(make())
    assert uvms_opt.load_problem(path).n_joints == 4


def test_mass_error_is_read(tmp_path):
    """``[scenario] mass_error`` reaches the scenario and, as ``1 + e``, the sweep's default
    constant ``mass_scale``; absent, it is 0."""
    path = tmp_path / "problem.toml"
    path.write_text(sub((DAMPING_ERROR, DAMPING_ERROR + "\nmass_error = -0.05"))())
    p = uvms_opt.load_problem(path)
    assert p.scenario.mass_error == -0.05 and p.model.mass_scale == 1.0  # the controller's model: nominal
    assert (p.sweep.mass_scale.kind, p.sweep.mass_scale.low, p.sweep.mass_scale.high) == ("constant", 0.95, 0.95)
    assert uvms_opt.load_problem(PROBLEMS_DIR / f"{BASE_NAME}.toml").scenario.mass_error == 0.0
