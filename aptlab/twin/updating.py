r"""Model updating: each trolley's damper rate and tyre stiffness fitted to its strokes.

The twin is built from the facility's nominal values; the real machine drifts from them
(a damper wears, a tyre is replaced by a softer one). The suspension stroke is measured
on every trolley, and its response to the known road depends on both: the damping sets
the chassis heave near its resonance, the tyre stiffness the wheel-hop and the heave
frequency. The fit is an output-error least-squares problem per trolley [1, 2]: the
parameters are the logarithms :math:`\theta` of the factors on the model's damper rate
and tyre stiffness (:class:`~aptlab.twin.sim.TrolleyVariation`), the residual is the
measured stroke less the twin's, matched by shaft angle, with each wheel's mean
removed (a stroke transducer's offset must not pass for a tyre), and

.. math:: \min_\theta \; \|r(\theta)\|^2 / \sigma^2 + \|\theta\|^2 / \sigma_p^2

is solved by Gauss-Newton with a finite-difference Jacobian taken afresh after every
accepted step; a step that raises a trolley's residual is halved. :math:`\sigma^2` is
the residual variance left at the best fit, :math:`\sigma_p` = ``PRIOR_LOG_SIGMA`` a
prior spread around the nominal model, which only matters where the strokes do not
see a parameter (a flat road in steady running leaves the damper unobservable).

The trolleys are coupled only through the shaft's speed, which its controller holds:
every simulation moves every trolley's parameters at once, and each trolley's problem
is solved on its own strokes (a block-diagonal Jacobian).

References
----------
.. [1] L. Ljung, "System Identification: Theory for the User", 2nd ed., Prentice Hall
   1999, sec 7.3 (output-error models) and 10.2 (Gauss-Newton).
.. [2] M. I. Friswell, J. E. Mottershead, "Finite Element Model Updating in Structural
   Dynamics", Kluwer 1995, ch. 7 (sensitivity-based updating with a parameter prior).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from aptlab.align import align_by_angle, on_time_base
from aptlab.noise import noise_variance
from aptlab.runlog import SHAFT_STATE, SIDES, RunLog, suspension_topic
from aptlab.twin.sim import TrolleyVariation

PARAMETERS = ("damper_scale", "spring_scale", "tyre_stiffness_scale")
"""The factors fitted per trolley."""

PRIOR_LOG_SIGMA = math.log(2.0)
"""Prior spread of every factor's logarithm around the nominal model (a factor of 2) [-]."""

LOG_BOUNDS = (math.log(0.1), math.log(5.0))
"""Range of every factor's logarithm [-]."""

PERTURBATION = math.log(0.8)
"""Finite-difference step of the first Jacobian, in the logarithm [-]; later ones take
the size of the last step, down to ``FINE_PERTURBATION`` (near a lightly damped
resonance the strokes are far from linear in the parameters)."""

FINE_PERTURBATION = 0.005

CONSISTENT = 3.0
"""A trolley whose stroke residual against the nominal twin is within this many times
its transducers' noise [-] is explained by the model and not fitted."""

Simulate = Callable[[Sequence[TrolleyVariation], float | None], RunLog]
"""The twin of the run with these variations over its first ``duration_s`` seconds
(None: the whole run)."""


@dataclass(frozen=True)
class TrolleyFit:
    """One trolley's fitted factors, their standard deviations and the stroke residuals."""

    trolley: int
    factors: dict[str, float]
    log_sigma: dict[str, float]         # std of each factor's logarithm [-]
    stroke_rms_before_m: float
    stroke_rms_after_m: float
    samples: int


