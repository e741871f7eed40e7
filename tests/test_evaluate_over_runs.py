"""Each wheel over several runs (:func:`aptlab.pipeline.evaluation_over_runs`): the
samples of all runs pooled, checked against the same statistics taken on the runs'
samples put end to end."""

import numpy as np
import pandas as pd
import pytest

from aptlab.fusion.consistency import coverage, nees_mean
from aptlab.pipeline import evaluation_over_runs, pooled_without_hubs


def one_run(rng, n, bias):
    """A run's table rows as :func:`~aptlab.pipeline.evaluate_run` makes them, from drawn
    errors and sigmas of two wheels, and those samples."""
    rows, samples = [], {}
    for trolley, hub in ((1, True), (2, False)):
        sigma = rng.uniform(50.0, 150.0, n)
        truth = rng.normal(0.0, 1e3, n)
        y = truth + bias * sigma + rng.normal(0.0, 1.0, n) * sigma
        peak = np.abs(truth) >= np.quantile(np.abs(truth), 0.95)
        rows.append({"trolley": trolley, "side": "left", "axis": "fz_N", "hub": hub,
                     "coverage_2sigma": coverage(y, sigma**2, truth),
                     "peak_coverage_2sigma": coverage(y[peak], sigma[peak] ** 2, truth[peak]),
                     "error_rms_N": float(np.sqrt(np.mean((y - truth) ** 2))),
                     "sigma_rms_N": float(np.sqrt(np.mean(sigma**2))),
                     "error_over_sigma": float(np.sqrt(np.mean((y - truth) ** 2) / np.mean(sigma**2))),
                     "nees": nees_mean(y, sigma**2, truth), "samples": n, "peak_samples": int(peak.sum())})
        samples[trolley] = (y, sigma, truth, peak)
    return pd.DataFrame(rows), samples


def test_a_wheel_over_runs_is_its_samples_put_end_to_end():
    """Three runs of unequal lengths, each with its own constant error (0, 1.5 and -0.5
    sigma: one draw per run): the coverage, NEES, error and sigma RMS over the runs are
    those of the concatenated samples, and no single run's coverage is the pool's."""
    rng = np.random.default_rng(4)
    runs = [one_run(rng, n, bias) for n, bias in ((3000, 0.0), (1000, 1.5), (6000, -0.5))]
    over = evaluation_over_runs([table for table, _ in runs]).set_index("trolley")
    for trolley in (1, 2):
        y, sigma, truth, peak = (np.concatenate(parts) for parts in zip(*(s[trolley] for _, s in runs)))
        row = over.loc[trolley]
        assert row["runs"] == 3 and row["samples"] == 10000
        assert row["coverage_2sigma"] == pytest.approx(coverage(y, sigma**2, truth), abs=1e-12)
        assert row["peak_coverage_2sigma"] == pytest.approx(coverage(y[peak], sigma[peak] ** 2, truth[peak]), abs=1e-12)
        assert row["nees"] == pytest.approx(nees_mean(y, sigma**2, truth), rel=1e-12)
        assert row["error_rms_N"] == pytest.approx(np.sqrt(np.mean((y - truth) ** 2)), rel=1e-12)
        assert row["error_over_sigma"] == pytest.approx(np.sqrt(np.mean((y - truth) ** 2) / np.mean(sigma**2)), rel=1e-12)
        per_run = [t.set_index("trolley").loc[trolley, "coverage_2sigma"] for t, _ in runs]
        assert min(per_run) < row["coverage_2sigma"] - 0.05 and all(abs(c - row["coverage_2sigma"]) > 0.01 for c in per_run)
    assert over.loc[1, "hub"] and not over.loc[2, "hub"]
    pooled = pooled_without_hubs(over.reset_index())
    assert list(pooled) == ["fz_N"] and pooled["fz_N"]["wheels"] == 1
    assert pooled["fz_N"]["coverage_2sigma"] == over.loc[2, "coverage_2sigma"]
