"""The twin updated to a run's strokes (aptlab.twin.updating): the fit of damper, spring
and tyre factors against a simulated rig whose factors are known."""

import numpy as np
import pytest
import scipy.signal

from aptlab.pipeline import PipelineConfig, run_twin, update_run_twin
from aptlab.runlog import SHAFT_STATE, SIDES, truth_contact_topic
from aptlab.twin.options import TrolleyVariation
from aptlab.twin.scenario import scenario_from_dict, simulate_scenario
from aptlab.twin.updating import PARAMETERS, debiased_score_covariance, score_covariance

BASE = {
    "format_version": 1, "name": "update-test", "duration_s": 8.0, "seed": 5,
    "schedule": {"speed_kmh": 10.0, "sideslip_deg": 0.0},
    "profiles": {"inner": {"kind": "iso8608", "class": "C"}, "outer": {"kind": "iso8608", "class": "B", "seed": 7}},
    "sensors": {"hub_trolleys": [1]},
}


def update_of(real, config=PipelineConfig()):
    scn = scenario_from_dict({**BASE, "real": real}, source="test")
    measured = simulate_scenario(scn)
    modelled = run_twin(measured, scn.facility, config)
    return update_run_twin(measured, modelled, scn.facility, config), modelled, measured, scn.facility


def test_a_healthy_machine_costs_no_twin_run():
    update, modelled, _, _ = update_of({})
    assert update.consistent == [1, 2, 3, 4] and not update.fits
    assert update.simulations == 0 and update.modelled is modelled


@pytest.fixture(scope="module")
def stiffer_spring():
    """The update of a rig with its spring x1.2 on trolley 4 only, and the nominal twin."""
    return update_of({"trolley": [{"trolley": 4, "spring_scale": 1.2}]})


def test_a_stiffer_spring_on_a_random_road_is_found_and_the_others_left_alone(stiffer_spring):
    """ISO 8608 class C/B roads (broadband), spring x1.2 on trolley 4 only."""
    update, modelled, _, _ = stiffer_spring
    assert update.consistent == [1, 2, 3]
    # the updated twin covers the whole run, to its last sample, as the nominal one does
    assert np.array_equal(update.modelled.topic(SHAFT_STATE).t_ns, modelled.topic(SHAFT_STATE).t_ns)
    (fit,) = update.fits
    assert fit.trolley == 4
    got = [fit.factors[k] for k in ("damper_scale", "spring_scale", "tyre_stiffness_scale")]
    assert np.allclose(got, [1.0, 1.2, 1.0], rtol=0.01), got
    assert fit.stroke_rms_after_m < 0.05 * fit.stroke_rms_before_m
    assert all(0.0 < s < 0.05 for s in fit.log_sigma.values())


def test_the_space_mapped_fit_finds_the_same_spring_with_a_third_of_the_twin_runs(stiffer_spring):
    import dataclasses

    config = PipelineConfig()
    config = dataclasses.replace(config, twin=dataclasses.replace(config.twin, update_fit="space-mapping"))
    mapped, _, _, _ = update_of({"trolley": [{"trolley": 4, "spring_scale": 1.2}]}, config)
    (fit,), (reference,) = mapped.fits, stiffer_spring[0].fits
    assert mapped.consistent == [1, 2, 3] and fit.trolley == 4
    for p in PARAMETERS:
        assert abs(np.log(fit.factors[p] / reference.factors[p])) < 0.5 * reference.log_sigma[p] + 1e-3, p
    assert fit.factors["spring_scale"] == pytest.approx(1.2, rel=0.01)
    assert mapped.simulations <= stiffer_spring[0].simulations / 3, (mapped.simulations,
                                                                      stiffer_spring[0].simulations)


