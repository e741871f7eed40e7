r"""Contact forces of every wheel from the measurements and the twin: an error-state filter.

The twin predicts every contact force :math:`F_{tw}` and every sensor signal of the run.
The filter estimates the discrepancy :math:`\delta F = F - F_{tw}` per wheel and axis
(fz, fy, fx), each the sum of a slow and a fast first-order Gauss-Markov process (fz
also a critically damped second-order one, :data:`SECOND_ORDER_AXES`), plus
a tie-rod force offset per trolley and the shaft's loss torque (random walks). All
trolleys are filtered together, since the shaft torque couples them. Every
measurement enters as its residual against the twin's own prediction of that
sensor, so the model is linear and time-invariant:

- hub transducer (trolleys that have one), corrected to the contact patch by the mass
  outboard of it: :math:`\tilde z = (H_{meas} - H_{tw}) + m_{out} (a_{meas} - a_{tw})`,
  with the vertical hub acceleration for fz and the centripetal :math:`\Omega^2` for fy;
- tie-rod force: :math:`\tilde z = a_L \delta F_{y,L} + a_R \delta F_{y,R} + b_{tr} + e_{tr}`,
  :math:`e_{tr}` the relation's own error (the aligning moments do not follow fy alone),
  a Gauss-Markov state with the correlation time of the relation's residual on the twin;
- tie-rod displacement, through steering and slip angle to side force: a pseudo
  measurement :math:`k_d (d_{meas} - d_{tw}) = \delta F_{y,L} + \delta F_{y,R}`;
- suspension stroke, through Newton's law of the mass under the spring: two states
  per stroked wheel, :math:`p = c_1 \delta s` and :math:`\dot p`, driven by the wheel's
  discrepancy, :math:`m_u \delta\ddot s + c_2 \delta\dot s + c_1 \delta s = \delta F_z
  - \delta F_{rates}` (:func:`stroke_transition`), measured as :math:`c_1 (s_{meas} -
  s_{tw}) = p` with the transducer's white noise; :math:`\delta F_{rates}`, the force
  of a spring or damper rate off the twin's, is a state of its own in the wheel's fz
  (a hub sees it, the strokes do not);
- shaft torque: :math:`\tilde z = -\sum_w r_w \delta F_{x,w} + \delta T_{loss}`, with the
  inertia term :math:`J \dot\Omega` of both subtracted (it constrains only the sum).

Every coefficient (outboard masses, tie-rod and stroke regressions, shaft lever arms)
is fitted on the twin's run of the same scenario, and the discrepancy statistics on
the residuals of the hub-instrumented trolleys; the calibration is returned with the
estimate so that it can be stored.

References
----------
.. [1] J. Lourens et al., "An augmented Kalman filter for force identification in
   structural dynamics", MSSP 27 (2012): the force as a state with a random-walk or
   Gauss-Markov model; the twin as prior replaces their "dummy measurement".
.. [2] shared/notes/kalman.md sec 4 (the state-space design prototyped for aptlab).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
from scipy import signal
from scipy.optimize import nnls

from aptlab.errors import InputError
from aptlab.facility import Facility
from aptlab.align import AngleMatch, on_time_base
from aptlab.noise import correlation_time_s, noise_variance, noise_variance_rel_se
from aptlab.fusion.consistency import Consistency, check_innovations
from aptlab.fusion.kalman import LinearModel, kalman_filter, rts_smoother
from aptlab.runlog import (SHAFT_STATE, SIDES, RunLog, Topic, estimate_topic, hub_topic,
                           suspension_topic, tie_rod_topic, truth_contact_topic)

AXES = ("fz_N", "fy_N", "fx_N")
DISCREPANCY_FLOOR_N = 1.0
"""Floor of every discrepancy part's and relation error's standard deviation in the
noise identification [N]: it keeps Q positive definite (0.1 and 0.01 N were tried: the
rough road's held-out NIS 0.977 -> 0.989-0.990 with its innovations coloured, lag-1
0.05 -> 0.17-0.19; class C 0.999 -> 1.124)."""
SLOW_CUTOFF_HZ = 1.0
"""Split of the discrepancy into its slow and fast parts [Hz]."""

DAMPER_WEAR = 0.5
"""Share of its damping rate a damper may have lost between services [-]: the stroke
relation fitted on a twin that was not updated to the run is trusted only to that
(dampers wear; springs do not)."""


# --- calibration -------------------------------------------------------------------------

@dataclass(frozen=True)
class Calibration:
    """Coefficients fitted on the twin's run; every one with the residual it left [unit]."""

    outboard_mass_kg: dict[str, float]          # "i/side" -> m_out (hub fz + m_out (g + az) = fz)
    # "i/side" -> contact fy - hub fy per Omega^2: m_out times the wheel's path radius
    centripetal_kgm: dict[str, float]
    tie_rod: dict[int, tuple[float, float, float, float]]   # i -> (a_L, a_R, offset [N], residual std [N])
    tie_rod_displacement: dict[int, tuple[float, float, float]]  # i -> (k_d [N/m], offset [N], residual std [N])
    stroke: dict[str, tuple[float, float, float, float]]   # "i/side" -> (c1 [N/m], c2 [N s/m], c0 [N], residual std [N])
    shaft_inertia_kgm2: float
    lever_m: dict[str, float]                    # "i/side" -> lever arm of fx about the shaft
    shaft_residual_Nm: float
    # "i/side" -> (m_u [kg], c1 [N/m], c2 [N s/m], residual std [N]): fz - m_u s'' = c1 s + c2 s' + c0
    stroke_dynamics: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    tie_rod_tau_s: dict[int, float] = field(default_factory=dict)   # i -> correlation time of the tie-rod residual [s]
    # i -> (k_L [N/m], c_L [N s/m], k_R, c_R): the tie-rod force's terms in the strokes
    # and stroke rates, where both wheels' strokes are measured (tie_rod_relation)
    tie_rod_stroke: dict[int, tuple[float, float, float, float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


FIT_SAMPLES = 1 << 18
"""At most this many samples, evenly strided over the run, enter each calibration fit
(the relations are pointwise: a quarter million samples fix them as well as millions)."""


def _lstsq(columns: list[np.ndarray], y: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares coefficients of ``y`` on the columns, and the residual's std."""
    stride = max(1, len(y) // FIT_SAMPLES)
    X = np.column_stack([np.broadcast_to(c, y.shape)[::stride] for c in columns])
    y = y[::stride]
    ok = np.all(np.isfinite(X), axis=1) & np.isfinite(y)
    coef, *_ = np.linalg.lstsq(X[ok], y[ok], rcond=None)
    resid = y[ok] - X[ok] @ coef
    return coef, float(np.std(resid))


TIE_ROD_SPLIT_T = 3.0
"""Smallest t statistic [-] of a tie-rod relation's term beyond the pair's sum of side
forces (their difference, the strokes') for the relation to keep it (:func:`tie_rod_relation`)."""


TIE_ROD_STROKE_GAIN = 0.5
"""Share [-] of the side forces' relation's residual (std) that the strokes' terms must
bring a tie rod's relation below to be kept: on class C they leave 50-62 N of 163-352 N,
on the rough road 8.6-35 N of 87-230 N; on the 5 s sample run, whose twin steers in
from rest, 15.05 of 15.48 kN with 2e9 N/m on the strokes' difference, the fit of a
transient."""


def tie_rod_relation(fy_left: np.ndarray, fy_right: np.ndarray, force: np.ndarray, dt: float,
                     strokes: tuple[np.ndarray, ...] = ()
                     ) -> tuple[tuple[float, float, float, float], tuple[float, ...], np.ndarray]:
    r"""The tie-rod force as a linear function of the trolley's two side forces, fitted
    on the twin: :math:`T = a_L F_{y,L} + a_R F_{y,R} + \sum_j k_j x_j + b` [N].

    ``strokes`` are the wheels' suspension strokes and stroke rates (:math:`x_j`: left
    stroke [m], its rate [m/s], right stroke, its rate) where they are measured: the
    trailing arm's rotation tilts the kingpin, and the side force, acting a loaded
    radius below the wheel centre, then turns the knuckle against the tie rod (about
    :math:`r_l F_y / (L a)` per metre of stroke, L the arm's length and a the steering
    arm's). On class C the twin's tie-rod force left 163-352 N unexplained by the side
    forces alone and 50-62 N with the strokes (-19.5 to -20.4 kN/m on every wheel, 0.82-0.86
    of that closed form; :math:`a_L = a_R` = -0.36 to -0.37 on all four trolleys
    instead of +0.07 to -0.29), and real against twin the relation's error fell from
    77-102 N to 51-52 N, the sensor's 50 N of noise.

    Fitted on the pairs' sums and differences, :math:`T = \alpha (F_{y,L} + F_{y,R}) +
    \beta (F_{y,L} - F_{y,R}) + \sum_j \kappa_j (x_{j,L} + x_{j,R}) + \delta_j (x_{j,L} -
    x_{j,R}) + b`, :math:`a_{L,R} = \alpha \pm \beta`, :math:`k_{j,L,R} = \kappa_j \pm
    \delta_j`. Where the twin's run moves both wheels alike (the same sideslip, both
    paths rough) the differences are hardly excited and their coefficients are the fit
    of the residual: on 10 s of class C :math:`\beta` made :math:`a_L = 0.29, a_R =
    -0.34` on one trolley and -0.24, -0.17 on the next, and the filter moved the two fy
    apart by 40-70 N on the tie rod's noise. Every term but :math:`\alpha` and
    :math:`b` is kept only where its t statistic reaches :data:`TIE_ROD_SPLIT_T`, its
    standard error counting one independent sample per two correlation times of the
    residual (G. V. Bayley, J. M. Hammersley, "The 'effective' number of independent
    observations in an autocorrelated time series", J. R. Stat. Soc. Suppl. 8 (1946)
    184-197); without :math:`\beta`, :math:`a_L = a_R` and the tie rod measures the
    pair's sum of fy only. The strokes' terms are kept only where they leave at most
    :data:`TIE_ROD_STROKE_GAIN` of the residual the side forces alone leave.

    Returns ((a_L, a_R, b, residual std [N]), the strokes' coefficients (one per
    ``strokes`` column, 0 where dropped), the residual (len(force),) [N]).
    """
    plain = _tie_rod_fit([(fy_left, fy_right)], force, dt)
    if strokes:
        pairs = [(fy_left, fy_right)] + [(strokes[j], strokes[j + 2]) for j in range(len(strokes) // 2)]
        with_strokes = _tie_rod_fit(pairs, force, dt)
        if with_strokes[2] <= TIE_ROD_STROKE_GAIN * plain[2]:
            return _tie_rod_result(with_strokes, len(pairs))
    return _tie_rod_result(plain, 1)[0], tuple(0.0 for _ in strokes), plain[3]


def _tie_rod_fit(pairs: list[tuple[np.ndarray, np.ndarray]], force: np.ndarray, dt: float
                 ) -> tuple[np.ndarray, float, float, np.ndarray]:
    """(per column of sums then differences the coefficient, 0 where dropped; the offset;
    the residual's std; the residual) of :func:`tie_rod_relation`'s fit."""
    columns = [l + r for l, r in pairs] + [l - r for l, r in pairs]
    keep = list(range(len(columns)))

    def fit(kept):
        X = np.column_stack([columns[c] for c in kept] + [np.ones_like(force)])
        coef, res = _lstsq([columns[c] for c in kept] + [1.0], force)
        return coef, res, force - X @ coef, X

    coef, res, resid, X = fit(keep)
    ok = np.isfinite(resid)
    tau = max(correlation_time_s(resid[ok], dt), 2 * dt)
    n_eff = max(ok.sum() * dt / (2.0 * tau), 4.0)
    se = np.sqrt(np.maximum(np.diag(np.linalg.pinv(X[ok].T @ X[ok])), 0.0) * res**2 * ok.sum() / n_eff)
    keep = [c for c in keep if c == 0 or abs(coef[c]) >= TIE_ROD_SPLIT_T * se[c]]
    coef, res, resid, _ = fit(keep)
    full = np.zeros(len(columns))
    full[keep] = coef[:-1]
    return full, float(coef[-1]), res, resid


def _tie_rod_result(fitted: tuple[np.ndarray, float, float, np.ndarray], n: int
                    ) -> tuple[tuple[float, float, float, float], tuple[float, ...], np.ndarray]:
    """:func:`tie_rod_relation`'s result from a fit of ``n`` pairs (sums, then differences)."""
    full, offset, res, resid = fitted
    per_wheel = [(full[j] + full[n + j], full[j] - full[n + j]) for j in range(n)]
    k_stroke = tuple(float(per_wheel[j][side]) for side in (0, 1) for j in range(1, n))
    return (float(per_wheel[0][0]), float(per_wheel[0][1]), offset, res), k_stroke, resid


def stroke_mass_kg(facility: Facility) -> float:
    """The mass that moves with the stroke at the wheel centre [kg]: the unsprung mass
    with the trailing arm counted at its effective m/3 (a uniform bar about its pivot,
    :math:`I/L^2`) instead of the half the facility's unsprung mass holds."""
    return facility.trolley.unsprung_mass_kg - facility.suspension.trailing_arm_mass_kg / 6.0


def calibrate(modelled: RunLog, facility: Facility, stroke_sensors: frozenset[str] = frozenset()) -> Calibration:
    r"""Fit the measurement relations on the twin's run (its hubs, tie rods and strokes
    against its own contact forces). ``stroke_sensors`` ("i/side") are the wheels whose
    strokes the measured run has: a trolley whose two are among them, with a stroke
    relation of a stable suspension, has its tie-rod relation in them too.

    The strokes give two relations: ``stroke``, the quasi-static :math:`F_z = c_1 s +
    c_2 \dot s + c_0` of the sensors-alone baseline, and ``stroke_dynamics``, Newton's
    law of the mass under the spring, :math:`F_z - m_u \ddot s = c_1 s + c_2 \dot s +
    c_0` with :math:`m_u` = :func:`stroke_mass_kg` (the chassis' own acceleration left
    out: 40 times the mass, it moves far less at the wheel-hop frequencies where the
    term matters), which the filter uses as its model of the strokes."""
    shaft = modelled.topic(SHAFT_STATE)
    t = shaft.t_ns
    dt = np.median(np.diff(t)) * 1e-9
    omega = shaft.fields["speed_radps"]
    omega_dot = np.gradient(omega, dt)
    n = facility.geometry.n_trolleys
    g = facility.geometry
    m_out, cent, stroke, lever, dyn = {}, {}, {}, {}, {}
    m_u = stroke_mass_kg(facility)
    tie, tie_d, tie_tau, tie_stroke = {}, {}, {}, {}
    fx_moment = np.zeros_like(omega)
    for i in range(1, n + 1):
        fy, strokes = {}, []
        for side in SIDES:
            key = f"{i}/{side}"
            c = modelled.topic(truth_contact_topic(i, side)).fields
            h = modelled.topics.get(hub_topic(i, side))
            if h is not None:
                coef, _ = _lstsq([h.fields["az_mps2"] + 9.80665], c["fz_N"] - h.fields["fz_N"])
                m_out[key] = float(coef[0])
                # the centripetal force of the mass outboard of the transducer, in closed
                # form: at the run's constant speed a fit on Omega^2 is the split of a
                # constant (class C: 64 t m and -19 kN for the 2.07 t m that matches the
                # twin's mean contact-minus-hub fy to 0.2 N)
                cent[key] = m_out[key] * (g.inner_path_radius_m if side == "left" else g.outer_path_radius_m)
            s = modelled.topics.get(suspension_topic(i, side))
            if s is not None and np.std(s.fields["stroke_m"]) > 1e-6:
                x = s.fields["stroke_m"]
                v = np.gradient(x, dt)
                coef, res = _lstsq([x, v, 1.0], c["fz_N"])
                stroke[key] = (float(coef[0]), float(coef[1]), float(coef[2]), res)
                coef, res = _lstsq([x, v, 1.0], c["fz_N"] - m_u * np.gradient(v, dt))
                dyn[key] = (m_u, float(coef[0]), float(coef[1]), res)
                if key in stroke_sensors and min(dyn[key][:3]) > 0.0:
                    strokes += [x, v]
            lever[key] = g.inner_path_radius_m if side == "left" else g.outer_path_radius_m
            fx_moment += lever[key] * c["fx_N"]
            fy[side] = c["fy_N"]
        tr = modelled.topics.get(tie_rod_topic(i))
        if tr is not None and min(np.std(fy["left"]), np.std(fy["right"])) >= TIE_ROD_EXCITATION_N:
            # after the twin's settling, whose strokes of the start leave the linear
            # relation 150 N more residual on class C (209 against 55 N)
            cut = slice(int(TWIN_SETTLE_S / dt) if len(t) * dt > 3 * TWIN_SETTLE_S else 0, None)
            both = tuple(x[cut] for x in strokes) if len(strokes) == 4 else ()
            tie[i], k_stroke, resid = tie_rod_relation(fy["left"][cut], fy["right"][cut],
                                                       tr.fields["force_N"][cut], dt, both)
            if any(k_stroke):
                tie_stroke[i] = k_stroke
            tie_tau[i] = max(correlation_time_s(resid[np.isfinite(resid)], dt), 2 * dt)
            d = tr.fields["displacement_m"]
            if np.std(d) > 1e-5:
                coef, res = _lstsq([d, 1.0], fy["left"] + fy["right"])
                tie_d[i] = (float(coef[0]), float(coef[1]), res)
    J = facility.drive.shaft_inertia_kgm2
    coef, res = _lstsq([-fx_moment, 1.0],
                       shaft.fields["torque_Nm"] - J * omega_dot)
    return Calibration(m_out, cent, tie, tie_d, stroke, J, lever, res, dyn, tie_tau, tie_stroke)


# --- the filter --------------------------------------------------------------------------

def stroke_transition(m_u: float, c1: float, c2: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Transition over ``dt`` [s] of a stroked wheel's discrepancy states and their input.

    With :math:`p = c_1 \delta s` [N] and :math:`r = \dot p` [N/s], Newton's law of the
    mass :math:`m_u` under a spring :math:`c_1` and a damper :math:`c_2`,
    :math:`m_u \delta\ddot s + c_2 \delta\dot s + c_1 \delta s = \delta F_z`, reads

    .. math:: \frac{d}{dt}\begin{bmatrix} p \\ r \end{bmatrix} =
              \begin{bmatrix} 0 & 1 \\ -c_1/m_u & -c_2/m_u \end{bmatrix}
              \begin{bmatrix} p \\ r \end{bmatrix} +
              \begin{bmatrix} 0 \\ c_1/m_u \end{bmatrix} \delta F_z

    Returns :math:`\Phi = e^{A\,dt}` (2, 2) and the zero-order-hold input
    :math:`\Gamma = \int_0^{dt} e^{A\tau} B\,d\tau` (2,) (Van Loan's block exponential).
    """
    M = np.zeros((3, 3))
    M[0, 1] = 1.0
    M[1, :] = (-c1 / m_u, -c2 / m_u, c1 / m_u)
    E = scipy.linalg.expm(M * dt)
    return E[:2, :2], E[:2, 2]


def rate_error_variance(stroke_m: np.ndarray, dt: float, spring_sd_N_per_m: float,
                        damper_sd_Ns_per_m: float) -> np.ndarray:
    r"""Variance [N^2] over time of the force a suspension's spring and damper rates, off
    the model's by unknown constants :math:`\Delta k`, :math:`\Delta c` (standard
    deviations ``spring_sd_N_per_m``, ``damper_sd_Ns_per_m``, independent), add to the
    contact force: :math:`\Delta F = \Delta k\, s + \Delta c\, \dot s` (the linear
    spring and damper of the quarter-car model, T. D. Gillespie, "Fundamentals of
    Vehicle Dynamics", SAE 1992, ch. 5), so :math:`\mathrm{var}\,\Delta F(t) =
    (\sigma_k s)^2 + (\sigma_c \dot s)^2`, ``stroke_m`` (N,) taken about its mean.
    Where the stroke is missing (and next to a gap, where its rate is) the variance is
    its mean over the run.

    The rates are constants of the run: where the strokes alone measure the wheel (no
    hub), nothing averages their error out, and its force is largest where the
    suspension moves most, at the peak loads (class C, trolley 4: the fused fz error at
    its 5 % largest loads 320-336 N against 173-179 N over the run).
    """
    s = stroke_m - np.nanmean(stroke_m)
    var = (spring_sd_N_per_m * s) ** 2 + (damper_sd_Ns_per_m * np.gradient(s, dt)) ** 2
    missing = ~np.isfinite(var)
    if missing.any():
        var[missing] = np.mean(var[~missing]) if (~missing).any() else 0.0
    return var


@dataclass(frozen=True)
class GaussMarkov:
    """A first-order Gauss-Markov process: stationary std [N] and correlation time [s]."""

    sigma_N: float
    tau_s: float


@dataclass(frozen=True)
class Resonance:
    r"""A lightly damped second-order process: stationary std [N], natural frequency [Hz]
    and damping ratio [-], :math:`\ddot x + 2 \zeta \omega \dot x + \omega^2 x = w`."""

    sigma_N: float
    freq_hz: float
    damping: float


@dataclass(frozen=True)
class DiscrepancyModel:
    """The twin's error per wheel ("i/side") and axis: a slow and a fast Gauss-Markov part,
    and for fx of a wheel whose hub shows one (or, unseen, the worst such) a resonant part."""

    slow: dict[str, GaussMarkov]
    fast: dict[str, GaussMarkov]
    source: dict[str, str]           # which residual each was fitted on
    resonant: dict[str, Resonance] = field(default_factory=dict)     # "i/side/fx_N" ->

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


STATISTICS_SAMPLES = 1 << 20
"""The discrepancy statistics come from the first this many samples (17 min at 1 kHz:
hundreds of revolutions and every correlation time the filter models)."""


def fit_gauss_markov(r: np.ndarray, noise_var: float, dt: float) -> tuple[GaussMarkov, GaussMarkov]:
    """Slow and fast Gauss-Markov parts of a residual series (twin error plus noise).

    The slow part is the residual low-passed at :data:`SLOW_CUTOFF_HZ`; the fast part is
    what remains less the sensor noise ``noise_var`` [unit^2]. Standard deviations are
    RMS values (a mean offset of the twin counts as error), correlation times the 1/e
    times of the autocorrelations; all over the first :data:`STATISTICS_SAMPLES`.
    """
    r = r[np.isfinite(r)][:STATISTICS_SAMPLES]
    b, a = signal.butter(2, SLOW_CUTOFF_HZ * 2 * dt)
    lo = signal.filtfilt(b, a, r - r.mean()) + r.mean()
    hi = r - lo
    hi_var = max(float(np.var(hi)) - noise_var, 0.05 * float(np.var(hi)))
    return (GaussMarkov(max(float(np.sqrt(np.mean(lo**2))), 1.0), correlation_time_s(lo, dt)),
            GaussMarkov(max(float(np.sqrt(hi_var)), 1.0), max(correlation_time_s(hi, dt), 2 * dt)))


TWIN_SETTLE_S = 2.0
"""The twin's start, which the resonance search and the noise identification leave out
[s]: the twin and the rig settle onto their tyres differently (on class C the hub fx
residual reaches 7.8 kN in the first 0.5 s, against 220 N RMS after it), as the twin
update leaves out the same."""
RESONANCE_SEARCH_HZ = (3.0, 100.0)
"""Band searched for a resonant fx discrepancy [Hz]: above the slow part, below where a
hub's noise dominates the residual."""
RESONANCE_SHARE = 0.5
"""Share of the fast residual's variance above the sensor's noise [-] that a spectral
peak must hold to be a resonant part of its own."""


def fit_resonance(r: np.ndarray, noise_var: float, dt: float) -> Resonance | None:
    r"""The resonant part of a residual's fast content, if one peak holds most of it.

    The peak of the Welch spectrum of ``r`` (less its part below :data:`SLOW_CUTOFF_HZ`)
    within :data:`RESONANCE_SEARCH_HZ`; its variance that of the band :math:`f_0 (1 \pm
    0.25)` less the white noise ``noise_var`` [unit^2] there; its damping ratio from that
    area and the peak's height, :math:`\zeta = \sigma^2 / (\pi f_0 S_{peak})` (the area
    of a lightly damped mode's spectrum is its peak times :math:`\pi/2` its half-power
    bandwidth :math:`2 \zeta f_0`: Clough & Penzien, "Dynamics of Structures", 2nd ed.
    1993, sec 3-7), the peak averaged over three bins (the half-power width itself, a few
    bins of an 8-segment spectrum, scattered 0.014-0.051 for a true 0.03). None
    unless that variance is at least :data:`RESONANCE_SHARE` of the fast part's above
    the noise, and more than the noise's own variance in the band (on class C the
    wheel-spin mode on the tyre's relaxed slip: 17.6 Hz, zeta 0.03, 160-230 N of the fx
    discrepancy's 166-238 N; the hub's noise holds 20 N in that band).
    """
    r = r[np.isfinite(r)][:STATISTICS_SAMPLES]
    fs = 1.0 / dt
    nperseg = min(len(r), 4096)
    if nperseg < 256:
        return None
    b, a = signal.butter(2, SLOW_CUTOFF_HZ * 2 * dt)
    hi = r - signal.filtfilt(b, a, r - r.mean()) - r.mean()
    f, P = signal.welch(hi, fs=fs, nperseg=nperseg)
    search = (f >= RESONANCE_SEARCH_HZ[0]) & (f <= min(RESONANCE_SEARCH_HZ[1], 0.4 * fs))
    if not search.any():
        return None
    k = int(np.flatnonzero(search)[np.argmax(P[search])])
    f0, df = float(f[k]), float(f[1] - f[0])
    band = (f >= 0.75 * f0) & (f <= 1.25 * f0)
    noise_density = noise_var / (fs / 2.0)
    band_var = float(np.sum(P[band] - noise_density) * df)
    above_noise = float(np.var(hi)) - noise_var
    band_noise = noise_density * 0.5 * f0            # the noise's own share of the band
    if band_var <= max(RESONANCE_SHARE * above_noise, band_noise, DISCREPANCY_FLOOR_N**2):
        return None
    peak = float(np.mean(P[max(k - 1, 0):k + 2])) - noise_density
    zeta = float(np.clip(band_var / (np.pi * f0 * max(peak, 1e-300)), 0.005, 0.5))
    return Resonance(float(np.sqrt(band_var)), f0, zeta)


def resonance_transition(res: Resonance, dt: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Transition (2, 2) over ``dt`` [s] of a resonant part's force and rate, and its
    process noise (2, 2): the rate driven by white noise held over the step, scaled so
    that the force's stationary standard deviation is ``sigma_N``."""
    w = 2.0 * np.pi * res.freq_hz
    Phi = scipy.linalg.expm(np.array([[0.0, 1.0], [-w * w, -2.0 * res.damping * w]]) * dt)
    unit = np.diag([0.0, 1.0])
    var = scipy.linalg.solve_discrete_lyapunov(Phi, unit)[0, 0]
    return Phi, unit * res.sigma_N**2 / var


TWIN_RESONANT_AXES = ("/fy_N",)
"""Axes whose fast discrepancy takes the resonance of the twin's own contact force
where it has one (:func:`discrepancy_model`): on class C the side force's error is the
wheel-hop mode, 11.0-11.2 Hz and zeta 0.02-0.03 (97-99 % of its power in 5-20 Hz),
which the twin's own side force shows at 11.0-11.5 Hz, zeta 0.03-0.05; a first-order
part of 18 ms cannot follow its autocorrelation (-0.9 at 40 ms, +0.7 at 80 ms) and the
noise identification put it at its floor."""


SECOND_ORDER_AXES = ("/fz_N",)
"""Axes whose fast discrepancy also takes a critically damped second-order part
(:func:`discrepancy_model`): a first-order part's spectrum falls as 1/f^2 above its
corner, and where the wheel's mass hides the force from its strokes (every wheel without
a hub) the smoother keeps that prior's power: on class C the filter's own fz sigma there
was 131-213 N against its part of the error's 77-143 N, 97-173 N of it at 100-500 Hz,
where the twin's error holds 2-4 N. A second-order part falls as 1/f^4, and the noise
identification sizes it beside the first-order one."""

CRITICAL_E_FOLD = 2.1462
r""":math:`\omega_0 \tau` of a critically damped second-order process whose
autocorrelation :math:`(1 + \omega_0 |t|) e^{-\omega_0 |t|}` falls to 1/e at
:math:`\tau` [-]."""


def fast_correlation_time_s(x: np.ndarray, dt: float) -> float:
    """Correlation time [s] of a series' content above :data:`SLOW_CUTOFF_HZ` (its 1/e
    time, at least two samples)."""
    x = x[np.isfinite(x)][:STATISTICS_SAMPLES]
    b, a = signal.butter(2, SLOW_CUTOFF_HZ * 2 * dt)
    return max(correlation_time_s(x - signal.filtfilt(b, a, x), dt), 2 * dt)


def discrepancy_model(residuals: dict[str, tuple[np.ndarray, float, str]], keys: list[str],
                      dt: float, twin_forces: dict[str, np.ndarray] | None = None) -> DiscrepancyModel:
    """Per wheel and axis ("i/side/axis"), the Gauss-Markov parts fitted on the best
    residual that wheel has (its hub, else its stroke or tie rod), else the largest
    fitted on any wheel for that axis: a wheel with no sensor of its own is assumed to
    be as wrong in the twin as the worst one that has.

    The fast part's correlation time is that of the twin's own contact force of the
    wheel and axis (``twin_forces``, its content above :data:`SLOW_CUTOFF_HZ`) where
    given: the twin's error is the same tyre and suspension's response to a road the
    twin does not know, of the same spectral shape, and on class C the two times agree
    (fy 18-19 ms against 18-20 ms, fx 11-12 against 11-12), while a residual under a
    hub's noise gives the noise's two samples (fy: 2 ms). fz takes, beside its fast part,
    a critically damped second-order part of the same 1/e time and first-guess size
    (:data:`SECOND_ORDER_AXES`), which the noise identification sizes with the rest."""
    slow, fast, source, resonant = {}, {}, {}, {}
    for key, (r, nv, where) in residuals.items():
        if np.isfinite(r).sum() > 1000:
            slow[key], fast[key] = fit_gauss_markov(r, nv, dt)
            source[key] = where
            settled = r[int(TWIN_SETTLE_S / dt):] if len(r) * dt > 3 * TWIN_SETTLE_S else r
            found = fit_resonance(settled, nv, dt) if key.endswith("/fx_N") and where == "hub" else None
            if found is not None:                     # the fast part is what it leaves
                resonant[key] = found
                rest = max(fast[key].sigma_N**2 - found.sigma_N**2, DISCREPANCY_FLOOR_N**2)
                fast[key] = GaussMarkov(float(np.sqrt(rest)), fast[key].tau_s)
    for key in keys:
        if key in slow:
            continue
        axis = key.rsplit("/", 1)[1]
        same = [k for k in slow if k.endswith("/" + axis)]
        if same:
            slow[key] = max((slow[k] for k in same), key=lambda g: g.sigma_N)
            fast[key] = max((fast[k] for k in same), key=lambda g: g.sigma_N)
            source[key] = "worst fitted wheel"
            peaks = [resonant[k] for k in same if k in resonant]
            if peaks:
                resonant[key] = max(peaks, key=lambda g: g.sigma_N)
        else:
            slow[key], fast[key], source[key] = GaussMarkov(3e3, 2.0), GaussMarkov(1e3, 0.02), "prior"
    for key, force in (twin_forces or {}).items():
        if key not in fast or np.isfinite(force).sum() <= 1000:
            continue
        fast[key] = GaussMarkov(fast[key].sigma_N, fast_correlation_time_s(force, dt))
        if key.endswith(SECOND_ORDER_AXES):           # beside the fast part, of its 1/e time
            resonant[key] = Resonance(fast[key].sigma_N, CRITICAL_E_FOLD / (2 * np.pi * fast[key].tau_s), 1.0)
            continue
        mode = fit_resonance(force, 0.0, dt) if key.endswith(TWIN_RESONANT_AXES) else None
        if mode is not None:                          # the fast part is the mode's
            resonant[key] = Resonance(fast[key].sigma_N, mode.freq_hz, mode.damping)
            fast[key] = GaussMarkov(DISCREPANCY_FLOOR_N, fast[key].tau_s)
    return DiscrepancyModel(slow, fast, source, resonant)


@dataclass
class FusionResult:
    """The estimate (a run log of estimate topics), how it was made and its consistency."""

    estimate: RunLog
    calibration: Calibration
    discrepancy: DiscrepancyModel
    consistency: Consistency
    measurements: list[str]
    states: list[str]
    r_scale: dict[str, float]        # each R as identified over its first guess
    identified: bool = True          # Q and R from the innovations (else the first guesses)
    model: LinearModel | None = None # the filter's model (F, H, Q, R) over ``states``, ``measurements``
    outputs: np.ndarray | None = None
    """(wheels x axes, states): the contact forces as combinations of the states."""

    def summary(self) -> dict[str, Any]:
        return {"calibration": self.calibration.to_dict(), "discrepancy": self.discrepancy.to_dict(),
                "consistency": self.consistency.to_dict(), "measurements": self.measurements,
                "r_scale": self.r_scale, "identified": self.identified,
                "n_states": len(self.states)}


def _mean_square(x: np.ndarray, block: int = 1 << 16) -> np.ndarray:
    """Mean square of each column of ``x`` over its finite values, a block of rows at a
    time (no temporary of the size of ``x``); NaN for a column with none."""
    total, count = np.zeros(x.shape[1]), np.zeros(x.shape[1])
    for lo in range(0, len(x), block):
        b = x[lo:lo + block]
        ok = np.isfinite(b)
        total += np.square(b, where=ok, out=np.zeros_like(b)).sum(axis=0)
        count += ok.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / count


IDENTIFICATION_SAMPLES = 1 << 16
"""The noise identification uses at most this many samples from the run's start (65 s at
1 kHz: hundreds of the slow parts' correlation times), and at most half the run: the
consistency checks are made on the rest, which the identification never saw."""

TIE_ROD_EXCITATION_N = 10.0
"""Side-force variation [N, standard deviation per wheel] the twin's run must have for the
tie-rod force relation to be fitted: a twin at rest or running straight on a flat road
varies by 0-0.7 N, and the coefficients fitted on it are the fit's noise (2e7 on 8 s of
the start-stop scenario at rest, which left the tie-rod bias unobservable); the rough
road at 0 degrees varies by 100 N."""

HANDOVER_COV_RTOL = 1e-2
"""After a gap the filter returns to its steady path once the covariance is within this
share of the standard deviations of the stationary one [-]: the tie-rod biases' random
walks would keep the exact gain criterion time-varying for ~1e5 steps after every
dropout (4 s of compute per second of log on the ISO class C demo run, against 0.1 s);
the estimate then stays within about a hundredth of its sigma of the exact filter's
(tests/test_fusion_handover.py)."""

IDENTIFICATION_MIN_SAMPLES = 2000
"""Below this many samples in the identification window the fitted noise model is kept."""


def sample_autocovariance(nu: np.ndarray, lags: np.ndarray) -> np.ndarray:
    r"""Sample autocovariances :math:`\hat C_j = \overline{\nu_{k+j} \nu_k^T}` (len(lags), m, m)
    of a zero-mean series ``nu`` (N, m) over the pairs of rows with every value present."""
    ok = np.all(np.isfinite(nu), axis=1)
    v = np.where(ok[:, None], nu, 0.0)
    w = ok.astype(float)
    N = len(v)
    out = np.empty((len(lags), nu.shape[1], nu.shape[1]))
    for a, j in enumerate(lags):
        count = float(w[j:] @ w[:N - j])
        out[a] = v[j:].T @ v[:N - j] / max(count, 1.0)
    return out


def autocovariance_least_squares(model: LinearModel, innovation: np.ndarray, lags: np.ndarray,
                                 Q_parts: list[np.ndarray], R_parts: list[np.ndarray],
                                 Q_fixed: np.ndarray, R_fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""Noise covariances from the innovations of a filter: autocovariance least squares [1]_.

    ``innovation`` (N, m) are those of the steady-state filter of ``model`` (gain K),
    whatever its Q and R. With :math:`\bar A = F (I - K H)` the prior error obeys
    :math:`\varepsilon_{k+1} = \bar A \varepsilon_k + w_k - F K v_k` and the innovation
    :math:`\nu_k = H \varepsilon_k + v_k`, so for the true Q, R ([1]_)

    .. math:: P = \bar A P \bar A^T + Q + F K R K^T F^T,\quad
              C_0 = H P H^T + R,\quad C_j = H \bar A^j P H^T - H \bar A^{j-1} F K R,

    linear in Q and R. With :math:`Q = Q_{fixed} + \sum_a \theta_a Q_a` and
    :math:`R = R_{fixed} + \sum_b \rho_b R_b` the weights are the non-negative
    least-squares fit of these :math:`C_j` to the sample autocovariances at ``lags``
    (each entry scaled by the sample innovations' standard deviations, so that channels
    in different units weigh alike); the non-negativity keeps Q and R positive
    semidefinite (the constraint of [2]_ for a diagonal parametrisation).

    Returns (theta, rho).

    References
    ----------
    .. [1] B. J. Odelson, M. R. Rajamani, J. B. Rawlings, "A new autocovariance
       least-squares method for estimating noise covariances", Automatica 42 (2006) 303-308.
    .. [2] M. R. Rajamani, J. B. Rawlings, "Estimation of the disturbance structure from
       data using semidefinite programming and optimal weighting", Automatica 45 (2009) 142-148.
    """
    F, H = model.F, model.H
    n, m = H.shape[1], H.shape[0]
    K = model.steady_state().K
    A = F - F @ K @ H
    FK = F @ K
    lags = np.asarray(lags, dtype=int)
    HA = {}                                      # H A^j for j in lags and j - 1
    need = set(lags.tolist()) | set((lags[lags > 0] - 1).tolist())
    M = H.copy()
    for j in range(int(lags.max()) + 1):
        if j in need:
            HA[j] = M
        M = M @ A

    def predicted(Qx: np.ndarray, Rx: np.ndarray) -> np.ndarray:
        P = scipy.linalg.solve_discrete_lyapunov(A, Qx + FK @ Rx @ FK.T)
        out = np.empty((len(lags), m, m))
        for a, j in enumerate(lags):
            out[a] = HA[j] @ P @ H.T + (Rx if j == 0 else -HA[j - 1] @ FK @ Rx)
        return out

    C_hat = sample_autocovariance(innovation, lags)
    d = np.sqrt(np.maximum(np.diag(C_hat[0]), 1e-300))
    scale = 1.0 / np.outer(d, d)
    zero_m, zero_n = np.zeros((m, m)), np.zeros((n, n))
    X = np.column_stack([(predicted(Qa, zero_m) * scale).ravel() for Qa in Q_parts]
                        + [(predicted(zero_n, Rb) * scale).ravel() for Rb in R_parts])
    y = ((C_hat - predicted(Q_fixed, R_fixed)) * scale).ravel()
    weights, _ = nnls(X, y, maxiter=50 * X.shape[1])
    return weights[:len(Q_parts)], weights[len(Q_parts):]


TWIN_ONLY_AXES = ("fy_N", "fx_N")
"""Axes whose estimate on a wheel without a hub is the twin's, as good as its updated
factors (:func:`fuse`): no sensor resolves the error those make. On class C (seed 3)
trolley 3's side force is 24-26 N off the updated twin, 7.4-7.6 N with the true factors;
one standard deviation of the fitted tyre stiffness (10 %) moves it by 31-33 N, and the
tie rod sees a pair's sum times 0.36 beside its 50-67 N of relation error."""


HUB_UNRESOLVED_AXES = ("fy_N",)
"""Axes whose discrepancy on a wheel with a hub the hub's noise does not resolve either:
the twin's factors' part of it floors the fast part's stationary variance after the
identification (:func:`fuse`). On class C the identification put the hub trolley's fy
parts at the 1 N floor, and its fy was 6-7 N off with a sigma of 1.7 N on seed 3 and
17-18 N off with 2 N on seed 6 (coverage 0.15-0.36): the hubs' 150 N of white noise do not
resolve 10-20 N. With the floor the error stays what it was (seeds 3, 6-11: 5-18 N), the
sigma becomes 5-19 N (coverage 0.94-1.00) and the held-out NIS moves by 0.003 at most. fx
is left alone: there the hubs and the shaft resolve it (coverage 0.93-0.96)."""


PAIRED_AXES = ("fy_N",)
"""Axes whose parts share one identified weight per trolley and part (:func:`_identify_noise`):
a tie rod measures its pair's sum of fy, and the two wheels' twins err alike (class C,
the fy discrepancy's std left/right 11.8/11.8, 7.6/7.6, 17.4/18.2, 6.5/6.4 N; seed 5
32/34, 28/30, 46/49, 23/24 N), while free weights split a pair's sum between its wheels
at random (class C trolley 3: 16 and 32 N off against the twin's 17 and 18)."""
SHARED_AXES = ("fx_N",)
"""Axes whose parts without a sensor of their own share one identified weight per part:
the shaft torque measures the sum of every wheel's fx (:func:`_identify_noise`)."""


FLOOR_SE_MARGIN = 2.0
"""How far below the sensors' noise, in standard errors of its estimate
(:func:`~aptlab.noise.noise_variance_rel_se`: 2.2 % on 10 s at 1 kHz), the noise
identification may set a measurement's R [-]. The floor is itself estimated: held
exactly, each R is the larger of two noisy estimates of the same noise, biased up, and
the rough road's held-out NIS read 0.983 (band 0.992-1.008; its strokes at their floors
0.92-0.98)."""


def _identify_noise(model: LinearModel, innovation: np.ndarray, states: list[str],
                    r_floor: np.ndarray, floor_rel_se: float, dt: float,
                    input_parts: list[tuple[np.ndarray, np.ndarray]] = (),
                    unseen: frozenset[str] = frozenset()) -> tuple[np.ndarray, np.ndarray]:
    r"""Q and R of the fusion model from its first filter's innovations (ALS,
    :func:`autocovariance_least_squares`).

    Each Gauss-Markov part's driving variance is :math:`Q_{kk} = q_{1N} + \theta_k Q^{fit}_{kk}`,
    :math:`q_{1N}` that of a 1 N process (the discrepancy model's floor); each
    measurement's :math:`R_{jj} = R^{floor}_{jj} + \rho_j R^{fit}_{jj}`, the floor being
    the sensor's own noise (its differences, ``r_floor``) less :data:`FLOOR_SE_MARGIN`
    of that estimate's relative standard errors ``floor_rel_se``: the share of the calibration residual
    that does not cancel, or any widening (a worn damper breaks the stroke relation of a
    twin that was not updated), is what the innovations show. ``input_parts`` are
    (first guess, floor) pairs of Q blocks of the strokes' dynamics (the error force of
    the stroke relation, through the input matrix): each is its floor plus a weight
    times its first guess, the weight identified like the others. The biases' random
    walks, and the rate-error states of wheels without a hub (no innovation sees them),
    are kept as they are; a hubbed wheel's rate error is one of ``input_parts``.

    The fy parts of a trolley share one weight per part (:data:`PAIRED_AXES`). The
    parts of ``unseen`` ("i/side/axis": a wheel and axis with no sensor of its own,
    its first guess that of the worst fitted wheel) are not fitted one by one: the
    innovations see only sums of them. The fx parts (:data:`SHARED_AXES`) share one
    weight per part (slow, fast): the shaft torque measures the sum of every fx, with
    only the loss torque beside it. The others take, per axis and part, the largest
    stationary variance identified on a wheel that has a sensor of its own. The lags
    reach three of the slowest correlation times.
    """
    F, Q, R = model.F, model.Q, model.R
    groups: dict[str, list[int]] = {}
    copied: dict[int, str] = {}                       # state -> "axis/part" it takes
    for k, name in enumerate(states):
        if len(name.split("/")) != 4:
            continue
        i, side, axis, part = name.split("/")
        if axis in PAIRED_AXES:
            groups.setdefault(f"{i}/{axis}/{part}", []).append(k)
        elif f"{i}/{side}/{axis}" not in unseen:
            groups.setdefault(name, []).append(k)
        elif axis in SHARED_AXES:
            groups.setdefault(f"unseen/{axis}/{part}", []).append(k)
        else:
            copied[k] = f"{axis}/{part}"
    gm = [k for members in groups.values() for k in members]
    phi = np.diag(F)[gm]
    q_floor = (1.0 - phi**2) * DISCREPANCY_FLOOR_N**2
    Q_fixed = Q.copy()
    Q_fixed[gm, gm] = q_floor
    for guess, floor in input_parts:
        Q_fixed += floor - guess
    R_fixed = np.diag(np.minimum(r_floor * (1.0 - FLOOR_SE_MARGIN * floor_rel_se), np.diag(R)))
    slowest = float(np.max(-dt / np.log(np.clip(phi, 1e-12, 1 - 1e-12))))
    top = int(max(2, min(len(innovation) // 20, 3 * slowest / dt)))
    lags = np.unique(np.r_[0, np.geomspace(1, top, 15).astype(int)])
    Q_parts, R_parts = [], []
    for members in groups.values():
        B = np.zeros_like(Q)
        B[members, members] = Q[members, members]
        Q_parts.append(B)
    Q_parts += [guess for guess, _ in input_parts]
    for j in range(R.shape[0]):
        B = np.zeros_like(R)
        B[j, j] = R[j, j]
        R_parts.append(B)
    theta, rho = autocovariance_least_squares(model, innovation, lags, Q_parts, R_parts,
                                              Q_fixed, R_fixed)
    Q_new = Q_fixed.copy()
    for w, part in zip(theta, Q_parts):
        Q_new += w * part
    R_new = R_fixed + np.diag(rho * np.diag(R))
    stationary = np.diag(Q_new) / np.maximum(1.0 - np.diag(F) ** 2, 1e-300)
    for k, kind in copied.items():                   # the worst identified wheel's variance
        seen = [j for name, members in groups.items() if not name.startswith("unseen/")
                and name.endswith("/" + kind) for j in members]
        if seen:
            Q_new[k, k] = float(stationary[seen].max()) * (1.0 - F[k, k] ** 2)
    return Q_new, R_new


IDENTIFIED_SIGMA_RATIO_MAX = 100.0
"""Largest factor [-] by which the noise identification may raise a state's stationary
standard deviation over the first guess's: the identifications that hold give 0.001-7.3
(10 s of every shipped scenario); one that failed gave 1.8e12 (a 5.6e12 N sigma, an
unseen part swallowing a start transient), which the Cholesky factor alone lets through
and on which a gap's update is singular."""


def _identified_model_ok(found: LinearModel, first: LinearModel) -> bool:
    """Whether the identified model's stationary prior covariance is numerically positive
    definite (its Cholesky factor exists: the smoother needs it) and no state's standard
    deviation exceeds the first guess's by more than :data:`IDENTIFIED_SIGMA_RATIO_MAX`.
    A noise identification of a short run with a start transient in its window can give
    parts variances 1e9 times the others' (unseen fx slow parts of (30 kN)^2 on a 4 s
    run without the twin update), beyond the Riccati solution's precision; the filter
    then keeps its first guesses."""
    try:
        P = found.steady_state().P_prior
        np.linalg.cholesky(P)
    except (np.linalg.LinAlgError, ValueError):
        return False
    ratio = np.sqrt(np.diag(P) / np.diag(first.steady_state().P_prior))
    return bool(np.all(ratio <= IDENTIFIED_SIGMA_RATIO_MAX))


def fuse(measured: RunLog, modelled: RunLog, facility: Facility, *,
         hide_hubs: tuple[int, ...] = (), smooth: bool = True,
         suspension_uncertainty: dict[int, tuple[float, float]] | None = None,
         twin_force_variance: dict[str, float] | None = None) -> FusionResult:
    """Estimate every wheel's contact forces with their standard deviations.

    ``modelled`` is the twin's run of the same scenario (its topics as the DAQ's, plus
    the truth contact topics: the twin's contact forces). ``hide_hubs`` withholds those
    trolleys' hub transducers from the filter (to check it against them).
    ``twin_force_variance`` ("i/side/axis" [N^2]) is the variance the twin's contact
    forces owe to the uncertainty of its updated factors
    (:meth:`~aptlab.twin.updating.TrolleyFit.force_variance_N2`); it is added to the
    estimate's of the axes of :data:`TWIN_ONLY_AXES` on a wheel without a hub, and on a
    wheel with one it floors the identified fast part of the axes of
    :data:`HUB_UNRESOLVED_AXES`.
    """
    n = facility.geometry.n_trolleys
    cal = calibrate(modelled, facility, frozenset(f"{i}/{s}" for i in range(1, n + 1) for s in SIDES
                                                  if suspension_topic(i, s) in measured.topics))
    match = AngleMatch(measured, modelled)
    t = match.t_ns
    twin_topics = {name: top for name, top in modelled.topics.items() if len(top) >= 2}

    # the twin predicts the measurements only over the shaft angles it ran through; a
    # measured sample past them (the run's last one or two, where the rig turned a
    # little further than the twin) is matched by time instead, a different place on
    # the track: there the measurement residuals would compare unlike with unlike (a
    # stroke rate of kN at the last sample), so they are missing and the filter
    # predicts through them
    theta_m = measured.topic(SHAFT_STATE).fields["angle_rad"]
    theta_t = twin_topics[SHAFT_STATE].fields["angle_rad"]
    unmatched = (theta_m < theta_t.min()) | (theta_m > theta_t.max())
    if unmatched.mean() > 0.5:
        raise InputError(f"{modelled.source}: the twin's shaft angles {theta_t.min():.3f}-{theta_t.max():.3f} rad "
                         f"miss most of the run's {theta_m.min():.3f}-{theta_m.max():.3f} rad; expected the "
                         f"twin of this run")

    def twin(name: str, field_: str) -> np.ndarray:
        """The twin's field on the measured time base (aligned when asked: one array),
        NaN where the twin did not reach the measured shaft angle."""
        x = match.field(twin_topics[name], field_)
        x[unmatched] = np.nan
        return x

    dt = float(np.median(np.diff(t))) * 1e-9
    shaft_m = measured.topic(SHAFT_STATE)
    omega_m = on_time_base(t, shaft_m, "speed_radps")
    omega_t = twin(SHAFT_STATE, "speed_radps")

    wheels = [(i, s) for i in range(1, n + 1) for s in SIDES]
    hubbed = {(i, s) for i, s in wheels if hub_topic(i, s) in measured.topics and i not in hide_hubs
              and hub_topic(i, s) in twin_topics and f"{i}/{s}" in cal.outboard_mass_kg}
    # the wheels whose strokes enter through their dynamics (a spring and a damper that
    # hold the wheel: the error dynamics are stable)
    stroked = [(i, s) for i, s in wheels
               if suspension_topic(i, s) in measured.topics and suspension_topic(i, s) in twin_topics
               and f"{i}/{s}" in cal.stroke_dynamics
               and min(cal.stroke_dynamics[f"{i}/{s}"][:3]) > 0.0]
    # state layout: per wheel and axis a slow and a fast part; then biases; then per
    # stroked wheel its spring-force and rate discrepancies, and where a hub sees it the
    # rate-error force (elsewhere nothing does: its variance is added to the estimate's)
    states = [f"{i}/{s}/{a}/{part}" for i, s in wheels for a in AXES for part in ("slow", "fast")]
    # a bias is a state only where its sensor is used (a random walk nothing measures has
    # no stationary covariance)
    tie_used = [i for i in range(1, n + 1) if i in cal.tie_rod
                and tie_rod_topic(i) in measured.topics and tie_rod_topic(i) in twin_topics]
    states += [f"{i}/tie_rod_bias" for i in tie_used]
    states += ["shaft_loss_torque"] if "torque_Nm" in shaft_m.fields else []
    states += [f"{i}/{s}/{part}" for i, s in stroked
               for part in ("stroke", "stroke_rate") + (("rate_error",) if (i, s) in hubbed else ())]
    tie_error = [i for i in tie_used if i in cal.tie_rod_tau_s]
    states += [f"{i}/tie_rod_error" for i in tie_error]
    index = {name: k for k, name in enumerate(states)}
    nx = len(states)

    rows: list[np.ndarray] = []
    zs: list[np.ndarray] = []
    rvar: list[float] = []
    rlow: list[float] = []                           # the sensor's noise alone: R's floor
    labels: list[str] = []
    residuals: dict[str, tuple[np.ndarray, float, str]] = {}   # "i/side/axis" -> (r, noise var, what)

    def row(weights: dict[str, float]) -> np.ndarray:
        h = np.zeros(nx)
        for name, w in weights.items():
            h[index[name]] = w
        return h

    def both(i, s, a, w=1.0) -> dict[str, float]:
        return {f"{i}/{s}/{a}/slow": w, f"{i}/{s}/{a}/fast": w}

    def total(i, s, a) -> dict[str, float]:
        """The wheel's whole discrepancy on axis a: for fz of a stroked wheel with a hub
        also the force of the suspension's rate errors, which its strokes do not show; for
        fx its resonant part where it has one."""
        extra = {f"{i}/{s}/rate_error": 1.0} if a == "fz_N" and f"{i}/{s}/rate_error" in index else {}
        if f"{i}/{s}/{a}/resonant/force" in index:
            extra[f"{i}/{s}/{a}/resonant/force"] = 1.0
        return {**both(i, s, a), **extra}

    for i, s in wheels:
        key = f"{i}/{s}"
        if (i, s) not in hubbed:
            continue
        hub = measured.topics[hub_topic(i, s)]
        az = on_time_base(t, hub, "az_mps2")
        corr = {"fz_N": cal.outboard_mass_kg[key] * (az - twin(hub_topic(i, s), "az_mps2")),
                "fy_N": cal.centripetal_kgm[key] * (omega_m**2 - omega_t**2),
                "fx_N": 0.0}
        for a in AXES:
            meas = on_time_base(t, hub, a)
            z = meas - twin(hub_topic(i, s), a) + corr[a]
            nv = noise_variance(meas) + (cal.outboard_mass_kg[key]**2 * noise_variance(az) if a == "fz_N" else 0.0)
            rows.append(row(total(i, s, a)))
            zs.append(z)
            rvar.append(max(nv, 1.0))
            rlow.append(rvar[-1])
            labels.append(f"hub {key} {a}")
            residuals[f"{key}/{a}"] = (z, nv, "hub")

    for i in range(1, n + 1):
        tr = measured.topics.get(tie_rod_topic(i))
        if tr is None or tie_rod_topic(i) not in twin_topics:
            continue
        if i in cal.tie_rod:
            aL, aR, _, res = cal.tie_rod[i]
            f = on_time_base(t, tr, "force_N")
            w = {**both(i, "left", "fy_N", aL), **both(i, "right", "fy_N", aR), f"{i}/tie_rod_bias": 1.0}
            if i in cal.tie_rod_stroke:                 # the strokes' terms, in their states c1 ds
                k_st = cal.tie_rod_stroke[i]
                for j, side in enumerate(SIDES):
                    c1 = cal.stroke_dynamics[f"{i}/{side}"][1]
                    w[f"{i}/{side}/stroke"] = k_st[2 * j] / c1
                    w[f"{i}/{side}/stroke_rate"] = k_st[2 * j + 1] / c1
            if i in tie_error:                          # in units of its first-guess std
                w[f"{i}/tie_rod_error"] = max(res, DISCREPANCY_FLOOR_N)
            rows.append(row(w))
            zs.append(f - twin(tie_rod_topic(i), "force_N"))
            rvar.append(max(noise_variance(f) + res**2, 1.0))
            rlow.append(max(noise_variance(f), 1.0))
            labels.append(f"tie rod {i} force")
        if i in cal.tie_rod_displacement:
            k_d, _, res = cal.tie_rod_displacement[i]
            d = on_time_base(t, tr, "displacement_m")
            rows.append(row({**both(i, "left", "fy_N"), **both(i, "right", "fy_N")}))
            zs.append(k_d * (d - twin(tie_rod_topic(i), "displacement_m")))
            rvar.append(max(k_d**2 * noise_variance(d) + res**2, 1.0))
            rlow.append(max(k_d**2 * noise_variance(d), 1.0))
            labels.append(f"tie rod {i} displacement")
            for side in SIDES:                       # the sum of two: half of it to each wheel
                residuals.setdefault(f"{i}/{side}/fy_N", (0.5 * zs[-1], 0.25 * rvar[-1], "tie rod"))

    # strokes: Newton's law of the mass under the spring (calibrate), in the
    # discrepancies of a stroked wheel, m_u ds'' + c2 ds' + c1 ds = dFz_slow + dFz_fast,
    # as two states, the spring-force discrepancy p = c1 ds and its rate; the stroke is
    # measured as c1 (x - x_twin) = p with the transducer's white noise. A rate of the
    # real suspension off the twin's (shares u_k, u_c) adds a force the strokes do not
    # show, u_k c1 s + u_c c2 s': where a hub sees it, the state rate_error, part of the
    # wheel's fz; elsewhere its variance over time, added to the estimate's
    dynamics: dict[tuple[int, str], tuple[float, float, float, float]] = {}
    rate_error: dict[tuple[int, str], GaussMarkov] = {}
    rate_unseen: dict[tuple[int, str], tuple[float, float]] = {}   # (sd of c1, of c2)
    for i, s in stroked:
        key = f"{i}/{s}"
        m_u, c1, c2, res = cal.stroke_dynamics[key]
        x = on_time_base(t, measured.topics[suspension_topic(i, s)], "stroke_m")
        dx = x - twin(suspension_topic(i, s), "stroke_m")
        nv = noise_variance(dx)
        rows.append(row({f"{key}/stroke": 1.0}))
        zs.append(c1 * dx)
        rvar.append(max(c1**2 * nv, 1.0))
        rlow.append(rvar[-1])
        labels.append(f"stroke {key}")
        dynamics[(i, s)] = (m_u, c1, c2, res)
        # the quasi-static relation's residual for the discrepancy statistics
        rate = np.gradient(dx, dt)                  # NaN next to a gap: missing, not a step
        residuals.setdefault(f"{key}/fz_N", (c1 * dx + c2 * rate, c1**2 * nv + c2**2 * nv / (2 * dt**2),
                                             "stroke"))
        u_k, u_c = (suspension_uncertainty or {}).get(i, (0.0, DAMPER_WEAR))
        if (i, s) not in hubbed:
            rate_unseen[(i, s)] = (u_k * c1, u_c * c2)
            continue
        var_u = float(np.mean(rate_error_variance(x, dt, u_k * c1, u_c * c2)))
        xs = np.nan_to_num(x - np.nanmean(x))
        rate_error[(i, s)] = GaussMarkov(max(float(np.sqrt(var_u)), 1.0),
                                         max(correlation_time_s(xs, dt), 2 * dt))

    torque = on_time_base(t, shaft_m, "torque_Nm")
    if torque is not None:
        J = cal.shaft_inertia_kgm2
        om_dot_m = np.gradient(np.nan_to_num(omega_m), dt)
        om_dot_t = np.gradient(omega_t, dt)
        w = {"shaft_loss_torque": 1.0}
        for i, s in wheels:
            w.update(both(i, s, "fx_N", -cal.lever_m[f"{i}/{s}"]))
        rows.append(row(w))
        zs.append((torque - twin(SHAFT_STATE, "torque_Nm")) - J * (om_dot_m - om_dot_t))
        rvar.append(max(noise_variance(torque) + cal.shaft_residual_Nm**2, 1.0))
        rlow.append(max(noise_variance(torque), 1.0))
        labels.append("shaft torque")
        z_shaft = zs[-1]
        settled = z_shaft[int(TWIN_SETTLE_S / dt):] if len(z_shaft) * dt > 3 * TWIN_SETTLE_S else z_shaft
        shaft_resonance = fit_resonance(settled, rlow[-1], dt)
    else:
        shaft_resonance = None

    if not rows:
        raise InputError("fusion found no measurement to use")
    disc = discrepancy_model(residuals, [f"{i}/{s}/{a}" for i, s in wheels for a in AXES], dt,
                             {f"{i}/{s}/{a}": twin(truth_contact_topic(i, s), a)[int(TWIN_SETTLE_S / dt):]
                              for i, s in wheels for a in AXES})
    del residuals                                    # from here on only z
    # a resonant fx part (force and rate) per wheel whose hub shows one: in its hub's fx
    # and in its fx, not in the shaft torque (the trolley's inertia takes a wheel-spin
    # force at 17 Hz: on class C the shaft residual holds 0.3 kN m there, not the 5 kN m
    # the wheels' 160-230 N would make at the arm). A wheel without a hub takes the worst
    # one's as variance of its fx alone: nothing sees it, and as states the unobservable
    # lightly damped modes left the Riccati solver's Schur reordering ill-conditioned
    # A resonant fy part (the twin's wheel-hop mode) is in every row its fast part is
    # in: the hub's fy, the tie rod's force and displacement; fz's second-order part in
    # the hub's fz and, as the fast part, drives the strokes
    resonant_unseen = {}
    for key in disc.resonant:
        i, s, a = key.split("/")
        seen = [r for r, h in enumerate(rows) if h[index[f"{key}/fast"]] != 0.0] if a in ("fy_N", "fz_N") \
            else [labels.index(f"hub {i}/{s} fx_N")] if f"hub {i}/{s} fx_N" in labels else []
        if not seen and not (a == "fz_N" and (int(i), s) in dynamics):
            resonant_unseen[key] = disc.resonant[key]
            continue
        for part in ("force", "rate"):
            index[f"{key}/resonant/{part}"] = len(states)
            states.append(f"{key}/resonant/{part}")
        rows = [np.pad(h, (0, len(states) - len(h))) for h in rows]
        for r in seen:
            rows[r][index[f"{key}/resonant/force"]] = rows[r][index[f"{key}/fast"]] if a in ("fy_N", "fz_N") else 1.0
    # what of the wheels' resonant fx reaches the shaft (on class C 0.3 kN m at 15-20 Hz,
    # 80 % of the shaft residual): a resonant part of the shaft torque's own
    if shaft_resonance is not None:
        for part in ("force", "rate"):
            index[f"shaft_resonance/{part}"] = len(states)
            states.append(f"shaft_resonance/{part}")
        rows = [np.pad(h, (0, len(states) - len(h))) for h in rows]
        rows[labels.index("shaft torque")][index["shaft_resonance/force"]] = 1.0
    nx = len(states)

    F = np.eye(nx)
    Q = np.zeros((nx, nx))
    for k, name in enumerate(states):
        parts = name.split("/")
        if len(parts) == 4:
            gm = (disc.slow if parts[3] == "slow" else disc.fast)["/".join(parts[:3])]
            phi = np.exp(-dt / gm.tau_s)
            F[k, k] = phi
            Q[k, k] = gm.sigma_N**2 * (1 - phi**2)
        elif parts[-1] == "tie_rod_bias":
            Q[k, k] = (10.0**2) * dt / 3600.0          # drifts by ~10 N an hour
        elif parts[-1] == "rate_error":
            gm = rate_error[(int(parts[0]), parts[1])]
            phi = np.exp(-dt / gm.tau_s)
            F[k, k] = phi
            Q[k, k] = gm.sigma_N**2 * (1 - phi**2)
        elif parts[-1] in ("stroke", "stroke_rate", "tie_rod_error") or len(parts) == 5 \
                or parts[0] == "shaft_resonance":
            continue                                    # below
        else:
            Q[k, k] = (100.0**2) * dt / 3600.0         # loss torque: ~100 N m an hour
    input_parts = []                                    # the relations' error forces
    for i, s in stroked:                                # a hub sees the rate error: identified
        if (i, s) in hubbed:
            k = index[f"{i}/{s}/rate_error"]
            guess, floor = np.zeros((nx, nx)), np.zeros((nx, nx))
            guess[k, k] = Q[k, k]
            floor[k, k] = DISCREPANCY_FLOOR_N**2 * (1 - F[k, k] ** 2)
            input_parts.append((guess, floor))
    resonances = [(f"{key}/resonant", res) for key, res in disc.resonant.items()
                  if key not in resonant_unseen]
    if shaft_resonance is not None:
        resonances.append(("shaft_resonance", shaft_resonance))
    paired: dict[str, int] = {}                       # "i/axis" -> its input part
    for name, res in resonances:                     # each seen by its sensor: identified
        pr = [index[f"{name}/force"], index[f"{name}/rate"]]
        F[np.ix_(pr, pr)], block = resonance_transition(res, dt)
        guess = np.zeros((nx, nx))
        guess[np.ix_(pr, pr)] = block
        Q += guess
        floor = guess * (DISCREPANCY_FLOOR_N / res.sigma_N) ** 2
        parts = name.split("/")
        pair = f"{parts[0]}/{parts[2]}" if len(parts) == 4 and parts[2] in PAIRED_AXES else None
        if pair in paired:                            # one weight for the trolley's two
            g0, f0 = input_parts[paired[pair]]
            input_parts[paired[pair]] = (g0 + guess, f0 + floor)
            continue
        if pair is not None:
            paired[pair] = len(input_parts)
        input_parts.append((guess, floor))
    for i in tie_error:
        k = index[f"{i}/tie_rod_error"]
        phi = np.exp(-dt / cal.tie_rod_tau_s[i])
        F[k, k] = phi
        # the state is the error over its first-guess std (the relation's residual on the
        # twin; row weight in the tie-rod force): a unit variance, whatever that residual,
        # keeps the stationary covariance well conditioned (a 17 kN residual of a run
        # without sideslip made it indefinite to rounding)
        scale = max(cal.tie_rod[i][3], DISCREPANCY_FLOOR_N)
        guess, floor = np.zeros((nx, nx)), np.zeros((nx, nx))
        guess[k, k] = 1.0 - phi**2
        floor[k, k] = (DISCREPANCY_FLOOR_N / scale) ** 2 * (1 - phi**2)
        Q += guess
        input_parts.append((guess, floor))
    for (i, s), (m_u, c1, c2, res) in dynamics.items():
        Phi, Gam = stroke_transition(m_u, c1, c2, dt)
        pr = [index[f"{i}/{s}/stroke"], index[f"{i}/{s}/stroke_rate"]]
        F[np.ix_(pr, pr)] = Phi
        for part in ("slow", "fast", "resonant/force"):
            if f"{i}/{s}/fz_N/{part}" in index:
                F[pr, index[f"{i}/{s}/fz_N/{part}"]] = Gam
        GG = np.zeros((nx, nx))
        GG[np.ix_(pr, pr)] = np.outer(Gam, Gam)
        Q += GG * (res**2 + 1.0)
        input_parts.append((GG * (res**2 + 1.0), GG * DISCREPANCY_FLOOR_N**2))
    H = np.array(rows)
    z = np.column_stack(zs)
    del zs
    R = np.diag(rvar)
    model = LinearModel(F, H, Q, R)
    # outputs: the total discrepancy of each wheel and axis
    C = np.zeros((len(wheels) * len(AXES), nx))
    out_names = []
    for r, (i, s) in enumerate(wheels):
        for a_idx, a in enumerate(AXES):
            k = r * len(AXES) + a_idx
            for name, w in total(i, s, a).items():
                C[k, index[name]] = w
            out_names.append((i, s, a))
    res = kalman_filter(model, z, C=C, cov_rtol=HANDOVER_COV_RTOL)     # from the stationary prior
    # noise identification (autocovariance least squares): the fitted Q and R are first
    # guesses (the discrepancy fitted on residuals that hold the sensors' noise, R with
    # the calibration residual, most of which cancels in the difference with the twin);
    # the innovations of this first filter over the run's start tell what they are
    n_id = min(len(z) // 2, IDENTIFICATION_SAMPLES)
    R_prior = R
    identified = False
    # the twin's start is left out where the window keeps enough without it: the twin and
    # the rig settle onto their tyres differently, and the identification would take
    # that transient for noise (class C: held-out NIS 0.938 with it, 1.002 without)
    settle = int(TWIN_SETTLE_S / dt)
    settle = settle if n_id - settle >= IDENTIFICATION_MIN_SAMPLES else 0
    if n_id >= IDENTIFICATION_MIN_SAMPLES:
        unseen = frozenset(k for k, where in disc.source.items() if where in ("worst fitted wheel", "prior"))
        Q_id, R_id = _identify_noise(model, res.innovation[settle:n_id], states, np.array(rlow),
                                     noise_variance_rel_se(len(t)), dt,
                                     input_parts, unseen)
        for i, s in hubbed:                          # what the hub's noise does not resolve
            for a in HUB_UNRESOLVED_AXES:
                k = index[f"{i}/{s}/{a}/fast"]
                floor = (twin_force_variance or {}).get(f"{i}/{s}/{a}", 0.0) * (1 - F[k, k] ** 2)
                Q_id[k, k] = max(Q_id[k, k], floor)
        found = LinearModel(F, H, Q_id, R_id)
        if _identified_model_ok(found, model):
            model, Q, R, identified = found, Q_id, R_id, True
            del res                                  # an hour's filter result holds GBs
            res = kalman_filter(model, z, C=C, cov_rtol=HANDOVER_COV_RTOL)
    if not identified:
        n_id = 0
    del z                                            # the filter's innovations hold what is left of it
    widen = np.diag(R) / np.diag(R_prior)
    rscale = dict(zip(labels, widen.tolist()))
    if smooth:
        sm = rts_smoother(res, keep_states=False)
        y, var = sm.y, sm.var
        del sm
    else:
        y, var = res.y_post, res.var_post
    consistency = check_innovations(res, start=n_id)  # on what the identification did not see
    del res
    # the estimate's fields are rows of y (plus the twin) and of sqrt(var), built in
    # place: an hour's estimate costs no more than the smoother's outputs
    y = np.ascontiguousarray(y.T)
    var = np.ascontiguousarray(var.T)
    for r, (i, s) in enumerate(wheels):              # the resonances and rate errors nothing sees
        for a in AXES:
            if f"{i}/{s}/{a}" in resonant_unseen:
                var[r * len(AXES) + AXES.index(a)] += resonant_unseen[f"{i}/{s}/{a}"].sigma_N ** 2
        if (i, s) not in hubbed:                      # the twin's factors' part
            for a in TWIN_ONLY_AXES:
                var[r * len(AXES) + AXES.index(a)] += (twin_force_variance or {}).get(f"{i}/{s}/{a}", 0.0)
        if (i, s) in rate_unseen:
            x = on_time_base(t, measured.topics[suspension_topic(i, s)], "stroke_m")
            var[r * len(AXES) + AXES.index("fz_N")] += rate_error_variance(x, dt, *rate_unseen[(i, s)])
    np.sqrt(np.maximum(var, 0.0, out=var), out=var)
    est = RunLog(facility=facility, metadata=dict(measured.metadata))
    for r, (i, s) in enumerate(wheels):
        fields = {}
        for a_idx, a in enumerate(AXES):
            k = r * len(AXES) + a_idx
            y[k] += match.field(twin_topics[truth_contact_topic(i, s)], a)   # the prior everywhere
            fields[a], fields[f"{a}_sigma"] = y[k], var[k]
        est.add(Topic(estimate_topic(i, s), t, fields))           # one clock, shared
    return FusionResult(est, cal, disc, consistency, labels, states, rscale, identified, model, C)


def sensor_estimate(measured: RunLog, cal: Calibration, facility: Facility,
                    hide_hubs: tuple[int, ...] = ()) -> RunLog:
    """The sensors-alone baseline: each wheel's contact forces from its own sensors
    through the twin-fitted relations, without the twin's dynamics or the filter.

    A wheel with a hub transducer takes it, corrected to the contact patch (fz by the
    outboard mass times the vertical acceleration, fy by its centripetal force); other
    wheels take fz from the stroke relation ``c1 s + c2 ds/dt + c0`` and fy from the
    trolley's two tie-rod relations solved for the pair (force: ``a_L fy_L + a_R fy_R``
    with its strokes' terms; displacement: ``fy_L + fy_R``). fx without a hub is not observable per wheel: NaN.
    Fields are absent where the sensors to form them are; ``hide_hubs`` as for :func:`fuse`.
    """
    shaft = measured.topic(SHAFT_STATE)
    t = shaft.t_ns
    dt = float(np.median(np.diff(t))) * 1e-9
    omega = on_time_base(t, shaft, "speed_radps")
    out = RunLog(facility=facility, metadata=dict(measured.metadata), source=f"sensors of {measured.source}")
    for i in range(1, facility.geometry.n_trolleys + 1):
        fy_pair = None
        tr = measured.topics.get(tie_rod_topic(i))
        if tr is not None and i in cal.tie_rod and i in cal.tie_rod_displacement:
            aL, aR, b, _ = cal.tie_rod[i]
            k_d, b_d, _ = cal.tie_rod_displacement[i]
            f = on_time_base(t, tr, "force_N") - b
            for j, side in enumerate(SIDES if i in cal.tie_rod_stroke else ()):
                k, c = cal.tie_rod_stroke[i][2 * j: 2 * j + 2]
                x = on_time_base(t, measured.topic(suspension_topic(i, side)), "stroke_m")
                f = f - k * x - c * np.gradient(x, dt)
            total = k_d * on_time_base(t, tr, "displacement_m") + b_d
            if abs(aL - aR) > 1e-6:                     # [aL aR; 1 1] [fyL fyR] = [f, total]
                fy_pair = ((f - aR * total) / (aL - aR), (aL * total - f) / (aL - aR))
        for k_side, side in enumerate(SIDES):
            key = f"{i}/{side}"
            fields: dict[str, np.ndarray] = {}
            hub = measured.topics.get(hub_topic(i, side))
            if hub is not None and i not in hide_hubs and key in cal.outboard_mass_kg:
                fields["fz_N"] = on_time_base(t, hub, "fz_N") + cal.outboard_mass_kg[key] * (
                    on_time_base(t, hub, "az_mps2") + 9.80665)
                fields["fy_N"] = on_time_base(t, hub, "fy_N") + cal.centripetal_kgm[key] * omega**2
                fields["fx_N"] = on_time_base(t, hub, "fx_N")
            else:
                st = measured.topics.get(suspension_topic(i, side))
                if st is not None and key in cal.stroke:
                    c1, c2, c0, _ = cal.stroke[key]
                    x = on_time_base(t, st, "stroke_m")
                    fields["fz_N"] = c1 * x + c2 * np.gradient(x, dt) + c0
                if fy_pair is not None:
                    fields["fy_N"] = fy_pair[k_side]
                fields["fx_N"] = np.full(len(t), np.nan)
            out.add(Topic(estimate_topic(i, side), t.copy(), fields))
    return out
