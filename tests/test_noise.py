"""The white-noise variance from a signal's differences, against its closed forms."""

import math

import numpy as np
import pytest

from aptlab.noise import DIFFERENCE_ORDER, noise_variance, noise_variance_rel_se

N = 1 << 20


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_white_noise_alone_gives_its_variance(order):
    """The k-th difference of white noise has variance C(2k, k) s^2; over 1 M samples the
    estimate's standard error is under 0.3 % of s^2."""
    x = np.random.default_rng(order).normal(0.0, 2.5, N)
    assert noise_variance(x, order) == pytest.approx(2.5**2, rel=0.01)


def test_a_wheel_hop_mode_biases_second_differences_not_third():
    """A sinusoid of amplitude A and frequency f passes the k-th difference with gain
    (2 sin(pi f dt))^k, so it adds (2 sin(pi f dt))^(2k) A^2 / (2 C(2k, k)) to the
    estimate: an 11 Hz mode at 1 kHz 200 times the noise adds 7.6 % at k = 2 and 1e-4
    at k = 3 (the order the filter uses)."""
    dt, f, A = 1e-3, 11.0, 200.0
    t = np.arange(N) * dt
    x = A * np.sin(2 * np.pi * f * t) + np.random.default_rng(7).normal(0.0, 1.0, N)
    g2 = (2 * np.sin(np.pi * f * dt)) ** 2
    for order in (2, 3):
        bias = g2**order * A**2 / (2 * math.comb(2 * order, order))
        assert noise_variance(x, order) == pytest.approx(1.0 + bias, rel=0.01)
    assert g2**2 * A**2 / 12 > 0.07
    assert noise_variance(x) == pytest.approx(1.0, rel=0.01) and DIFFERENCE_ORDER == 3


@pytest.mark.parametrize("order", [1, 3])
def test_the_estimates_scatter_has_its_closed_form(order):
    """Over 2000 records of 10 000 samples of white noise the estimate's relative standard
    deviation is sqrt(2 C(4k, 2k) / C(2k, k)^2 / n): sqrt(3 / n) for first differences
    (a known result: 1.73 % here), 2.15 % for the third. The scatter of a standard
    deviation estimated from 2000 draws is 1.6 %: 5 % tolerance."""
    n, draws = 10_000, 2000
    x = np.random.default_rng(order + 10).normal(0.0, 1.0, (draws, n))
    estimates = np.array([noise_variance(row, order) for row in x])
    assert np.std(estimates) == pytest.approx(noise_variance_rel_se(n, order), rel=0.05)
    assert noise_variance_rel_se(n, 1) == pytest.approx(np.sqrt(3 / n), rel=1e-12)
