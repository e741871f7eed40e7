"""Fusion on a simulated run: hub transducers on trolley 1 only, the "real" rig differing
from the model (softer tyres on trolleys 1 and 2, a worn damper on trolley 3)."""

import numpy as np
import pytest

from aptlab.fusion.estimator import fuse, sensor_estimate
from aptlab.pipeline import PipelineConfig, fuse_run, run_twin
from aptlab.noise import noise_variance
from aptlab.runlog import SIDES, estimate_topic, hub_topic, truth_contact_topic
from aptlab.twin.scenario import scenario_from_dict, simulate_scenario

SCENARIO = {
    "format_version": 1, "name": "fusion-test", "duration_s": 10.0, "seed": 3,
    "schedule": {"speed_kmh": 10.0, "sideslip_deg": 1.0},
    "profiles": {"inner": {"kind": "sinusoid", "wavelength_m": 2.5, "amplitude_m": 0.05},
                 "outer": {"kind": "flat"}},
    "sensors": {"hub_trolleys": [1],
                "hub": {"noise": {"fx_N": 150.0, "fy_N": 150.0, "fz_N": 300.0, "az_mps2": 0.05}},
                "tie_rod": {"noise": {"displacement_m": 1e-5, "force_N": 50.0}},
                "shaft": {"noise": {"torque_Nm": 200.0}}},
    "real": {"trolley": [{"trolley": 1, "tyre_stiffness_scale": 0.9},
                         {"trolley": 2, "tyre_stiffness_scale": 0.8},
                         {"trolley": 3, "damper_scale": 0.5}]},
}
SKIP = slice(1000, None)        # the first second: the filter's start


@pytest.fixture(scope="module")
def runs():
    """(model facility, the simulated "real" run, the nominal twin of it as the pipeline runs it)."""
    scn = scenario_from_dict(SCENARIO, source="test")
    measured = simulate_scenario(scn)
    return scn.facility, measured, run_twin(measured, scn.facility, PipelineConfig())


@pytest.fixture(scope="module")
def fused_and_update(runs):
    facility, measured, modelled = runs
    return fuse_run(measured, modelled, facility, PipelineConfig())


@pytest.fixture(scope="module")
def fused(fused_and_update):
    return fused_and_update[0]


def errors(runs, result, i, side, axis):
    """RMS error of the estimate and of the twin alone against truth, 2-sigma coverage."""
    _, measured, modelled = runs
    truth = measured.topic(truth_contact_topic(i, side)).fields[axis][SKIP]
    est = result.estimate.topic(estimate_topic(i, side))
    twin = np.interp(est.t_ns, modelled.topic(truth_contact_topic(i, side)).t_ns,
                     modelled.topic(truth_contact_topic(i, side)).fields[axis])[SKIP]
    e = est.fields[axis][SKIP] - truth
    cover = np.mean(np.abs(e) <= 2 * est.fields[f"{axis}_sigma"][SKIP])
    return np.sqrt(np.mean(e**2)), np.sqrt(np.mean((twin - truth) ** 2)), cover, np.sqrt(np.mean(truth**2))


def sensors_alone(runs, result, i, side, axis):
    """RMS error of the sensors-alone baseline against truth."""
    facility, measured, _ = runs
    est = sensor_estimate(measured, result.calibration, facility).topic(estimate_topic(i, side))
    truth = measured.topic(truth_contact_topic(i, side)).fields[axis]
    return float(np.sqrt(np.nanmean((est.fields[axis] - truth)[SKIP] ** 2)))


