"""The parameters ``uvms-opt identify`` estimates: names, units, bounds, and how each one edits a
problem.

Vehicle parameters (body frame FRD at CO, DOFs ``surge, sway, heave, roll, pitch, yaw`` =
``nu = [u, v, w, p, q, r]``), each a field of ``[vehicle]``:

* ``added_mass.<dof>``: the diagonal of the added-mass matrix M_A (``X_udot`` ... ``N_rdot``,
  positive magnitudes; kg, kg m^2), >= 0;
* ``added_mass_coupling.<dof>_<dof>``: an off-diagonal element ``M_A[i, j] = M_A[j, i]``, ``i < j``
  (kg, kg m, kg m^2), free in sign; with these the estimated M_A is kept positive
  semi-definite (:func:`uvms_opt.identify.estimate.identify`) and written as a 6x6 matrix;
* ``linear_damping.<dof>``: the diagonal of D_lin (``X_u`` ... ``N_r``; N s/m, N m s/rad), >= 0;
* ``quadratic_damping.<dof>``: D_q (``X_u|u|`` ... ``N_r|r|``; N s^2/m^2, N m s^2/rad^2), >= 0;
* ``restoring.net_weight``: ``W - B`` (N, weight minus buoyancy of the vehicle alone), and
  ``restoring.moment_x|y|z``: the components of ``W r_g - B r_b`` (N m, body frame), with which
  the vehicle's restoring wrench is ``-[(W - B) u; (W r_g - B r_b) x u]``, ``u = R^T e_3`` the
  body-frame direction of gravity.  Written back with the mass ``m`` (weighed in air) and the
  centre of buoyancy ``r_b`` (the hull's geometry) kept: ``displaced_volume = (W - (W - B)) /
  (rho g)`` and ``center_of_gravity = (moment + B r_b) / W``;
* ``thruster_gain.<name>``: the factor of each thruster's force (delivered = gain x logged
  thrust), > 0; the problem format has no field for it, so it is reported, not written.

Arm parameters, per link ``k`` (named by the link), each a field of its ``[[manipulator.links]]``:

* ``link_drag.<link>``: the link's cross-flow drag coefficient ``drag_coefficient`` (C_D, 1),
  >= 0; a link without one (Table 1 of the paper by Reynolds number) starts from
  :data:`~uvms_opt.dynamics.hydro.CD_SUBCRITICAL`, the table's value below Re 2e5 (a 4 cm link
  at 5 m/s), and is written with the estimate;
* ``joint_damping.<link>``: the viscous friction of its joint ``joint.damping`` (N m s/rad or
  N s/m), >= 0;
* ``armature.<link>``: the rotor inertia reflected through the joint's gear ``joint.armature``
  (kg m^2 or kg), >= 0;
* ``link_added_mass.<link>``: the factor ``added_mass_scale`` (1) on the whole added-mass
  tensor of the link's cylinder (paper, Section 2.2), >= :data:`MIN_ADDED_MASS_SCALE` (the
  format needs it > 0).

These need the joint rows of the inverse dynamics, i.e. the logged joint torques.

Groups name several at once: ``added_mass``, ``linear_damping``, ``quadratic_damping``,
``restoring``, ``thruster_gain``, ``link_drag``, ``joint_damping``, ``armature``,
``link_added_mass``, ``added_mass_coupling``, ``vehicle`` (the first four) and ``arm``
(link_drag, joint_damping, armature: :data:`ARM`).

The inverse dynamics is affine in each of these (restoring: up to the parallel-axis term of the
rigid-body inertia about CO, quadratic in the CG offset, see :mod:`uvms_opt.identify.regressor`;
a link's added mass enters as ``I_a a_r + v_r x* (I_a v_r)``, linear in its factor).
"""
from __future__ import annotations

import dataclasses
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from uvms_opt.dynamics.hydro import CD_SUBCRITICAL
from uvms_opt.errors import UVMSError
from uvms_opt.robot.toml_text import toml_value