@dataclass
class TwinUpdate:
    """The fitted trolleys, the variations that make the updated twin, its run of the
    whole measured run."""

    fits: list[TrolleyFit]
    iterations: int
    simulations: int
    window_s: float
    modelled: RunLog | None = field(default=None, repr=False)
    consistent: list[int] = field(default_factory=list)   # trolleys the nominal twin explains

    @property
    def variations(self) -> tuple[TrolleyVariation, ...]:
        return tuple(TrolleyVariation(f.trolley, **f.factors) for f in self.fits)

    def to_dict(self) -> dict[str, Any]:
        return {"iterations": self.iterations, "simulations": self.simulations,
                "window_s": self.window_s, "consistent": list(self.consistent),
                "trolleys": [{"trolley": f.trolley, **f.factors,
                              **{f"{k}_log_sigma": v for k, v in f.log_sigma.items()},
                              "stroke_rms_before_m": f.stroke_rms_before_m,
                              "stroke_rms_after_m": f.stroke_rms_after_m, "samples": f.samples}
                             for f in self.fits]}


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if x.size else 0.0


def _variations(trolleys: Sequence[int], theta: np.ndarray) -> tuple[TrolleyVariation, ...]:
    return tuple(TrolleyVariation(i, **{p: float(math.exp(theta[k, j])) for j, p in enumerate(PARAMETERS)})
                 for k, i in enumerate(trolleys))


class _Strokes:
    """The measured strokes of the fitted trolleys in the window, and the twin's on them."""

    def __init__(self, measured: RunLog, trolleys: Sequence[int], skip_s: float, window_s: float):
        self.measured = measured
        self.trolleys = list(trolleys)
        t = measured.topic(SHAFT_STATE).t_ns
        self.keep = (t >= t[0] + skip_s * 1e9) & (t <= t[0] + window_s * 1e9)
        self.names = {i: [suspension_topic(i, s) for s in SIDES
                          if suspension_topic(i, s) in measured.topics] for i in trolleys}
        self.values = {n: on_time_base(t, measured.topics[n], "stroke_m")[self.keep]
                       for names in self.names.values() for n in names}
        self.angle_rad = measured.topic(SHAFT_STATE).fields["angle_rad"][self.keep]

    def twin(self, modelled: RunLog) -> dict[str, np.ndarray]:
        topics = [n for names in self.names.values() for n in names]
        _, tw = align_by_angle(self.measured, modelled, topics)
        return {n: tw[n]["stroke_m"][self.keep] for n in topics}

    def lengths(self, i: int) -> list[int]:
        """The samples of each of trolley i's wheels in :meth:`response` (its finite
        measurements), in order."""
        return [int(np.isfinite(self.values[n]).sum()) for n in self.names[i]]

    def places(self, i: int) -> tuple[np.ndarray, int]:
        """Each sample of :meth:`residual` of trolley i as its place on the lap (the shaft
        angle in steps of one sample at the window's median speed), and the places a lap has."""
        step = float(np.median(np.abs(np.diff(self.angle_rad)))) if len(self.angle_rad) > 1 else 0.0
        laps = abs(float(np.ptp(np.unwrap(self.angle_rad)))) / (2 * math.pi) if step > 0 else 0.0
        if laps <= 1.0:                                 # no place seen twice
            return np.zeros(sum(self.lengths(i)), dtype=int), 0
        n_places = int(round(2 * math.pi / step))
        place = (np.mod(self.angle_rad, 2 * math.pi) / (2 * math.pi) * n_places).astype(int) % n_places
        return np.concatenate([place[np.isfinite(self.values[n])] for n in self.names[i]]), n_places

    def residual(self, i: int, twin: dict[str, np.ndarray]) -> np.ndarray:
        """Measured less twin stroke of trolley i, both wheels, each less its mean [m]."""
        parts = []
        for n in self.names[i]:
            r = self.values[n] - twin[n]
            r = r[np.isfinite(r)]
            parts.append(r - r.mean())
        return np.concatenate(parts)

    def response(self, i: int, twin: dict[str, np.ndarray]) -> np.ndarray:
        """The twin's strokes of trolley i where the measurement is finite, each less its mean."""
        parts = []
        for n in self.names[i]:
            ok = np.isfinite(self.values[n])
            x = twin[n][ok]
            parts.append(x - x.mean())
        return np.concatenate(parts)


