"""Reading a URDF into the serial chain of an underwater arm (:func:`read_chain`).

The file is read by :func:`uvms_opt.robot.urdf_file.load_urdf` (xacro expanded, strict XML
and attribute checks, then ``yourdfpy``).  The links must form one tree.  Between the
``base`` link and the ``tip`` link the movable joints (revolute, continuous, prismatic) are
the joints of the arm; every other joint below the base is *fixed*: a fixed joint, a mimic
joint (held at its offset), a joint below the tip (held at 0, or the limit nearest 0), and
its child is merged into the body of its parent (mass, centre of mass and inertia combined
exactly; collision shapes kept).  A movable joint on a side branch between base and tip, a
planar or floating joint, a kinematic loop, an axis of zero length, a non-positive mass or
inertia, a link of the arm without ``<inertial>``: each is a
:class:`~uvms_opt.errors.ProblemError` naming the file and the element.

Frames (URDF conventions): a body's frame is the frame of its first link, the child link
frame of the joint that moves it (= that joint's frame); ``rpy`` is ``R = Rz(y) Ry(p) Rx(r)``;
transforms are 4x4 homogeneous matrices (m).  Collision shapes are kept as bounding
cylinders, volumes and centroids in the body frame (:mod:`uvms_opt.robot.geometry`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uvms_opt.errors import ProblemError
from uvms_opt.robot.exporter import END_EFFECTOR
from uvms_opt.robot.geometry import (
    MassProperties,
    Shape,
    axis_motion,
    bounding_cylinder,
    check_inertial,
    inertial_in_body,
    link_shapes,
    merge_mass,
    solid_cylinder,
)
from uvms_opt.robot.urdf_file import load_urdf

URDF_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
MOVABLE_TYPES = ("revolute", "continuous", "prismatic")


# --------------------------------------------------------------------------- data
@dataclass(frozen=True)
class Body:
    """The links rigidly joined into one body (the first one gives the frame), their merged
    mass properties (None: massless) and collision shapes."""

    links: tuple[str, ...]
    masses: tuple[tuple[str, float], ...]  #: (link, kg) of each link with a mass, merged
    inertial: MassProperties | None
    shapes: tuple[Shape, ...]
    estimated: tuple[str, ...] = ()  #: links whose inertial was estimated from their collision geometry
    notes: tuple[str, ...] = ()
    #: the problem keys of a ``<uvms_opt kind="link">`` element (export-urdf), points and
    #: directions in the body frame: name, cylinder, center_of_buoyancy, displaced_volume, ...
    hydro: dict[str, Any] | None = None

    @property
    def name(self) -> str:
        return self.links[0]


@dataclass(frozen=True)
class ChainJoint:
    """A movable joint of the arm: ``origin`` (4x4) is its frame in the parent body frame
    (fixed joints on the way composed in), ``axis`` a unit vector in its own frame; limits in
    rad, rad/s, N m (m, m/s, N for a prismatic joint), None where the URDF gives none."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float | None
    upper: float | None
    velocity: float | None
    effort: float | None
    damping: float = 0.0  #: <dynamics damping>, N m s/rad or N s/m
    composed: tuple[str, ...] = ()  #: fixed joints composed into ``origin``
    armature: float = 0.0  #: kg m^2 (kg), from a ``<uvms_opt kind="joint">`` element


@dataclass(frozen=True)
class Chain:
    """The serial chain of a URDF from ``base`` to ``tip``: ``joints[k]`` moves
    ``bodies[k + 1]``; ``bodies[0]`` is the base body (fixed to the vehicle).  ``tip_frame``
    is the tip link in the last body frame, ``root_to_base`` the base link in the URDF root
    frame and ``poses`` every link in the root frame (joints at their reference values)."""

    file: str
    robot: str
    root: str
    base: str
    tip: str
    joints: tuple[ChainJoint, ...]
    bodies: tuple[Body, ...]
    tip_frame: np.ndarray
    root_to_base: np.ndarray
    poses: dict[str, np.ndarray] = field(repr=False)
    notes: tuple[str, ...] = ()
    #: the ``<uvms_opt>`` attributes by ``(tag, name)`` (export-urdf's extension elements)
    extensions: dict[tuple[str, str], dict[str, str]] = field(default_factory=dict, repr=False)