DOFS = ("surge", "sway", "heave", "roll", "pitch", "yaw")
VEHICLE_GROUPS = ("added_mass", "linear_damping", "quadratic_damping", "restoring")
#: the groups of ``--params arm``
ARM = ("link_drag", "joint_damping", "armature")
#: every per-link group (identified with the joint rows)
ARM_GROUPS = (*ARM, "link_added_mass")
COUPLING = "added_mass_coupling"
GROUPS = (*VEHICLE_GROUPS, "thruster_gain", *ARM_GROUPS, COUPLING)
#: the (i, j), i < j, of the off-diagonal added-mass elements, in order
PAIRS = tuple((i, j) for i in range(6) for j in range(i + 1, 6))
_ARM_UNITS = {"link_drag": ("1", "1"), "joint_damping": ("N m s/rad", "N s/m"), "armature": ("kg m^2", "kg"),
              "link_added_mass": ("1", "1")}
#: the size below which an arm parameter counts as zero (see :func:`floors`)
_ARM_FLOORS = {"link_drag": 0.1, "joint_damping": 0.05, "armature": 0.005, "link_added_mass": 0.1}
#: the lower bound of a link's added-mass factor (the problem format needs it > 0)
MIN_ADDED_MASS_SCALE = 0.05
#: the field of a link's ``[[manipulator.links]]`` table that each arm group sets
_ARM_FIELDS = {"link_drag": "drag_coefficient", "joint_damping": "joint.damping", "armature": "joint.armature",
               "link_added_mass": "added_mass_scale"}
RESTORING = ("net_weight", "moment_x", "moment_y", "moment_z")
_SYMBOLS = {
    "added_mass": ("X_udot", "Y_vdot", "Z_wdot", "K_pdot", "M_qdot", "N_rdot"),
    "linear_damping": ("X_u", "Y_v", "Z_w", "K_p", "M_q", "N_r"),
    "quadratic_damping": ("X_u|u|", "Y_v|v|", "Z_w|w|", "K_p|p|", "M_q|q|", "N_r|r|"),
    "restoring": ("W-B", "(W r_g - B r_b)_x", "(W r_g - B r_b)_y", "(W r_g - B r_b)_z"),
}
_UNITS = {
    "added_mass": ("kg", "kg m^2"),
    "linear_damping": ("N s/m", "N m s/rad"),
    "quadratic_damping": ("N s^2/m^2", "N m s^2/rad^2"),
}
#: the lower bound of the thruster gains (a thruster delivering less than this is failed, not weak)
MIN_GAIN = 0.05


@dataclass(frozen=True)
class Parameter:
    """One identifiable parameter (see the module docstring).

    Attributes
    ----------
    name : str
        ``group.member``, e.g. ``added_mass.surge``.
    group : str
        One of :data:`GROUPS`.
    index : int
        The DOF (0..5), the restoring component (0: ``W - B``, 1..3: moment x, y, z) or the thruster.
    symbol : str
        Fossen's name (``X_udot``) or the thruster's name.
    unit : str
    lower : float
        Lower bound (``-inf``: none).
    affine : bool
        The inverse dynamics is exactly affine in it, with a column independent of the other
        parameters' values (not so the restoring group, which moves the CG: see
        :mod:`uvms_opt.identify.regressor`).
    """

    name: str
    group: str
    index: int
    symbol: str
    unit: str
    lower: float
    affine: bool = True


def all_parameters(problem) -> tuple[Parameter, ...]:
    """Every parameter of ``problem``'s vehicle and thrusters, in a fixed order."""
    out = []
    for g in ("added_mass", "linear_damping", "quadratic_damping"):
        out += [Parameter(f"{g}.{d}", g, i, _SYMBOLS[g][i], _UNITS[g][i >= 3], 0.0) for i, d in enumerate(DOFS)]
    out += [Parameter(f"restoring.{r}", "restoring", i, _SYMBOLS["restoring"][i], "N" if i == 0 else "N m",
                      -np.inf, affine=False) for i, r in enumerate(RESTORING)]
    out += [Parameter(f"thruster_gain.{t.name}", "thruster_gain", i, t.name, "1", MIN_GAIN)
            for i, t in enumerate(problem.thrusters)]
    out += [Parameter(f"{COUPLING}.{DOFS[i]}_{DOFS[j]}", COUPLING, 6 * i + j, f"M_A[{i + 1},{j + 1}]",
                      ("kg", "kg m", "kg m^2")[(i >= 3) + (j >= 3)], -np.inf) for i, j in PAIRS]
    for g in ARM_GROUPS:
        lower = MIN_ADDED_MASS_SCALE if g == "link_added_mass" else 0.0
        out += [Parameter(f"{g}.{lk.name}", g, k, f"{lk.name} {g}", _ARM_UNITS[g][lk.joint.type == "prismatic"],
                          lower) for k, lk in enumerate(problem.manipulator.links)]
    return tuple(out)


