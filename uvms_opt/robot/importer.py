"""``uvms-opt import-urdf``: a URDF arm on a vehicle, as a complete, commented problem file
(:func:`import_urdf`).

The serial chain of the URDF (:func:`uvms_opt.robot.urdf.read_chain`) becomes the
``[manipulator]``: one ``origin``/``axis`` link per movable joint (URDF conventions, the link
frame is the joint frame), with the merged URDF inertials, limits from ``<limit>``, and a
hydrodynamic cylinder from the collision geometry: a collision cylinder as it is, a box,
sphere or mesh by its bounding cylinder, several shapes by one cylinder holding them all, no
geometry by the solid cylinder of the link's mass and inertia.  Displaced volumes and centres
of buoyancy come from the collision shapes' volumes and centroids; they and the drag
coefficients (left to Table 1 of the paper) are marked "review" in the file.  A joint whose
``<limit>`` gives no velocity or effort (0 or absent) gets :data:`DEFAULT_VELOCITY` and
:data:`DEFAULT_EFFORT`, marked "review" (and listed in the warnings); a revolute or prismatic
joint without ``<limit>``, or with ``lower >= upper``, is an error.  A URDF written by
``export-urdf`` brings back what URDF has no element for (its ``<uvms_opt>`` elements: link
names, hydrodynamics, armature, task, drag model).

The base body (the links before the first movable joint) is fixed to the vehicle and not part
of the model.  The manipulator base frame {0} is the base link's frame, placed in the vehicle
body frame (FRD) by ``mount``; without it, when the URDF has a vehicle (``base`` below the
root, or thruster links), the URDF root is the vehicle body frame in ROS axes (FLU,
REP-103), converted to FRD by a rotation of pi about x; otherwise {0} is the body frame.

Everything else (environment, vehicle, thrusters unless the URDF gives them, run settings)
comes from a vehicle problem, table by table: tables that do not depend on the arm are copied
word for word with their comments; those that do are rewritten with joint angles that fit the
new arm (see :func:`adjust_run_settings`).  The result is validated before it is returned.
"""
from __future__ import annotations

import copy
import itertools
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from fnmatch import fnmatchcase
from pathlib import Path

import numpy as np

from uvms_opt._version import __version__
from uvms_opt.config.problem import Problem, load_problem, parse_problem_text, resolve_problem_path
from uvms_opt.config.system import DEFAULT_TASK_ORDER, MAX_LINKS, TASK_NAMES
from uvms_opt.errors import ProblemError, UVMSError
from uvms_opt.robot.geometry import bounding_cylinder, frame_of, inertial_cylinder
from uvms_opt.robot.run_settings import adjust_run_settings
from uvms_opt.robot.toml_text import split_tables, toml_number, toml_table, toml_value
from uvms_opt.robot.urdf import Body, Chain, ChainJoint, read_chain

#: max_velocity and max_torque of a joint whose URDF ``<limit>`` gives none (0 or missing),
#: marked "review" in the file: rad/s and N m (revolute, continuous), m/s and N (prismatic)
DEFAULT_VELOCITY = {"revolute": 1.0, "continuous": 1.0, "prismatic": 0.1}
DEFAULT_EFFORT = {"revolute": 10.0, "continuous": 10.0, "prismatic": 100.0}
#: FRD body axes from ROS (FLU) body axes: a rotation of pi about x
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0, 1.0])
_SYSTEM_TABLES = ("environment", "vehicle")
_FILE_KEYS = ("version", "name", "description")


@dataclass(frozen=True)
class ImportedProblem:
    """The text of an imported problem, its validated :class:`Problem` and the warnings
    (defaults and estimates the user should review)."""

    text: str
    problem: Problem
    warnings: tuple[str, ...]


# --------------------------------------------------------------------------- numbers
def _tidy(x: float, scale: float) -> float:
    """``x`` without rounding noise: 0 below 1e-14 ``scale``, the 12-digit decimal within 1e-14."""
    x = float(x)
    if abs(x) < 1e-14 * scale:
        return 0.0
    short = float(f"{x:.12g}")
    return short if abs(short - x) <= 1e-14 * max(abs(x), scale) else x