SCORE_MAX_LAG_S = 2.0
"""Longest lag of the residual's autocovariance in :func:`score_covariance` [s]: the
chassis heave near 1 Hz, its damping ratio 0.2-0.3, has decayed to a few per cent."""


def score_covariance(J: np.ndarray, r: np.ndarray, lengths: Sequence[int], dt: float,
                     max_lag_s: float = SCORE_MAX_LAG_S, places: np.ndarray | None = None,
                     n_places: int = 0) -> np.ndarray:
    r"""Covariance (p, p) of the score :math:`J^T r` when the residual is coloured.

    For an output-error fit whose residual :math:`v` is not white, the least-squares
    estimate's covariance is the sandwich :math:`A^{-1} (J^T \Sigma_v J) A^{-1}` [1,
    sec 9.3], with :math:`J^T \Sigma_v J = \sum_{w, u} \sum_\tau R_{wu}(\tau)
    \sum_t \psi_w(t) \psi_u(t + \tau)^T`, :math:`\psi_w` the sensitivities of wheel
    w, :math:`R_{wu}` the residuals' (cross-)autocovariances, taken to ``max_lag_s``
    under a Bartlett window (Newey & West, Econometrica 55 (1987) 703-708, which keeps
    the estimate positive semidefinite). ``J`` (n, p) and ``r`` (n,) hold the wheels one
    after the other, ``lengths`` samples each; wheels of unequal length (a gap in one)
    are taken as uncorrelated with each other. For a white residual it is
    :math:`\sigma^2 J^T J`.

    ``places`` (n,) is each sample's place on the lap (0 .. ``n_places`` - 1, by shaft
    angle). A road the twin does not know is the same on every lap, and so is the
    residual's response to it: that part does not average out over laps. The residual is split into its lap-periodic part
    :math:`p_b` (its mean over the visits of place b) and the rest; the rest is taken as
    above, and :math:`p` once, as one lap whose sensitivities are the sum over the
    visits, :math:`\Psi_b = \sum_{t \in b} \psi(t)`, its covariances circular.
    """
    edges = np.cumsum([0, *lengths])
    parts = [(J[a:b], r[a:b]) for a, b in zip(edges[:-1], edges[1:])]
    cross = len(set(lengths)) == 1
    L = int(max_lag_s / dt)
    if places is None or n_places < 2:
        return _lagged_covariance(parts, L, cross)
    folded, rest = [], []
    for (Jw, rw), bw in zip(parts, (places[a:b] for a, b in zip(edges[:-1], edges[1:]))):
        count = np.maximum(np.bincount(bw, minlength=n_places), 1)
        periodic = np.bincount(bw, weights=rw, minlength=n_places) / count
        folded.append((np.column_stack([np.bincount(bw, weights=Jw[:, a], minlength=n_places)
                                        for a in range(Jw.shape[1])]), periodic))
        rest.append((Jw, rw - periodic[bw]))
    return _lagged_covariance(rest, L, cross) + _lagged_covariance(folded, L, cross, circular=True)


