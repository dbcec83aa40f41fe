"""Load-time constants of the manipulator links (numpy): joint placement, joint motion subspace,
rigid-body and added inertia, centres of mass and buoyancy, drag points, and an optional
end-effector payload.  Built once by :class:`~uvms_opt.dynamics.model.UVMSModel`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from uvms_opt.dynamics import hydro
from uvms_opt.dynamics import spatial as sp
from uvms_opt.dynamics.backend import NUMPY


@dataclass(frozen=True)
class LinkConst:
    """Load-time constants of link k (numpy; frame k is the link frame, lengths m).

    The parent-to-link transform is ``T(R_pre, p_pre) Motion(axis, q + offset) T(R_post, p_post)``
    (:class:`uvms_opt.config.system.JointPlacement`)."""

    prismatic: bool
    axis: np.ndarray  # (3,) unit joint axis, joint frame
    R_pre: np.ndarray  # (3, 3) joint frame axes in the parent link frame
    p_pre: np.ndarray  # (3,) joint frame origin in the parent link frame, m
    R_post: np.ndarray  # (3, 3) link frame axes in the moved joint frame
    p_post: np.ndarray  # (3,) link frame origin in the moved joint frame, m
    offset: float  # rad or m, added to q
    S: np.ndarray  # (6,) joint motion subspace in link frame k
    I_rb: np.ndarray  # (6, 6) about frame k origin
    I_a: np.ndarray  # (6, 6) added mass about frame k origin
    com: np.ndarray
    cob: np.ndarray
    mass: float
    buoyancy_mass: float  # rho * volume (kg), 0 when dry
    drag: tuple  # DragPoint list


def link_constants(lk, env, man, added_mass_scale: float, damping_scale: float,
                   mass_scale: float = 1.0) -> LinkConst:
    """The constants of one ``[[manipulator.links]]`` entry ``lk``, in the water of ``env`` when
    ``env.hydrodynamics`` (added mass of its cylinder, drag points of ``man.drag_model``), with
    the added mass and every damping coefficient scaled, and the link's mass and inertia
    times ``mass_scale`` (its added mass, whose axial term is 10 % of the link's mass, stays
    that of the nominal mass).

    The motion subspace: the joint moves the frame after ``Motion`` with twist ``[0; a]``
    (revolute, axis ``a`` through its origin) or ``[a; 0]`` (prismatic); seen in the link
    frame, displaced by ``(R_post, p_post)``, that is ``[R_post^T (a x p_post); R_post^T a]``
    or ``[R_post^T a; 0]``.

    The added-mass tensor (6, 6, about the link frame origin, link axes) is the cylinder's
    (:func:`~uvms_opt.dynamics.hydro.cylinder_added_mass`) times ``added_mass_scale *
    lk.added_mass_scale``: the model's factor times the link's own (``problems/README.md``).
    """
    pl = lk.placement
    axis = np.asarray(pl.axis, float)
    R_pre, p_pre = sp.rpy_matrix(NUMPY, *pl.origin.rpy), np.asarray(pl.origin.position, float)
    R_post, p_post = sp.rpy_matrix(NUMPY, *pl.post.rpy), np.asarray(pl.post.position, float)
    prismatic = pl.type == "prismatic"
    if prismatic:
        S = np.concatenate([R_post.T @ axis, np.zeros(3)])
    else:
        S = np.concatenate([R_post.T @ np.cross(axis, p_post), R_post.T @ axis])
    mass = mass_scale * lk.mass
    I_rb = sp.rigid_inertia(NUMPY, mass, lk.center_of_mass, mass_scale * np.asarray(lk.inertia))
    wet, rho = bool(env.hydrodynamics), env.water_density
    if wet:
        cyl = lk.cylinder
        Ic = hydro.cylinder_added_mass(lk.mass, rho, cyl.radius, cyl.length)
        # the model-wide factor (a perturbed plant) composes with the file's per-link factor
        k_a = added_mass_scale * lk.added_mass_scale
        I_a = k_a * sp.transport_inertia(NUMPY, Ic, sp.rotation_from_axis(cyl.axis), cyl.center)
        drag = tuple(hydro.drag_points(lk, rho, env.kinematic_viscosity, man.drag_model, man.strip_points,
                                       scale=damping_scale))
    else:
        I_a, drag = np.zeros((6, 6)), ()
    return LinkConst(prismatic, axis, R_pre, p_pre, R_post, p_post, float(pl.offset), S, I_rb, 0.5 * (I_a + I_a.T),
                     np.asarray(lk.center_of_mass, float), np.asarray(lk.center_of_buoyancy, float),
                     mass, rho * lk.displaced_volume if wet else 0.0, drag)


def with_payload(lc: LinkConst, mass: float, buoyancy_mass: float, point: np.ndarray) -> LinkConst:
    """Link constants ``lc`` with a point mass ``mass`` (kg) and the buoyancy ``buoyancy_mass``
    (rho V, kg) of its displaced volume, both at ``point`` (link frame, m), rigidly attached.

    Spatial inertias about a common origin add (Featherstone 2008, Sec. 2.13): the point mass
    contributes ``rigid_inertia(mass, point, 0)``, which is the parallel-axis term; weight and
    buoyancy act at the combined centres ``(m c + m_p p) / (m + m_p)`` and
    ``(rho V c_B + rho V_p p) / (rho V + rho V_p)``.  The payload carries no added mass or drag
    of its own: the link's cylinder keeps them.
    """
    point = np.asarray(point, float)
    m = lc.mass + mass
    com = (lc.mass * lc.com + mass * point) / m
    bm = lc.buoyancy_mass + buoyancy_mass
    cob = (lc.buoyancy_mass * lc.cob + buoyancy_mass * point) / bm if bm > 0 else lc.cob
    I_rb = lc.I_rb + sp.rigid_inertia(NUMPY, mass, point, np.zeros((3, 3)))
    return dataclasses.replace(lc, I_rb=I_rb, com=com, mass=m, buoyancy_mass=bm, cob=cob)


__all__ = ["LinkConst", "link_constants", "with_payload"]
