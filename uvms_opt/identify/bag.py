"""A ROS 2 bag (rosbag2 folder or its ``.mcap``) read for identification through a bag mapping
(:class:`uvms_opt.replay.mapping.BagMapping`): the same :class:`~uvms_opt.replay.runs.RunLogs`
a simulation run file gives (:func:`uvms_opt.identify.data.load_run`), so that everything after
reading is shared.

* the pose (``nav_msgs/Odometry`` or ``geometry_msgs/PoseStamped``) and the body velocity
  (the Odometry's twist, or ``geometry_msgs/TwistStamped``), in REP-103 frames (an ENU world,
  a FLU body: converted to NED and FRD by :mod:`uvms_opt.results.ros2_frames`' own matrices) or
  already in NED/FRD;
* ``sensor_msgs/JointState`` position and velocity, in the problem's joint order (or the
  mapping's ``joints`` names);
* ``std_msgs/Float64MultiArray`` thrust per thruster (N, the problem's ``[[thrusters]]``
  order): the wrench on the vehicle is ``B f`` (:class:`~uvms_opt.dynamics.actuation.ThrusterActuation`),
  each message held for the mapping's ``hold`` (default: the topic's median period).

Times are the bag's receive times (ns).  The velocity, joint and thrust topics are interpolated
linearly at the pose topic's times (an exact copy when they share them, as an export's do),
and all of them onto a uniform grid of the pose topic's median period when its samples are not
uniform.  Bad input is one line (:class:`~uvms_opt.replay.logs.LogError`): not a bag, a topic
the mapping names that the bag lacks (naming the topics it has), a topic of another type, a
joint count or names other than the problem's (a bag of another robot), a thrust width other
than the problem's thruster count.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from uvms_opt.dynamics.actuation import ThrusterActuation
from uvms_opt.replay import frames
from uvms_opt.replay.logs import JointLog, LogError, PoseLog
from uvms_opt.replay.mapping import BAG_TOPIC_TYPES, BagMapping
from uvms_opt.replay.runs import RunLogs
from uvms_opt.replay.smoothing import resample
from uvms_opt.results.ros2_frames import R_ENU_NED, R_FRD_FLU, frd_to_flu

_NS = 1e-9
#: s, how far sample times may be from a uniform grid and still be used as they are
UNIFORM_TOL = 1e-6


def _reader(path):
    from rosbags.highlevel import AnyReader

    p = Path(path)
    if not p.exists():
        raise LogError(str(path), "", "no such bag (a rosbag2 folder or its .mcap file)")
    try:
        reader = AnyReader([p])
        reader.open()
    except Exception as e:  # rosbags raises its own error classes for every kind of unreadable bag
        raise LogError(str(path), "", f"not a readable ROS 2 bag ({type(e).__name__}: {e})") from None
    return reader


def _topic(reader, path, mapping: BagMapping, key: str):
    name = mapping.topics[key]
    conns = [c for c in reader.connections if c.topic == name]
    if not conns:
        have = ", ".join(sorted({c.topic for c in reader.connections}))
        raise LogError(str(path), name, f"the topic the mapping {mapping.name} names as {key} is not in the bag "
                                        f"(it has {have})")
    if conns[0].msgtype not in BAG_TOPIC_TYPES[key]:
        raise LogError(str(path), name, f"type {conns[0].msgtype}, expected {' or '.join(BAG_TOPIC_TYPES[key])}")
    out = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=conns)]
    if len(out) < 2:
        raise LogError(str(path), name, f"{len(out)} messages")
    return np.array([t for t, _ in out], float) * _NS, [m for _, m in out]


def _xyz(v) -> list[float]:
    return [v.x, v.y, v.z]


def _pose(msgs):
    poses = [m.pose.pose if hasattr(m, "child_frame_id") else m.pose for m in msgs]
    p = np.array([_xyz(x.position) for x in poses])
    quat = np.array([[x.orientation.w, x.orientation.x, x.orientation.y, x.orientation.z] for x in poses])
    return p, frames.quaternion_rotations(quat / np.linalg.norm(quat, axis=1, keepdims=True))


def _twist(msgs) -> np.ndarray:
    tw = [m.twist.twist if hasattr(m, "child_frame_id") else m.twist for m in msgs]
    return np.array([_xyz(x.linear) + _xyz(x.angular) for x in tw])


def _joints(path, mapping: BagMapping, problem, msgs) -> tuple[np.ndarray, np.ndarray]:
    name = mapping.topics["joint_states"]
    n = problem.n_joints
    names = list(msgs[0].name)
    if mapping.joints is not None:
        missing = [j for j in mapping.joints if j not in names]
        if missing or len(mapping.joints) != n:
            raise LogError(str(path), name, f"joints {', '.join(missing) or mapping.joints} of the mapping not in "
                                            f"the messages ({', '.join(names)}), or not {n} (a bag of another robot?)")
        idx = [names.index(j) for j in mapping.joints]
    elif len(names) != n:
        raise LogError(str(path), name, f"{len(names)} joints ({', '.join(names)}), the problem {problem.name} has "
                                        f"{n}: a bag of another robot?")
    else:
        idx = list(range(n))
    try:
        q = np.array([[m.position[i] for i in idx] for m in msgs], float)
        qd = np.array([[m.velocity[i] for i in idx] for m in msgs], float)
    except IndexError:
        raise LogError(str(path), name, "a message without position or velocity for every joint") from None
    return q, qd


def read_bag_logs(path, problem, mapping: BagMapping) -> tuple[RunLogs, np.ndarray]:
    """The run logs and per-thruster forces (n, m; N) of a ROS 2 bag (see the module docstring).

    Raises
    ------
    LogError
        One line: see the module docstring.
    """
    reader = _reader(path)
    try:
        t_p, pose_msgs = _topic(reader, path, mapping, "pose")
        t_v, vel_msgs = _topic(reader, path, mapping, "velocity")
        t_j, joint_msgs = _topic(reader, path, mapping, "joint_states")
        t_f, thrust_msgs = _topic(reader, path, mapping, "thrust")
        q, qdot = _joints(path, mapping, problem, joint_msgs)
    finally:
        reader.close()
    f = np.array([np.asarray(m.data, float) for m in thrust_msgs])
    if f.ndim != 2 or f.shape[1] != len(problem.thrusters):
        raise LogError(str(path), mapping.topics["thrust"], f"{f.shape[-1] if f.ndim == 2 else '?'} thrusts per "
                                                            f"message, the problem {problem.name} has "
                                                            f"{len(problem.thrusters)} thrusters")
    p, R = _pose(pose_msgs)
    nu = _twist(vel_msgs)
    if mapping.frames == "rep103":  # map ENU -> NED, base_link FLU -> FRD (both maps are their own inverses)
        p, R, nu = p @ R_ENU_NED.T, R_ENU_NED @ R @ R_FRD_FLU, frd_to_flu(nu)
    period = float(np.median(np.diff(t_p)))
    grid = t_p[0] + period * np.arange(int(np.floor((t_p[-1] - t_p[0]) / period + 1e-9)) + 1)
    if len(grid) == len(t_p) and np.max(np.abs(grid - t_p)) < UNIFORM_TOL:
        grid = t_p
    else:  # the pose resampled too: its rotation through the interpolated (and re-orthogonalised) Euler angles
        eta = frames.eta_from(p, R)
        eta[:, 3:6] = np.unwrap(eta[:, 3:6], axis=0)
        eta = resample(t_p, eta, grid)
        p, R = eta[:, 0:3], frames.euler_rotations(eta[:, 3:6])
    eta = frames.eta_from(p, R)

    def at(t, y):
        return y if t is grid or (len(t) == len(grid) and np.max(np.abs(t - grid)) < UNIFORM_TOL) \
            else resample(t, y, np.clip(grid, t[0], t[-1]))

    nu, q, qdot, f = at(t_v, nu), at(t_j, q), at(t_j, qdot), at(t_f, f)
    wrench = f @ ThrusterActuation.from_problem(problem).B.T
    hold = mapping.hold if mapping.hold is not None else float(np.median(np.diff(t_f)))
    file = str(path)
    logs = RunLogs(file, JointLog(file, grid, q), PoseLog(file, grid, p, R, eta, len(grid), 0), qdot, nu, wrench,
                   hold, period, np.asarray(mapping.current, float), False, problem.name, (), "")
    return logs, f


def read_bag_joint_torque(path, problem, mapping: BagMapping, grid: np.ndarray) -> np.ndarray:
    """The joint efforts (n, N; N m or N) of the bag's ``joint_states`` topic at the times
    ``grid`` (s; those of :func:`read_bag_logs`)."""
    reader = _reader(path)
    try:
        t_j, msgs = _topic(reader, path, mapping, "joint_states")
    finally:
        reader.close()
    name = mapping.topics["joint_states"]
    names = list(msgs[0].name)
    idx = [names.index(j) for j in mapping.joints] if mapping.joints is not None else list(range(problem.n_joints))
    try:
        tq = np.array([[m.effort[i] for i in idx] for m in msgs], float)
    except IndexError:
        raise LogError(str(path), name, "a message without an effort for every joint (needed for arm "
                                        "parameters)") from None
    if len(t_j) == len(grid) and np.max(np.abs(t_j - grid)) < UNIFORM_TOL:
        return tq
    return resample(t_j, tq, np.clip(grid, t_j[0], t_j[-1]))


__all__ = ["UNIFORM_TOL", "read_bag_joint_torque", "read_bag_logs"]