# --------------------------------------------------------------------------- the tree
def _fail(file: str, where: str, reason: str) -> ProblemError:
    return ProblemError(file, where, reason)


class _Tree:
    """Links and joints of a URDF, checked to form one tree (no loop, one root)."""

    def __init__(self, robot, file: str):
        self.file = file
        self.links: dict[str, Any] = {}
        self.joints: dict[str, Any] = {}
        self.parent: dict[str, Any] = {}  # child link -> its joint
        self.children: dict[str, list[Any]] = {}
        for lk in robot.links:
            if lk.name in self.links:
                raise _fail(file, f"link '{lk.name}'", "defined twice (link names must be unique)")
            self.links[lk.name] = lk
            self.children[lk.name] = []
        for j in robot.joints:
            self._add(j)
        roots = [n for n in self.links if n not in self.parent]
        if len(roots) != 1:
            raise _fail(file, "", "loop: every link has a parent joint (a closed kinematic loop)" if not roots
                        else f"several root links ({', '.join(roots)}): the links must form one tree")
        self.root = roots[0]
        seen = set(self.subtree(self.root))
        if len(seen) != len(self.links):
            lost = [n for n in self.links if n not in seen]
            raise _fail(file, f"link '{lost[0]}'", f"loop: links {lost} are not connected to the root "
                                                   f"'{self.root}' (a closed kinematic loop)")

    def _add(self, j) -> None:
        where = f"joint '{j.name}'"
        if j.name in self.joints:
            raise _fail(self.file, where, "defined twice (joint names must be unique)")
        if j.type not in URDF_JOINT_TYPES:
            raise _fail(self.file, f"{where} type",
                        f"unknown joint type {j.type!r} (URDF: {', '.join(URDF_JOINT_TYPES)})")
        for role, name in (("parent", j.parent), ("child", j.child)):
            if name not in self.links:
                raise _fail(self.file, f"{where} {role}", f"no link '{name}' in the file")
        if j.child in self.parent:
            raise _fail(self.file, f"link '{j.child}'", f"loop: two parent joints ('{self.parent[j.child].name}' "
                                                        f"and '{j.name}'); a URDF is a tree")
        if j.parent == j.child:
            raise _fail(self.file, where, f"loop: link '{j.child}' is its own parent")
        self.joints[j.name] = j
        self.parent[j.child] = j
        self.children[j.parent].append(j)

    def subtree(self, link: str) -> list[str]:
        """``link`` and every link below it (depth first)."""
        out, todo = [], [link]
        while todo:
            n = todo.pop()
            out.append(n)
            todo += [j.child for j in reversed(self.children[n])]
        return out

    def path(self, base: str, tip: str) -> list[Any]:
        """The joints from ``base`` down to ``tip`` (ProblemError unless tip is below base)."""
        out, n = [], tip
        while n != base:
            if n not in self.parent:
                raise _fail(self.file, f"tip link '{tip}'", f"is not below the base link '{base}'")
            out.append(self.parent[n])
            n = self.parent[n].parent
        return out[::-1]

    def ancestors(self, link: str) -> list[str]:
        out = []
        while link in self.parent:
            link = self.parent[link].parent
            out.append(link)
        return out


def _axis(j, file: str) -> np.ndarray:
    a = np.asarray(j.axis, float)
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise _fail(file, f"joint '{j.name}' axis", "zero length")
    return a / n


def _origin(j) -> np.ndarray:
    return np.eye(4) if j.origin is None else np.asarray(j.origin, float)


def _is_active(j) -> bool:
    return j.type in MOVABLE_TYPES and j.mimic is None


def _held_value(j) -> float:
    """The value a movable joint outside the arm is held at: its mimic offset, else 0 or the
    limit nearest 0."""
    if j.mimic is not None:
        return float(j.mimic.offset or 0.0)
    lim = j.limit
    if j.type == "continuous" or lim is None:
        return 0.0
    lo = -math.inf if lim.lower is None else lim.lower
    hi = math.inf if lim.upper is None else lim.upper
    return float(min(max(0.0, lo), hi))



