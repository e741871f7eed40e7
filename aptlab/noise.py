"""Sensor noise and correlation time of a sampled signal, estimated from the signal itself."""

from __future__ import annotations

import numpy as np


def noise_variance(x: np.ndarray) -> float:
    """White-noise variance of a sampled signal from its second differences [unit^2].

    For a smooth signal plus white noise of variance s^2, the second difference has
    variance 6 s^2 (the signal's part is negligible well below the Nyquist frequency).
    """
    d2 = np.diff(x[np.isfinite(x)], 2)
    return float(np.var(d2) / 6.0) if d2.size > 10 else 0.0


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
