"""The twin updated to a run's strokes (aptlab.twin.updating): the fit of damper, spring
and tyre factors against a simulated rig whose factors are known."""

import numpy as np

from aptlab.pipeline import PipelineConfig, run_twin, update_run_twin
from aptlab.twin.scenario import scenario_from_dict, simulate_scenario

BASE = {
    "format_version": 1, "name": "update-test", "duration_s": 8.0, "seed": 5,
    "schedule": {"speed_kmh": 10.0, "sideslip_deg": 0.0},
    "profiles": {"inner": {"kind": "iso8608", "class": "C"}, "outer": {"kind": "iso8608", "class": "B", "seed": 7}},
    "sensors": {"hub_trolleys": [1]},
}


def update_of(real):
    scn = scenario_from_dict({**BASE, "real": real}, source="test")
    measured = simulate_scenario(scn)
    config = PipelineConfig()
    modelled = run_twin(measured, scn.facility, config)
    return update_run_twin(measured, modelled, scn.facility, config), modelled


def test_a_healthy_machine_costs_no_twin_run():
    update, modelled = update_of({})
    assert update.consistent == [1, 2, 3, 4] and not update.fits
    assert update.simulations == 0 and update.modelled is modelled


def test_a_stiffer_spring_on_a_random_road_is_found_and_the_others_left_alone():
    """ISO 8608 class C/B roads (broadband), spring x1.2 on trolley 4 only."""
    update, _ = update_of({"trolley": [{"trolley": 4, "spring_scale": 1.2}]})
    assert update.consistent == [1, 2, 3]
    (fit,) = update.fits
    assert fit.trolley == 4
    got = [fit.factors[k] for k in ("damper_scale", "spring_scale", "tyre_stiffness_scale")]
    assert np.allclose(got, [1.0, 1.2, 1.0], rtol=0.01), got
    assert fit.stroke_rms_after_m < 0.05 * fit.stroke_rms_before_m
    assert all(0.0 < s < 0.05 for s in fit.log_sigma.values())