def needs_joint_rows(params: Sequence[Parameter]) -> bool:
    """Whether ``params`` hold an arm parameter (identified from the joint rows and torques)."""
    return any(p.group in ARM_GROUPS for p in params)


def select(problem, names: str | Sequence[str]) -> tuple[Parameter, ...]:
    """The parameters named by ``names`` (a comma-separated string or a list of parameter and
    group names, see the module docstring), in the order of :func:`all_parameters`.

    Raises
    ------
    UVMSError
        A name that is neither a parameter nor a group (one line listing the valid ones), or none.
    """
    items = [s.strip() for s in (names.split(",") if isinstance(names, str) else names) if s.strip()]
    every = all_parameters(problem)
    by_name = {p.name: p for p in every}
    chosen: set[str] = set()
    for item in items:
        groups = VEHICLE_GROUPS if item == "vehicle" else ARM if item == "arm" else \
            (item,) if item in GROUPS else ()
        if groups:
            chosen |= {p.name for p in every if p.group in groups}
        elif item in by_name:
            chosen.add(item)
        else:
            like = ", ".join(next(p.name for p in every if p.group == g)
                             for g in ("added_mass", "restoring", *GROUPS[4:]) if any(p.group == g for p in every))
            raise UVMSError(f"--params: unknown parameter or group {item!r} (groups: vehicle, arm, "
                            f"{', '.join(GROUPS)}; parameters like {like})")
    if not chosen:
        raise UVMSError("--params: no parameter named")
    return tuple(p for p in every if p.name in chosen)


def _weights(problem) -> tuple[float, float]:
    """``(W, B)`` of the vehicle alone, N."""
    env, veh = problem.environment, problem.vehicle
    return veh.mass * env.gravity, env.water_density * env.gravity * veh.displaced_volume


def _restoring(problem) -> np.ndarray:
    """``[W - B, W r_g - B r_b]`` (4: N, N m body frame) of the vehicle alone."""
    veh = problem.vehicle
    W, Bw = _weights(problem)
    return np.r_[W - Bw, W * veh.center_of_gravity - Bw * veh.center_of_buoyancy]


def _arm_values(problem) -> dict[str, np.ndarray]:
    links = problem.manipulator.links
    return {"link_drag": np.array([CD_SUBCRITICAL if lk.drag_coefficient is None else lk.drag_coefficient
                                   for lk in links], float),
            "joint_damping": np.array([lk.joint.damping for lk in links], float),
            "armature": np.array([lk.joint.armature for lk in links], float),
            "link_added_mass": np.array([lk.added_mass_scale for lk in links], float)}


def values(problem, params: Sequence[Parameter]) -> np.ndarray:
    """The values of ``params`` in ``problem`` (thruster gains: 1), in their units."""
    veh = problem.vehicle
    restoring = _restoring(problem)
    table = {"added_mass": np.diag(veh.added_mass), "linear_damping": np.diag(veh.linear_damping),
             "quadratic_damping": veh.quadratic_damping, "restoring": restoring, **_arm_values(problem),
             COUPLING: veh.added_mass.ravel()}
    return np.array([table[p.group][p.index] if p.group in table else 1.0 for p in params], float)