def _lagged_covariance(parts: list[tuple[np.ndarray, np.ndarray]], max_lag: int, cross: bool,
                       circular: bool = False) -> np.ndarray:
    r""":math:`\sum_{w, u} \sum_\tau (1 - |\tau| / (L + 1)) R_{wu}(\tau) \sum_t
    \psi_w(t) \psi_u(t + \tau)^T` over the (sensitivities, residual) ``parts``, lags to
    ``max_lag`` samples (:func:`score_covariance`); ``circular`` for series that are one
    period of a periodic one."""
    p = parts[0][0].shape[1]
    M = np.zeros((p, p))
    for w, (Jw, rw) in enumerate(parts):
        for u, (Ju, ru) in enumerate(parts):
            if len(rw) != len(ru) or (u != w and (not cross or len(rw) == 0)):
                continue
            n = len(rw)
            L = int(min(max_lag, n - 1))
            nfft = n if circular else 1 << int(np.ceil(np.log2(2 * n)))
            # c[tau] = sum_t x(t) y(t + tau), lags -L..L (t + tau modulo n where circular)
            def corr(x, y):
                c = np.fft.irfft(np.conj(np.fft.rfft(x, nfft)) * np.fft.rfft(y, nfft), nfft)
                return np.concatenate([c[nfft - L:], c[:L + 1]])
            lags = np.arange(-L, L + 1)
            weight = (1.0 - np.abs(lags) / (L + 1)) * corr(rw, ru) / n
            for a in range(p):
                for b in range(p):
                    M[a, b] += float(weight @ corr(Jw[:, a], Ju[:, b]))
    return 0.5 * (M + M.T)


def _jacobian(strokes: _Strokes, simulate: Simulate, theta: np.ndarray, window_s: float,
              y: list[np.ndarray], h: float = PERTURBATION) -> list[np.ndarray]:
    """Per trolley, d(stroke response)/d(theta) by a difference of step ``h`` from
    ``theta``, whose responses are ``y``: one simulation per parameter, all trolleys at once."""
    J = [np.empty((len(v), len(PARAMETERS))) for v in y]
    for j in range(len(PARAMETERS)):
        th = theta.copy()
        th[:, j] += h
        tw = strokes.twin(simulate(_variations(strokes.trolleys, th), window_s))
        for k, i in enumerate(strokes.trolleys):
            J[k][:, j] = (strokes.response(i, tw) - y[k]) / h
    return J


