"""The mapping file of a replay: which CSV columns hold the joint angles and the vehicle pose,
in which units and frames (TOML, ``version = 1``).

A mapping has three tables (the shipped ``mappings/hinsdale.toml`` is a commented example):

``[joints]``
    ``time`` (column name) and ``time_unit`` (``s``, ``ms``, ``us``, ``ns``); ``max_gap`` (s, the
    longest interval between two samples); ``[[joints.columns]]``, one per joint of the problem
    in its order: ``column``, ``unit`` (``rad``/``deg``, ``m``/``mm`` for a prismatic joint),
    ``sign`` (+-1) and ``offset`` (rad or m): ``q = sign * value * unit + offset``;
    ``pattern`` (optional, fnmatch) names every joint column of the log: each must be mapped or
    listed in ``ignored`` (a log of another robot is then refused); ``limit_margin`` (rad or m):
    a position beyond the problem's joint limits by more is refused as a unit error.
``[pose]``
    ``time``, ``time_unit``, ``max_gap`` (s); ``position`` (3 columns) and ``position_unit``
    (``m``, ``cm``, ``mm``); ``orientation`` = ``"quaternion"`` with ``orientation_columns`` in
    the order w, x, y, z, or ``"euler_zyx"`` with columns roll, pitch, yaw and ``angle_unit``;
    ``[pose.frames]``: ``capture_in_ned`` and ``body_in_marker`` (rpy, rad) and ``body_origin``
    (m), see :mod:`uvms_opt.replay.frames`; sanity bounds ``max_distance`` (m from the capture
    origin), ``max_tilt`` (rad of roll or pitch, FRD), optionally ``max_jump`` (rad) and
    ``max_jump_rate`` (rad/s) of the attitude-continuity test of marker swaps
    (:func:`uvms_opt.replay.logs.continuity_mask`), and ``max_dropped_fraction``.
``[files]`` (optional, for a folder of trials)
    ``joints`` and ``pose``: file-name patterns with one ``*`` (e.g. ``"*_joint_states.csv"``);
    the part the ``*`` stands for is the trial's name, and a trial is a joint log and a pose log
    of the same name.
``[smoothing]`` (optional)
    The Savitzky-Golay differentiator of the joint angles: ``window`` (s), ``order``, ``rate``
    (Hz of the uniform grid the log is resampled on); see :mod:`uvms_opt.replay.smoothing`.

A ROS 2 bag's mapping (:class:`BagMapping`, :func:`load_bag_mapping`, for ``uvms-opt identify
--mapping``) names the bag's topics instead: ``[topics]`` pose, velocity, joint_states, thrust.

Every defect is a one-line :class:`~uvms_opt.errors.ProblemError` naming the file and the field.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from uvms_opt.config.problem import parse_toml
from uvms_opt.config.table import Table
from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import NUMPY
from uvms_opt.errors import ProblemError
from uvms_opt.replay.smoothing import Smoothing

FORMAT_VERSION = 1
#: the mapping used when none is given: the Hinsdale pool trials' CSV logs
DEFAULT_MAPPING = "hinsdale"
MAX_MAPPING_BYTES = 1 << 20

TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
LENGTH_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180}
JOINT_UNITS = {**ANGLE_UNITS, "m": 1.0, "mm": 1e-3}
ORIENTATIONS = ("quaternion", "euler_zyx")


@dataclass(frozen=True)
class JointColumn:
    """One joint of the problem: ``q = sign * value * scale + offset`` (rad or m)."""

    column: str
    unit: str
    scale: float  #: unit -> SI
    sign: float
    offset: float  #: rad or m


@dataclass(frozen=True)
class JointMapping:
    time: str
    time_scale: float  #: time unit -> s
    max_gap: float  #: s
    columns: tuple[JointColumn, ...]
    pattern: str | None  #: fnmatch of the log's joint columns (None: not checked)
    ignored: tuple[str, ...]
    limit_margin: float  #: rad or m


@dataclass(frozen=True)
class PoseMapping:
    time: str
    time_scale: float
    max_gap: float  #: s
    position: tuple[str, ...]  #: 3 columns, x y z
    position_scale: float  #: unit -> m
    orientation: str  #: "quaternion" or "euler_zyx"
    orientation_columns: tuple[str, ...]  #: w, x, y, z or roll, pitch, yaw
    angle_scale: float  #: for euler_zyx
    capture_in_ned: np.ndarray  #: (3, 3) R_NC: v_ned = R_NC v_capture
    body_in_marker: np.ndarray  #: (3, 3) R_MB: v_marker = R_MB v_frd
    body_origin: np.ndarray  #: (3,) CO in the marker body's frame, m
    max_distance: float  #: m
    max_tilt: float  #: rad
    max_jump: float | None  #: rad (None: no continuity test)
    max_jump_rate: float  #: rad/s
    max_dropped_fraction: float


@dataclass(frozen=True)
class LogMapping:
    """A parsed mapping file (see the module docstring)."""

    name: str
    file: str
    joints: JointMapping
    pose: PoseMapping
    smoothing: Smoothing
    files: tuple[str, str] | None = None  #: joint-log and pose-log name patterns (one ``*`` each)


def _scale(t: Table, key: str, units: dict[str, float], default: str) -> tuple[str, float]:
    u = t.string(key, default, choices=tuple(units))
    return u, units[u]


def _names(t: Table, key: str, n: int | None = None) -> tuple[str, ...]:
    v = t.get(key)
    if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v) or (n is not None and len(v) != n):
        t.fail(key, f"expected a list of {n or 'some'} column names, got {v!r}")
    return tuple(v)


def _joints(t: Table) -> JointMapping:
    time = t.string("time")
    _, ts = _scale(t, "time_unit", TIME_UNITS, "s")
    cols = []
    for ct in t.tables("columns"):
        unit, sc = _scale(ct, "unit", JOINT_UNITS, "rad")
        sign = ct.number("sign", 1.0)
        if sign not in (1.0, -1.0):
            ct.fail("sign", f"must be 1 or -1, got {sign:g}")
        cols.append(JointColumn(ct.string("column"), unit, sc, sign, ct.number("offset", 0.0)))
        ct.finish()
    if not cols:
        t.fail("columns", "at least one [[joints.columns]] entry is required")
    pattern = t.string("pattern") if t.has("pattern") else None
    ignored = _names(t, "ignored") if t.has("ignored") else ()
    m = JointMapping(time, ts, t.number("max_gap", positive=True), tuple(cols), pattern, ignored,
                     t.number("limit_margin", 0.05, nonneg=True))
    t.finish()
    return m


def _rotation(t: Table, key: str) -> np.ndarray:
    return np.asarray(sp.rpy_matrix(NUMPY, *t.array(key, (3,), np.zeros(3))))


def _pose(t: Table) -> PoseMapping:
    time = t.string("time")
    _, ts = _scale(t, "time_unit", TIME_UNITS, "s")
    _, ps = _scale(t, "position_unit", LENGTH_UNITS, "m")
    kind = t.string("orientation", "quaternion", choices=ORIENTATIONS)
    ocols = _names(t, "orientation_columns", 4 if kind == "quaternion" else 3)
    _, ans = _scale(t, "angle_unit", ANGLE_UNITS, "rad")
    ft = t.table("frames", {})
    frames = (_rotation(ft, "capture_in_ned"), _rotation(ft, "body_in_marker"),
              ft.array("body_origin", (3,), np.zeros(3)))
    ft.finish()
    frac = t.number("max_dropped_fraction", 0.1, nonneg=True)
    if frac >= 1:
        t.fail("max_dropped_fraction", f"must be below 1, got {frac:g}")
    m = PoseMapping(time, ts, t.number("max_gap", positive=True), _names(t, "position", 3), ps, kind, ocols,
                    ans, *frames, t.number("max_distance", 1.0e3, positive=True),
                    t.number("max_tilt", math.pi / 2, positive=True),
                    t.number("max_jump", positive=True) if t.has("max_jump") else None,
                    t.number("max_jump_rate", 0.0, nonneg=True), frac)
    t.finish()
    return m


def _smoothing(t: Table) -> Smoothing:
    d = Smoothing()
    s = Smoothing(t.number("window", d.window, positive=True), t.integer("order", d.order, lo=1, hi=7),
                  t.number("rate", d.rate, positive=True))
    t.finish()
    if s.window_samples() < s.order + 2:
        t.fail("window", f"{s.window:g} s at {s.rate:g} Hz is {s.window_samples()} samples, fewer than order + 2 "
                         f"= {s.order + 2}")
    return s


def _files(t: Table) -> tuple[str, str] | None:
    if not t.data:
        return None
    pats = (t.string("joints"), t.string("pose"))
    for key, pat in zip(("joints", "pose"), pats):
        if pat.count("*") != 1 or "/" in pat:
            t.fail(key, f"a file-name pattern with exactly one '*' (no folder), got {pat!r}")
    t.finish()
    return pats


def parse_mapping(data: dict, file: str) -> LogMapping:
    """Validate a parsed mapping document (see the module docstring)."""
    top = Table(data, "", file)
    version = top.integer("version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        top.fail("version", f"unsupported mapping version {version} (this toolkit reads version {FORMAT_VERSION})")
    m = LogMapping(top.string("name", Path(file).stem), file, _joints(top.table("joints")), _pose(top.table("pose")),
                   _smoothing(top.table("smoothing", {})), _files(top.table("files", {})))
    top.string("description", "")
    top.finish()
    return m


def resolve_mapping_path(path: str | Path | None) -> Path:
    """A mapping file, or the name of a shipped one (``None``: :data:`DEFAULT_MAPPING`)."""
    p = Path(DEFAULT_MAPPING if path is None else path)
    if p.exists() or p.suffix == ".toml" or len(p.parts) > 1:
        return p
    cand = resources.files("uvms_opt.replay") / "mappings" / f"{p.name}.toml"
    return Path(str(cand)) if cand.is_file() else p


def load_mapping(path: str | Path | None = None) -> LogMapping:
    """Load and validate a mapping file (a path, or the name of a shipped mapping; default
    :data:`DEFAULT_MAPPING`).  Raises :class:`~uvms_opt.errors.ProblemError`."""
    data, p = _read_mapping(path)
    return parse_mapping(data, str(p))


def _read_mapping(path: str | Path | None) -> tuple[dict, Path]:
    """The parsed TOML of a mapping file (a path or a shipped name) and its path."""
    p = resolve_mapping_path(path)
    try:
        if not p.is_file():
            raise ProblemError(str(p), "", "cannot read the mapping file (not a regular file)")
        if p.stat().st_size > MAX_MAPPING_BYTES:
            raise ProblemError(str(p), "", f"too large for a mapping file (limit {MAX_MAPPING_BYTES} bytes)")
        raw = p.read_bytes()
    except OSError as e:
        raise ProblemError(str(p), "", f"cannot read the mapping file ({e.strerror or e})") from None
    data, _ = parse_toml(raw, str(p))
    return data, p


# --------------------------------------------------------------------------- ROS 2 bags
#: the frames a bag's pose and body velocity are in
BAG_FRAMES = ("rep103", "ned")
#: the message types each bag topic may have
BAG_TOPIC_TYPES = {
    "pose": ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped"),
    "velocity": ("nav_msgs/msg/Odometry", "geometry_msgs/msg/TwistStamped"),
    "joint_states": ("sensor_msgs/msg/JointState",),
    "thrust": ("std_msgs/msg/Float64MultiArray",),
}


@dataclass(frozen=True)
class BagMapping:
    """A ROS 2 bag's mapping (``[topics]`` table, ``version = 1``; shipped: ``uvms_opt_ros2``,
    the topics of ``uvms-opt export --ros2``).

    ``[topics]``: ``pose`` (``nav_msgs/Odometry`` or ``geometry_msgs/PoseStamped``: the vehicle's
    pose), ``velocity`` (``nav_msgs/Odometry`` twist or ``geometry_msgs/TwistStamped``: the body
    velocity, in the body frame), ``joint_states`` (``sensor_msgs/JointState``: position and
    velocity of the problem's joints, in its order or named by ``joints``), ``thrust``
    (``std_msgs/Float64MultiArray``: each thruster's force, N, in the problem's ``[[thrusters]]``
    order).  ``frames``: ``"rep103"`` (an ENU world frame and a FLU body frame, REP-103 as the
    export writes them) or ``"ned"`` (NED and FRD, uvms_opt's own).  ``hold`` (s, optional):
    how long each thrust message is held (default: the thrust topic's median period).
    ``current`` (3, NED m/s, optional): the water velocity of the run (default still water).
    """

    name: str
    file: str
    topics: dict[str, str]
    frames: str
    joints: tuple[str, ...] | None
    hold: float | None
    current: np.ndarray


def parse_bag_mapping(data: dict, file: str) -> BagMapping:
    """Validate a parsed bag mapping document (see :class:`BagMapping`)."""
    top = Table(data, "", file)
    version = top.integer("version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        top.fail("version", f"unsupported mapping version {version} (this toolkit reads version {FORMAT_VERSION})")
    t = top.table("topics")
    topics = {k: t.string(k) for k in BAG_TOPIC_TYPES}
    t.finish()
    joints = _names(top, "joints") if top.has("joints") else None
    m = BagMapping(top.string("name", Path(file).stem), file, topics,
                   top.string("frames", "rep103", choices=BAG_FRAMES), joints,
                   top.number("hold", positive=True) if top.has("hold") else None,
                   top.array("current", (3,), np.zeros(3)))
    top.string("description", "")
    top.finish()
    return m


def load_bag_mapping(path: str | Path) -> BagMapping:
    """Load and validate a bag mapping file (a path, or the name of a shipped mapping).
    Raises :class:`~uvms_opt.errors.ProblemError`."""
    data, p = _read_mapping(path)
    return parse_bag_mapping(data, str(p))


__all__ = ["BAG_FRAMES", "BAG_TOPIC_TYPES", "DEFAULT_MAPPING", "BagMapping", "JointColumn", "JointMapping",
           "LogMapping", "PoseMapping", "load_bag_mapping", "load_mapping", "parse_bag_mapping", "parse_mapping",
           "resolve_mapping_path"]
