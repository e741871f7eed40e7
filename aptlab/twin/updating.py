r"""Model updating: each trolley's damper rate and tyre stiffness fitted to its strokes.

The twin is built from the facility's nominal values; the real machine drifts from them
(a damper wears, a tyre is replaced by a softer one). The suspension stroke is measured
on every trolley, and its response to the known road depends on both: the damping sets
the chassis heave near its resonance, the tyre stiffness the wheel-hop and the heave
frequency. The fit is an output-error least-squares problem per trolley [1, 2]: the
parameters are the logarithms :math:`\theta` of the factors on the model's damper rate
and tyre stiffness (:class:`~aptlab.twin.options.TrolleyVariation`), the residual is the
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

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from aptlab.align import align_by_angle, on_time_base
from aptlab.noise import noise_variance
from aptlab.runlog import SETPOINT, SHAFT_STATE, SIDES, RunLog, suspension_topic, truth_contact_topic
from aptlab.twin.options import TrolleyVariation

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

WARM_RESIDUAL_RATIO = 1.25
"""A stored fit is taken for a later run of its rig when every fitted trolley's stroke
residual against the twin with those factors is within this ratio of the residual the
fit left on its own run [-]. The residual of a fitted rig is the response to the road
the twin does not know, the same on every lap, so a later run at the same operating
point leaves the same residual whatever stretch of the lap its window covers."""

FORCE_AXES = ("fx_N", "fy_N", "fz_N")
"""The contact forces whose sensitivities to the factors the update keeps."""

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
    log_covariance: np.ndarray | None = field(default=None, repr=False)
    """(p, p) covariance of the factors' logarithms, in :data:`PARAMETERS`' order."""
    force_moments: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    """Per "side/axis" of :data:`FORCE_AXES`, the mean over the fit's window of
    :math:`g g^T`, g (p,) the twin's contact force's derivatives by the factors'
    logarithms [N^2]."""
    fitted_rms_m: float = 0.0
    """The stroke residual the fit left on the run it was made on [m] (0: this run); a
    later run that confirms the fit is judged against it, so no drift adds up."""

    def force_variance_N2(self, side: str, axis: str) -> float:
        r"""Variance [N^2] that the factors' uncertainty gives the twin's contact force of
        one wheel and axis, averaged over the fit's window: the first-order propagation
        :math:`\overline{g^T \Sigma g} = \mathrm{tr}(\Sigma\, \overline{g g^T})`
        (the delta method; ISO/IEC Guide 98-3:2008, GUM, sec. 5.1.2). 0 where unknown."""
        G = self.force_moments.get(f"{side}/{axis}")
        if G is None or self.log_covariance is None:
            return 0.0
        return float(np.trace(self.log_covariance @ G))

    def to_record(self) -> dict[str, Any]:
        """The fit as JSON-able data (what the store keeps of a rig's state)."""
        return {"trolley": self.trolley, "factors": dict(self.factors), "log_sigma": dict(self.log_sigma),
                "stroke_rms_before_m": self.stroke_rms_before_m, "stroke_rms_after_m": self.stroke_rms_after_m,
                "samples": self.samples,
                "log_covariance": None if self.log_covariance is None else self.log_covariance.tolist(),
                "force_moments": {k: v.tolist() for k, v in self.force_moments.items()},
                "fitted_rms_m": self.fitted_rms_m or self.stroke_rms_after_m}

    @classmethod
    def from_record(cls, record: Mapping[str, Any]) -> "TrolleyFit":
        cov = record.get("log_covariance")
        return cls(int(record["trolley"]), {k: float(v) for k, v in record["factors"].items()},
                   {k: float(v) for k, v in record["log_sigma"].items()},
                   float(record["stroke_rms_before_m"]), float(record["stroke_rms_after_m"]),
                   int(record["samples"]), None if cov is None else np.asarray(cov, dtype=float),
                   {k: np.asarray(v, dtype=float) for k, v in record.get("force_moments", {}).items()},
                   float(record.get("fitted_rms_m", 0.0)))


@dataclass(frozen=True)
class RigState:
    """A rig's accepted fits at one operating point: where a later run of the same rig
    starts (:func:`update_twin`'s ``warm``)."""

    speed_mps: float
    sideslip_rad: float
    fits: tuple[TrolleyFit, ...]

    def fit_of(self, trolley: int) -> TrolleyFit | None:
        return next((f for f in self.fits if f.trolley == trolley), None)

    def holds(self, operating_point: tuple[float, float] | None) -> bool:
        """True when the fits were made at ``operating_point`` (speed [m/s], sideslip [rad])."""
        return operating_point is not None and math.isclose(operating_point[0], self.speed_mps, rel_tol=1e-6) \
            and math.isclose(operating_point[1], self.sideslip_rad, rel_tol=1e-6, abs_tol=1e-9)

    def to_dict(self) -> dict[str, Any]:
        return {"speed_mps": self.speed_mps, "sideslip_rad": self.sideslip_rad,
                "trolleys": [f.to_record() for f in self.fits]}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "RigState":
        return cls(float(data["speed_mps"]), float(data["sideslip_rad"]),
                   tuple(TrolleyFit.from_record(r) for r in data["trolleys"]))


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
    operating_point: tuple[float, float] | None = None    # the run's held speed [m/s] and sideslip [rad]
    warm_start: bool = False                              # the fits are a stored rig state's, confirmed

    @property
    def variations(self) -> tuple[TrolleyVariation, ...]:
        return tuple(TrolleyVariation(f.trolley, **f.factors) for f in self.fits)

    def rig_state(self) -> RigState | None:
        """What a later run of this rig may start from (None: no fit, or setpoints not held)."""
        if not self.fits or self.operating_point is None:
            return None
        return RigState(*self.operating_point, tuple(self.fits))

    def to_dict(self) -> dict[str, Any]:
        return {"iterations": self.iterations, "simulations": self.simulations,
                "window_s": self.window_s, "consistent": list(self.consistent), "warm_start": self.warm_start,
                "trolleys": [{"trolley": f.trolley, **f.factors,
                              **{f"{k}_log_sigma": v for k, v in f.log_sigma.items()},
                              **{f"{s}_{a.removesuffix('_N')}_factor_sigma_N": math.sqrt(f.force_variance_N2(s, a))
                                 for s in SIDES for a in FORCE_AXES},
                              "stroke_rms_before_m": f.stroke_rms_before_m,
                              "stroke_rms_after_m": f.stroke_rms_after_m, "samples": f.samples,
                              "warm_start": self.warm_start, "simulations": self.simulations}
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
    return _Score(J, lengths, dt, max_lag_s, places, n_places)(r)


class _Score:
    """:func:`score_covariance` for fixed sensitivities: their lagged products are taken
    once, for any number of residuals."""

    def __init__(self, J: np.ndarray, lengths: Sequence[int], dt: float, max_lag_s: float,
                 places: np.ndarray | None, n_places: int):
        edges = np.cumsum([0, *lengths])
        self.pieces = [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]
        self.cross = len(set(lengths)) == 1
        self.max_lag = int(max_lag_s / dt)
        self.places = [places[w] for w in self.pieces] if places is not None and n_places >= 2 else None
        self.n_places = n_places
        psi = [J[w] for w in self.pieces]
        self.rest = _LaggedSums(psi, self.max_lag, self.cross)
        self.lap = None if self.places is None else _LaggedSums(
            [np.column_stack([np.bincount(b, weights=Jw[:, a], minlength=n_places) for a in range(Jw.shape[1])])
             for Jw, b in zip(psi, self.places)], self.max_lag, self.cross, circular=True)

    def split(self, r: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray] | None]:
        """Each wheel's residual less its lap-periodic part, and that part (None: no lap seen twice)."""
        parts = [r[w] for w in self.pieces]
        if self.places is None:
            return parts, None
        lap = [_lap_mean(rw, b, self.n_places) for rw, b in zip(parts, self.places)]
        return [rw - p[b] for rw, p, b in zip(parts, lap, self.places)], lap

    def __call__(self, r: np.ndarray) -> np.ndarray:
        rest, lap = self.split(r)
        return self.rest(rest) if lap is None else self.rest(rest) + self.lap(lap)


def _lap_mean(r: np.ndarray, places: np.ndarray, n_places: int) -> np.ndarray:
    """The mean of ``r`` over the visits of each place on the lap (n_places,)."""
    return np.bincount(places, weights=r, minlength=n_places) / np.maximum(np.bincount(places, minlength=n_places), 1)


class _LaggedSums:
    r""":math:`\sum_{w, u} \sum_\tau (1 - |\tau| / (L + 1)) R_{wu}(\tau) \sum_t
    \psi_w(t) \psi_u(t + \tau)^T` for the sensitivities ``psi`` of each wheel and any
    residuals, lags to ``max_lag`` samples (:func:`score_covariance`); ``circular`` for
    series that are one period of a periodic one."""

    def __init__(self, psi: list[np.ndarray], max_lag: int, cross: bool, circular: bool = False):
        self.p = psi[0].shape[1] if psi else 0
        self.pairs = []
        for w, Jw in enumerate(psi):
            for u, Ju in enumerate(psi):
                n = len(Jw)
                if n != len(Ju) or n < 2 or (u != w and not cross):
                    continue
                L = int(min(max_lag, n - 1))
                nfft = n if circular else 1 << int(np.ceil(np.log2(2 * n)))
                lags = np.arange(-L, L + 1)
                # c[tau] = sum_t x(t) y(t + tau), lags -L..L (t + tau modulo n where circular)
                c = np.fft.irfft(np.conj(np.fft.rfft(Jw, nfft, axis=0))[:, :, None]
                                 * np.fft.rfft(Ju, nfft, axis=0)[:, None, :], nfft, axis=0)
                products = np.concatenate([c[nfft - L:], c[:L + 1]]) * ((1.0 - np.abs(lags) / (L + 1)) / n)[:, None, None]
                self.pairs.append((w, u, nfft, L, products))

    def __call__(self, residuals: list[np.ndarray]) -> np.ndarray:
        M = np.zeros((self.p, self.p))
        spectra: dict[tuple[int, int], np.ndarray] = {}
        for w, u, nfft, L, products in self.pairs:
            for k in (w, u):
                if (k, nfft) not in spectra:
                    spectra[k, nfft] = np.fft.rfft(residuals[k], nfft)
            c = np.fft.irfft(np.conj(spectra[w, nfft]) * spectra[u, nfft], nfft)
            M += np.tensordot(np.concatenate([c[nfft - L:], c[:L + 1]]), products, axes=1)
        return 0.5 * (M + M.T)


SCORE_BIAS_DRAWS = 32
"""Draws of the bootstrap in :func:`debiased_score_covariance`: its correction's own
sampling error is about 3 % of the standard deviations."""


def debiased_score_covariance(M: np.ndarray, J: np.ndarray, r: np.ndarray, gain: np.ndarray,
                              lengths: Sequence[int], dt: float, max_lag_s: float = SCORE_MAX_LAG_S,
                              places: np.ndarray | None = None, n_places: int = 0,
                              draws: int = SCORE_BIAS_DRAWS, seed: int = 0) -> np.ndarray:
    r"""``M``, the :func:`score_covariance` of a fit's residual ``r``, corrected for its bias.

    ``r`` is what the fit left: the noise less its projection on the sensitivities ``J``,
    and the lag window tapers the covariances taken from it. On a residual that holds few
    independent stretches, as the chassis heave near 1 Hz over a window of seconds does,
    both take a share of the score's covariance: on class C's 10 s runs :math:`\hat M`
    was 0.6-0.85 of it, and the factors' errors over their sigmas had an rms of 1.47 /
    1.14 / 1.28 (damper, spring, tyre; 32 fits, seeds 3, 5-11). The share is found by a
    parametric bootstrap [3, ch. 10]: ``draws`` Gaussian residuals with the covariances
    :math:`\hat M` took from ``r`` (auto and cross to ``max_lag_s`` under the Bartlett
    window; the lap-periodic part as one circular lap repeated at each sample's place),
    each refitted (:math:`\beta^* = G J^T v^*`, ``gain`` :math:`G = A^{-1} / \sigma^2`),
    its residual taken as ``r`` is. With :math:`\kappa_j` the mean of :math:`\hat M^*_{jj}`
    over :math:`M_{jj}`, the bias is taken as a scale (the projection's share and the
    taper's both scale with the residual's level): :math:`K M K`, :math:`K = \mathrm{diag}
    (\kappa^{-1/2})`. The same 32 fits then have an rms of 1.11 / 0.86 / 0.99, 97-100 %
    within two sigmas.

    .. [3] B. Efron, R. J. Tibshirani, "An Introduction to the Bootstrap", Chapman & Hall
       1993, ch. 10 (bias estimation) and sec 6.5 (the parametric bootstrap).
    """
    score = _Score(J, lengths, dt, max_lag_s, places, n_places)
    rest, lap = score.split(r)
    draw_rest = _GaussianLike(rest, score.max_lag, score.cross)
    draw_lap = None if lap is None else _GaussianLike(lap, score.max_lag, score.cross, circular=True)
    rng = np.random.default_rng(seed)
    total = np.zeros(J.shape[1])
    for _ in range(draws):
        v = draw_rest(rng)
        if draw_lap is not None:
            v = [x + p[b] for x, p, b in zip(v, draw_lap(rng), score.places)]
        v = np.concatenate([x - x.mean() for x in v])       # as the fit's residual: each wheel less its mean
        total += np.diag(score(v - J @ (gain @ (J.T @ v))))
    k = np.sqrt(np.clip(np.diag(M), 0.0, None) * draws / np.maximum(total, 1e-300))
    return M * np.outer(k, k)


class _GaussianLike:
    """Draws of Gaussian series with the auto- (and, ``joint``, cross-) covariances of
    ``series`` to ``max_lag`` lags under the Bartlett window, as :class:`_LaggedSums` takes
    them: the circulant embedding of their spectral matrix (``circular``: each series one
    period of a periodic one). Series of unequal lengths are drawn one by one."""

    def __init__(self, series: Sequence[np.ndarray], max_lag: int, joint: bool, circular: bool = False):
        groups = [list(series)] if joint and len({len(x) for x in series}) == 1 else [[x] for x in series]
        self.factors = []
        for group in groups:
            n = len(group[0])
            N = n if circular else 1 << int(np.ceil(np.log2(2 * max(n, 1))))
            lag = np.minimum(np.arange(N), N - np.arange(N))
            window = np.clip(1.0 - lag / (min(max_lag, n - 1) + 1), 0.0, None)
            X = np.fft.fft(np.asarray(group), N, axis=1)
            # S_ab(k): the windowed c_ab(tau) = sum_t x_a(t) x_b(t + tau) / n, transformed
            S = np.fft.fft(np.fft.ifft(np.conj(X)[:, None, :] * X[None, :, :], axis=2) / max(n, 1) * window, axis=2)
            lam, V = np.linalg.eigh(np.moveaxis(0.5 * (S + np.conj(np.swapaxes(S, 0, 1))), 2, 0))
            self.factors.append((n, V * np.sqrt(np.clip(lam, 0.0, None) * N)[:, None, :]))

    def __call__(self, rng: np.random.Generator) -> list[np.ndarray]:
        out = []
        for n, B in self.factors:
            g = rng.standard_normal(B.shape[:2]) + 1j * rng.standard_normal(B.shape[:2])
            x = np.fft.ifft(np.conj(np.einsum("kab,kb->ka", B, g)), axis=0).real   # covariance S
            out.extend(x[:n, a] for a in range(B.shape[2]))
        return out


def _jacobian(strokes: _Strokes, simulate: Simulate, theta: np.ndarray, window_s: float,
              at: RunLog, h: float = PERTURBATION, skip_s: float = 0.0
              ) -> tuple[list[np.ndarray], list[dict[str, np.ndarray]]]:
    """Per trolley, d(stroke response)/d(theta) by a difference of step ``h`` from
    ``theta``, whose run is ``at``: one simulation per parameter, all trolleys at once.
    Also per trolley the contact forces' moments of :attr:`TrolleyFit.force_moments`,
    from ``skip_s`` to ``window_s`` of the same runs."""
    base = strokes.twin(at)
    y = [strokes.response(i, base) for i in strokes.trolleys]
    J = [np.empty((len(v), len(PARAMETERS))) for v in y]
    columns: dict[tuple[int, str, str], list[np.ndarray]] = {}
    for j in range(len(PARAMETERS)):
        th = theta.copy()
        th[:, j] += h
        run = simulate(_variations(strokes.trolleys, th), window_s)
        tw = strokes.twin(run)
        for k, i in enumerate(strokes.trolleys):
            J[k][:, j] = (strokes.response(i, tw) - y[k]) / h
            for s in SIDES:                       # the twin's runs share one time base
                was, now = at.topic(truth_contact_topic(i, s)), run.topic(truth_contact_topic(i, s))
                n = min(len(was), len(now))
                keep = was.t_ns[:n] >= was.t_ns[0] + skip_s * 1e9
                for a in FORCE_AXES:
                    columns.setdefault((i, s, a), []).append((now.fields[a][:n][keep] - was.fields[a][:n][keep]) / h)
    moments = []
    for i in strokes.trolleys:
        g = {f"{s}/{a}": np.column_stack(columns[(i, s, a)]) for s in SIDES for a in FORCE_AXES}
        moments.append({key: x.T @ x / max(len(x), 1) for key, x in g.items()})
    return J, moments


def update_twin(measured: RunLog, n_trolleys: int, simulate: Simulate, *,
                window_s: float = 30.0, skip_s: float = 2.0, max_iterations: int = 5,
                tol: float = 2e-3, baseline: RunLog | None = None,
                warm: RigState | None = None, lap_runs=None) -> TwinUpdate:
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
    samples than it has, and its part that repeats every lap is worth one lap; the fit's
    own share of it is restored by :func:`debiased_score_covariance`.

    ``warm``, the rig state a run of the same rig left at the same operating point, is
    confirmed first: the twin of the whole run with its factors, taken as the update when
    every trolley to fit is within :data:`WARM_RESIDUAL_RATIO` of the residual its fit
    left (one twin run, none if a cache holds it); otherwise the rig has changed since,
    and the run is fitted from the nominal model as without it.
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
    point = operating_point(measured)
    if not trolleys:
        return TwinUpdate([], 0, simulations, window_s, base if baseline is not None or window_s >= run_s
                          else simulate((), None), consistent, point)
    strokes = _Strokes(measured, trolleys, skip_s, window_s)
    if warm is not None and warm.holds(point) and all(warm.fit_of(i) for i in trolleys):
        confirmed = _confirm(strokes, simulate, [warm.fit_of(i) for i in trolleys], tw)
        simulations += 1
        if confirmed is not None:
            fits, run = confirmed
            return TwinUpdate(fits, 0, simulations, window_s, run, consistent, point, warm_start=True)
    n_t, n_p = len(trolleys), len(PARAMETERS)
    r0 = [strokes.residual(i, tw) for i in trolleys]
    if lap_runs is not None and point is not None:
        fit = _space_mapped(strokes, simulate, lap_runs, base, r0, window_s, skip_s, max_iterations, tol)
    else:
        fit = _gauss_newton(strokes, simulate, np.zeros((n_t, n_p)), base, r0, window_s, skip_s,
                            max_iterations, tol)
    simulations += fit.simulations
    best, best_rss, residuals, J, moments, at_best = fit.best, fit.rss, fit.residuals, fit.J, fit.moments, fit.at_best
    iterations = fit.iterations
    fits = []
    for k, i in enumerate(trolleys):
        n = len(residuals[k])
        sigma2 = max(best_rss[k] / n, 1e-18)
        A = J[k].T @ J[k] / sigma2 + np.eye(n_p) / PRIOR_LOG_SIGMA**2
        A_inv = np.linalg.inv(A)
        places, n_places = strokes.places(i)
        M = score_covariance(J[k], residuals[k], strokes.lengths(i), dt, places=places, n_places=n_places)
        M = debiased_score_covariance(M, J[k], residuals[k], A_inv / sigma2, strokes.lengths(i), dt,
                                      places=places, n_places=n_places)
        cov = A_inv @ (M / sigma2**2 + np.eye(n_p) / PRIOR_LOG_SIGMA**2) @ A_inv
        fits.append(TrolleyFit(i, {p: float(math.exp(best[k, j])) for j, p in enumerate(PARAMETERS)},
                               {p: float(math.sqrt(cov[j, j])) for j, p in enumerate(PARAMETERS)},
                               float(np.sqrt(np.mean(r0[k] ** 2))), float(np.sqrt(best_rss[k] / n)), n,
                               cov, moments[k]))
    whole_run = at_best is not None and (at_best is baseline or window_s >= run_s)
    if not whole_run:
        at_best = simulate(_variations(trolleys, best), None)
        simulations += 1
    return TwinUpdate(fits, iterations, simulations, window_s, at_best, consistent, point)



@dataclass
class _Fit:
    """Where a fit of the factors' logarithms ended."""

    best: np.ndarray                    # (trolleys, parameters)
    rss: np.ndarray                     # each trolley's residual sum of squares [m^2]
    residuals: list[np.ndarray]
    J: list[np.ndarray]
    moments: list[dict[str, np.ndarray]]
    iterations: int
    simulations: int
    at_best: RunLog | None              # a run with every trolley at ``best`` (None: none made)


def _gauss_newton(strokes: _Strokes, simulate: Simulate, start: np.ndarray, at: RunLog,
                  residuals: list[np.ndarray], window_s: float, skip_s: float, max_iterations: int,
                  tol: float) -> _Fit:
    """Gauss-Newton from ``start`` (its run ``at``, its ``residuals``), a fresh
    finite-difference Jacobian after every accepted step, a step that raises a
    trolley's residual halved (:func:`update_twin`)."""
    trolleys = strokes.trolleys
    n_t, n_p = len(trolleys), len(PARAMETERS)
    best = start.copy()
    J, moments = _jacobian(strokes, simulate, best, window_s, at, skip_s=skip_s)
    simulations = n_p
    best_rss = np.array([float(r @ r) for r in residuals])
    residuals = list(residuals)
    shrink = np.ones(n_t)
    at_best, iterations = at, 0                          # a run with every trolley at ``best``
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
            h = max(FINE_PERTURBATION, min(abs(PERTURBATION), float(np.abs(step).max())))
            J, moments = _jacobian(strokes, simulate, best, window_s, at_best, -h, skip_s)
            simulations += n_p
    return _Fit(best, best_rss, residuals, J, moments, iterations, simulations, at_best)


SPACE_MAPPING_STEPS = 4
"""Full twin runs the space-mapped fit makes at most (:func:`_space_mapped`)."""

SPACE_MAPPING_TOL = 0.01
"""A step of the space-mapped fit below this in every factor's logarithm (1 %) ends it:
the factors' stated sigmas are 3-15 % on the class C runs (:func:`_space_mapped`)."""


def _space_mapped(strokes: _Strokes, simulate: Simulate, lap_runs, base: RunLog,
                  residuals: list[np.ndarray], window_s: float, skip_s: float, max_iterations: int,
                  tol: float) -> _Fit:
    """The fit on the vertical model anchored to full twin runs (output space mapping,
    :class:`aptlab.twin.surrogate.LapRuns`): Gauss-Newton on ``anchor + model(theta) -
    model(anchor)``, which costs no twin run, then one full twin run of the fit's window
    at its result, which becomes the next anchor; until the model's step from the anchor
    is below :data:`SPACE_MAPPING_TOL`. Each trolley keeps the best factors a full run
    confirmed. The sensitivities the covariance and the contact forces' moments take are
    the full twin's finite differences at the result.

    On ``fusion_class_c`` (seed 3, 60 s) the fit makes 2 twin runs where the
    finite-difference fit makes 23, and finds the same factors to 0.01-0.04 (0.1-0.5 of
    their sigmas); with the final differences, 5-6 twin runs in all."""
    trolleys = strokes.trolleys
    n_t, n_p = len(trolleys), len(PARAMETERS)
    anchor, run_a = np.zeros((n_t, n_p)), base
    best, best_rss = anchor.copy(), np.array([float(r @ r) for r in residuals])
    best_residuals, at_best = list(residuals), base
    simulations, iterations, step = 0, 0, abs(PERTURBATION)
    for _ in range(SPACE_MAPPING_STEPS):
        was = {i: tuple(np.exp(anchor[k])) for k, i in enumerate(trolleys)}

        def on_model(variations, duration_s, run_a=run_a, was=was):
            now = {v.trolley: (v.damper_scale, v.spring_scale, v.tyre_stiffness_scale) for v in variations}
            return lap_runs.predict(run_a, was, now, duration_s)

        tw = strokes.twin(run_a)
        fit = _gauss_newton(strokes, on_model, anchor, run_a, [strokes.residual(i, tw) for i in trolleys],
                            window_s, skip_s, max_iterations, tol)
        iterations += fit.iterations
        if np.abs(fit.best - anchor).max() < SPACE_MAPPING_TOL:
            break
        step = float(np.abs(fit.best - anchor).max())
        anchor, run_a = fit.best, simulate(_variations(trolleys, fit.best), window_s)
        simulations += 1
        tw = strokes.twin(run_a)
        improved = []
        for k, i in enumerate(trolleys):
            r = strokes.residual(i, tw)
            # a step too small to matter is taken as it is: its residual is the noise's
            if float(r @ r) < best_rss[k] or np.abs(anchor[k] - best[k]).max() < SPACE_MAPPING_TOL:
                best[k], best_rss[k], best_residuals[k] = anchor[k], float(r @ r), r
                improved.append(k)
        at_best = run_a if len(improved) == n_t else None
    # the covariance and the contact forces' sensitivities from the full twin: the model's
    # contact forces are too coarse for them (its fz sensitivity to the tyre correlates
    # with the twin's at 0.74)
    if at_best is None:
        at_best = simulate(_variations(trolleys, best), window_s)
        simulations += 1
    h = max(FINE_PERTURBATION, min(abs(PERTURBATION), step))
    J, moments = _jacobian(strokes, simulate, best, window_s, at_best, -h, skip_s)
    simulations += n_p
    return _Fit(best, best_rss, best_residuals, J, moments, iterations, simulations, at_best)


def _confirm(strokes: _Strokes, simulate: Simulate, fits: Sequence[TrolleyFit],
             nominal: dict[str, np.ndarray]) -> tuple[list[TrolleyFit], RunLog] | None:
    """The stored ``fits`` with this run's residuals and the twin of the whole run with
    their factors, if every trolley's residual is within :data:`WARM_RESIDUAL_RATIO` of
    its fit's; None otherwise."""
    run = simulate(tuple(TrolleyVariation(f.trolley, **f.factors) for f in fits), None)
    tw = strokes.twin(run)
    out = []
    for f in fits:
        r = strokes.residual(f.trolley, tw)
        fitted = f.fitted_rms_m or f.stroke_rms_after_m
        if _rms(r) > WARM_RESIDUAL_RATIO * fitted:
            return None
        out.append(dataclasses.replace(f, stroke_rms_before_m=_rms(strokes.residual(f.trolley, nominal)),
                                       stroke_rms_after_m=_rms(r), samples=len(r), fitted_rms_m=fitted))
    return out, run


def operating_point(measured: RunLog) -> tuple[float, float] | None:
    """The run's held setpoint, ``(speed_mps, sideslip_rad)``; None if it changes or is unknown."""
    top = measured.topics.get(SETPOINT)
    if top is None or not len(top):
        return None
    speed, sideslip = top.fields["speed_mps"], top.fields["sideslip_rad"]
    if np.ptp(speed) > 0.0 or np.ptp(sideslip) > 0.0 or not speed[0] > 0.0:
        return None
    return float(speed[0]), float(sideslip[0])
