"""The hub transducer's forces carried to the contact patch, against the twin's own truth."""

import math

import numpy as np
import pytest

from aptlab import road
from aptlab.facility import load_facility
from aptlab.hubload import contact_from_hub, hub_contact_topics
from aptlab.runlog import SHAFT_STATE, Topic, hub_topic, truth_contact_topic
from aptlab.units import G_MPS2


@pytest.fixture(scope="module")
def twin_run():
    from aptlab.twin import Schedule, Twin, TwinOptions

    fac = load_facility()
    g = fac.geometry
    profiles = {s: road.iso8608("C", path_length_m=2 * math.pi * r, seed=k)
                for k, (s, r) in enumerate((("left", g.inner_path_radius_m), ("right", g.outer_path_radius_m)))}
    with Twin(fac, profiles, TwinOptions(start_at_speed=True)) as twin:
        return fac, twin.run(3.0, Schedule.constant(20 / 3.6, math.radians(1.0)))


def test_contact_fz_is_the_hub_plus_the_wheel_below_it(twin_run):
    fac, log = twin_run
    contact = hub_contact_topics(log, fac)
    wheels = [(i, s) for i in range(1, 5) for s in ("left", "right")]
    assert {hub_topic(i, s) for i, s in wheels} <= set(contact)
    for i, s in wheels:
        top, hub, truth = contact[hub_topic(i, s)], log.topic(hub_topic(i, s)), log.topic(truth_contact_topic(i, s))
        assert np.sqrt(np.mean((hub["fz_N"] - truth["fz_N"]) ** 2)) > 2000.0     # what is missing uncorrected
        np.testing.assert_allclose(top["fz_N"], truth["fz_N"], rtol=0, atol=1e-9)


def test_the_centripetal_term_takes_the_lateral_bias_out(twin_run):
    fac, log = twin_run
    keep = slice(500, None)
    for i, side in ((1, "left"), (2, "right")):
        fy = hub_contact_topics(log, fac)[hub_topic(i, side)]["fy_N"][keep]
        truth = log.topic(truth_contact_topic(i, side))["fy_N"][keep]
        raw = log.topic(hub_topic(i, side))["fy_N"][keep]
        assert abs(np.mean(raw - truth)) > 600.0
        assert abs(np.mean(fy - truth)) < 5.0


def test_closed_form_by_hand():
    fac = load_facility()
    t = np.array([0, 1_000_000], dtype=np.int64)
    hub = Topic("/trolley/1/hub/right", t, {"fz_N": np.array([50e3, 51e3]), "fy_N": np.zeros(2),
                                             "az_mps2": np.array([0.0, 2.0])})
    shaft = Topic(SHAFT_STATE, t, {"speed_radps": np.array([0.5, 0.5])})
    out = contact_from_hub(hub, fac, "right", shaft)
    m = fac.wheel_mass_kg
    np.testing.assert_allclose(out["fz_N"], [50e3 + m * G_MPS2, 51e3 + m * (G_MPS2 + 2.0)], rtol=1e-15)
    np.testing.assert_allclose(out["fy_N"], m * 0.25 * fac.geometry.outer_path_radius_m, rtol=1e-15)
    no_acc = contact_from_hub(Topic(hub.name, t, {"fz_N": hub["fz_N"]}), fac, "right")
    np.testing.assert_allclose(no_acc["fz_N"], hub["fz_N"] + m * G_MPS2, rtol=1e-15)