def update_twin(measured: RunLog, n_trolleys: int, simulate: Simulate, *,
                window_s: float = 30.0, skip_s: float = 2.0, max_iterations: int = 5,
                tol: float = 2e-3, baseline: RunLog | None = None) -> TwinUpdate:
    """Fit :data:`PARAMETERS` of every trolley with strokes to the run ``measured``.

    ``simulate(variations, duration_s)`` runs the twin of this run; the fit uses the
    strokes from ``skip_s`` (the twin's start) to ``window_s`` seconds into the run.
    ``baseline``, if given, is the nominal twin of the whole run. Iterates until no trolley's
    step exceeds ``tol`` in the logarithms; the update's ``modelled`` is the updated
    twin of the whole run (``baseline`` itself if nothing moved). Trolleys whose strokes
    the nominal twin already explains to within :data:`CONSISTENT` times the noise are
    left nominal (``consistent``): a run of a healthy machine costs no twin run at all.

    The standard deviations are those of the linearised least-squares fit whose
    residual is coloured (:func:`score_covariance`): a residual that is model error,
    not noise (the response to a road the twin does not know), is worth far fewer
    samples than it has, and its part that repeats every lap is worth one lap.
    """
    trolleys = [i for i in range(1, n_trolleys + 1)
                if any(suspension_topic(i, s) in measured.topics for s in SIDES)]
    span = measured.span_ns
    if not trolleys or not span or span[1] <= span[0]:
        return TwinUpdate([], 0, 0, 0.0)
    dt = float(np.median(np.diff(measured.topic(SHAFT_STATE).t_ns))) * 1e-9
    # the run lasts its span plus one sample, as its twin does (:func:`twin_of_run`): a
    # window cut at the span would leave the updated twin one sample short of the run
    run_s = (span[1] - span[0]) * 1e-9 + dt
    window_s = min(window_s, run_s)
    if window_s <= skip_s + 1.0:
        return TwinUpdate([], 0, 0, window_s)
    strokes = _Strokes(measured, trolleys, skip_s, window_s)
    base = baseline if baseline is not None else simulate((), window_s)
    simulations = 0 if baseline is not None else 1
    tw = strokes.twin(base)
    consistent = [i for i in trolleys if _rms(strokes.residual(i, tw)) <= CONSISTENT * math.sqrt(
        np.mean([noise_variance(strokes.values[n]) for n in strokes.names[i]]))]
    trolleys = [i for i in trolleys if i not in consistent]
    if not trolleys:
        return TwinUpdate([], 0, simulations, window_s, base if baseline is not None or window_s >= run_s
                          else simulate((), None), consistent)
    strokes = _Strokes(measured, trolleys, skip_s, window_s)
    n_t, n_p = len(trolleys), len(PARAMETERS)
    best = np.zeros((n_t, n_p))
    r0 = [strokes.residual(i, tw) for i in trolleys]
    J = _jacobian(strokes, simulate, best, window_s, [strokes.response(i, tw) for i in trolleys])
    simulations += n_p
    best_rss = np.array([float(r @ r) for r in r0])
    residuals = list(r0)
    shrink = np.ones(n_t)
    at_best, iterations = base, 0                          # a run with every trolley at ``best``
    for iterations in range(1, max_iterations + 1):
        step = np.zeros_like(best)
        for k in range(n_t):
            sigma2 = max(best_rss[k] / max(len(residuals[k]) - n_p, 1), 1e-18)
            A = J[k].T @ J[k] / sigma2 + np.eye(n_p) / PRIOR_LOG_SIGMA**2
            g = J[k].T @ residuals[k] / sigma2 - best[k] / PRIOR_LOG_SIGMA**2
            step[k] = shrink[k] * np.linalg.solve(A, g)
        trial = np.clip(best + step, *LOG_BOUNDS)
        if np.abs(trial - best).max() < tol:
            break
        run = simulate(_variations(trolleys, trial), window_s)
        simulations += 1
        tw = strokes.twin(run)
        improved = np.zeros(n_t, dtype=bool)
        for k, i in enumerate(trolleys):
            r = strokes.residual(i, tw)
            rss = float(r @ r)
            if rss < best_rss[k]:
                best[k], best_rss[k], residuals[k] = trial[k], rss, r
                shrink[k] = 1.0
                improved[k] = True
            else:
                shrink[k] *= 0.5
        at_best = run if improved.all() else None
        if improved.any() and iterations < max_iterations:   # Gauss-Newton: a fresh Jacobian
            if at_best is None:
                at_best = simulate(_variations(trolleys, best), window_s)
                simulations += 1
            tw = strokes.twin(at_best)
            h = max(FINE_PERTURBATION, min(abs(PERTURBATION), float(np.abs(step).max())))
            J = _jacobian(strokes, simulate, best, window_s, [strokes.response(i, tw) for i in trolleys], -h)
            simulations += n_p
    fits = []
    for k, i in enumerate(trolleys):
        n = len(residuals[k])
        sigma2 = max(best_rss[k] / n, 1e-18)
        A = J[k].T @ J[k] / sigma2 + np.eye(n_p) / PRIOR_LOG_SIGMA**2
        A_inv = np.linalg.inv(A)
        places, n_places = strokes.places(i)
        M = score_covariance(J[k], residuals[k], strokes.lengths(i), dt, places=places, n_places=n_places)
        cov = A_inv @ (M / sigma2**2 + np.eye(n_p) / PRIOR_LOG_SIGMA**2) @ A_inv
        fits.append(TrolleyFit(i, {p: float(math.exp(best[k, j])) for j, p in enumerate(PARAMETERS)},
                               {p: float(math.sqrt(cov[j, j])) for j, p in enumerate(PARAMETERS)},
                               float(np.sqrt(np.mean(r0[k] ** 2))), float(np.sqrt(best_rss[k] / n)), n))
    whole_run = at_best is not None and (at_best is baseline or window_s >= run_s)
    if not whole_run:
        at_best = simulate(_variations(trolleys, best), None)
        simulations += 1
    return TwinUpdate(fits, iterations, simulations, window_s, at_best, consistent)