def _vec(v, floor: float = 1.0) -> str:
    v = np.asarray(v, float)
    scale = max(float(np.abs(v).max()), floor)
    return toml_value([_tidy(x, scale) for x in v])


def _matrix(a, indent: int) -> str:
    a = np.asarray(a, float)
    scale = max(float(np.abs(a).max()), 1e-300)
    rows = [toml_value([_tidy(x, scale) for x in row]) for row in a]
    return "[" + (",\n" + " " * indent).join(rows) + "]"


def _num(x: float) -> str:
    return toml_number(_tidy(x, abs(x)))


def _names(names: Sequence[str]) -> str:
    return ", ".join(f"'{n}'" for n in names)


# --------------------------------------------------------------------------- a link
def _limits(j: ChainJoint, file: str, review: list[str]) -> dict:
    """The ``joint`` table of a link from the URDF ``<limit>`` (defaults marked for review)."""
    t: dict = {"type": j.type}
    if j.type != "continuous":
        if j.lower is None and j.upper is None and j.velocity is None and j.effort is None:
            raise ProblemError(file, f"joint '{j.name}' limit", f"missing: a {j.type} joint needs <limit lower "
                                                                "upper velocity effort> (or type continuous)")
        lo, hi = j.lower or 0.0, j.upper or 0.0  # URDF: absent lower/upper are 0
        if not lo < hi:
            raise ProblemError(file, f"joint '{j.name}' limit", f"lower {lo:g} must be below upper {hi:g}")
        t["lower"], t["upper"] = lo, hi
    for key, urdf, default in (("max_velocity", j.velocity, DEFAULT_VELOCITY),
                               ("max_torque", j.effort, DEFAULT_EFFORT)):
        if urdf is not None and urdf > 0:
            t[key] = urdf
        else:
            t[key] = default[j.type]
            review.append(f"joint '{j.name}': {key} {t[key]:g} is a default (the URDF <limit> gives "
                          f"{'none' if urdf is None else urdf})")
    if j.damping > 0:
        t["damping"] = j.damping
    if j.armature > 0:
        t["armature"] = j.armature
    return t


def _mass_lines(body: Body) -> list[str]:
    mp = body.inertial
    assert mp is not None  # read_chain refuses a massless link of the arm
    if len(body.masses) == 1:
        src = f"the URDF <inertial> of '{body.masses[0][0]}'"
    else:
        parts = ", ".join(f"'{n}' {m:.6g} kg" for n, m in body.masses)
        src = f"{len(body.masses)} URDF inertials merged exactly (fixed joints; parallel axis): {parts}"
    lines = [f"# mass, centre of mass, inertia: {src}"]
    for n in body.estimated:
        lines.append(f"# '{n}' has no <inertial>: a solid cylinder of its collision geometry, neutrally "
                     "buoyant (--estimate-inertia; review)")
    return lines + [f"mass = {_num(mp.mass)}                  # kg",
                    f"center_of_mass = {_vec(mp.com, 1e-3)}   # m, link frame",
                    f"inertia = {_matrix(mp.inertia, 11)}   # kg m^2 about the centre of mass, link axes"]


def _shape_source(shapes) -> str:
    approx = sorted({s.kind for s in shapes} - {"cylinder"})
    what = ", ".join(f"{s.kind} of '{s.link}'" for s in shapes)
    if len(shapes) == 1 and not approx:
        return f"the collision cylinder of '{shapes[0].link}'"
    src = f"the bounding cylinder of the collision {what}" if len(shapes) == 1 else \
        f"one cylinder holding the {len(shapes)} collision shapes ({what})"
    return src + (f", approximated from {'/'.join(approx)}" if approx else "")


