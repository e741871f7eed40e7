"""The vertical model of each trolley (aptlab.twin.surrogate) against the full twin."""

import math

import numpy as np
import pytest

from aptlab import road
from aptlab.facility import load_facility
from aptlab.runlog import SHAFT_STATE, SIDES, suspension_topic
from aptlab.twin.surrogate import LapRuns, VerticalModel

PARAMS = ("damper_scale", "spring_scale", "tyre_stiffness_scale")
SPEED = 20 / 3.6
SETTLE_S = 8.0


@pytest.fixture(scope="module")
def twin_laps():
    """The twin's strokes over its last lap, nominal and with each factor x0.8 on every trolley."""
    from aptlab.twin import Schedule, Twin, TrolleyVariation, TwinOptions

    fac = load_facility()
    g = fac.geometry
    profiles = {"left": road.iso8608("C", path_length_m=2 * math.pi * g.inner_path_radius_m, seed=3),
                "right": road.iso8608("C", path_length_m=2 * math.pi * g.outer_path_radius_m, seed=7)}
    lap_s = 2 * math.pi * g.track_radius_m / SPEED
    keep = slice(int(round(SETTLE_S / 1e-3)), int(round((SETTLE_S + lap_s) / 1e-3)))
    runs = {}
    for name in (None, *PARAMS):
        var = [TrolleyVariation(i, **({name: 0.8} if name else {})) for i in (1, 2)]
        with Twin(fac, profiles, TwinOptions(start_at_speed=True), var) as twin:
            log = twin.run(SETTLE_S + lap_s, Schedule.constant(SPEED, math.radians(1.0)))
        runs[name] = log
    angle = runs[None].topic(SHAFT_STATE)["angle_rad"][keep]
    strokes = {name: np.array([[log.topic(suspension_topic(i, s))["stroke_m"][keep] for s in SIDES]
                               for i in (1, 2)]) for name, log in runs.items()}
    return fac, profiles, angle, strokes


def _model_laps(fac, profiles, angle, factors):
    g = fac.geometry
    model = VerticalModel.of_facility(fac)
    radius = {"left": g.inner_path_radius_m, "right": g.outer_path_radius_m}
    out = []
    for i in (1, 2):
        r = np.array([profiles[s]((angle + 2 * math.pi * (i - 1) / g.n_trolleys) * radius[s]) for s in SIDES])
        out.append(model.lap_response(i, factors, r, 1e-3)[0])
    return np.array(out)


def _centred(x):
    return x - x.mean(axis=-1, keepdims=True)


def test_the_vertical_model_follows_the_twins_strokes_and_their_sensitivities(twin_laps):
    fac, profiles, angle, strokes = twin_laps
    nominal = _model_laps(fac, profiles, angle, (1.0, 1.0, 1.0))
    y = _centred(strokes[None])
    nrmse = np.sqrt(np.mean((_centred(nominal) - y) ** 2, axis=-1)) / y.std(axis=-1)
    assert nrmse.max() < 0.05, nrmse                     # 0.029-0.033
    for j, name in enumerate(PARAMS):
        f = [1.0, 1.0, 1.0]
        f[j] = 0.8
        twin = _centred(strokes[name] - strokes[None])
        model = _centred(_model_laps(fac, profiles, angle, tuple(f)) - nominal)
        corr = (twin * model).sum(-1) / np.sqrt((twin**2).sum(-1) * (model**2).sum(-1))
        ratio = np.sqrt((model**2).sum(-1) / (twin**2).sum(-1))
        assert corr.min() > 0.97 and np.all(np.abs(ratio - 1) < 0.12), (name, corr, ratio)


def test_lap_runs_move_an_anchor_run_by_the_models_difference(twin_laps):
    from aptlab.runlog import RunLog, Topic

    fac, profiles, angle, _ = twin_laps
    n = angle.size
    t = np.arange(2 * n, dtype=np.int64) * 1_000_000
    theta = np.concatenate([angle, angle + 2 * math.pi])            # two laps
    topics = {SHAFT_STATE: Topic(SHAFT_STATE, t, {"angle_rad": theta - theta[0]})}
    for s in SIDES:
        topics[suspension_topic(1, s)] = Topic(suspension_topic(1, s), t, {"stroke_m": np.zeros(2 * n)})
    laps = LapRuns(VerticalModel.of_facility(fac), fac, profiles, SPEED, 1e-3)
    same = laps.predict(RunLog(topics=topics), {1: (1.0, 1.0, 1.0)}, {1: (1.0, 1.0, 1.0)})
    assert np.all(same.topic(suspension_topic(1, "left"))["stroke_m"] == 0.0)
    moved = laps.predict(RunLog(topics=topics), {1: (1.0, 1.0, 1.0)}, {1: (0.5, 1.0, 1.0)}, duration_s=0.5)
    x = moved.topic(suspension_topic(1, "left"))["stroke_m"]
    assert len(x) == 500 and np.abs(x).max() > 1e-4                 # a worn damper moves the strokes
