r"""Time stepping of the twin: force elements, tyres, drive, and the recorded topics.

Per step (explicit force coupling around pybullet's semi-implicit Euler step), Python
only around the pybullet calls and the arithmetic compiled with numba
(``@njit(cache=True)``: compiled once per machine, then loaded from ``__pycache__``):

1. read every joint state and the eight knuckle link states (one batched call each,
   ``computeForwardKinematics=1``: otherwise poses are one step old, twin.md 4) and
   pack the tuples into arrays (``struct.pack_into``);
2. :func:`_wheel_kinematics`: heading, wheel-frame velocity and spin of each wheel;
   road height and slope under it at the arc length of the wheel centre's angle
   (:func:`_road_spec`: sinusoids and node tables compiled, other profiles called
   from Python before);
3. :func:`aptlab.tyre.step_tyres`: single-point disc contact on the road height under
   the wheel centre (Chrono ``Synchronize``), transient slips by the relaxation length
   (Pacejka ch. 7, the exact first-order update of :func:`aptlab.tyre.transient_slip`),
   Fiala forces with rolling resistance f = f0 + K V^2 (eq 4); with
   ``[tyre] turn_slip = "brush"`` the knuckle's yaw rate is the turn slip
   phi = -psi_dot / v_x of :class:`aptlab.tyre.FialaParams` ``turn_slip``;
4. :func:`_generalized_forces`: generalized forces of the force elements, applied as
   ``TORQUE_CONTROL`` on their joints in one ``setJointMotorControlArray`` call: rail
   bearings (linear springs and dampers per bearing, linearized kinematics
   :func:`~aptlab.twin.rig.bearing_jacobian`), suspension springs with preload and
   dampers, the stiff bar (Fig 17), the tie rod, and the shaft motor with its PI speed
   controller limited by torque and power; the tyre wrenches in world axes; the
   recorded row;
5. external forces (they last one step, so applied every step): tyre forces at the
   contact points, tyre moments, aerodynamic drag (eq 5) at each chassis;
6. ``stepSimulation``.

The compiled functions do plain Python's arithmetic operation for operation (no
``fastmath``), so they give the numbers the interpreter would.

Derived signals (hub transducer, bearing forces, shaft moments, stroke ...) are
computed after the run from the recorded states, all samples at once.

References
----------
.. [1] Politecnico di Torino, "Multi-Body Dynamic Modeling of the Expected Performance
   of Accelerated Pavement Testing Facilities" (shared/seed): eqs (4), (5); Figs 9-17.
.. [2] Project Chrono, ``ChFialaTire.cpp`` (disc contact and slips at the wheel centre).
.. [3] Pacejka, H. B. (2012), Tire and Vehicle Dynamics, 3rd ed., ch. 7 (relaxation).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace
from itertools import chain
from typing import Callable, Mapping, Sequence

import numpy as np
from numba import njit
from aptlab.twin._pybullet import pb

from aptlab import runlog as rl
from aptlab.errors import InputError
from aptlab.facility import Facility
from aptlab.tyre import FialaParams, step_params, step_tyres
from aptlab.twin.rig import RigGeometry, bearing_jacobian, build_rig
from aptlab.units import G_MPS2, NS_PER_S

Profile = Callable[[np.ndarray], np.ndarray]
"""A wheel-path profile: road height [m] as a function of arc length [m] (array in, out)."""


def flat_profile(s_m: np.ndarray) -> np.ndarray:
    """The flat road: height 0 [m] everywhere."""
    return np.zeros_like(np.asarray(s_m, dtype=float))


@dataclass(frozen=True)
class Schedule:
    """Setpoints against time, piecewise linear between knots (held after the last).

    Parameters
    ----------
    t_s : sequence of float
        Knot times [s] from the start of the run, increasing, the first one 0.
    speed_mps : sequence of float
        Trolley speed at the track radius R [m/s] at each knot.
    sideslip_rad : sequence of float
        Sideslip angle imposed by the tie rods [rad] at each knot; positive steers the
        wheels outwards (the side force adds to the arm force, eq 1).
    """

    t_s: tuple[float, ...]
    speed_mps: tuple[float, ...]
    sideslip_rad: tuple[float, ...]

    def __post_init__(self) -> None:
        n = len(self.t_s)
        if n == 0 or len(self.speed_mps) != n or len(self.sideslip_rad) != n:
            raise InputError("Schedule: t_s, speed_mps and sideslip_rad must be non-empty and "
                             "of equal length")
        t = np.asarray(self.t_s, dtype=float)
        if t[0] != 0.0 or np.any(np.diff(t) <= 0.0):
            raise InputError(f"Schedule: t_s = {self.t_s}; expected 0 first, then increasing")
        for name in ("t_s", "speed_mps", "sideslip_rad"):
            if not np.all(np.isfinite(np.asarray(getattr(self, name), dtype=float))):
                raise InputError(f"Schedule: {name} has non-finite values")

    @classmethod
    def constant(cls, speed_mps: float, sideslip_rad: float = 0.0) -> "Schedule":
        """One operating point held for the whole run."""
        return cls((0.0,), (float(speed_mps),), (float(sideslip_rad),))

    def at(self, t_s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Speed [m/s] and sideslip [rad] at time(s) ``t_s`` [s]."""
        t = np.asarray(t_s, dtype=float)
        return (np.interp(t, self.t_s, self.speed_mps), np.interp(t, self.t_s, self.sideslip_rad))