def _hydro_lines(body: Body, review: list[str]) -> list[str]:
    """The hydrodynamic cylinder, displaced volume and centre of buoyancy of a link."""
    shapes = list(body.shapes)
    if shapes:
        r, length, u, c = bounding_cylinder(shapes)
        src = _shape_source(shapes)
    else:
        assert body.inertial is not None
        r, length, u, c = inertial_cylinder(body.inertial)
        src = "no collision geometry: the solid cylinder of the link's mass and inertia (estimate, review)"
        review.append(f"link '{body.name}': {src}")
    cyl = (f"{{ radius = {_num(r)}, length = {_num(length)}, axis = {_vec(u)}, "
           f"center = {_vec(c, 1e-3)} }}")
    lines = [f"# hydrodynamic cylinder: {src}", f"cylinder = {cyl}"]
    if not shapes:
        return lines + ["# displaced_volume: omitted = the cylinder's volume (estimate, review)"]
    volume = sum(s.volume for s in shapes)
    cob = sum(s.volume * s.centroid for s in shapes) / volume
    if np.abs(cob - c).max() > 1e-12:
        lines.append(f"center_of_buoyancy = {_vec(cob, 1e-3)}   # m, estimate: centroid of the collision shapes "
                     "(review)")
    return lines + [f"displaced_volume = {_num(volume)}   # m^3, estimate: volume of the collision shapes (review)"]


def _exported_lines(h: dict) -> list[str]:
    """The hydrodynamic keys of a ``<uvms_opt kind="link">`` element (written by export-urdf)."""
    lines = ["# hydrodynamics: the <uvms_opt> element of the URDF (written by uvms-opt export-urdf)"]
    if {"cylinder_radius", "cylinder_length", "cylinder_axis", "cylinder_center"} <= set(h):
        lines.append(f"cylinder = {{ radius = {_num(h['cylinder_radius'])}, length = {_num(h['cylinder_length'])}, "
                     f"axis = {_vec(h['cylinder_axis'])}, center = {_vec(h['cylinder_center'], 1e-3)}"
                     + (f", normal = {_vec(h['cylinder_normal'])}" if "cylinder_normal" in h else "") + " }")
    for key, fmt in (("center_of_buoyancy", _vec), ("displaced_volume", _num), ("drag_coefficient", _num),
                     ("axial_drag_coefficient", _num), ("skin_friction", _vec), ("added_mass_scale", _num)):
        if key in h:
            lines.append(f"{key} = {fmt(h[key])}")
    return lines


def _link_lines(k: int, chain: Chain, file: str, review: list[str]) -> list[str]:
    j, body = chain.joints[k], chain.bodies[k + 1]
    parent = chain.bodies[k].name
    xyz, rpy = frame_of(j.origin)
    via = f"; fixed joint(s) {_names(j.composed)} composed into its origin" if j.composed else ""
    h = body.hydro or {}
    lines = ["", "[[manipulator.links]]", f"name = {toml_value(h.get('name', body.name))}",
             f"# URDF joint '{j.name}' ({j.type}) from link '{j.parent}'{via}",
             f"origin = {{ xyz = {_vec(xyz, 1e-3)}, rpy = {_vec(rpy)} }}   # joint frame in the frame of "
             f"'{parent}' (m, rad)",
             f"axis = {_vec(j.axis)}   # joint frame",
             f"joint = {toml_value(_limits(j, file, review))}   # URDF <limit>"]
    if len(body.links) > 1:
        lines.append(f"# rigidly joined (fixed, mimic or held joints): {_names(body.links)}")
    lines += [f"# note: {n}" for n in body.notes]
    if "cylinder_radius" in h:
        return lines + _mass_lines(body) + _exported_lines(h)
    lines += _mass_lines(body) + _hydro_lines(body, review)
    lines.append("# drag_coefficient: omitted = Table 1 of the paper by Reynolds number (review)")
    review += [f"link '{body.name}': {n}" for n in body.estimated]
    return lines


