"""The physical system of a problem file: ``[environment]``, ``[vehicle]``, ``[manipulator]``
and ``[[thrusters]]``, as frozen dataclasses, and their parsers.

Each parser reads one table through a :class:`~uvms_opt.config.table.Table` and checks the
physics as well as the form: positive masses, volumes and added-mass factors, symmetric
positive-definite inertias satisfying the triangle inequality, positive semi-definite added
mass and damping, nonzero directions, ordered limits, unique names.  Optional keys take their
defaults from the dataclass fields.  Frames: earth NED, vehicle body FRD with origin CO, link k
in DH frame {k} (standard Spong convention) or, for a general joint (``origin`` and ``axis``, URDF
conventions), in its joint frame (``problems/README.md``).  Both forms are converted to one
:class:`JointPlacement`, which is all the model reads.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from uvms_opt.config.table import REQUIRED, TOML_KEY, Table, field_default, format_values, suggest, zeros_factory

TASK_NAMES = ("x", "y", "z", "wx", "wy", "wz")
DEFAULT_TASK_ORDER = ("x", "y", "z", "wz", "wy", "wx")
DragModel = Literal["lumped", "strip"]
JointType = Literal["revolute", "prismatic", "continuous"]
JOINT_TYPES: tuple[JointType, ...] = get_args(JointType)
DRAG_MODELS: tuple[DragModel, ...] = get_args(DragModel)
# Axial drag of a blunt-ended cylinder, Hoerner (1965) "Fluid-Dynamic Drag", Fig. 3-33.
DEFAULT_AXIAL_DRAG_COEFFICIENT = 0.82
MAX_LINKS = 8
URDF_DEFAULT_AXIS = np.array([1.0, 0.0, 0.0])  # a URDF <joint> without <axis> turns about x
# Display box of the vehicle (length x width x height, m) when [vehicle] box is omitted: the
# BlueROV2 Heavy's outer dimensions, 457 x 575 x 254 mm (Blue Robotics' BlueROV2 Heavy spec).
VEHICLE_BOX_DEFAULT = np.array([0.457, 0.575, 0.254])


# --------------------------------------------------------------------------- data
@dataclass(frozen=True)
class Environment:
    """Water and gravity. ``current`` is the earth-frame (NED) water velocity, m/s."""

    water_density: float  #: kg/m^3
    gravity: float  #: m/s^2
    kinematic_viscosity: float  #: m^2/s
    current: np.ndarray = field(default_factory=zeros_factory(3))  #: (3,) NED, m/s
    hydrodynamics: bool = True  #: False: every water effect off (the dry system)


@dataclass(frozen=True)
class Vehicle:
    """Rigid vehicle (Fossen's 6-DOF model). Body frame FRD, origin CO."""

    mass: float  #: kg
    inertia: np.ndarray  #: (3, 3) kg m^2 about the centre of gravity, body axes
    center_of_gravity: np.ndarray  #: (3,) body frame, m
    center_of_buoyancy: np.ndarray  #: (3,) body frame, m
    displaced_volume: float  #: m^3
    added_mass: np.ndarray  #: (6, 6) positive-magnitude added mass about CO (kg, kg m, kg m^2)
    linear_damping: np.ndarray  #: (6, 6) N s/m, N m s/rad
    quadratic_damping: np.ndarray  #: (6,) D = diag(Dq |nu_r|), N s^2/m^2, N m s^2/rad^2
    #: (3,) display size [length x, width y, height z] of the box drawn for the vehicle in
    #: Foxglove's 3D view, m, centred on CO, body axes; no effect on the dynamics
    box: np.ndarray = field(default_factory=lambda: VEHICLE_BOX_DEFAULT.copy())


@dataclass(frozen=True)
class DH:
    """Standard (Spong) Denavit-Hartenberg parameters: A = Rz(q+theta_offset) Tz(d) Tx(a) Rx(alpha)."""

    a: float  #: m
    alpha: float  #: rad
    d: float  #: m
    theta_offset: float = 0.0  #: rad


@dataclass(frozen=True)
class Frame:
    """A fixed frame: ``position`` (m) and ``rpy`` (rad, R = Rz(yaw) Ry(pitch) Rx(roll))."""

    position: np.ndarray = field(default_factory=zeros_factory(3))
    rpy: np.ndarray = field(default_factory=zeros_factory(3))


@dataclass(frozen=True)
class JointPlacement:
    """Where joint k sits and how it moves: the transform from the parent link frame (the
    manipulator base frame {0} for link 1) to link k's frame at joint coordinate ``q`` is

        T(q) = T(origin) * Motion(axis, q + offset) * T(post)

    ``Motion`` a rotation by ``q + offset`` (rad) about ``axis`` (revolute) or a translation by
    ``q + offset`` (m) along it (prismatic), ``axis`` a unit vector in the joint frame.  A URDF
    joint is ``origin`` = its ``<origin>``, ``post`` = identity (the link frame is the joint
    frame); a standard DH row A = Rz(q + theta_offset) Tz(d) Tx(a) Rx(alpha) is ``origin`` =
    identity, ``axis`` = z, ``offset`` = theta_offset, ``post`` = Tz(d) Tx(a) Rx(alpha) (for a
    prismatic DH joint ``q`` adds to ``d``: ``offset`` = d, ``post`` = Tx(a) Rx(alpha)).
    """

    type: Literal["revolute", "prismatic"]
    axis: np.ndarray  #: (3,) unit vector, joint frame
    origin: Frame = field(default_factory=Frame)  #: joint frame in the parent link frame
    post: Frame = field(default_factory=Frame)  #: link frame in the moved joint frame
    offset: float = 0.0  #: rad (revolute) or m (prismatic), added to q


def dh_placement(dh: DH, joint_type: str = "revolute") -> JointPlacement:
    """The :class:`JointPlacement` of a standard DH row (revolute, or prismatic along z)."""
    z, twist = np.array([0.0, 0.0, 1.0]), np.array([dh.alpha, 0.0, 0.0])
    if joint_type == "prismatic":
        return JointPlacement("prismatic", z, Frame(), Frame(np.array([dh.a, 0.0, 0.0]), twist), dh.d)
    return JointPlacement("revolute", z, Frame(), Frame(np.array([dh.a, 0.0, dh.d]), twist), dh.theta_offset)


@dataclass(frozen=True)
class Cylinder:
    """Hydrodynamic shape of a link, in its link frame."""

    radius: float  #: m
    length: float  #: m
    axis: np.ndarray  #: (3,) unit vector, link frame
    center: np.ndarray  #: (3,) link frame, m
    #: (3,) unit vector normal to ``axis``, link frame: the first of the two normal axes on
    #: which the cross-flow drag and the normal skin friction act (componentwise, as in the
    #: paper); None: ``z x axis`` (``x x axis`` for an axis near z), see ``problems/README.md``
    normal: np.ndarray | None = None

    @property
    def volume(self) -> float:
        """Volume pi r^2 L, m^3."""
        return math.pi * self.radius**2 * self.length


@dataclass(frozen=True)
class Joint:
    """Joint limits, in the joint's units: rad, rad/s, N m for a revolute joint, m, m/s, N for a
    prismatic one.  A continuous joint is a revolute one with infinite ``lower``/``upper``."""

    lower: float  #: rad or m (-inf: unlimited)
    upper: float  #: rad or m (+inf: unlimited)
    max_velocity: float  #: rad/s or m/s
    max_torque: float  #: N m or N (effort limit)
    armature: float = 0.0  #: kg m^2 (kg), rotor inertia reflected through the gear (on M's joint diagonal)
    damping: float = 0.0  #: N m s/rad (N s/m), viscous joint friction (on D's joint diagonal)
    type: JointType = "revolute"  #: as written in the file ("continuous" keeps infinite limits)


@dataclass(frozen=True)
class Link:
    """One manipulator link k, rigidly attached to its link frame: DH frame {k} (at joint k+1)
    for a ``dh`` link, the joint frame of joint k for an ``origin``/``axis`` link.

    ``placement`` is the one form the model reads; ``dh`` is the row it came from (None for a
    general joint).  The fields after ``displaced_volume`` are keyword-only."""

    name: str
    placement: JointPlacement = field(metadata={TOML_KEY: "dh"})  #: read from ``dh`` or ``origin`` + ``axis``
    mass: float  #: kg
    center_of_mass: np.ndarray  #: (3,) link frame, m
    inertia: np.ndarray  #: (3, 3) kg m^2 about the centre of mass, link axes
    cylinder: Cylinder
    center_of_buoyancy: np.ndarray  #: (3,) link frame, m
    displaced_volume: float  #: m^3
    #: cross-flow C_D; None = Table 1 by Reynolds number
    drag_coefficient: float | None = field(default=None, kw_only=True)
    #: axial C_D on the end area pi r^2
    axial_drag_coefficient: float = field(default=DEFAULT_AXIAL_DRAG_COEFFICIENT, kw_only=True)
    #: (3,) linear D_S along the cylinder axes [axial, normal, normal], N s/m
    skin_friction: np.ndarray = field(default_factory=zeros_factory(3), kw_only=True)
    #: factor (> 0, 1) on the whole added-mass tensor of the link's cylinder (paper, Sec. 2.2)
    added_mass_scale: float = field(default=1.0, kw_only=True)
    joint: Joint = field(kw_only=True)
    #: the DH row, when the file gave one (the file's ``dh`` is documented with ``placement``)
    dh: DH | None = field(default=None, kw_only=True, metadata={TOML_KEY: "dh"})


@dataclass(frozen=True)
class Manipulator:
    """Serial arm of revolute and prismatic joints mounted on the vehicle."""

    base: Frame  #: frame {0} in the vehicle body frame
    end_effector: Frame  #: tool frame in the last link frame {N}
    links: tuple[Link, ...]
    task: tuple[str, ...]  #: earth-frame end-effector velocity components used as task (len N when N <= 6)
    drag_model: DragModel = "lumped"  #: "lumped" (paper) or "strip"
    strip_points: int = 3  #: Gauss points per link of the strip model


@dataclass(frozen=True)
class Thruster:
    """A fixed thruster: force ``f * direction`` applied at ``position`` (body frame)."""

    name: str
    position: np.ndarray  #: (3,) body frame, m
    direction: np.ndarray  #: (3,) unit vector, body frame
    max_thrust: float  #: N
    min_thrust: float  #: N
    failed: bool = False  #: out of service from the start of every run


# --------------------------------------------------------------------------- checks
def _inertia(t: Table, key: str) -> np.ndarray:
    """A rigid-body inertia (3 principal values or 3x3): symmetric, positive definite, triangle inequality."""
    a = t.array_or(key, [(3,), (3, 3)])
    J = np.diag(a) if a.shape == (3,) else a
    if not np.allclose(J, J.T, rtol=0, atol=1e-12 * max(1.0, np.abs(J).max())):
        t.fail(key, "inertia matrix must be symmetric")
    ev = np.linalg.eigvalsh(J)
    if ev.min() <= 0:
        t.fail(key, f"inertia must be positive definite (principal moments {format_values(ev)})")
    tol = 1e-9 * ev.sum()
    for i in range(3):
        if ev[i] > ev[(i + 1) % 3] + ev[(i + 2) % 3] + tol:
            t.fail(key, f"principal moments {format_values(ev)} violate the triangle inequality (I1 + I2 >= I3)")
    return J


def _six(t: Table, key: str, *, diagonal_only: bool = False) -> np.ndarray:
    """A 6x6 added-mass or damping matrix (6 magnitudes >= 0 or symmetric positive semi-definite)."""
    a = t.array_or(key, [(6,), (6, 6)])
    if a.shape == (6,):
        if np.any(a < 0):
            t.fail(key, "values are positive magnitudes; negative entries are not allowed "
                        "(enter Fossen's derivatives X_udot, X_u, ... without their minus sign)")
        return np.diag(a)
    if not np.allclose(a, a.T, rtol=0, atol=1e-12 * max(1.0, np.abs(a).max())):
        t.fail(key, "6x6 matrix must be symmetric")
    if diagonal_only and np.any(a - np.diag(np.diag(a))):
        t.fail(key, "as a matrix it must be diagonal (the quadratic model is diag(D_q |nu_r|))")
    ev = np.linalg.eigvalsh(a)
    if ev.min() < -1e-12 * max(1.0, abs(ev).max()):
        t.fail(key, f"6x6 matrix must be positive semi-definite (smallest eigenvalue {ev.min():.3g})")
    return a


def _unit_vector(t: Table, key: str, default=REQUIRED) -> np.ndarray:
    v = t.array(key, (3,), default)
    if np.linalg.norm(v) < 1e-12:
        t.fail(key, "must be a nonzero vector")
    return v / np.linalg.norm(v)


# --------------------------------------------------------------------------- parsers
def parse_environment(t: Table) -> Environment:
    env = Environment(
        water_density=t.number("water_density", positive=True),
        gravity=t.number("gravity", nonneg=True),
        kinematic_viscosity=t.number("kinematic_viscosity", positive=True),
        current=t.array("current", (3,), field_default(Environment, "current")),
        hydrodynamics=t.boolean("hydrodynamics", field_default(Environment, "hydrodynamics")),
    )
    t.finish()
    return env


def parse_vehicle(t: Table) -> Vehicle:
    v = Vehicle(
        mass=t.number("mass", positive=True),
        inertia=_inertia(t, "inertia"),
        center_of_gravity=t.array("center_of_gravity", (3,)),
        center_of_buoyancy=t.array("center_of_buoyancy", (3,)),
        displaced_volume=t.number("displaced_volume", positive=True),
        added_mass=_six(t, "added_mass"),
        linear_damping=_six(t, "linear_damping"),
        quadratic_damping=np.diag(_six(t, "quadratic_damping", diagonal_only=True)).copy(),
        box=t.array("box", (3,), field_default(Vehicle, "box")),
    )
    if not np.all(v.box > 0):
        t.fail("box", f"every side must be > 0, got {format_values(v.box)}")
    t.finish()
    return v


def _frame(t: Table) -> Frame:
    f = Frame(t.array("position", (3,), field_default(Frame, "position")),
              t.array("rpy", (3,), field_default(Frame, "rpy")))
    t.finish()
    return f


def _joint(t: Table) -> Joint:
    jtype = t.choice("type", JOINT_TYPES, field_default(Joint, "type"))
    if jtype == "continuous":
        for key in ("lower", "upper"):
            if t.has(key):
                t.fail(key, "a continuous joint has no position limits (use type = \"revolute\" to give them)")
        lower, upper = -math.inf, math.inf
    else:
        lower, upper = t.number("lower"), t.number("upper")
    j = Joint(lower, upper, t.number("max_velocity", positive=True),
              t.number("max_torque", positive=True),
              t.number("armature", field_default(Joint, "armature"), nonneg=True),
              t.number("damping", field_default(Joint, "damping"), nonneg=True), jtype)
    if not j.lower < j.upper:
        t.fail("lower", f"lower limit {j.lower:g} must be below upper limit {j.upper:g}")
    t.finish()
    return j


def _placement(t: Table, joint: Joint) -> tuple[JointPlacement, DH | None]:
    """The joint placement of a link table: ``dh`` (standard DH) or ``origin`` + ``axis``
    (URDF conventions), exactly one of the two."""
    moving: Literal["revolute", "prismatic"] = "prismatic" if joint.type == "prismatic" else "revolute"
    if t.has("dh"):
        for key in ("origin", "axis"):
            if t.has(key):
                t.fail(key, "give either dh or origin/axis for a link, not both")
        dt = t.table("dh")
        dh = DH(dt.number("a"), dt.number("alpha"), dt.number("d"),
                dt.number("theta_offset", field_default(DH, "theta_offset")))
        dt.finish()
        return dh_placement(dh, moving), dh
    if not (t.has("origin") or t.has("axis")):
        t.fail("dh", "missing: each link needs its joint placement, dh = {...} or origin = {...} and axis")
    ot = t.table("origin", {})
    origin = Frame(ot.array("xyz", (3,), field_default(Frame, "position")),
                   ot.array("rpy", (3,), field_default(Frame, "rpy")))
    ot.finish()
    axis = _unit_vector(t, "axis", URDF_DEFAULT_AXIS)
    return JointPlacement(moving, axis, origin), None


def _link(t: Table, index: int) -> Link:
    name = t.string("name", f"link{index + 1}")
    joint = _joint(t.table("joint"))
    placement, dh = _placement(t, joint)
    mass = t.number("mass", positive=True)
    com = t.array("center_of_mass", (3,))
    inertia = _inertia(t, "inertia")
    ct = t.table("cylinder")
    cyl = Cylinder(ct.number("radius", positive=True), ct.number("length", positive=True),
                   _unit_vector(ct, "axis"), ct.array("center", (3,)))
    if ct.has("normal"):
        n = _unit_vector(ct, "normal")
        n = n - (n @ cyl.axis) * cyl.axis
        if np.linalg.norm(n) < 1e-6:
            ct.fail("normal", "must not be parallel to the cylinder axis")
        cyl = dataclasses.replace(cyl, normal=n / np.linalg.norm(n))
    ct.finish()
    cd = (t.number("drag_coefficient", nonneg=True) if t.has("drag_coefficient")
          else field_default(Link, "drag_coefficient"))
    lk = Link(name, placement, mass, com, inertia, cyl,
              center_of_buoyancy=t.array("center_of_buoyancy", (3,), cyl.center),
              displaced_volume=t.number("displaced_volume", cyl.volume, positive=True),
              drag_coefficient=cd,
              axial_drag_coefficient=t.number("axial_drag_coefficient", field_default(Link, "axial_drag_coefficient"),
                                              nonneg=True),
              skin_friction=t.vector("skin_friction", 3, field_default(Link, "skin_friction"), nonneg=True),
              added_mass_scale=t.number("added_mass_scale", field_default(Link, "added_mass_scale"), positive=True),
              joint=joint, dh=dh)
    t.finish()
    return lk


def _task(t: Table, n: int) -> tuple[str, ...]:
    """``task``: exactly min(n, 6) distinct names of :data:`TASK_NAMES` (default: the first of
    :data:`DEFAULT_TASK_ORDER`)."""
    task = t.get("task", list(DEFAULT_TASK_ORDER[: min(n, 6)]))
    if not isinstance(task, list) or not all(isinstance(x, str) for x in task):
        t.fail("task", f"expected a list of names from {list(TASK_NAMES)}")
    for x in task:
        if x not in TASK_NAMES:
            t.fail("task", f"unknown task component {x!r}" + suggest(x, TASK_NAMES))
    if len(set(task)) != len(task) or len(task) != min(n, 6):
        t.fail("task", f"needs exactly {min(n, 6)} distinct components for {n} joints, got {task}")
    return tuple(task)


def parse_manipulator(t: Table) -> Manipulator:
    base = _frame(t.table("base"))
    ee = _frame(t.table("end_effector", {}))
    lts = t.tables("links")
    if not 1 <= len(lts) <= MAX_LINKS:
        t.fail("links", f"need between 1 and {MAX_LINKS} links, got {len(lts)}")
    links = tuple(_link(lt, i) for i, lt in enumerate(lts))
    names = [lk.name for lk in links]
    if len(set(names)) != len(names):
        t.fail("links", f"link names must be unique, got {names}")
    m = Manipulator(base, ee, links, _task(t, len(links)),
                    t.choice("drag_model", DRAG_MODELS, field_default(Manipulator, "drag_model")),
                    t.integer("strip_points", field_default(Manipulator, "strip_points"), lo=1, hi=8))
    t.finish()
    return m


def _thruster(t: Table, i: int) -> Thruster:
    th = Thruster(t.string("name", f"T{i + 1}"), t.array("position", (3,)), _unit_vector(t, "direction"),
                  t.number("max_thrust"), t.number("min_thrust"),
                  t.boolean("failed", field_default(Thruster, "failed")))
    if not th.min_thrust < th.max_thrust:
        t.fail("min_thrust", f"min_thrust {th.min_thrust:g} must be below max_thrust {th.max_thrust:g}")
    t.finish()
    return th


def parse_thrusters(top: Table) -> tuple[Thruster, ...]:
    """The ``[[thrusters]]`` of the top-level table: at least one, unique names."""
    ths = tuple(_thruster(t, i) for i, t in enumerate(top.tables("thrusters")))
    if not ths:
        top.fail("thrusters", "at least one [[thrusters]] entry is required")
    names = [t.name for t in ths]
    if len(set(names)) != len(names):
        top.fail("thrusters", f"thruster names must be unique, got {names}")
    return ths