def _numbers(attrs: dict[str, str], key: str, n: int, where: str, file: str) -> np.ndarray | None:
    if key not in attrs:
        return None
    try:
        v = np.array([float(x) for x in attrs[key].split()])
    except ValueError:
        v = np.zeros(0)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise _fail(file, f"{where} uvms_opt {key}", f"expected {n} finite number(s), got {attrs[key]!r}")
    return v


def link_extension(attrs: dict[str, str], T: np.ndarray, where: str, file: str) -> dict[str, Any]:
    """The problem keys of a ``<uvms_opt kind="link">`` element, its points and directions
    moved from the link frame into the body frame (``T``: the link in the body frame)."""
    R, p = T[:3, :3], T[:3, 3]
    out: dict[str, Any] = {"name": attrs["name"]} if "name" in attrs else {}
    for key, n, kind in (("cylinder_radius", 1, ""), ("cylinder_length", 1, ""), ("cylinder_axis", 3, "axis"),
                         ("cylinder_normal", 3, "axis"), ("cylinder_center", 3, "point"),
                         ("center_of_buoyancy", 3, "point"), ("displaced_volume", 1, ""), ("drag_coefficient", 1, ""),
                         ("axial_drag_coefficient", 1, ""), ("skin_friction", 3, ""), ("added_mass_scale", 1, "")):
        v = _numbers(attrs, key, n, where, file)
        if v is not None:
            out[key] = R @ v if kind == "axis" else R @ v + p if kind == "point" else v if n == 3 else float(v[0])
    return out


# --------------------------------------------------------------------------- the chain
@dataclass
class _BodyParts:
    links: list[str] = field(default_factory=list)
    parts: list[tuple[str, MassProperties]] = field(default_factory=list)
    shapes: list[Shape] = field(default_factory=list)
    estimated: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    hydro: dict[str, Any] | None = None