# --------------------------------------------------------------------------- the manipulator
def _mount(chain: Chain, mount, vehicle_urdf: bool) -> tuple[np.ndarray, np.ndarray, str]:
    """Position (m) and rpy (rad) of frame {0} in the body frame (FRD), and where they come from."""
    if mount is not None:
        return np.asarray(mount[:3], float), np.asarray(mount[3:], float), "--mount"
    if vehicle_urdf:
        xyz, rpy = frame_of(FLU_TO_FRD @ chain.root_to_base)
        return xyz, rpy, (f"the URDF transform from the root '{chain.root}' (the vehicle body frame, ROS axes FLU, "
                          f"REP-103) to '{chain.base}', turned into FRD by pi about x")
    return np.zeros(3), np.zeros(3), ("identity (review): the base is the URDF root, so {0} is put at CO with the "
                                      "body axes (FRD); if the root is a vehicle (ROS axes, FLU), pass --base LINK "
                                      "(the arm's first link), else --mount X Y Z R P Y")


def _manipulator_extension(chain: Chain) -> dict[str, str]:
    """The ``<uvms_opt kind="manipulator">`` attributes of a base-body link (export-urdf), or {}."""
    for n in chain.bodies[0].links:
        a = chain.extensions.get(("link", n), {})
        if a.get("kind") == "manipulator":
            return a
    return {}


def _manipulator_text(chain: Chain, mount, vehicle_urdf: bool, task: Sequence[str] | None,
                      review: list[str]) -> str:
    base = chain.bodies[0]
    n = len(chain.joints)
    bmass = sum(m for _, m in base.masses)
    lines = ["[manipulator]",
             f"# The serial chain of '{chain.robot}' from '{chain.base}' to '{chain.tip}': {n} movable joints.",
             f"# The base body ({_names(base.links)}, {f'{bmass:.6g} kg' if bmass else 'no mass'}) is fixed to the "
             "vehicle and NOT in the model:",
             "# add its mass and volume to [vehicle] if the vehicle's numbers do not include them.",
             "# Link frames are the URDF joint frames (origin/axis links, URDF conventions)."]
    lines += [f"# note: {t}" for t in chain.notes + base.notes]
    ext = _manipulator_extension(chain)
    if task is not None:
        src = "the <uvms_opt> element" if ext.get("task") else "the rows of J_2 best conditioned at the scenario poses"
        lines.append(f"task = {toml_value(list(task))}   # {src}")
    if "drag_model" in ext:
        lines.append(f"drag_model = {toml_value(ext['drag_model'])}   # the <uvms_opt> element")
    if "strip_points" in ext:
        lines.append(f"strip_points = {int(ext['strip_points'])}   # the <uvms_opt> element")
    xyz, rpy, src = _mount(chain, mount, vehicle_urdf)
    if src.startswith("identity"):
        review.append(f"[manipulator.base]: {src}")
    lines += ["", "[manipulator.base]", f"# frame {{0}} = link '{chain.base}'; placed by {src}",
              f"position = {_vec(xyz, 1e-3)}   # m, body frame (FRD)", f"rpy = {_vec(rpy)}   # rad"]
    exyz, erpy = frame_of(chain.tip_frame)
    if np.abs(chain.tip_frame - np.eye(4)).max() > 1e-15:
        lines += ["", "[manipulator.end_effector]",
                  f"# the tip link '{chain.tip}' in the frame of the last link '{chain.bodies[-1].name}'",
                  f"position = {_vec(exyz, 1e-3)}", f"rpy = {_vec(erpy)}"]
    else:
        below = [n for n in chain.bodies[-1].links[1:]]
        more = f" (fixed to it: {_names(below)}; choose one with --tip)" if below else ""
        lines.append(f"# [manipulator.end_effector] omitted: the tool frame is the tip link '{chain.tip}'{more}")
    for k in range(n):
        lines += _link_lines(k, chain, chain.file, review)
    return "\n".join(lines) + "\n"