def test_the_factors_force_moments_predict_a_perturbed_twins_contact_forces(stiffer_spring):
    """The delta method of ``force_variance_N2``: the moments of the contact forces'
    derivatives by the factors, taken from the fit's finite differences, give the RMS
    change of the twin's contact forces over the window when the factors move by
    delta, sqrt(delta^T G delta), to 15 % of a twin run with the factors so moved (the
    forces are close to linear in the logarithms over a few per cent)."""
    update, _, measured, facility = stiffer_spring
    (fit,) = update.fits
    delta = np.array([0.05, -0.03, 0.05])                  # damper, spring, tyre logarithms
    moved = TrolleyVariation(4, **{p: fit.factors[p] * np.exp(d) for p, d in zip(PARAMETERS, delta)})
    run = run_twin(measured, facility, PipelineConfig(), (moved,), update.window_s)
    at = update.modelled
    for side in SIDES:
        was, now = at.topic(truth_contact_topic(4, side)), run.topic(truth_contact_topic(4, side))
        n = min(len(was), len(now))
        keep = was.t_ns[:n] >= was.t_ns[0] + 2e9
        for axis in ("fz_N", "fy_N"):
            actual = np.sqrt(np.mean((now.fields[axis][:n] - was.fields[axis][:n])[keep] ** 2))
            G = fit.force_moments[f"{side}/{axis}"]
            predicted = np.sqrt(delta @ G @ delta)
            assert predicted == pytest.approx(actual, rel=0.15), (side, axis, predicted, actual)
    assert fit.force_variance_N2("left", "fz_N") == pytest.approx(
        np.trace(fit.log_covariance @ fit.force_moments["left/fz_N"]))


def test_score_covariance_of_a_coloured_residual_matches_its_spread_over_draws():
    """Two sensitivities over two wheels, residuals AR(1) with phi 0.98 (a 50 ms
    correlation at 1 kHz), correlated 0.6 between the wheels: the covariance of J^T r
    over 300 draws equals the mean of score_covariance to the draws' sampling error
    (8 %, one standard error), and is about (1 + phi) / (1 - phi) = 99 times the white formula's."""
    rng = np.random.default_rng(4)
    n, dt, phi = 3000, 1e-3, 0.98
    t = np.arange(n) * dt
    J = np.vstack([np.column_stack([np.sin(2 * np.pi * 1.1 * t), np.cos(2 * np.pi * 0.7 * t)])] * 2)
    scores, estimates = [], []
    for _ in range(300):
        e = rng.standard_normal((n, 2)) @ np.linalg.cholesky([[1.0, 0.6], [0.6, 1.0]]).T
        v = np.empty((n, 2))
        v[0] = e[0] / np.sqrt(1 - phi**2)
        for k in range(1, n):
            v[k] = phi * v[k - 1] + e[k]
        r = np.concatenate([v[:, 0], v[:, 1]])
        scores.append(J.T @ r)
        estimates.append(score_covariance(J, r, [n, n], dt))
    spread, mean = np.cov(np.array(scores).T), np.mean(estimates, axis=0)
    assert np.allclose(np.diag(mean) / np.diag(spread), 1.0, atol=0.16), (mean, spread)
    white = np.var(r) * J.T @ J
    assert np.all(np.diag(mean) / np.diag(white) > 20.0)


