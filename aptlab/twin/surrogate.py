r"""A linear vertical model of each trolley, for the twin update's sensitivities.

The rails leave each chassis free only in heave (they hold it in roll and pitch through
the rail bearings), so the vertical dynamics of a trolley are three degrees of freedom:
the chassis heave :math:`z` and the two trailing-arm angles :math:`\beta_L, \beta_R`,

.. math:: M \ddot q + C \dot q + K q = \sum_s a_s (k_t r_s + c_t \dot r_s),

with :math:`M` the pybullet multibody's own mass matrix restricted to those joints (arms,
knuckles, wheels and chassis as the twin has them), :math:`a_s` the wheel centre's
height per joint (its Jacobian in pybullet), :math:`K = \sum_s k_t a_s a_s^T + k_s L^2
e_s e_s^T`, :math:`C` likewise with the dampers, and :math:`r_s` the road under wheel s.
In steady running the road repeats every lap, so the response over one lap is its
periodic steady state, solved frequency by frequency (:math:`(-\omega^2 M + i\omega C
+ K)^{-1}`). The stroke is :math:`L \cos\beta_0\, \beta_s`, the dynamic contact force
:math:`k_t (r_s - a_s^T q) + c_t (\dot r_s - a_s^T \dot q)`.

On the reference rig at 20 km/h on ISO 8608 class C (both paths) the model's strokes are
within 3 % (NRMSE) of the twin's, and its stroke sensitivities to the damper rate,
spring rate and tyre stiffness correlate with the twin's finite differences at 0.993,
0.998 and 0.98 (norms within 0.3 %, 0.3 % and 9 %). What it leaves out (the tyre's
lateral and longitudinal forces, the bearings' compliance) the update's full twin runs
keep in the residual.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aptlab.facility import Facility
from aptlab.runlog import SHAFT_STATE, SIDES, RunLog, Topic, suspension_topic, truth_contact_topic
from aptlab.twin._pybullet import pb


@dataclass(frozen=True)
class TrolleyModel:
    """The vertical model of one trolley: mass matrix (3, 3) [kg, kg m, kg m^2] over
    (heave, left arm, right arm), wheel-centre height per joint (2, 3) [m/m, m/rad] and
    the stroke per arm angle (2,) [m/rad]."""

    mass: np.ndarray
    wheel_height: np.ndarray
    stroke_per_rad: np.ndarray


@dataclass(frozen=True)
class VerticalModel:
    """Each trolley's :class:`TrolleyModel` and the facility's nominal rates."""

    trolleys: tuple[TrolleyModel, ...]
    spring_N_per_m: float
    damper_Ns_per_m: float
    tyre_N_per_m: float
    tyre_damping_Ns_per_m: float

    @classmethod
    def of_facility(cls, facility: Facility) -> "VerticalModel":
        """The model read from the twin's multibody of ``facility`` at its design pose."""
        from aptlab.twin.sim import Twin

        with Twin(facility) as twin:
            c, body = twin.client, twin.body
            nj = pb.getNumJoints(body, physicsClientId=c)
            q = [pb.getJointState(body, j, physicsClientId=c)[0] for j in range(nj)]
            mass = np.array(pb.calculateMassMatrix(body, q, physicsClientId=c))
            zeros = [0.0] * nj
            models = []
            for i in range(facility.geometry.n_trolleys):
                arms = [int(a) for a in twin.idx.arm[i]]
                dofs = [int(twin.idx.chassis_chain[i, 3]), *arms]
                heights = np.array([np.array(pb.calculateJacobian(body, int(w), (0.0, 0.0, 0.0), q, zeros, zeros,
                                                                  physicsClientId=c)[0])[2, dofs]
                                    for w in twin.idx.wheel[i]])
                L = facility.suspension.trailing_arm_length_m
                models.append(TrolleyModel(mass[np.ix_(dofs, dofs)], heights,
                                           np.array([L * math.cos(q[a]) for a in arms])))
        s, t = facility.suspension, facility.tyre
        return cls(tuple(models), s.spring_stiffness_N_per_m, s.damping_Ns_per_m,
                   t.radial_stiffness_N_per_m, t.radial_damping_Ns_per_m)

    def lap_response(self, trolley: int, factors: tuple[float, float, float], road_m: np.ndarray,
                     dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Strokes [m] and dynamic contact forces [N], each (2, N), of ``trolley`` (1-based)
        over one lap whose road under its wheels is ``road_m`` (2, N), sampled every
        ``dt_s`` [s]; ``factors`` on the damper rate, spring rate and tyre stiffness."""
        m = self.trolleys[trolley - 1]
        damper, spring, tyre = factors
        kt, ct = self.tyre_N_per_m * tyre, self.tyre_damping_Ns_per_m
        K = kt * m.wheel_height.T @ m.wheel_height
        C = ct * m.wheel_height.T @ m.wheel_height
        for s in range(2):
            K[1 + s, 1 + s] += self.spring_N_per_m * spring * m.stroke_per_rad[s] ** 2
            C[1 + s, 1 + s] += self.damper_Ns_per_m * damper * m.stroke_per_rad[s] ** 2
        n = road_m.shape[1]
        w = 2.0 * np.pi * np.fft.rfftfreq(n, dt_s)
        R = np.fft.rfft(road_m, axis=1)                                 # (2, F)
        tyre_in = (kt + 1j * w * ct)[None, :] * R                       # the tyres' force per road
        force = np.einsum("sk,sf->fk", m.wheel_height, tyre_in)         # (F, 3)
        Z = -w[:, None, None] ** 2 * m.mass[None] + 1j * w[:, None, None] * C[None] + K[None]
        Q = np.linalg.solve(Z, force[..., None])[..., 0]               # (F, 3)
        H = Q @ m.wheel_height.T                                        # wheel-centre heights (F, 2)
        strokes = np.fft.irfft((Q[:, 1:] * m.stroke_per_rad[None, :]).T, n, axis=1)
        fz = np.fft.irfft(tyre_in - (kt + 1j * w * ct)[None, :] * H.T, n, axis=1)
        return strokes, fz


class LapRuns:
    """Runs of the twin predicted from one full twin run (the anchor) and the vertical
    model: ``anchor + model(factors) - model(anchor's factors)`` for the strokes and the
    contact fz, lap by lap at each sample's shaft angle (output space mapping [1]).

    .. [1] J. W. Bandler, Q. S. Cheng et al., "Space mapping: the state of the art", IEEE
       Trans. Microwave Theory Tech. 52 (2004) 337-361, sec. II (output space mapping).
    """

    def __init__(self, model: VerticalModel, facility: Facility, profiles, speed_mps: float, dt_s: float):
        g = facility.geometry
        n = max(int(round(2.0 * math.pi * g.track_radius_m / speed_mps / dt_s)), 8)
        self.model, self.n, self.dt_s = model, n, 2.0 * math.pi * g.track_radius_m / speed_mps / n
        lap = 2.0 * math.pi * np.arange(n) / n
        radius = {"left": g.inner_path_radius_m, "right": g.outer_path_radius_m}
        self.roads = [np.array([np.asarray(profiles[s]((lap + 2.0 * math.pi * i / g.n_trolleys) * radius[s]), float)
                                if profiles.get(s) is not None else np.zeros(n) for s in SIDES])
                      for i in range(g.n_trolleys)]
        self._laps: dict[tuple[int, tuple[float, float, float]], tuple[np.ndarray, np.ndarray]] = {}

    def lap(self, trolley: int, factors: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
        """Strokes [m] and contact fz [N] over one lap (2, n) of ``trolley`` with ``factors``."""
        key = (trolley, tuple(float(f) for f in factors))
        if key not in self._laps:
            self._laps[key] = self.model.lap_response(trolley, key[1], self.roads[trolley - 1], self.dt_s)
        return self._laps[key]

    def predict(self, anchor, anchor_factors: dict[int, tuple[float, float, float]],
                factors: dict[int, tuple[float, float, float]], duration_s: float | None = None):
        """The anchor run's shaft, strokes and contact forces of the trolleys in ``factors``
        (its first ``duration_s``, None: all of it), each trolley moved from its
        ``anchor_factors`` to its ``factors``."""
        names = [SHAFT_STATE] + [n for i in factors for s in SIDES
                                 for n in (suspension_topic(i, s), truth_contact_topic(i, s))]
        topics = {n: anchor.topics[n] for n in names if n in anchor.topics}
        if duration_s is not None:
            end = anchor.topic(SHAFT_STATE).t_ns[0] + int(duration_s * 1e9)
            topics = {n: Topic(n, t.t_ns[:k], {f: v[:k] for f, v in t.fields.items()})
                      for n, t in topics.items() for k in [int(np.searchsorted(t.t_ns, end))]}
        shaft = topics[SHAFT_STATE]
        out = RunLog(topics=topics, facility=anchor.facility, metadata=anchor.metadata,
                     source=f"lap model of {anchor.source}")
        for i, f in factors.items():
            was, now = self.lap(i, anchor_factors[i]), self.lap(i, f)
            for s, side in enumerate(SIDES):
                for name, field, k in ((suspension_topic(i, side), "stroke_m", 0),
                                       (truth_contact_topic(i, side), "fz_N", 1)):
                    top = topics.get(name)
                    if top is None:
                        continue
                    at = shaft.fields["angle_rad"] if top.t_ns is shaft.t_ns else \
                        np.interp(top.t_ns, shaft.t_ns, shaft.fields["angle_rad"])
                    delta = np.interp(np.mod(at, 2.0 * math.pi), 2.0 * math.pi * np.arange(self.n + 1) / self.n,
                                      np.append(now[k][s] - was[k][s], now[k][s][0] - was[k][s][0]))
                    out.topics[name] = Topic(name, top.t_ns, {**top.fields, field: top.fields[field] + delta[:len(top)]})
        return out