class _Walker:
    """Assigns every link below the base to a body (see :func:`read_chain`)."""

    def __init__(self, tree: _Tree, base: str, tip: str, estimate_inertia: bool, density: float, urdf_dir: Path,
                 extensions: dict[tuple[str, str], dict[str, str]]):
        self.tree, self.base, self.tip, self.file, self.ext = tree, base, tip, tree.file, extensions
        self.on_path = {j.name for j in tree.path(base, tip)}
        self.estimate, self.density, self.urdf_dir = estimate_inertia, density, urdf_dir
        self.bodies = [_BodyParts()]
        self.joints: list[ChainJoint] = []
        self.tip_frame = np.eye(4)

    def run(self) -> None:
        todo: list[tuple[str, int, np.ndarray, bool, tuple[str, ...]]] = [(self.base, 0, np.eye(4), False, ())]
        while todo:
            name, b, T, below, via = todo.pop()
            self._add_link(name, b, T)
            if name == self.tip:
                self.tip_frame = T
            for j in reversed(self.tree.children[name]):
                role, value = self._role(j, below or name == self.tip, b)
                if role == "active":
                    self.joints.append(self._chain_joint(j, T @ _origin(j), via))
                    self.bodies.append(_BodyParts())
                    todo.append((j.child, len(self.bodies) - 1, np.eye(4), False, ()))
                else:
                    move = np.eye(4) if j.type == "fixed" else axis_motion(j.type, _axis(j, self.file), value)
                    todo.append((j.child, b, T @ _origin(j) @ move, below or name == self.tip, via + (j.name,)))

    def _role(self, j, below: bool, b: int) -> tuple[str, float]:
        """``("active", 0)`` for a joint of the arm, else ``("held", value)``."""
        if j.type == "fixed":
            return "held", 0.0
        where = f"joint '{j.name}'"
        if j.type not in MOVABLE_TYPES:
            raise _fail(self.file, f"{where} type", f"unsupported joint type '{j.type}' (an arm takes revolute, "
                                                    "continuous, prismatic and fixed joints)")
        _axis(j, self.file)
        if j.mimic is not None:
            v = _held_value(j)
            self.bodies[b].notes.append(f"mimic joint '{j.name}' (of '{j.mimic.joint}') held at its offset {v:g} "
                                        "(the coupling is not modelled)")
            return "held", v
        if j.name in self.on_path:
            return "active", 0.0
        if below:
            v = _held_value(j)
            self.bodies[b].notes.append(f"joint '{j.name}' ({j.type}, below the tip '{self.tip}') held at {v:g}")
            return "held", v
        raise _fail(self.file, where, f"branch: a {j.type} joint on a side branch at link '{j.parent}'; the movable "
                                      f"joints from base '{self.base}' to tip '{self.tip}' must form a serial chain "
                                      "(choose another --tip, or make it a fixed joint)")

    def _chain_joint(self, j, origin: np.ndarray, via: tuple[str, ...]) -> ChainJoint:
        lim = j.limit

        def get(k: str) -> float | None:
            return None if lim is None or getattr(lim, k) is None else float(getattr(lim, k))
        damping = 0.0 if j.dynamics is None or j.dynamics.damping is None else float(j.dynamics.damping)
        arm = _numbers(self.ext.get(("joint", j.name), {}), "armature", 1, f"joint '{j.name}'", self.file)
        return ChainJoint(j.name, j.type, j.parent, j.child, origin, _axis(j, self.file), get("lower"),
                          get("upper"), get("velocity"), get("effort"), damping, via,
                          0.0 if arm is None else float(arm[0]))

    def _add_link(self, name: str, b: int, T: np.ndarray) -> None:
        body, lk = self.bodies[b], self.tree.links[name]
        body.links.append(name)
        shapes, notes = link_shapes(lk, T, self.urdf_dir, self.file)
        body.shapes += shapes
        body.notes += notes
        if ("link", name) in self.ext and body.hydro is None and b > 0:
            body.hydro = link_extension(self.ext[("link", name)], T, f"link '{name}'", self.file)
        if lk.inertial is not None:
            check_inertial(lk.inertial, f"link '{name}'", self.file)
            body.parts.append((name, inertial_in_body(lk, T)))
        elif b > 0 and shapes and self.estimate:
            r, length, u, c = bounding_cylinder(shapes)
            body.parts.append((name, solid_cylinder(self.density * sum(s.volume for s in shapes), r, length, u, c)))
            body.estimated.append(name)
        elif b > 0 and shapes:
            raise _fail(self.file, f"link '{name}'", "no <inertial>: give its mass and inertia, or pass "
                                                     "--estimate-inertia to estimate them from its collision geometry")

    def body(self, b: int) -> Body:
        bp = self.bodies[b]
        merged = merge_mass([p for _, p in bp.parts])
        where = f"link '{bp.links[0]}'"
        if b > 0 and merged is None:
            raise _fail(self.file, where, f"no <inertial>: the body moved by joint '{self.joints[b - 1].name}' "
                                          f"(links {', '.join(bp.links)}) has no mass and no collision geometry "
                                          "to estimate one from")
        if b > 0 and merged is not None:
            ev = np.linalg.eigvalsh(merged.inertia)
            if ev.min() <= 1e-12 * max(float(ev.max()), 1e-300):
                raise _fail(self.file, f"{where} inertial/inertia", f"not positive definite (principal moments "
                                                                    f"{', '.join(f'{v:.6g}' for v in ev)} kg m^2 "
                                                                    f"of links {', '.join(bp.links)})")
        return Body(tuple(bp.links), tuple((n, p.mass) for n, p in bp.parts), merged, tuple(bp.shapes),
                    tuple(bp.estimated), tuple(bp.notes), bp.hydro)


