r"""The rig's multibody in pybullet: one fixed-base reduced-coordinate tree.

Built from a :class:`~aptlab.facility.Facility` (every dimension, mass and stiffness
comes from it). The tree, parent first (trolley i = 1..n, side s = left, right):

``base (ground)``
  ``rotor`` -- revolute about the facility z axis: central shaft and the rigid arms.
    per trolley, six joints in series give the chassis all six degrees of freedom
    relative to its arm (the rails and bearings are force elements, not joints):

    ``c_x`` prismatic along the trolley x axis (tangential, direction of travel)
    ``c_y`` prismatic along y (towards the shaft)
    ``c_yaw`` revolute about z
    ``c_z`` prismatic along z (heave: the rails are vertical and frictionless)
    ``c_roll`` revolute about x
    ``chassis`` revolute about y (pitch); carries the chassis and its steel blocks
      per side: ``arm`` revolute about y at the trailing-arm pivot, ahead of the
      wheel; ``knuckle`` revolute about the vertical kingpin through the wheel
      centre; ``wheel`` revolute about the axle (spin).

Frames: the facility frame F has its origin on the shaft axis at pavement
level, z up. The trolley frame T_i sits at angle theta_i on the track radius R at
pavement level with x forward (counter-clockwise tangent), y to the left (towards the
shaft, so the left wheel is the inner one) and z up. The chassis joints sit at the
sprung mass's centre of gravity; the wheel centres lie on the arm line (x_T = 0), so
that an unsteered wheel has no built-in slip angle (twin.md 2.3 item 2).

Only the five links between an arm and its chassis (``c_x`` .. ``c_roll``) are not
physical: they carry :data:`CHAIN_LINK_MASS_KG` each, taken off the chassis for the two
below the heave joint so that the mass standing on the tyres is exactly W/g.

This module and :mod:`aptlab.twin.sim` are the only ones importing pybullet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from aptlab.twin._pybullet import pb

from aptlab.facility import Facility
from aptlab.units import G_MPS2

CHAIN_LINK_MASS_KG = 1.0
"""Mass of each massless-in-principle link of the six-joint chassis chain [kg]."""

CHAIN_LINK_INERTIA_KGM2 = 0.01
"""Rotational inertia of each chain link about each axis [kg m^2]."""

ROTOR_MASS_KG = 8000.0
"""Shaft and arms [kg]: only loads the (unreported) vertical shaft reaction."""


@dataclass(frozen=True)
class RigGeometry:
    """Derived geometry and masses of one trolley, in the trolley frame T [m, kg].

    Attributes
    ----------
    cg_height_m : float
        Chassis centre of gravity above the pavement at static equilibrium.
    wheel_centre_height_m : float
        Wheel centre above the pavement at static equilibrium: R0 - W/(2 k_t).
    side_y_m : tuple of float
        Lateral position of the left and right wheel centres (+b/2, -b/2).
    arm_length_m : float
        Trailing-arm pivot to wheel centre; the pivot is ahead (+x) of the wheel.
    chassis_mass_kg, arm_mass_kg, knuckle_mass_kg, wheel_mass_kg : float
        Body masses; the chassis mass is what remains of W/g.
    spring_preload_N : float
        Spring force at the wheel centre at static equilibrium (arm horizontal):
        W/2 less the unsprung weight, so the static ride height is the design one.
    bearing_pos_m : numpy.ndarray
        (n_bearings, 3) bearing positions relative to the chassis centre of gravity.
    """

    cg_height_m: float
    wheel_centre_height_m: float
    side_y_m: tuple[float, float]
    arm_length_m: float
    chassis_mass_kg: float
    arm_mass_kg: float
    knuckle_mass_kg: float
    wheel_mass_kg: float
    spring_preload_N: float
    bearing_pos_m: np.ndarray

    @classmethod
    def from_facility(cls, facility: Facility) -> "RigGeometry":
        trolley, tyre, susp = facility.trolley, facility.tyre, facility.suspension
        rails = facility.rail_bearings
        m_total = trolley.mass_kg
        m_arm = susp.trailing_arm_mass_kg
        m_knuckle = susp.knuckle_mass_kg
        m_wheel = facility.wheel_mass_kg
        if m_wheel <= 0.0:
            raise ValueError(f"{facility.source}: unsprung_mass_kg = {trolley.unsprung_mass_kg} "
                             f"leaves no wheel mass after half the arm and the knuckle")
        # everything below the heave joint stands on the tyres: the c_z and c_roll links, chassis,
        # two arms, knuckles and wheels must add up to W/g exactly
        m_chassis = m_total - 2.0 * (m_arm + m_knuckle + m_wheel) - 2.0 * CHAIN_LINK_MASS_KG
        wheel_load_N = 0.5 * trolley.static_load_N
        h_w = tyre.unloaded_radius_m - wheel_load_N / tyre.radial_stiffness_N_per_m
        preload = wheel_load_N - trolley.unsprung_mass_kg * G_MPS2
        lx = 0.5 * rails.rail_spacing_longitudinal_m
        ly = 0.5 * rails.rail_spacing_lateral_m
        dz = rails.bearing_centre_height_m - trolley.cg_height_m
        pos = []
        for sx in (1.0, -1.0):
            for sy in (1.0, -1.0):
                for k in range(rails.bearings_per_rail):
                    frac = 0.0 if rails.bearings_per_rail == 1 else \
                        k / (rails.bearings_per_rail - 1) - 0.5
                    pos.append((sx * lx, sy * ly, dz - frac * rails.bearing_spacing_vertical_m))
        pos = np.array(pos[: rails.bearings_per_trolley] if rails.rails_per_trolley == 4
                       else _rails_generic(facility, dz), dtype=float)
        b = facility.geometry.wheel_track_m
        return cls(cg_height_m=trolley.cg_height_m, wheel_centre_height_m=h_w,
                   side_y_m=(0.5 * b, -0.5 * b), arm_length_m=susp.trailing_arm_length_m,
                   chassis_mass_kg=m_chassis, arm_mass_kg=m_arm, knuckle_mass_kg=m_knuckle,
                   wheel_mass_kg=m_wheel, spring_preload_N=preload, bearing_pos_m=pos)


def _rails_generic(facility: Facility, dz: float) -> list[tuple[float, float, float]]:
    """Rails spread evenly round the chassis rectangle when there are not four."""
    rails = facility.rail_bearings
    lx = 0.5 * rails.rail_spacing_longitudinal_m
    ly = 0.5 * rails.rail_spacing_lateral_m
    out = []
    for r in range(rails.rails_per_trolley):
        phi = 2.0 * math.pi * (r + 0.5) / rails.rails_per_trolley
        x, y = lx * math.copysign(1.0, math.cos(phi)), ly * math.copysign(1.0, math.sin(phi))
        for k in range(rails.bearings_per_rail):
            frac = 0.0 if rails.bearings_per_rail == 1 else k / (rails.bearings_per_rail - 1) - 0.5
            out.append((x, y, dz - frac * rails.bearing_spacing_vertical_m))
    return out


@dataclass(frozen=True)
class RigIndices:
    """pybullet link/joint indices (a link's index is its joint's index)."""

    rotor: int
    chassis_chain: np.ndarray   # (n, 6) c_x .. c_pitch; [:, 5] is the chassis link
    arm: np.ndarray             # (n, 2) left, right
    knuckle: np.ndarray         # (n, 2)
    wheel: np.ndarray           # (n, 2)

    @property
    def chassis(self) -> np.ndarray:
        return self.chassis_chain[:, 5]


def _quat_z(angle: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(0.5 * angle), math.cos(0.5 * angle))


def build_rig(client: int, facility: Facility, geo: RigGeometry) -> tuple[int, RigIndices]:
    """Create the multibody in ``client`` (a DIRECT connection); body id and indices.

    Sets the pitfall-free dynamics of twin.md section 4: zero linear and angular body
    damping on every link, every default joint velocity motor off, no collision shapes.
    """
    n = facility.geometry.n_trolleys
    R = facility.geometry.track_radius_m
    trolley, tyre = facility.trolley, facility.tyre
    L = geo.arm_length_m
    masses, positions, orientations, inertial_pos, parents, types, axes = [], [], [], [], [], [], []
    inertia: list[tuple[float, float, float]] = []

    def link(mass, pos, parent, jtype, axis, inert, orn=(0.0, 0.0, 0.0, 1.0), com=(0.0, 0.0, 0.0)):
        masses.append(mass)
        positions.append(pos)
        orientations.append(orn)
        inertial_pos.append(com)
        parents.append(parent + 1)          # createMultiBody: 0 is the base
        types.append(jtype)
        axes.append(axis)
        inertia.append(inert)
        return len(masses) - 1

    izz = facility.drive.shaft_inertia_kgm2
    rotor = link(ROTOR_MASS_KG, (0.0, 0.0, 0.0), -1, pb.JOINT_REVOLUTE, (0, 0, 1),
                 (0.5 * izz, 0.5 * izz, izz))
    chain, arm, knuckle, wheel = [], [], [], []
    ci = CHAIN_LINK_INERTIA_KGM2
    w = tyre.width_m
    i_spin = tyre.spin_inertia_kgm2
    i_wheel_t = 0.5 * i_spin + geo.wheel_mass_kg * w * w / 12.0
    m_arm = max(geo.arm_mass_kg, 1e-3)
    m_kn = max(geo.knuckle_mass_kg, 1e-3)
    for i in range(n):
        theta = 2.0 * math.pi * i / n
        orn = _quat_z(theta + 0.5 * math.pi)     # x_T along the CCW tangent, y_T inwards
        pos = (R * math.cos(theta), R * math.sin(theta), geo.cg_height_m)
        c = [link(CHAIN_LINK_MASS_KG, pos, rotor, pb.JOINT_PRISMATIC, (1, 0, 0), (ci, ci, ci), orn)]
        for jtype, axis in ((pb.JOINT_PRISMATIC, (0, 1, 0)), (pb.JOINT_REVOLUTE, (0, 0, 1)),
                            (pb.JOINT_PRISMATIC, (0, 0, 1)), (pb.JOINT_REVOLUTE, (1, 0, 0))):
            c.append(link(CHAIN_LINK_MASS_KG, (0.0, 0.0, 0.0), c[-1], jtype, axis, (ci, ci, ci)))
        c.append(link(geo.chassis_mass_kg, (0.0, 0.0, 0.0), c[-1], pb.JOINT_REVOLUTE, (0, 1, 0),
                      (trolley.roll_inertia_kgm2, trolley.pitch_inertia_kgm2,
                       trolley.yaw_inertia_kgm2)))
        chain.append(c)
        a_row, k_row, w_row = [], [], []
        for y in geo.side_y_m:
            pivot = (L, y, geo.wheel_centre_height_m - geo.cg_height_m)
            i_arm = m_arm * L * L / 12.0
            a = link(m_arm, pivot, c[-1], pb.JOINT_REVOLUTE, (0, 1, 0),
                     (0.01 * i_arm + 1e-3, i_arm, i_arm), com=(-0.5 * L, 0.0, 0.0))
            k = link(m_kn, (-L, 0.0, 0.0), a, pb.JOINT_REVOLUTE, (0, 0, 1),
                     (0.05 * m_kn, 0.05 * m_kn, 0.05 * m_kn))
            wl = link(geo.wheel_mass_kg, (0.0, 0.0, 0.0), k, pb.JOINT_REVOLUTE, (0, 1, 0),
                      (i_wheel_t, i_spin, i_wheel_t))
            a_row.append(a)
            k_row.append(k)
            w_row.append(wl)
        arm.append(a_row)
        knuckle.append(k_row)
        wheel.append(w_row)
    nl = len(masses)
    body = pb.createMultiBody(
        baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1,
        basePosition=(0.0, 0.0, 0.0), baseOrientation=(0.0, 0.0, 0.0, 1.0),
        linkMasses=masses, linkCollisionShapeIndices=[-1] * nl, linkVisualShapeIndices=[-1] * nl,
        linkPositions=positions, linkOrientations=orientations,
        linkInertialFramePositions=inertial_pos,
        linkInertialFrameOrientations=[(0.0, 0.0, 0.0, 1.0)] * nl,
        linkParentIndices=parents, linkJointTypes=types, linkJointAxis=axes,
        useMaximalCoordinates=0, physicsClientId=client)
    if body < 0:
        raise RuntimeError("pybullet could not create the rig multibody")
    pb.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
    for j in range(nl):
        pb.changeDynamics(body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                          maxJointVelocity=1e4, physicsClientId=client)
        # separately: in pybullet 3.2.7 maxJointVelocity in the same call drops the inertia
        pb.changeDynamics(body, j, localInertiaDiagonal=inertia[j], physicsClientId=client)
    check_inertia(client, body, inertia)
    # the default velocity motors would add a hidden ~1 kN (N m) friction at dt = 1 ms
    pb.setJointMotorControlArray(body, list(range(nl)), pb.VELOCITY_CONTROL,
                                 targetVelocities=[0.0] * nl, forces=[0.0] * nl,
                                 physicsClientId=client)
    idx = RigIndices(rotor=rotor, chassis_chain=np.array(chain, dtype=int),
                     arm=np.array(arm, dtype=int), knuckle=np.array(knuckle, dtype=int),
                     wheel=np.array(wheel, dtype=int))
    return body, idx


def bearing_jacobian(bearing_pos_m: np.ndarray) -> np.ndarray:
    r"""Horizontal bearing deflections per chassis coordinate, linearized at the design pose.

    Parameters
    ----------
    bearing_pos_m : numpy.ndarray
        (nb, 3) bearing positions relative to the chassis centre of gravity [m].

    Returns
    -------
    numpy.ndarray
        (2 nb, 5) matrix J with ``d = J q``: d stacks (dx_1, dy_1, dx_2, ...), the
        horizontal (trolley x, y) deflection of each bearing from its rail [m], and
        q = (x, y, yaw, roll, pitch) the chassis coordinates [m, rad].

    Notes
    -----
    A point p of the chassis moves by :math:`\delta + \omega \times p` for a small
    translation delta and rotation omega = (roll, pitch, yaw). Its horizontal part:

    .. math:: d_x = x - p_y\,\psi + p_z\,\theta, \qquad d_y = y + p_x\,\psi - p_z\,\varphi

    The vertical part runs along the rail and meets no resistance, so the bearings
    carry no vertical load. Errors are of the order of the squared angles (the
    chassis rotations stay below 1e-2 rad, so below 1e-4 relative).
    """
    p = np.asarray(bearing_pos_m, dtype=float)
    nb = p.shape[0]
    J = np.zeros((2 * nb, 5))
    J[0::2, 0] = 1.0
    J[0::2, 2] = -p[:, 1]
    J[0::2, 4] = p[:, 2]
    J[1::2, 1] = 1.0
    J[1::2, 2] = p[:, 0]
    J[1::2, 3] = -p[:, 2]
    return J


def check_inertia(client: int, body: int, expected: list[tuple[float, float, float]]) -> None:
    """Raise if pybullet did not take a link inertia (it drops some silently)."""
    for j, want in enumerate(expected):
        got = pb.getDynamicsInfo(body, j, physicsClientId=client)[2]
        if not np.allclose(got, want, rtol=1e-9, atol=0.0):
            raise RuntimeError(f"pybullet link {j}: inertia {got}, expected {want}")