def _thrusters_text(chain: Chain, pattern: str, vehicle: Problem) -> tuple[str, int]:
    """``[[thrusters]]`` at the links named by ``pattern`` (fnmatch), x axis = thrust direction."""
    names = [n for n in chain.poses if fnmatchcase(n, pattern)]
    if not names:
        raise ProblemError(chain.file, f"--thrusters {pattern!r}", "no link of the URDF matches")
    arm = {n for b in chain.bodies[1:] for n in b.links}
    if arm.intersection(names):
        raise ProblemError(chain.file, f"--thrusters {pattern!r}", f"matches links of the arm: "
                                                                   f"{_names(sorted(arm.intersection(names)))}")
    first = vehicle.thrusters[0]
    lines = [f"# Thrusters: the URDF links matching {pattern!r}, at their origins, thrust along their x axes "
             "(URDF root = vehicle body, FLU, turned into FRD);",
             f"# limits of the first thruster of {vehicle.path} (review)."]
    for n in names:
        T = FLU_TO_FRD @ chain.poses[n]
        lines += ["", "[[thrusters]]", f"name = {toml_value(n)}", f"position = {_vec(T[:3, 3], 1e-3)}",
                  f"direction = {_vec(T[:3, 0])}", f"max_thrust = {_num(first.max_thrust)}",
                  f"min_thrust = {_num(first.min_thrust)}"]
    return "\n".join(lines) + "\n", len(names)


def best_task(problem: Problem, poses: Sequence[np.ndarray]) -> list[str]:
    """The ``[manipulator] task`` (N < 6 names of :data:`TASK_NAMES`) whose rows of the
    earth-frame ``J_2`` have the largest smallest singular value over the joint ``poses``
    (vehicle at rest at the origin); ties keep the default order."""
    n = problem.n_joints
    J2 = [np.asarray(problem.model.jacobians(np.asarray(q, float), np.zeros(6))[2], float) for q in poses]
    order = [TASK_NAMES.index(t) for t in DEFAULT_TASK_ORDER]
    best, best_s = order[:n], -1.0
    for rows in itertools.combinations(order, n):
        s = min(float(np.linalg.svd(J[list(rows), :], compute_uv=False)[-1]) for J in J2)
        if s > best_s * (1 + 1e-9):
            best, best_s = list(rows), s
    return [TASK_NAMES[i] for i in sorted(best)]


# --------------------------------------------------------------------------- the vehicle's tables
def _groups(text: str) -> dict[str, list[str]]:
    """The sections of a problem text by top-level table, in order of first appearance."""
    _, sections = split_tables(text)
    groups: dict[str, list[str]] = {}
    for name, sec in sections:
        groups.setdefault(name, []).append(sec)
    return groups


def _group_text(name: str, value, original: dict, groups: dict[str, list[str]], note: str) -> str:
    """A top-level table as text: its sections copied when unchanged and self-contained, else written."""
    copied = "\n".join(groups.get(name, []))
    if copied and value == original.get(name) and tomllib.loads(copied).get(name) == value:
        return copied
    items = value if isinstance(value, list) else [value]
    lines = [f"# [{name}]: {note}"] if note else []
    for item in items:
        lines += toml_table([name], item, array=isinstance(value, list)) + [""]
    return "\n".join(lines)


def _options(path, tip, base, mount, vehicle, estimate_inertia, pattern) -> str:
    opts = [str(path)]
    for flag, v in (("--tip", tip), ("--base", base), ("--vehicle", vehicle), ("--thrusters", pattern)):
        if v is not None:
            opts.append(f"{flag} {v}")
    if mount is not None:
        opts.append("--mount " + " ".join(repr(float(x)) for x in mount))
    if estimate_inertia:
        opts.append("--estimate-inertia")
    return " ".join(opts)


def _check_mount(mount) -> list[float] | None:
    if mount is None:
        return None
    m = [float(x) for x in mount]
    if len(m) != 6 or not all(math.isfinite(x) for x in m):
        raise UVMSError(f"--mount: expected 6 finite numbers X Y Z (m) R P Y (rad), got {list(mount)}")
    return m


