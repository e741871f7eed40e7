"""Sensor noise and correlation time of a sampled signal, estimated from the signal itself."""

from __future__ import annotations

import math

import numpy as np


DIFFERENCE_ORDER = 3
"""Order of the differences the white-noise variance is estimated from [-]: a sinusoid of
frequency f passes the k-th difference with gain (2 sin(pi f dt))^k against the noise's
sqrt(C(2k, k)), so each order divides a smooth signal's share by (2 sin(pi f dt))^2
(an 11 Hz wheel-hop mode at 1 kHz: 2e-5 at k = 2, 1e-7 at k = 3). On the rough road's
tie-rod forces the second differences put the 50 N noise at 50.2-52.0 N, which the
filter's NIS then read as 0.93-0.97 on those channels; the third give 49.2-51.0 N."""


def noise_variance(x: np.ndarray, order: int = DIFFERENCE_ORDER) -> float:
    """White-noise variance of a sampled signal from its differences of ``order`` [unit^2].

    For a smooth signal plus white noise of variance s^2, the k-th difference has
    variance C(2k, k) s^2 (the sum of the squared binomial coefficients), the signal's
    part negligible well below the Nyquist frequency (the difference-based estimators of
    P. Hall, J. W. Kay, D. M. Titterington, "Asymptotically optimal difference-based
    estimation of variance in nonparametric regression", Biometrika 77 (1990) 521-528,
    with the binomial sequence: :data:`DIFFERENCE_ORDER`).
    """
    d = np.diff(x[np.isfinite(x)], order)
    return float(np.var(d) / math.comb(2 * order, order)) if d.size > 10 else 0.0


def noise_variance_rel_se(n: int, order: int = DIFFERENCE_ORDER) -> float:
    """Relative standard error [-] of :func:`noise_variance` on ``n`` samples of Gaussian
    white noise.

    The k-th differences d_i of white noise are correlated at lags j <= k with
    rho_j = (-1)^j C(2k, k+j) / C(2k, k), so the mean of d_i^2 has the variance
    (2 s^4 / n) sum_j rho_j^2, and sum_j C(2k, k+j)^2 = C(4k, 2k) (Vandermonde): the
    relative standard error is sqrt(2 C(4k, 2k) / C(2k, k)^2 / n), 2.2 % on 10 s at 1 kHz
    for k = 3 (1.7 times the sqrt(2/n) of a variance seen directly).
    """
    return math.sqrt(2.0 * math.comb(4 * order, 2 * order) / math.comb(2 * order, order) ** 2 / max(n, 1))


def correlation_time_s(x: np.ndarray, dt: float, max_samples: int = 1 << 17) -> float:
    """1/e time of the autocorrelation of x [s] (FFT autocorrelation of its first
    ``max_samples``: two minutes at 1 kHz hold every time scale the filter models)."""
    x = x[:max_samples] - x[:max_samples].mean()
    n = len(x)
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    if ac[0] <= 0:
        return dt
    ac /= ac[0]
    below = np.flatnonzero(ac < np.exp(-1.0))
    return float(max(1, below[0] if below.size else n) * dt)