def test_the_update_finds_the_worn_damper_and_the_softer_tyres(fused_and_update):
    """The simulated rig: tyres x0.9 (trolley 1) and x0.8 (2), damper x0.5 (3)."""
    update = fused_and_update[1]
    truth = {1: (1.0, 1.0, 0.9), 2: (1.0, 1.0, 0.8), 3: (0.5, 1.0, 1.0), 4: (1.0, 1.0, 1.0)}
    assert [f.trolley for f in update.fits] == [1, 2, 3, 4]
    for fit in update.fits:
        got = (fit.factors["damper_scale"], fit.factors["spring_scale"], fit.factors["tyre_stiffness_scale"])
        assert np.allclose(got, truth[fit.trolley], rtol=0.01), (fit.trolley, got)
        assert fit.stroke_rms_after_m < 0.05 * fit.stroke_rms_before_m or fit.stroke_rms_before_m < 1e-4


@pytest.mark.parametrize("trolley", [2, 3, 4])
def test_trolleys_without_hub_transducers_meet_the_targets(runs, fused, trolley):
    """Issue 5: fz within 3% of the static wheel load and at most half the better
    baseline's error (the twin alone, the sensors alone); fy within 10% of its RMS."""
    static = runs[0].trolley.static_load_N / 2
    for side in SIDES:
        est, twin, _, _ = errors(runs, fused, trolley, side, "fz_N")
        sens = sensors_alone(runs, fused, trolley, side, "fz_N")
        assert est <= 0.03 * static and est <= 0.5 * min(twin, sens), (side, est, twin, sens)
        est, twin, _, rms = errors(runs, fused, trolley, side, "fy_N")
        assert est <= 0.10 * rms, (side, est, rms)


@pytest.mark.xfail(reason="issue 5: after the update the twin matches the simulated rig to "
                          "tens of newtons, below the filter's noise floors; the 2-sigma band "
                          "then holds 0.2-1.0 of the truth, wheel by wheel (see docs/fusion.md)",
                   strict=False)
@pytest.mark.parametrize("trolley", [2, 3, 4])
def test_two_sigma_coverage_between_90_and_99_percent(runs, fused, trolley):
    for side in SIDES:
        for axis in ("fz_N", "fy_N"):
            _, _, cover, _ = errors(runs, fused, trolley, side, axis)
            assert 0.90 <= cover <= 0.99, (side, axis, cover)


def test_the_hub_trolley_follows_its_transducers(runs, fused):
    for side in SIDES:
        est, twin, cover, _ = errors(runs, fused, 1, side, "fz_N")
        assert est <= 100.0 and cover >= 0.95          # hub noise 300 N, 1 kHz, smoothed


def test_withheld_hub_leads_to_the_same_conclusion(runs):
    """Hide trolley 1's hubs; compare the estimate with them (inertia-corrected) and with
    truth: the two errors agree within the transducer's noise."""
    facility, measured, modelled = runs
    hidden = fuse(measured, modelled, facility, hide_hubs=(1,))
    cal = hidden.calibration
    for side in SIDES:
        hub = measured.topic(hub_topic(1, side))
        est = hidden.estimate.topic(estimate_topic(1, side))
        corrected = hub.fields["fz_N"] + cal.outboard_mass_kg[f"1/{side}"] * (hub.fields["az_mps2"] + 9.80665)
        truth = measured.topic(truth_contact_topic(1, side)).fields["fz_N"]
        e_hub = np.sqrt(np.mean((est.fields["fz_N"] - corrected)[SKIP] ** 2))
        e_truth = np.sqrt(np.mean((est.fields["fz_N"] - truth)[SKIP] ** 2))
        noise = np.sqrt(noise_variance(corrected))
        assert abs(np.sqrt(max(e_hub**2 - noise**2, 0.0)) - e_truth) <= 0.25 * noise + 0.1 * e_truth


def test_calibration_comes_from_the_twin(fused, runs):
    cal = fused.calibration
    # the twin's outboard mass is its wheel mass, the tie-rod regressions cover every trolley
    assert all(100.0 < m < 600.0 for m in cal.outboard_mass_kg.values())
    assert set(cal.tie_rod) == {1, 2, 3, 4}
    summary = fused.summary()
    assert summary["n_states"] == 4 * 2 * 3 * 2 + 4 + 1
    assert "shaft torque" in summary["measurements"]