def floors(problem, params: Sequence[Parameter]) -> np.ndarray:
    """The size below which a value counts as zero when its standard error is judged
    (:func:`uvms_opt.identify.estimate.identify`): 5 % of the rigid-body mass (kg, or inertia
    about CO, kg m^2) for added mass, and per second (linear damping) or per m/s (quadratic
    damping) for damping; 1 % of the weight ``W`` for ``W - B``, ``W`` x 5 mm for the moments;
    1 for a gain."""
    veh = problem.vehicle
    W, _ = _weights(problem)
    rigid = np.r_[np.full(3, veh.mass), np.diag(veh.inertia)]
    out = []
    for p in params:
        if p.group == "restoring":
            out.append(0.01 * W if p.index == 0 else 0.005 * W)
        elif p.group == "thruster_gain":
            out.append(1.0)
        elif p.group in ARM_GROUPS:
            out.append(_ARM_FLOORS[p.group])
        elif p.group == COUPLING:
            out.append(0.25 * np.sqrt(rigid[p.index // 6] * rigid[p.index % 6]))
        else:
            out.append(0.05 * rigid[p.index])
    return np.array(out, float)


def problem_with(problem, params: Sequence[Parameter], theta: np.ndarray):
    """``problem`` with its ``[vehicle]`` and links set to the values ``theta`` of ``params``
    (thruster gains are not problem fields and are ignored): a new
    :class:`~uvms_opt.config.problem.Problem` (its ``text`` unchanged, see :func:`file_changes`
    for that).  A link with a ``link_drag`` parameter gets a fixed ``drag_coefficient``; a
    ``link_added_mass`` value is its ``added_mass_scale`` (not checked here: the regressor's
    differences may step it anywhere)."""
    veh = problem.vehicle
    Ma, Dl, Dq = veh.added_mass.copy(), veh.linear_damping.copy(), veh.quadratic_damping.copy()
    W, Bw = _weights(problem)
    restoring = _restoring(problem)
    arm: dict[int, dict[str, float]] = {}
    for p, x in zip(params, np.asarray(theta, float)):
        if p.group == "added_mass":
            Ma[p.index, p.index] = x
        elif p.group == "linear_damping":
            Dl[p.index, p.index] = x
        elif p.group == "quadratic_damping":
            Dq[p.index] = x
        elif p.group == "restoring":
            restoring[p.index] = x
        elif p.group == COUPLING:
            Ma[p.index // 6, p.index % 6] = Ma[p.index % 6, p.index // 6] = x
        elif p.group in ARM_GROUPS:
            arm.setdefault(p.index, {})[p.group] = float(x)
    env = problem.environment
    Bw = W - restoring[0]
    new = dataclasses.replace(veh, added_mass=Ma, linear_damping=Dl, quadratic_damping=Dq,
                              displaced_volume=Bw / (env.water_density * env.gravity),
                              center_of_gravity=(restoring[1:4] + Bw * veh.center_of_buoyancy) / W)
    out = dataclasses.replace(problem, vehicle=new)
    if not arm:
        return out
    links = list(problem.manipulator.links)
    for k, changes in arm.items():
        lk = links[k]
        joint = dataclasses.replace(lk.joint, damping=changes.get("joint_damping", lk.joint.damping),
                                    armature=changes.get("armature", lk.joint.armature))
        links[k] = dataclasses.replace(lk, joint=joint, drag_coefficient=changes.get("link_drag", lk.drag_coefficient),
                                       added_mass_scale=changes.get("link_added_mass", lk.added_mass_scale))
    return dataclasses.replace(out, manipulator=dataclasses.replace(problem.manipulator, links=tuple(links)))


def file_changes(problem, params: Sequence[Parameter]) -> dict[str, list[str]]:
    """``{"vehicle.<key>": [parameter names]}``: the ``[vehicle]`` keys that the values of
    ``params`` change (thruster gains change none); ``"manipulator.links[k].<key>"`` for an arm
    parameter of link ``k`` (``drag_coefficient``, ``joint.damping``, ``joint.armature``,
    ``added_mass_scale``)."""
    keys: dict[str, list[str]] = {}
    for p in params:
        if p.group == "restoring":
            for k in (("displaced_volume",) if p.index == 0 else ()) + ("center_of_gravity",):
                keys.setdefault(f"vehicle.{k}", []).append(p.name)
        elif p.group in ARM_GROUPS:
            keys.setdefault(f"manipulator.links[{p.index}].{_ARM_FIELDS[p.group]}", []).append(p.name)
        elif p.group == COUPLING:
            keys.setdefault("vehicle.added_mass", []).append(p.name)
        elif p.group != "thruster_gain":
            keys.setdefault(f"vehicle.{p.group}", []).append(p.name)
    return keys


def file_value(problem, key: str):
    """The value of ``[vehicle] key`` of ``problem`` as the file writes it: a 6x6 matrix stays a
    matrix, 6 magnitudes stay 6 unless the matrix has off-diagonal elements (lists of floats; a
    number for ``displaced_volume``); a link value (see :func:`file_changes`) as a number."""
    if key.startswith("manipulator.links["):
        k = int(key[len("manipulator.links["):key.index("]")])
        lk = problem.manipulator.links[k]
        field = key.split("].", 1)[1]
        return float(getattr(lk.joint, field.split(".")[1]) if "." in field else getattr(lk, field))
    veh = problem.vehicle
    field = key.split(".", 1)[1]
    v = getattr(veh, field)
    if field in ("added_mass", "linear_damping"):
        try:
            raw = tomllib.loads(problem.text).get("vehicle", {}).get(field)
        except tomllib.TOMLDecodeError:
            raw = None
        matrix = (isinstance(raw, list) and bool(raw) and isinstance(raw[0], list)) or \
            bool(np.any(v != np.diag(np.diag(v))))
        return [[float(x) for x in row] for row in v] if matrix else [float(x) for x in np.diag(v)]
    if np.ndim(v) == 0:
        return float(v)
    return [float(x) for x in v]


_LINKS = re.compile(r"^\s*\[\[\s*manipulator\s*\.\s*links\s*\]\]")
#: a table header (a bare name after the bracket: not a row of a multi-line array)
_ANY_HEADER = re.compile(r"^\s*\[\[?\s*[A-Za-z_]")


def _set_line(lines: list[str], lo: int, hi: int, key: str, value, why: str) -> None:
    """``key = value   # why`` in ``lines[lo + 1:hi]`` (replaced, or inserted after line ``lo``)."""
    line = f"{key} = {toml_value(value)}   # {why}"
    own = [i for i in range(lo + 1, hi) if re.match(rf"^\s*{re.escape(key)}\s*=", lines[i])]
    if own:
        lines[own[0]] = line
    else:
        lines.insert(lo + 1, line)


def set_link_value(problem, key: str, value: float, why: str):
    """``problem`` with the link value ``key`` (``manipulator.links[k].drag_coefficient``,
    ``.added_mass_scale``, ``.joint.damping`` or ``.joint.armature``, see :func:`file_changes`)
    written into its text (a key of the link's own table on its own line, a joint key in the
    link's ``joint`` table), the line commented with ``why``, the rest of the text kept;
    validated again.

    Raises
    ------
    UVMSError
        The file's links are not written as ``[[manipulator.links]]`` tables (one line).
    """
    from uvms_opt.config.problem import parse_problem_text

    k = int(key[len("manipulator.links["):key.index("]")])
    field = key.split("].", 1)[1]
    lines = problem.text.splitlines()
    heads = [i for i, ln in enumerate(lines) if _LINKS.match(ln)]
    if k >= len(heads):
        raise UVMSError(f"{problem.path}: {key}: the file's links are not [[manipulator.links]] tables; "
                        "edit the file instead")
    lo = heads[k]
    hi = next((i for i in range(lo + 1, len(lines)) if _ANY_HEADER.match(lines[i])), len(lines))
    if "." not in field:  # a key of the link's own table
        _set_line(lines, lo, hi, field, float(value), why)
    else:
        sub = field.split(".")[1]
        inline = next((i for i in range(lo + 1, hi) if re.match(r"^\s*joint\s*=\s*\{", lines[i])), None)
        if inline is not None:
            joint = tomllib.loads(lines[inline].split("#", 1)[0])["joint"]
            joint[sub] = float(value)
            lines[inline] = f"joint = {toml_value(joint)}   # {why}"
        elif hi < len(lines) and re.match(r"^\s*\[\s*manipulator\s*\.\s*links\s*\.\s*joint\s*\]", lines[hi]):
            end = next((i for i in range(hi + 1, len(lines)) if _ANY_HEADER.match(lines[i])), len(lines))
            _set_line(lines, hi, end, sub, float(value), why)
        else:
            raise UVMSError(f"{problem.path}: {key}: link {k + 1} has no joint table to write into; edit the file")
    return parse_problem_text("\n".join(lines) + "\n", file=problem.path)


__all__ = ["ARM", "ARM_GROUPS", "COUPLING", "DOFS", "GROUPS", "MIN_ADDED_MASS_SCALE", "MIN_GAIN", "PAIRS",
           "Parameter", "RESTORING", "VEHICLE_GROUPS", "all_parameters", "file_changes", "file_value", "floors",
           "needs_joint_rows", "problem_with", "select", "set_link_value", "values"]