def test_score_covariance_counts_a_residual_that_repeats_every_lap_once():
    """A residual that is one lap's coloured response (AR(1), phi 0.99; a lap of 2.5 s,
    longer than the lags taken) repeated over four laps, plus white noise, under sensitivities that are not periodic: the covariance of
    J^T r over 300 draws equals the mean of score_covariance given each sample's place on
    the lap (to the draws' 8 %), and about four times what the residual's lags alone give
    (which take the four laps for four independent draws)."""
    rng = np.random.default_rng(6)
    lap, laps, dt, phi = 2500, 4, 1e-3, 0.99
    n = lap * laps
    t = np.arange(n) * dt
    lap_s = lap * dt                  # the sensitivities: the twin's response to the known road, periodic
    J = np.vstack([np.column_stack([np.sin(2 * np.pi * 3 * t / lap_s) + 0.3 * np.sin(2 * np.pi * 0.9 * t),
                                    np.cos(2 * np.pi * t / lap_s)])] * 2)
    places = np.tile(np.arange(lap), 2 * laps)
    scores, estimates, lags_only = [], [], []
    for _ in range(300):
        e = rng.standard_normal((lap, 2))
        p = np.empty((lap, 2))
        p[0] = e[0] / np.sqrt(1 - phi**2)
        for k in range(1, lap):
            p[k] = phi * p[k - 1] + e[k]
        r = np.concatenate([np.tile(p[:, w], laps) for w in range(2)]) + rng.normal(0.0, 0.5, 2 * n)
        scores.append(J.T @ r)
        estimates.append(score_covariance(J, r, [n, n], dt, places=places, n_places=lap))
        lags_only.append(score_covariance(J, r, [n, n], dt))
    spread, mean = np.cov(np.array(scores).T), np.mean(estimates, axis=0)
    assert np.allclose(np.diag(mean) / np.diag(spread), 1.0, atol=0.16), (np.diag(mean), np.diag(spread))
    assert np.all(np.diag(spread) / np.diag(np.mean(lags_only, axis=0)) > 2.0)


def test_score_covariance_of_a_white_residual_is_the_white_formula():
    rng = np.random.default_rng(8)
    J = rng.standard_normal((4000, 3))
    r = rng.normal(0.0, 2.0, 4000)
    M = score_covariance(J, r, [2000, 2000], 1e-3, max_lag_s=0.05)
    assert np.allclose(np.diag(M) / np.diag(4.0 * J.T @ J), 1.0, atol=0.1), np.diag(M) / np.diag(4.0 * J.T @ J)


def test_the_debiased_score_covariance_states_the_spread_of_a_fit_on_few_independent_stretches():
    """A fit of three sensitivities in the heave band (0.7-1.5 Hz) to two wheels' 4 s of
    AR(1) residual (a 0.25 s correlation, 0.6 between the wheels), 200 draws: the fit's
    residual has lost its projection on the sensitivities, and the 2 s lag window tapers
    half the window, so score_covariance states 0.67 / 0.75 / 0.90 of the fitted factors'
    variance over the draws, the debiased one 1.08 / 1.05 / 1.01 (that variance's own
    sampling error is 10 %: the bound is two of it)."""
    rng = np.random.default_rng(12)
    n, dt, phi = 4000, 1e-3, np.exp(-1e-3 / 0.25)
    t = np.arange(n) * dt
    psi = np.column_stack([np.sin(2 * np.pi * 0.7 * t), np.cos(2 * np.pi * 1.1 * t), np.sin(2 * np.pi * 1.5 * t + 1.0)])
    J = np.vstack([psi, psi[::-1]])
    gain = np.linalg.inv(J.T @ J)
    mix = np.linalg.cholesky([[1.0, 0.6], [0.6, 1.0]])
    fitted, plain, debiased = [], [], []
    for _ in range(200):
        e = rng.standard_normal((n, 2)) @ mix.T
        e[0] /= np.sqrt(1 - phi**2)
        v = scipy.signal.lfilter([1.0], [1.0, -phi], e, axis=0)
        v = np.concatenate([v[:, 0] - v[:, 0].mean(), v[:, 1] - v[:, 1].mean()])
        beta = gain @ (J.T @ v)
        r = v - J @ beta
        M = score_covariance(J, r, [n, n], dt)
        fitted.append(beta)
        plain.append(np.diag(gain @ M @ gain))
        debiased.append(np.diag(gain @ debiased_score_covariance(M, J, r, gain, [n, n], dt, draws=4) @ gain))
    spread = np.var(fitted, axis=0)
    assert np.all(np.mean(plain, axis=0)[:2] / spread[:2] < 0.85), np.mean(plain, axis=0) / spread
    assert np.allclose(np.mean(debiased, axis=0) / spread, 1.0, atol=0.2), np.mean(debiased, axis=0) / spread