def imported_problem(path: str | Path, *, tip: str | None = None, base: str | None = None,
                     mount: Sequence[float] | None = None, vehicle: str | Path | None = None,
                     estimate_inertia: bool = False, thruster_pattern: str | None = None) -> ImportedProblem:
    """The problem of a URDF arm (see the module docstring and :func:`import_urdf`)."""
    mount = _check_mount(mount)
    vproblem = load_problem(resolve_problem_path(vehicle))
    chain = read_chain(path, tip=tip, base=base, estimate_inertia=estimate_inertia,
                       density=vproblem.environment.water_density)
    if len(chain.joints) > MAX_LINKS:
        raise ProblemError(chain.file, f"tip link '{chain.tip}'", f"{len(chain.joints)} movable joints from the "
                                                                  f"base; a problem takes at most {MAX_LINKS}")
    review: list[str] = []
    original = tomllib.loads(vproblem.text)
    groups = _groups(vproblem.text)
    vehicle_urdf = chain.base != chain.root or thruster_pattern is not None
    if thruster_pattern is not None:
        thrusters, n_thrusters = _thrusters_text(chain, thruster_pattern, vproblem)
    else:
        thrusters = _group_text("thrusters", original["thrusters"], original, groups, "")
        n_thrusters = len(vproblem.thrusters)
    opts = _options(path, tip, base, mount, vehicle, estimate_inertia, thruster_pattern)
    head = [f"# Generated by uvms-opt import-urdf (uvms_opt {__version__}): import-urdf {opts}",
            f"# The arm: URDF '{chain.robot}' ({chain.file}); the rest: {vproblem.path}.",
            "# Values marked \"review\" are defaults or estimates: check them.", "",
            "version = 1",
            f"description = {toml_value(f'{vproblem.name} with the arm {chain.robot!r} imported from {chain.file}')}",
            ""]
    system = "\n".join(head + [_group_text(g, original[g], original, groups, "") for g in _SYSTEM_TABLES])

    # the system alone first (default run settings): its links and model fit the run settings and the task
    first = parse_problem_text("\n".join([system, _manipulator_text(chain, mount, vehicle_urdf, None, []), thrusters]),
                               file="<import-urdf>")
    data = copy.deepcopy(original)
    notes = adjust_run_settings(data, first, n_thrusters)
    task = _manipulator_extension(chain).get("task", "").split() or None
    if first.n_joints < 6 and (task is None or len(task) != first.n_joints):
        task = best_task(first, notes.poses)
    task = task if first.n_joints < 6 else None
    run = [_group_text(g, data[g], original, groups, notes.rewritten.get(g, ""))
           for g in data if g not in _FILE_KEYS + _SYSTEM_TABLES + ("manipulator", "thrusters")]
    manip = _manipulator_text(chain, mount, vehicle_urdf, task, review)
    text = "\n".join([system, manip, thrusters, *run]).rstrip("\n") + "\n"
    problem = parse_problem_text(text, file="<import-urdf>")
    return ImportedProblem(text, problem, tuple(review))


def import_urdf(path: str | Path, *, tip: str | None = None, base: str | None = None,
                mount: Sequence[float] | None = None, vehicle: str | Path | None = None,
                estimate_inertia: bool = False, thruster_pattern: str | None = None) -> str:
    """A complete, commented problem file (TOML text) of the URDF arm ``path`` on a vehicle.

    Parameters
    ----------
    path : path-like
        URDF file (``.xacro``: expanded with the ``xacro`` package when installed).
    tip, base : str, optional
        Link names of the chain's ends (default: the root, and the one chain end below it).
    mount : 6 floats, optional
        ``X Y Z`` (m) and ``R P Y`` (rad) of the manipulator base frame (the base link's) in
        the vehicle body frame, FRD (default: see the module docstring).
    vehicle : path-like or str, optional
        The problem giving environment, vehicle, thrusters and run settings (default: the
        shipped default problem).
    estimate_inertia : bool
        Estimate the inertial of an arm link without one from its collision geometry.
    thruster_pattern : str, optional
        fnmatch pattern of URDF link names: each matching link is a thruster at its origin,
        thrusting along its x axis (limits of the vehicle problem's first thruster).

    Returns
    -------
    str
        The problem text; it parses (:func:`uvms_opt.config.problem.parse_problem_text`).

    Raises
    ------
    ProblemError
        A defect of the URDF (one line naming the file and the element) or of the vehicle problem.
    UVMSError
        A bad option value.
    """
    return imported_problem(path, tip=tip, base=base, mount=mount, vehicle=vehicle,
                            estimate_inertia=estimate_inertia, thruster_pattern=thruster_pattern).text