@dataclass(frozen=True)
class TrolleyVariation:
    """How one trolley of the simulated ("real") facility differs from the nominal model.

    Attributes
    ----------
    trolley : int
        Trolley index, 1-based.
    damper_scale, spring_scale : float
        Factors on both suspension dampers and springs (a worn damper: < 1) [-].
    tyre_stiffness_scale : float
        Factor on both tyres' radial stiffness (a softer tyre: < 1) [-].
    rail_misalignment_m : float
        Lateral offset of one rail (the front inner one, bearings 1 and 2) from the
        line of the others [m]: the statically indeterminate bearings are preloaded.
    """

    trolley: int
    damper_scale: float = 1.0
    spring_scale: float = 1.0
    tyre_stiffness_scale: float = 1.0
    rail_misalignment_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("damper_scale", "spring_scale", "tyre_stiffness_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 10.0):
                raise InputError(f"TrolleyVariation.{name} = {v!r}; expected 0 <= x <= 10")
        if not (math.isfinite(self.rail_misalignment_m) and abs(self.rail_misalignment_m) <= 0.05):
            raise InputError(f"TrolleyVariation.rail_misalignment_m = {self.rail_misalignment_m!r}; "
                             "expected |x| <= 0.05 m")


@dataclass(frozen=True)
class TwinOptions:
    """Numerical options of a twin run.

    Attributes
    ----------
    dt_s : float
        Step [s]. 1 ms integrates the wheel-hop modes and the default bearings well
        (twin.md 2.3 items 5, 6); stiffer bearings than ~2e8 N/m need less.
    record_every : int
        Record one sample every this many steps (1: every step).
    start_at_speed : bool
        Start at the first knot's speed in steady rolling (shaft, wheel spin, PI
        integrator, bearing deflection preset) rather than at rest.
    start_time_ns : int
        Timestamp of the first sample [ns since the Unix epoch].
    start_angle_rad : float
        Shaft angle at the first sample [rad, unwrapped, from station 0]: where on the
        track the run starts, so that each wheel meets the road a logged run met.
    pre_roll_s : float
        With ``start_at_speed``, run this long [s] at the first knot before the first
        sample, from that much track earlier, and record from there: a log that begins
        at speed comes from a rig that had been running, without the start transient
        of a preset state (on the rough road 12 kN of fz in its first second, decaying
        about 3x a second: 1 N after 8 s).
    shaft_sensor : bool
        Also record pybullet's own joint reaction at the shaft (``/twin/shaft/reaction``),
        an independent check of the shaft moments; costs some speed.
    """

    dt_s: float = 1e-3
    record_every: int = 1
    start_at_speed: bool = True
    start_time_ns: int = 0
    start_angle_rad: float = 0.0
    pre_roll_s: float = 0.0
    shaft_sensor: bool = False


MAX_OMEGA_DT = 1.0
"""Largest omega dt allowed for the stiffest explicit force element. Measured on the
reference rig at dt = 1 ms: the bearings' highest mode at 883 rad/s (K = 2e8 N/m) runs
stably, at 1 082 rad/s (K = 3e8 N/m) it diverges within a second."""


def stiff_modes_radps(twin: "Twin") -> dict[str, float]:
    r"""Highest undamped angular frequency of each explicit force element [rad/s].

    For an element of stiffness matrix K on the joints p, with every other joint free:
    :math:`\omega^2_{max} = \lambda_{max}(K\,(M^{-1})_{pp})`, M the rig's joint-space
    mass matrix from pybullet (``calculateMassMatrix``) at the initial pose. Tyre and
    relaxed spin use the unsprung mass and the spin inertia.
    """
    fac, idx, c = twin.facility, twin.idx, twin.client
    ty = fac.tyre
    n_dof = pb.getNumJoints(twin.body, physicsClientId=c)
    q = [pb.getJointState(twin.body, j, physicsClientId=c)[0] for j in range(n_dof)]
    Minv = np.linalg.inv(np.array(pb.calculateMassMatrix(twin.body, q, physicsClientId=c)))
    pp = [int(j) for j in twin.j_planar[0]]
    w2 = np.linalg.eigvals(twin.Kq @ Minv[np.ix_(pp, pp)])
    kn = int(idx.knuckle[0, 0])
    a = fac.tie_rod.steering_arm_m
    modes = {
        "rail bearings": float(np.sqrt(np.max(np.abs(w2)))),
        "tie rod": math.sqrt(fac.tie_rod.stiffness_N_per_m * a * a * Minv[kn, kn]),
        "tyre, vertical": math.sqrt(ty.radial_stiffness_N_per_m / fac.trolley.unsprung_mass_kg),
    }
    if twin.bar:
        arms = [int(j) for j in idx.arm[0]]
        g = np.array([1.0, -1.0])
        modes["stiff bar"] = math.sqrt(fac.suspension.stiff_bar_stiffness_Nm_per_rad
                                       * float(g @ Minv[np.ix_(arms, arms)] @ g))
    if ty.relaxation_length_m > 0.0:
        r = ty.unloaded_radius_m
        modes["wheel spin on the relaxed slip"] = math.sqrt(
            ty.longitudinal_stiffness_N * r * r / (ty.relaxation_length_m * ty.spin_inertia_kgm2))
    return modes


def check_pitch_restraint(twin: "Twin") -> None:
    """Raise InputError if the rail bearings leave the chassis' pitch unrestrained.

    A single-axle trolley has no pitch stiffness of its own (the wheels sit under the
    centre of gravity): only the bearing couples, bearings at different heights on a
    rail, hold it, which is what the paper says the bearings are for. With one bearing
    per rail at the centre of gravity's height the chassis tips over (measured: 0.3 rad
    of pitch and wheel loads swinging 0-370 kN on the rough road).
    """
    pz = twin.geo.bearing_pos_m[:, 2]
    if float(np.sum(pz * pz)) <= 1e-12:
        rb = twin.facility.rail_bearings
        raise InputError(f"{twin.facility.source}: [rail_bearings] bearings_per_rail = "
                         f"{rb.bearings_per_rail} at bearing_centre_height_m = "
                         f"{rb.bearing_centre_height_m} = cg_height_m leaves the chassis free "
                         f"to pitch; a single-axle trolley needs bearing couples "
                         f"(bearings_per_rail >= 2 or bearings off the centre of gravity)")


def check_time_step(twin: "Twin") -> None:
    """Raise InputError if the step is too long for the stiffest explicit element.

    Explicit springs on pybullet's semi-implicit Euler step diverge once omega dt nears 1
    here (:data:`MAX_OMEGA_DT`; twin.md 2.3 item 6: stiff bearings need small steps).
    """
    dt = twin.options.dt_s
    name, omega = max(stiff_modes_radps(twin).items(), key=lambda kv: kv[1])
    if omega * dt > MAX_OMEGA_DT:
        raise InputError(f"dt_s = {dt:g} s is too long for the {name} "
                         f"({omega:.0f} rad/s, omega dt = {omega * dt:.2f} > {MAX_OMEGA_DT}); "
                         f"use dt_s <= {MAX_OMEGA_DT / omega:.2g} s")


@dataclass
class _State:
    integral: float          # the PI controller's integral of the speed error [rad]


class Twin:
    """The digital twin of a facility: a pybullet DIRECT multibody and its force elements.

    Parameters
    ----------
    facility : Facility
        Every parameter of the model (``aptlab.facility``).
    profiles : mapping of side to Profile, optional
        Road height [m] against arc length [m] along the ``"left"`` (inner) and
        ``"right"`` (outer) wheel paths; missing sides are flat. :mod:`aptlab.road`
        profiles (their ``slope`` gives the road's vertical velocity under the wheel)
        or any callable of a numpy array (then differentiated backwards in time).
    options : TwinOptions, optional
    variations : sequence of TrolleyVariation, optional
        Per-trolley departures from the facility (a worn damper, a softer tyre, a
        misaligned rail), so that a "real" rig can be simulated next to its model.

    Notes
    -----
    One twin holds one pybullet connection; :meth:`close` (or ``with``) releases it.
    """

    def __init__(self, facility: Facility, profiles: Mapping[str, Profile] | None = None,
                 options: TwinOptions | None = None,
                 variations: Sequence[TrolleyVariation] = ()) -> None:
        self.facility = facility
        self.variations = tuple(variations)
        self.options = options or TwinOptions()
        if not (1e-5 <= self.options.dt_s <= 1e-2):
            raise InputError(f"dt_s = {self.options.dt_s}; expected 1e-5 <= dt_s <= 1e-2 s")
        if self.options.record_every < 1:
            raise InputError(f"record_every = {self.options.record_every}; expected >= 1")
        profiles = dict(profiles or {})
        unknown = set(profiles) - set(rl.SIDES)
        if unknown:
            raise InputError(f"profiles for unknown sides {sorted(unknown)}; expected left, right")
        self.profiles = {s: profiles.get(s) for s in rl.SIDES}
        self.geo = RigGeometry.from_facility(facility)
        self.tyre = FialaParams.from_facility(facility)
        self.client = pb.connect(pb.DIRECT)
        try:
            pb.setGravity(0.0, 0.0, -G_MPS2, physicsClientId=self.client)
            pb.setPhysicsEngineParameter(fixedTimeStep=self.options.dt_s, numSubSteps=0,
                                         deterministicOverlappingPairs=1,
                                         physicsClientId=self.client)
            self.body, self.idx = build_rig(self.client, facility, self.geo)
            self._prepare()
            check_pitch_restraint(self)
            check_time_step(self)
        except Exception:
            pb.disconnect(self.client)
            raise

    # -- context management -----------------------------------------------------------
    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            pb.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> "Twin":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- constant matrices ---------------------------------------------------------------
    def _prepare(self) -> None:
        fac, idx = self.facility, self.idx
        n = fac.geometry.n_trolleys
        self.n = n
        rails = fac.rail_bearings
        self.J = bearing_jacobian(self.geo.bearing_pos_m)            # (2nb, 5)
        self.lateral_at_centre = rails.lateral_restraint == "centre"
        if self.lateral_at_centre:
            # lateral forces act at the pair's mid-height: no roll couple
            self.J[1::2, 3] = 0.0
        JtJ = self.J.T @ self.J
        self.Kq = rails.horizontal_stiffness_N_per_m * JtJ            # (5, 5)
        self.Cq = rails.damping_Ns_per_m * JtJ
        chain = idx.chassis_chain
        self.j_planar = chain[:, [0, 1, 2, 4, 5]]                    # x, y, yaw, roll, pitch
        self.j_heave = chain[:, 3]
        # joints read each step: rotor, chain (6), arms, knuckles, wheels
        self.read_joints = np.concatenate([[idx.rotor], chain.ravel(), idx.arm.ravel(),
                                           idx.knuckle.ravel(), idx.wheel.ravel()]).astype(int)
        pos = {j: k for k, j in enumerate(self.read_joints)}
        self.r_chain = np.array([[pos[j] for j in row] for row in chain])
        self.r_planar = self.r_chain[:, [0, 1, 2, 4, 5]]
        self.r_arm = np.array([pos[j] for j in idx.arm.ravel()])
        self.r_knuckle = np.array([pos[j] for j in idx.knuckle.ravel()])
        self.r_wheel = np.array([pos[j] for j in idx.wheel.ravel()])
        # joints driven each step (TORQUE_CONTROL): rotor, planar chain, arms, knuckles
        self.ctrl_joints = [int(j) for j in np.concatenate(
            [[idx.rotor], self.j_planar.ravel(), idx.arm.ravel(), idx.knuckle.ravel()])]
        self.knuckles = [int(j) for j in idx.knuckle.ravel()]
        self.wheels = [int(j) for j in idx.wheel.ravel()]
        self.chassis = [int(j) for j in idx.chassis]
        g = fac.geometry
        self.path_radius = np.tile([g.inner_path_radius_m, g.outer_path_radius_m], n)
        self.is_left = np.tile([True, False], n)
        self.bar = fac.suspension.coupling == "stiff_bar"
        nw = 2 * n
        self.k_s = np.full(nw, fac.suspension.spring_stiffness_N_per_m)
        self.c_s = np.full(nw, fac.suspension.damping_Ns_per_m)
        self.k_z = np.full(nw, fac.tyre.radial_stiffness_N_per_m)
        self.d0 = np.zeros((n, self.J.shape[0]))          # rail offsets, bearing order
        for var in self.variations:
            if not 1 <= var.trolley <= n:
                raise InputError(f"variation for trolley {var.trolley}; the rig has 1..{n}")
            w = slice(2 * (var.trolley - 1), 2 * var.trolley)
            self.k_s[w] *= var.spring_scale
            self.c_s[w] *= var.damper_scale
            self.k_z[w] *= var.tyre_stiffness_scale
            nb_rail = fac.rail_bearings.bearings_per_rail
            self.d0[var.trolley - 1, 1: 2 * nb_rail: 2] = var.rail_misalignment_m   # dy of rail 1
        # constant generalized force of the offsets: K J^T d0
        self.Q0 = fac.rail_bearings.horizontal_stiffness_N_per_m * self.d0 @ self.J

    # -- running ------------------------------------------------------------------------
    def run(self, duration_s: float, schedule: Schedule | None = None) -> rl.RunLog:
        """Simulate ``duration_s`` [s] under ``schedule``; the run log of every topic.

        Returns
        -------
        RunLog
            DAQ topics of the log format (``/shaft/state``, ``/trolley/i/hub/side``,
            ``/trolley/i/tie_rod``, ``/trolley/i/suspension/side``,
            ``/control/setpoint``), the ground truth ``/truth/trolley/i/contact/side``
            and the twin's internals under ``/twin/...`` (bearing forces, arm forces,
            drive torque and power, slips). ``source`` is ``"twin"``.
        """
        if not (duration_s > 0.0 and math.isfinite(duration_s)):
            raise InputError(f"duration_s = {duration_s}; expected a positive number of seconds")
        schedule = schedule or Schedule.constant(0.0)
        opt = self.options
        if not (opt.start_at_speed and opt.pre_roll_s > 0.0):
            return _Recorder.run(self, duration_s, schedule)
        sample_dt = opt.dt_s * opt.record_every
        pre = round(opt.pre_roll_s / sample_dt) * sample_dt
        rolled = Schedule((0.0,) + tuple(pre + t for t in schedule.t_s), schedule.speed_mps[:1] + schedule.speed_mps,
                          schedule.sideslip_rad[:1] + schedule.sideslip_rad)
        self.options = replace(
            opt, pre_roll_s=0.0, start_time_ns=opt.start_time_ns - int(round(pre * NS_PER_S)),
            start_angle_rad=opt.start_angle_rad - schedule.speed_mps[0] / self.facility.geometry.track_radius_m * pre)
        try:
            log = _Recorder.run(self, pre + duration_s, rolled)
        finally:
            self.options = opt
        log = log.window(opt.start_time_ns)
        n_pre = int(round(pre / sample_dt))                  # the setpoints from the first sample
        sent = setpoint_times(rolled, n_pre + len(log.topic(rl.SHAFT_STATE)), sample_dt, first=n_pre)
        sv, sa = rolled.at(sent)
        log.topics[rl.SETPOINT] = rl.Topic(rl.SETPOINT, log.topic(rl.SHAFT_STATE).t_ns[0] + np.round(
            (sent - pre) * NS_PER_S).astype(np.int64), {"speed_mps": sv, "sideslip_rad": sa,
                                                        "load_N": np.full(len(sent), self.facility.trolley.static_load_N)})
        return log

    # internal: set the initial state at the first knot
    def _initial_state(self, schedule: Schedule) -> _State:
        fac, idx, c = self.facility, self.idx, self.client
        v0 = schedule.speed_mps[0] if self.options.start_at_speed else 0.0
        a0 = schedule.sideslip_rad[0] if self.options.start_at_speed else 0.0
        R = fac.geometry.track_radius_m
        w0 = v0 / R
        pb.resetJointState(self.body, idx.rotor, self.options.start_angle_rad, w0, physicsClientId=c)
        m_tot = fac.trolley.mass_kg
        k_total = fac.rail_bearings.horizontal_stiffness_N_per_m * self.geo.bearing_pos_m.shape[0]
        y0 = -m_tot * w0 * w0 * R / k_total      # bearings deflected by the centripetal force
        r_e = fac.tyre.unloaded_radius_m - 0.5 * fac.trolley.static_load_N \
            / fac.tyre.radial_stiffness_N_per_m
        for i in range(self.n):
            for k, j in enumerate(idx.chassis_chain[i]):
                pb.resetJointState(self.body, int(j), y0 if k == 1 else 0.0, 0.0, physicsClientId=c)
            for s in range(2):
                pb.resetJointState(self.body, int(idx.arm[i, s]), 0.0, 0.0, physicsClientId=c)
                pb.resetJointState(self.body, int(idx.knuckle[i, s]), -a0, 0.0, physicsClientId=c)
                r_path = self.path_radius[2 * i + s]
                pb.resetJointState(self.body, int(idx.wheel[i, s]), 0.0,
                                   w0 * r_path * math.cos(a0) / r_e, physicsClientId=c)
        from aptlab import statics
        p_ss = fac.geometry.n_trolleys * float(statics.trolley_power_W(fac, v0, a0))
        tau0 = p_ss / w0 if w0 > 0 else 0.0
        ki = fac.drive.speed_ki_Nm_per_rad
        return _State(integral=tau0 / ki if ki > 0 else 0.0)


@dataclass
class _Buffers:
    """Recorded samples: views into one (n_rec, width) array, filled one row per sample
    with a single list assignment (per-field numpy conversions cost ~60 us a step)."""

    raw: np.ndarray
    nxt: np.ndarray        # the wheel-centre velocity and spin at the next step
    q: np.ndarray
    qd: np.ndarray
    hx: np.ndarray         # (ns, nw) wheel heading, world x and y components
    hy: np.ndarray
    pz: np.ndarray         # (ns, nw) wheel-centre height
    vel: np.ndarray        # (ns, nw, 3) wheel-centre velocity, world
    spin: np.ndarray       # (ns, nw) absolute spin about the axle
    tyre: np.ndarray       # (ns, 8, nw): fz, fx, fy, mz, my, kappa, alpha, road z
    drive: np.ndarray      # (ns, 4): torque, omega_ref, sideslip_ref, tie-rod stroke
    vel_next: np.ndarray
    spin_next: np.ndarray
    reaction: np.ndarray | None

    @classmethod
    def allocate(cls, n_rec: int, nj: int, nw: int, reaction: bool) -> "_Buffers":
        widths = [nj, nj, nw, nw, nw, 3 * nw, nw, 8 * nw, 4]
        raw = np.zeros((n_rec, sum(widths)))
        nxt = np.zeros((n_rec, 4 * nw))
        cuts = np.cumsum([0] + widths)
        v = [raw[:, a:b] for a, b in zip(cuts[:-1], cuts[1:])]
        return cls(raw=raw, nxt=nxt, q=v[0], qd=v[1], hx=v[2], hy=v[3], pz=v[4],
                   vel=v[5].reshape(n_rec, nw, 3), spin=v[6], tyre=v[7].reshape(n_rec, 8, nw),
                   drive=v[8], vel_next=nxt[:, :3 * nw].reshape(n_rec, nw, 3),
                   spin_next=nxt[:, 3 * nw:], reaction=np.zeros((n_rec, 6)) if reaction else None)


class _Recorder:
    """The step loop and the conversion of its records into topics."""

    @staticmethod
    def run(twin: Twin, duration_s: float, schedule: Schedule) -> rl.RunLog:
        fac, geo, opt, c, body = twin.facility, twin.geo, twin.options, twin.client, twin.body
        dt = opt.dt_s
        n_steps = int(round(duration_s / dt))
        every = opt.record_every
        n_rec = (n_steps + every - 1) // every
        nw = 2 * twin.n
        nj = len(twin.read_joints)
        buf = _Buffers.allocate(n_rec, nj, nw, opt.shaft_sensor)
        st = twin._initial_state(schedule)
        if opt.shaft_sensor:
            pb.enableJointForceTorqueSensor(body, twin.idx.rotor, 1, physicsClientId=c)
            pb.setPhysicsEngineParameter(
                jointFeedbackMode=pb.JOINT_FEEDBACK_IN_WORLD_SPACE | pb.JOINT_FEEDBACK_IN_JOINT_FRAME,
                physicsClientId=c)

        # pybullet's state tuples are packed into these buffers (struct.pack_into: ~15 ns
        # a float, against ~40 ns for assigning a list to an ndarray)
        pack_js = struct.Struct(f"{2 * nj}d").pack_into
        js_raw = bytearray(16 * nj)
        jq = np.frombuffer(js_raw).reshape(2, nj)      # q, qd of read_joints
        pack_ls = struct.Struct(f"{13 * nw}d").pack_into
        ls_raw = bytearray(8 * 13 * nw)
        lk = np.frombuffer(ls_raw).reshape(nw, 13)     # knuckles: position, quaternion, v, omega
        road = np.zeros((2, nw))           # height [m], slope [-] per wheel, from Python profiles
        h_prev = np.zeros(nw)
        W = np.zeros((_W_ROWS, nw))                    # wheel kinematics (_wheel_kinematics)
        tyre_in = W[:5]                                # the rows tyre.step_tyres reads
        yaw_rate = W[11]                               # and the wheels' yaw rates
        tyre_out = np.zeros((7, nw))
        slip = np.zeros((3, nw))                       # transient kappa', tan(alpha'), q_phi
        Q = np.zeros(len(twin.ctrl_joints))
        wrench = np.zeros((3, nw, 3))                  # tyre force, moment, contact point
        state = np.array([st.integral])

        # constants of the step, in the order _generalized_forces unpacks them
        drive = fac.drive
        aero = fac.aerodynamics
        cst = np.array([
            dt, fac.geometry.track_radius_m, geo.arm_length_m, geo.spring_preload_N,
            fac.suspension.stiff_bar_stiffness_Nm_per_rad if twin.bar else 0.0,
            fac.tie_rod.steering_arm_m, fac.tie_rod.stiffness_N_per_m,
            fac.tie_rod.damping_Ns_per_m, drive.speed_kp_Nms_per_rad, drive.speed_ki_Nm_per_rad,
            drive.max_torque_Nm, drive.driveline_efficiency * drive.motor_power_W,
            0.5 * aero.air_density_kg_per_m3 * aero.frontal_area_m2 * aero.drag_coefficient,
            1.0 if opt.start_at_speed else 0.0])
        sched = np.array([schedule.t_s, schedule.speed_mps, schedule.sideslip_rad], dtype=float)
        susp = np.array([twin.k_s, twin.c_s])
        susp_r = np.array([twin.r_arm, twin.r_knuckle], dtype=np.int64)
        # (output row, joint-state index) and (K, C) of every non-zero bearing term (Kq is
        # diagonal for bearings placed symmetrically about the centre of gravity)
        terms = [(5 * i + a, int(twin.r_planar[i, b]), float(twin.Kq[a, b]), float(twin.Cq[a, b]))
                 for i in range(twin.n) for a in range(5) for b in range(5)
                 if twin.Kq[a, b] != 0.0 or twin.Cq[a, b] != 0.0]
        b_idx = np.array([[t[0] for t in terms], [t[1] for t in terms]], dtype=np.int64)
        b_coef = np.array([[t[2] for t in terms], [t[3] for t in terms]], dtype=float)
        Q0 = twin.Q0.ravel().copy()
        tyre_p = step_params(twin.tyre)
        k_z = twin.k_z.copy()
        wheel_r = np.asarray(twin.r_wheel, dtype=np.int64)
        start_steady = opt.start_at_speed
        # roads (_road_spec): per side, a compiled profile or one called from Python
        specs = [_road_spec(twin.profiles[side]) for side in rl.SIDES]
        road_mode = np.array([sp[0] for sp in specs], dtype=np.int64)
        road_par = np.array([sp[1] for sp in specs])
        m = max(sp[2].shape[1] for sp in specs)
        road_tab = np.zeros((2, 3, m))
        for s, sp in enumerate(specs):
            road_tab[s, :, :sp[2].shape[1]] = sp[2]
        path_r = np.asarray(twin.path_radius, dtype=float)
        py_sides = []
        for s, (_, _, _, height, slope) in enumerate(specs):
            if height is not None:
                ws = list(range(s, nw, 2))             # the wheels of that side
                py_sides.append((ws, [float(path_r[j]) for j in ws], height, slope,
                                 road[0, s::2], road[1, s::2]))
        read_joints = [int(j) for j in twin.read_joints]
        ctrl, knuckles, wheels, chassis = twin.ctrl_joints, twin.knuckles, twin.wheels, twin.chassis
        getJointStates, getLinkStates = pb.getJointStates, pb.getLinkStates
        setArray, applyF, applyT = pb.setJointMotorControlArray, pb.applyExternalForce, pb.applyExternalTorque
        TORQUE, WORLD, LINK = pb.TORQUE_CONTROL, pb.WORLD_FRAME, pb.LINK_FRAME
        step = pb.stepSimulation
        flatten = chain.from_iterable
        atan2, two_pi = math.atan2, 2.0 * math.pi
        reaction = buf.reaction
        origin = (0.0, 0.0, 0.0)
        rec = -1
        for k in range(n_steps + 1):
            js = getJointStates(body, read_joints, c)
            ls = getLinkStates(body, knuckles, 1, 1, c)   # velocities, forward kinematics
            pack_js(js_raw, 0, *[s_[0] for s_ in js], *[s_[1] for s_ in js])
            pack_ls(ls_raw, 0, *flatten([s_[0] + s_[1] + s_[6] + s_[7] for s_ in ls]))
            for ws, radii, height, slope, h_out, dh_out in py_sides:
                s_arc = np.array([(atan2(ls[j][0][1], ls[j][0][0]) % two_pi) * r
                                  for j, r in zip(ws, radii)])
                h_out[:] = height(s_arc)
                if slope is not None:
                    dh_out[:] = slope(s_arc)
            _wheel_kinematics(lk, jq, wheel_r, path_r, road_mode, road_par, road_tab, road,
                              h_prev, k, dt, W, buf.nxt, rec)
            if k == n_steps:
                break
            step_tyres(tyre_p, k_z, tyre_in, yaw_rate, slip, k == 0 and start_steady, dt,
                       tyre_out)
            rec = k // every if k % every == 0 else -1
            drag = _generalized_forces(jq, W, tyre_out, slip, lk, k, sched, cst, susp, susp_r,
                                       b_idx, b_coef, Q0, state, Q, wrench, buf.raw, rec)
            setArray(body, ctrl, TORQUE, forces=Q.tolist(), physicsClientId=c)
            # external forces (they last one step); positional arguments: pybullet parses
            # keywords noticeably slower
            Fl, Ml, Pl = wrench.tolist()
            for j in range(nw):
                applyF(body, wheels[j], Fl[j], Pl[j], WORLD, c)
                applyT(body, wheels[j], Ml[j], WORLD, c)
            drag_v = (drag, 0.0, 0.0)
            for j in chassis:
                applyF(body, j, drag_v, origin, LINK, c)
            step(c)
            if reaction is not None and rec >= 0:
                reaction[rec] = pb.getJointState(body, twin.idx.rotor, physicsClientId=c)[2]
        return _topics(twin, buf, schedule, n_rec, every * dt)


_W_ROWS = 12
"""Rows of the wheel-kinematics array: gap (centre height above the road) [m], its
closing rate d(road z - centre z)/dt [m/s], v_x, v_y [m/s] (wheel frame), spin [rad/s]
(the inputs of :func:`aptlab.tyre.step_tyres`); heading h_x, h_y [-]; centre x, y, z
[m]; road height z_r [m]; yaw rate psi_dot [rad/s] (the knuckle's angular velocity about
the vertical, the turn-slip input of :func:`aptlab.tyre.step_tyres`)."""


@njit(cache=True)
def _wheel_kinematics(lk, jq, wheel_r, path_r, road_mode, road_par, road_tab, road, h_prev, k,
                      dt, W, nxt, prev_row):
    """Wheel-frame kinematics of every wheel from its knuckle's link state (compiled).

    ``lk`` (nw, 13): knuckle position [m], quaternion (x, y, z, w), linear [m/s] and
    angular [rad/s] velocity, world axes; ``jq`` (2, nj): joint positions and velocities,
    the wheels' spin joints at ``wheel_r``. Heading: the knuckle's x axis projected on the
    road (ISO 8855); spin: the wheel joint's rate plus the knuckle's angular velocity
    about its y axis (the axle). The road under wheel j (side j % 2, ``road_mode`` and
    ``road_par``/``road_tab`` of :func:`_road_spec`): a compiled profile at the arc
    length ``path_r`` x the wheel centre's angle, or ``road`` (2, nw), the height [m]
    and slope [-] a Python profile gave; the road's vertical velocity is slope x v_x,
    or the backward difference of the height over ``dt`` (0 at step ``k`` = 0) for a
    profile without slope. Fills ``W`` (rows in :data:`_W_ROWS`) and, if ``prev_row``
    >= 0, that row of ``nxt`` with the centre velocities and spins (the hub's inertia
    force).
    """
    qd = jq[1]
    nw = lk.shape[0]
    two_pi = 2.0 * math.pi
    for j in range(nw):
        x, y, z, w = lk[j, 3], lk[j, 4], lk[j, 5], lk[j, 6]
        hx = 1.0 - 2.0 * (y * y + z * z)
        hy = 2.0 * (x * y + w * z)
        nrm = math.sqrt(hx * hx + hy * hy)
        hx /= nrm
        hy /= nrm
        spin = qd[wheel_r[j]] + (2.0 * (x * y - w * z) * lk[j, 10]
                                 + (1.0 - 2.0 * (x * x + z * z)) * lk[j, 11]
                                 + 2.0 * (y * z + w * x) * lk[j, 12])
        v0, v1, vz = lk[j, 7], lk[j, 8], lk[j, 9]
        vx = v0 * hx + v1 * hy
        side = j % 2
        mode = road_mode[side]
        if mode >= ROAD_SINE:
            s_arc = (math.atan2(lk[j, 1], lk[j, 0]) % two_pi) * path_r[j]
            zr, dz_ds = _road_at(mode, road_par[side], road_tab[side], s_arc)
            zr_rate = dz_ds * vx                   # dz/dt = dz/ds * ds/dt
        else:
            zr = road[0, j]
            if mode == ROAD_SLOPE:
                zr_rate = road[1, j] * vx
            elif mode == ROAD_DIFF and k > 0:
                zr_rate = (zr - h_prev[j]) / dt
            else:
                zr_rate = 0.0
        h_prev[j] = zr
        W[0, j] = lk[j, 2] - zr
        W[1, j] = zr_rate - vz
        W[2, j] = vx
        W[3, j] = -v0 * hy + v1 * hx
        W[4, j] = spin
        W[5, j] = hx
        W[6, j] = hy
        W[7, j] = lk[j, 0]
        W[8, j] = lk[j, 1]
        W[9, j] = lk[j, 2]
        W[10, j] = zr
        W[11, j] = lk[j, 12]
        if prev_row >= 0:
            nxt[prev_row, 3 * j] = v0
            nxt[prev_row, 3 * j + 1] = v1
            nxt[prev_row, 3 * j + 2] = vz
            nxt[prev_row, 3 * nw + j] = spin


@njit(cache=True)
def _generalized_forces(jq, W, tyre, slip, lk, k, sched, cst, susp, susp_r, b_idx, b_coef, Q0,
                        state, Q, wrench, raw, rec):
    """Force elements, drive, tyre wrenches and the record of one step (compiled).

    Fills ``Q`` with the ``TORQUE_CONTROL`` forces of ``Twin.ctrl_joints``: the shaft
    motor (PI on shaft speed, limited by torque and power, no integration while
    saturated; the integral in ``state[0]``, preset at step 0 to the rig's resistive
    torque when starting at speed), the rail bearings Q0 - Kq q - Cq qd (non-zero
    terms ``b_idx``/``b_coef``), the suspension torques -L cos(beta) (F0 + k L sin(beta)
    + c L cos(beta) beta_dot) (Fig 3) and the stiff bar (Fig 17), and the tie-rod torques
    on the knuckles. Fills ``wrench`` with each tyre's force and moment [N, N m] (world
    axes) and contact point [m], and row ``rec`` of ``raw`` (:class:`_Buffers`) if
    ``rec`` >= 0. Returns the aerodynamic drag on each chassis along its x axis [N]
    (eq 5). ``cst``: the constants unpacked first; ``sched`` (3, knots): times [s],
    speeds [m/s] and sideslips [rad] of the schedule; ``tyre``:
    :func:`aptlab.tyre.step_tyres`' output.
    """
    dt, R, L, F0, k_bar, a_st, k_tr, c_tr = cst[0], cst[1], cst[2], cst[3], cst[4], cst[5], cst[6], cst[7]
    kp, ki, max_torque, p_avail, drag_k, preset = cst[8], cst[9], cst[10], cst[11], cst[12], cst[13]
    q, qd = jq[0], jq[1]
    nw = W.shape[1]
    n = nw // 2
    # setpoints, piecewise linear in time, held after the last knot
    t = k * dt
    nk = sched.shape[1]
    knot = 0
    while knot + 1 < nk and t >= sched[0, knot + 1]:
        knot += 1
    if knot + 1 < nk:
        t0, t1 = sched[0, knot], sched[0, knot + 1]
        u = (t - t0) / (t1 - t0)
        v_ref = sched[1, knot] + u * (sched[1, knot + 1] - sched[1, knot])
        alpha_ref = sched[2, knot] + u * (sched[2, knot + 1] - sched[2, knot])
        alpha_rate = (sched[2, knot + 1] - sched[2, knot]) / (t1 - t0)
    else:
        v_ref, alpha_ref, alpha_rate = sched[1, knot], sched[2, knot], 0.0
    w_ref = v_ref / R
    stroke = a_st * math.sin(alpha_ref)
    stroke_rate = a_st * math.cos(alpha_ref) * alpha_rate
    # rail bearings
    for i in range(Q0.shape[0]):
        Q[1 + i] = Q0[i]
    for m in range(b_idx.shape[1]):
        r = b_idx[1, m]
        Q[1 + b_idx[0, m]] -= b_coef[0, m] * q[r] + b_coef[1, m] * qd[r]
    # suspension and tie rod
    o_arm = 1 + Q0.shape[0]
    o_kn = o_arm + nw
    for j in range(nw):
        ja, jk = susp_r[0, j], susp_r[1, j]
        beta = q[ja]
        cb = math.cos(beta)
        f_spring = F0 + susp[0, j] * L * math.sin(beta) + susp[1, j] * L * cb * qd[ja]  # down
        Q[o_arm + j] = -L * cb * f_spring
        delta = q[jk]
        cd = math.cos(delta)
        f_link = (-k_tr * (-a_st * math.sin(delta) - stroke)
                  - c_tr * (-a_st * cd * qd[jk] - stroke_rate))
        Q[o_kn + j] = -a_st * cd * f_link
    if k_bar != 0.0:
        for i in range(n):
            d = k_bar * (q[susp_r[0, 2 * i]] - q[susp_r[0, 2 * i + 1]])
            Q[o_arm + 2 * i] -= d
            Q[o_arm + 2 * i + 1] += d
    # drive
    w = qd[0]
    integral = state[0]
    if k == 0 and preset != 0.0 and ki > 0.0:
        # the rig's resistive torque about the shaft axis (tyre forces and moments, aero
        # drag at R) in steady free rolling, where fx balances the rolling resistance,
        # fx = my / r_e
        tau_res = 0.0
        for j in range(nw):
            fxs = tyre[4, j] / tyre[6, j]
            fwx = fxs * W[5, j] - tyre[2, j] * W[6, j]
            fwy = fxs * W[6, j] + tyre[2, j] * W[5, j]
            tau_res -= W[7, j] * fwy - W[8, j] * fwx + tyre[3, j]
        tau_res += n * drag_k * (w * R) * abs(w * R) * R
        integral = tau_res / ki
    e = w_ref - w
    tau_u = kp * e + ki * integral
    tau_lim = min(max_torque, p_avail / max(abs(w), 1e-6))
    tau = min(max(tau_u, -tau_lim), tau_lim)
    if tau == tau_u or (tau_u > tau_lim and e < 0) or (tau_u < -tau_lim and e > 0):
        integral += e * dt
    state[0] = integral
    Q[0] = tau
    # tyre wrenches, world axes
    for j in range(nw):
        hx, hy = W[5, j], W[6, j]
        fz, fx, fy, mz, my = tyre[0, j], tyre[1, j], tyre[2, j], tyre[3, j], tyre[4, j]
        wrench[0, j, 0] = fx * hx - fy * hy
        wrench[0, j, 1] = fx * hy + fy * hx
        wrench[0, j, 2] = fz
        wrench[1, j, 0] = -my * hy
        wrench[1, j, 1] = my * hx
        wrench[1, j, 2] = mz
        wrench[2, j, 0] = W[7, j]
        wrench[2, j, 1] = W[8, j]
        wrench[2, j, 2] = W[10, j]
    if rec >= 0:
        row = raw[rec]
        nj = q.shape[0]
        for i in range(nj):
            row[i] = q[i]
            row[nj + i] = qd[i]
        o = 2 * nj
        for j in range(nw):
            row[o + j] = W[5, j]
            row[o + nw + j] = W[6, j]
            row[o + 2 * nw + j] = W[9, j]
            row[o + 3 * nw + 3 * j] = lk[j, 7]
            row[o + 3 * nw + 3 * j + 1] = lk[j, 8]
            row[o + 3 * nw + 3 * j + 2] = lk[j, 9]
            row[o + 6 * nw + j] = W[4, j]
            ot = o + 7 * nw
            for f in range(5):                  # fz, fx, fy, mz, my
                row[ot + f * nw + j] = tyre[f, j]
            row[ot + 5 * nw + j] = slip[0, j]
            row[ot + 6 * nw + j] = tyre[5, j]
            row[ot + 7 * nw + j] = W[10, j]
        od = o + 15 * nw
        row[od] = tau
        row[od + 1] = w_ref
        row[od + 2] = alpha_ref
        row[od + 3] = stroke
    v_c = w * R
    return -drag_k * v_c * abs(v_c)


ROAD_FLAT, ROAD_SLOPE, ROAD_DIFF, ROAD_SINE, ROAD_TABLE = range(5)
"""How the step gets the road under a wheel (:func:`_road_spec`): flat; a profile called
from Python, with its slope or without (backward difference of the height); compiled,
a periodic sinusoid or a periodic node table."""


def _road_spec(profile) -> tuple[int, np.ndarray, np.ndarray, Callable | None, Callable | None]:
    """How the step evaluates ``profile``: ``(mode, par, table, height, slope)``.

    A periodic :class:`aptlab.road.SinusoidProfile` is evaluated compiled
    (:func:`_road_at`) from ``par`` = (A [m], 2 pi/lambda [1/m], phi [rad], period [m]); a
    periodic :class:`aptlab.road.SampledProfile` (ISO 8608, CSV) from ``par`` = (s0 [m],
    period [m], node count) and ``table`` (3, nodes): arc lengths, heights and slopes,
    closed at the seam: the linear interpolation of its ``height_m``/``slope`` without
    the sort that ``np.interp(..., period=)`` does on every call. Any other callable is
    called from Python: ``height`` and ``slope`` (None: differentiated backwards in
    time) of an array of arc lengths [m].
    """
    par, table = np.zeros(4), np.zeros((3, 1))
    if profile is None:
        return ROAD_FLAT, par, table, None, None
    if type(profile).__name__ == "SinusoidProfile" and profile.period_m is not None:
        par[:] = (profile.amplitude_m, 2.0 * math.pi / profile.wavelength_m, profile.phase_rad,
                  profile.period_m)
        return ROAD_SINE, par, table, None, None
    nodes = getattr(profile, "s_m", None)
    period = getattr(profile, "period_m", None)
    if isinstance(nodes, np.ndarray) and period is not None and hasattr(profile, "dz_ds"):
        s0 = float(nodes[0])
        table = np.array([np.concatenate([nodes, [s0 + period]]),
                          np.concatenate([profile.z_m, profile.z_m[:1]]),
                          np.concatenate([profile.dz_ds, profile.dz_ds[:1]])], dtype=float)
        par[:3] = (s0, period, table.shape[1])
        return ROAD_TABLE, par, table, None, None
    slope = getattr(profile, "slope", None)
    return (ROAD_DIFF if slope is None else ROAD_SLOPE), par, table, profile, slope


@njit(cache=True)
def _road_at(mode, par, table, s):
    """Road height [m] and slope [-] at arc length ``s`` [m] of a compiled profile
    (``ROAD_SINE`` or ``ROAD_TABLE``, ``par`` and ``table`` of :func:`_road_spec`)."""
    if mode == ROAD_SINE:
        x = par[1] * (s % par[3]) + par[2]
        return par[0] * math.sin(x), par[0] * par[1] * math.cos(x)
    m = int(par[2])
    return _interp2((s - par[0]) % par[1] + par[0], table[0, :m], table[1, :m], table[2, :m])


@njit(cache=True)
def _interp2(x, xp, fa, fb):
    """``np.interp(x, xp, fa)`` and ``np.interp(x, xp, fb)`` for finite tables, one search.

    numpy's arithmetic (``arr_interp``): the node value at or beyond the ends and on a
    node, else slope (fp[j+1] - fp[j]) / (xp[j+1] - xp[j]) times (x - xp[j]) plus fp[j];
    numba's own ``np.interp`` gives the same numbers but takes seconds to compile.
    """
    n = xp.shape[0]
    if x <= xp[0]:
        return fa[0], fb[0]
    if x >= xp[n - 1]:
        return fa[n - 1], fb[n - 1]
    lo, hi = 0, n - 1                          # xp[lo] <= x < xp[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    if xp[lo] == x:
        return fa[lo], fb[lo]
    dx, d = xp[hi] - xp[lo], x - xp[lo]
    return (fa[hi] - fa[lo]) / dx * d + fa[lo], (fb[hi] - fb[lo]) / dx * d + fb[lo]


def setpoint_times(schedule: Schedule, n_samples: int, sample_dt_s: float, first: int = 0) -> np.ndarray:
    """Times [s] of the samples from ``first`` at which a DAQ sends the setpoint: the
    first, and every one whose speed or sideslip differs from the sample before."""
    t = np.arange(first, n_samples) * sample_dt_s
    sv, sa = schedule.at(t)
    changed = np.r_[True, (np.diff(sv) != 0.0) | (np.diff(sa) != 0.0)]
    return t[changed]


def _topics(twin: Twin, buf: _Buffers, schedule: Schedule, n_rec: int,
            sample_dt_s: float) -> rl.RunLog:
    """All topics from the recorded states, vectorized over samples."""
    fac, geo, opt = twin.facility, twin.geo, twin.options
    n = twin.n
    dt = opt.dt_s
    t_ns = opt.start_time_ns + np.round(np.arange(n_rec) * sample_dt_s * NS_PER_S).astype(np.int64)
    topics: dict[str, rl.Topic] = {}

    def add(name: str, fields: dict[str, np.ndarray], times: np.ndarray = t_ns) -> None:
        topics[name] = rl.Topic(name, times, fields)

    q, qd = buf.q, buf.qd
    theta = q[:, 0]
    omega = qd[:, 0]
    tau = buf.drive[:, 0]
    # bearing forces on each chassis, trolley frame: F = -K J q - c J qd, (ns, n, nb, 2)
    rails = fac.rail_bearings
    J = twin.J
    nb = geo.bearing_pos_m.shape[0]
    qp, qdp = q[:, twin.r_planar], qd[:, twin.r_planar]
    Fb = -(rails.horizontal_stiffness_N_per_m * (qp @ J.T - twin.d0[None, :, :])
           + rails.damping_Ns_per_m * qdp @ J.T)
    Fb = Fb.reshape(n_rec, n, nb, 2)
    # shaft bearing reaction moments about the facility x, y axes at pavement level:
    # M = sum r_b x F_b over bearings (F horizontal, so only heights matter)
    heave = q[:, twin.r_chain[:, 3]]                                   # (ns, n)
    z_b = geo.cg_height_m + heave[:, :, None] + geo.bearing_pos_m[None, None, :, 2]
    z_lat = (geo.cg_height_m + heave[:, :, None]
             + (fac.rail_bearings.bearing_centre_height_m - geo.cg_height_m)) \
        if twin.lateral_at_centre else z_b                 # height of the lateral forces
    ang = theta[:, None] + 2.0 * np.pi * np.arange(n)[None, :] / n + 0.5 * np.pi  # x_T angle
    cx, sx = np.cos(ang)[:, :, None], np.sin(ang)[:, :, None]
    # (r x F)_x = -z F_y and (r x F)_y = z F_x, world axes; x_T = (cx, sx), y_T = (-sx, cx)
    mx = np.sum(-(z_b * Fb[..., 0] * sx + z_lat * Fb[..., 1] * cx), axis=(1, 2))
    my = np.sum(z_b * Fb[..., 0] * cx - z_lat * Fb[..., 1] * sx, axis=(1, 2))
    add(rl.SHAFT_STATE, {"angle_rad": theta, "speed_radps": omega, "torque_Nm": tau,
                         "mx_Nm": mx, "my_Nm": my})
    power = tau * omega
    add("/twin/shaft/drive", {"torque_Nm": tau, "shaft_power_W": power,
                              "motor_power_W": power / fac.drive.driveline_efficiency,
                              "speed_ref_radps": buf.drive[:, 1]})
    if buf.reaction is not None:
        rc = buf.reaction
        add("/twin/shaft/reaction", {"fx_N": rc[:, 0], "fy_N": rc[:, 1], "fz_N": rc[:, 2],
                                     "mx_Nm": rc[:, 3], "my_Nm": rc[:, 4], "mz_Nm": rc[:, 5]})
    # setpoints as the DAQ sends them: at the start and whenever they change (every
    # sample of a ramp: :func:`aptlab.twin.model_run.schedule_of` rebuilds the ramp)
    sent = setpoint_times(schedule, n_rec, sample_dt_s)
    sv, sa = schedule.at(sent)
    add(rl.SETPOINT, {"speed_mps": sv, "sideslip_rad": sa,
                      "load_N": np.full(len(sent), fac.trolley.static_load_N)},
        opt.start_time_ns + np.round(sent * NS_PER_S).astype(np.int64))
    # wheels
    ty = buf.tyre
    fz, fx, fy, mz, myr = ty[:, 0], ty[:, 1], ty[:, 2], ty[:, 3], ty[:, 4]
    hx, hy = buf.hx, buf.hy
    # contact force in world axes and its moment about the wheel centre
    Fx_w = fx * hx - fy * hy
    Fy_w = fx * hy + fy * hx
    lever_z = ty[:, 7] - buf.pz                               # contact below the centre (< 0)
    Mc_x = -myr * hy - lever_z * Fy_w                          # (r x F)_x = ry Fz - rz Fy
    Mc_y = myr * hx + lever_z * Fx_w                           # (r x F)_y = rz Fx - rx Fz
    Mc_z = mz
    # wheel accelerations over the step that followed each sample (exact for the
    # integrator: the velocity change is what the step's forces produced)
    acc = (buf.vel_next - buf.vel) / dt
    spin = buf.spin
    spin_acc = (buf.spin_next - spin) / dt
    m_w = geo.wheel_mass_kg
    i_s = fac.tyre.spin_inertia_kgm2
    # hub: force the wheel (spinning body) puts on the knuckle = contact force less
    # the wheel's weight and inertia; moment less the spin inertia
    Hx_w = Fx_w - m_w * acc[..., 0]
    Hy_w = Fy_w - m_w * acc[..., 1]
    Hz = fz - m_w * (G_MPS2 + acc[..., 2])
    Mh_x = Mc_x + i_s * spin_acc * hy          # minus I ws_dot along the axle (-hy, hx)
    Mh_y = Mc_y - i_s * spin_acc * hx
    steer = q[:, twin.r_knuckle]
    beta = q[:, twin.r_arm]
    L = geo.arm_length_m
    a_st = fac.tie_rod.steering_arm_m
    k_tr, c_tr = fac.tie_rod.stiffness_N_per_m, fac.tie_rod.damping_Ns_per_m
    stroke_cmd = buf.drive[:, 3]
    y_end = -a_st * np.sin(steer)
    y_end_rate = -a_st * np.cos(steer) * qd[:, twin.r_knuckle]
    stroke_rate = np.gradient(stroke_cmd, sample_dt_s) if n_rec > 1 else np.zeros(n_rec)
    f_link = -k_tr * (y_end - stroke_cmd[:, None]) - c_tr * (y_end_rate - stroke_rate[:, None])
    for i in range(n):
        ti = i + 1
        for s, side in enumerate(rl.SIDES):
            wj = 2 * i + s
            ex, ey = hx[:, wj], hy[:, wj]
            add(rl.hub_topic(ti, side), {
                "fx_N": Hx_w[:, wj] * ex + Hy_w[:, wj] * ey,
                "fy_N": -Hx_w[:, wj] * ey + Hy_w[:, wj] * ex,
                "fz_N": Hz[:, wj],
                "mx_Nm": Mh_x[:, wj] * ex + Mh_y[:, wj] * ey,
                "my_Nm": -Mh_x[:, wj] * ey + Mh_y[:, wj] * ex,
                "mz_Nm": Mc_z[:, wj],
                "az_mps2": acc[:, wj, 2]})
            add(rl.truth_contact_topic(ti, side), {"fx_N": fx[:, wj], "fy_N": fy[:, wj],
                                                   "fz_N": fz[:, wj], "mz_Nm": mz[:, wj]})
            add(rl.suspension_topic(ti, side), {"stroke_m": L * np.sin(beta[:, wj])})
            add(f"/twin/trolley/{ti}/wheel/{side}", {
                "slip_ratio": ty[:, 5, wj], "slip_angle_rad": ty[:, 6, wj],
                "steer_rad": steer[:, wj], "spin_radps": spin[:, wj],
                "road_z_m": ty[:, 7, wj], "my_Nm": myr[:, wj]})
        fl = f_link[:, 2 * i: 2 * i + 2]
        add(rl.tie_rod_topic(ti), {"displacement_m": y_end[:, 2 * i: 2 * i + 2].mean(axis=1),
                                   "force_N": fl.sum(axis=1)})
        fb = Fb[:, i]
        fields = {}
        for b in range(nb):
            fields[f"b{b + 1}_fx_N"] = fb[:, b, 0]
            fields[f"b{b + 1}_fy_N"] = fb[:, b, 1]
        add(f"/twin/trolley/{ti}/bearings", fields)
        qc = q[:, twin.r_chain[i]]
        add(f"/twin/trolley/{ti}/chassis", {
            "arm_force_N": fb[:, :, 1].sum(axis=1), "tangential_force_N": fb[:, :, 0].sum(axis=1),
            "x_m": qc[:, 0], "y_m": qc[:, 1], "yaw_rad": qc[:, 2], "heave_m": qc[:, 3],
            "roll_rad": qc[:, 4], "pitch_rad": qc[:, 5]})
    meta = {"source": "twin", "dt_s": repr(dt), "coupling": fac.suspension.coupling}
    return rl.RunLog(topics=topics, metadata={}, facility=fac, source="twin",
                     other_metadata={"aptlab.twin": meta})