def _default_tip(tree: _Tree, base: str) -> str:
    """The end of the one chain below ``base``: the child link of the one movable (non-mimic)
    joint with no movable joint below it, then down its fixed joints while each link has exactly
    one child joint and it is fixed (a tool frame, as a ROS user names the chain's tip)."""
    active = [j for n in tree.subtree(base) for j in tree.children[n] if _is_active(j)]
    if not active:
        raise _fail(tree.file, f"base link '{base}'", "no movable joint (revolute, continuous, prismatic) below it")
    inner = set()
    for j in active:
        n = j.parent
        while n != base:
            pj = tree.parent[n]
            if _is_active(pj):
                inner.add(pj.name)
            n = pj.parent
    ends = [j.child for j in active if j.name not in inner]
    if len(ends) > 1:
        raise _fail(tree.file, "tip", f"several chain ends below base '{base}' ({', '.join(map(repr, ends))}); "
                                      "choose one with --tip")
    tip = ends[0]
    while len(tree.children[tip]) == 1 and tree.children[tip][0].type == "fixed":
        tip = tree.children[tip][0].child
    return tip


def _known_link(tree: _Tree, name: str, role: str) -> str:
    if name not in tree.links:
        names = list(tree.links)
        shown = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
        raise _fail(tree.file, f"{role} link '{name}'", f"not in the file (links: {shown})")
    return name


def _poses(tree: _Tree) -> dict[str, np.ndarray]:
    """Every link in the root frame, movable joints at their held values (0 or the limit nearest 0)."""
    poses = {tree.root: np.eye(4)}
    for name in tree.subtree(tree.root):
        for j in tree.children[name]:
            move = (axis_motion(j.type, _axis(j, tree.file), _held_value(j)) if j.type in MOVABLE_TYPES
                    else np.eye(4))
            poses[j.child] = poses[name] @ _origin(j) @ move
    return poses


def read_chain(path: str | Path, *, tip: str | None = None, base: str | None = None, estimate_inertia: bool = False,
               density: float = 1000.0) -> Chain:
    """The serial chain of the URDF (or xacro) file ``path`` from ``base`` to ``tip``.

    Parameters
    ----------
    path : path-like
        The URDF file.
    tip, base : str, optional
        Link names; default: the root link as base, and as tip the child of the one movable
        joint below the base with no movable joint below it (a URDF written by export-urdf:
        its ``arm_base`` and ``end_effector``).
    estimate_inertia : bool
        A link of the arm without ``<inertial>`` gets a solid cylinder (its collision
        geometry's bounding cylinder) of ``density`` times its collision volume (kg/m^3,
        default that of fresh water: neutrally buoyant) instead of an error.
    density : float
        See ``estimate_inertia``.

    Raises
    ------
    ProblemError
        One line naming the file and the element, for every defect in the module docstring.
    """
    loaded = load_urdf(path)
    robot = loaded.urdf.robot
    tree = _Tree(robot, str(path))
    exported = [n for (tag, n), a in loaded.extensions.items() if tag == "link" and a.get("kind") == "manipulator"]
    if base is None:  # a URDF of export-urdf: its arm base frame, and its tool frame as the tip
        base = exported[0] if len(exported) == 1 else tree.root
        if len(exported) == 1 and tip is None and END_EFFECTOR in tree.links:
            tip = END_EFFECTOR
    base = _known_link(tree, base, "base")
    tip = _default_tip(tree, base) if tip is None else _known_link(tree, tip, "tip")
    walker = _Walker(tree, base, tip, estimate_inertia, density, Path(path).resolve().parent, loaded.extensions)
    if not walker.on_path:
        raise _fail(tree.file, f"tip link '{tip}'", f"is the base link '{base}'; the arm needs a movable joint")
    walker.run()
    if not walker.joints:
        raise _fail(tree.file, f"tip link '{tip}'", f"no movable joint between base '{base}' and it")
    bodies = tuple(walker.body(b) for b in range(len(walker.bodies)))
    poses = _poses(tree)
    notes = []
    if any(tree.parent[n].type in MOVABLE_TYPES for n in [base, *tree.ancestors(base)] if n in tree.parent):
        notes.append(f"movable joints between the root '{tree.root}' and the base '{base}' are taken at 0 "
                     "(or the limit nearest 0) for the mount")
    return Chain(str(path), str(robot.name), tree.root, base, tip, tuple(walker.joints), bodies, walker.tip_frame,
                 poses[base], poses, tuple(notes), loaded.extensions)
