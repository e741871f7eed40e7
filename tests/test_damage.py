"""Tests of aptlab.damage: published tables, ASTM's example, closed forms, properties."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rainflow as rainflow_pkg
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aptlab import damage as dm
from aptlab.damage import fatigue
from aptlab.damage import passes as damage_passes
from aptlab.errors import InputError
from aptlab.facility import load_facility
from aptlab.runlog import SHAFT_STATE, RunLog, Topic, hub_topic
from aptlab.units import INCH, KIP, LBF

TWO_PI = 2.0 * math.pi

# --------------------------------------------------------------------------------------
# AASHTO Guide 1993, Appendix D
# --------------------------------------------------------------------------------------

# Table D.4: axle load equivalency factors, flexible pavements, single axles, pt = 2.5.
# Columns SN = 1..6. Values as printed (3 significant digits, 2 for >= 10).
TABLE_D4_SN = (1, 2, 3, 4, 5, 6)
TABLE_D4 = {
    10: (0.078, 0.102, 0.118, 0.102, 0.088, 0.080),
    18: (1.00, 1.00, 1.00, 1.00, 1.00, 1.00),
    20: (1.61, 1.57, 1.49, 1.47, 1.51, 1.55),
    30: (10.3, 9.5, 7.9, 6.8, 7.0, 7.8),
}


def _printed_tolerance(value: float) -> float:
    """Half a unit of the last printed digit of a table value."""
    if value >= 10:
        return 0.05
    if value >= 1:
        return 0.005 if value < 5 else 0.05
    return 0.0005


@pytest.mark.parametrize("load_kip", sorted(TABLE_D4))
def test_aashto_flexible_reproduces_table_d4(load_kip):
    got = [float(dm.lef_aashto_flexible(load_kip, float(sn), 2.5)) for sn in TABLE_D4_SN]
    for sn, want, value in zip(TABLE_D4_SN, TABLE_D4[load_kip], got):
        assert abs(value - want) <= _printed_tolerance(want), (load_kip, sn, value, want)


def test_aashto_table_points():
    # Table D.4 (flexible, single, pt 2.5, SN 3, 30 kip) and D.13 (rigid, single,
    # pt 2.5, D 7 in, 30 kip).
    assert round(float(dm.lef_aashto_flexible(30.0, 3.0, 2.5)), 1) == 7.9
    assert round(float(dm.lef_aashto_rigid(30.0, 7.0, 2.5)), 1) == 7.7


@pytest.mark.parametrize("pt", [2.0, 2.5, 3.0])
@pytest.mark.parametrize("sn_or_d", [1.0, 3.0, 6.0, 10.0])
def test_aashto_18_kip_single_axle_is_one(pt, sn_or_d):
    assert float(dm.lef_aashto_flexible(18.0, sn_or_d, pt)) == pytest.approx(1.0, abs=1e-12)
    assert float(dm.lef_aashto_rigid(18.0, sn_or_d + 4.0, pt)) == pytest.approx(1.0, abs=1e-12)


def test_aashto_serviceability_terms():
    # G_t for pt = 2.5: log10(1.7 / 2.7) = -0.2009 (flexible), log10(2 / 3) = -0.1761 (rigid).
    assert dm.aashto_flexible_G(2.5) == pytest.approx(-0.2009, abs=5e-5)
    assert dm.aashto_rigid_G(2.5) == pytest.approx(-0.1761, abs=5e-5)


def test_aashto_tandem_worked_example():
    # Worked example: 76 kip tandem, flexible, SN = 4, pt = 2.5:
    # G = -0.2009, beta_18 = 0.6577, beta_76 = 3.03, LEF = 24.87 (computed there with
    # the intermediates rounded to 3-4 digits, hence the 0.5 % tolerance on the LEF).
    # (0.65775 printed as 0.6577: the source truncates, so allow one unit of the last digit)
    assert float(dm.aashto_flexible_beta(18.0, 4.0)) == pytest.approx(0.6577, abs=1e-4)
    assert float(dm.aashto_flexible_beta(76.0, 4.0, "tandem")) == pytest.approx(3.03, abs=5e-3)
    assert float(dm.lef_aashto_flexible(76.0, 4.0, 2.5, "tandem")) == pytest.approx(24.87, rel=5e-3)


def test_aashto_axle_codes_order_damage():
    # At the same group load, spreading it over more axles damages less.
    for f in (lambda ax: dm.lef_aashto_flexible(40.0, 5.0, 2.5, ax),
              lambda ax: dm.lef_aashto_rigid(40.0, 9.0, 2.5, ax)):
        assert f("single") > f("tandem") > f("triple") > 0.0


def test_aashto_bad_parameters():
    with pytest.raises(InputError, match="pt"):
        dm.lef_aashto_flexible(18.0, 5.0, 4.2)
    with pytest.raises(InputError, match="pt"):
        dm.lef_aashto_rigid(18.0, 9.0, 1.5)
    with pytest.raises(InputError, match="axle"):
        dm.lef_aashto_flexible(18.0, 5.0, 2.5, axle="quad")
    with pytest.raises(InputError, match="sn"):
        dm.lef_aashto_flexible(18.0, 0.0, 2.5)
    with pytest.raises(InputError, match="slab_thickness_m"):
        dm.LoadEquivalency(method="aashto-rigid")
    with pytest.raises(InputError, match="method"):
        dm.LoadEquivalency(method="fifth-power")


def test_power_law():
    assert float(dm.lef_power(80e3)) == 1.0
    assert float(dm.lef_power(160e3)) == 16.0
    assert float(dm.lef_power(160e3, n=2.0)) == 4.0
    assert float(dm.lef_power(-5.0)) == 0.0
    with pytest.raises(InputError):
        dm.lef_power(1.0, n=0.0)


def test_equivalency_converts_newtons_to_kip_at_the_boundary():
    eq = dm.LoadEquivalency(method="aashto-flexible", sn=3.0, pt=2.5)
    assert float(eq(np.array([30.0 * KIP]))[0]) == pytest.approx(
        float(dm.lef_aashto_flexible(30.0, 3.0, 2.5)), rel=1e-14)
    assert float(dm.LoadEquivalency(tyre_factor=1.5)(np.array([80e3]))[0]) == 1.5
    rigid = dm.LoadEquivalency(method="aashto-rigid", slab_thickness_m=7 * INCH, pt=2.5)
    assert float(rigid(np.array([30.0 * KIP]))[0]) == pytest.approx(
        float(dm.lef_aashto_rigid(30.0, 7.0, 2.5)), rel=1e-14)


# --------------------------------------------------------------------------------------
# Rainflow, ASTM E1049-85
# --------------------------------------------------------------------------------------

def _aggregate(ranges, means, counts):
    """Cycle counts keyed by (range, mean); two half cycles equal one full cycle."""
    c: Counter = Counter()
    for r, m, n in zip(ranges, means, counts):
        if r > 0:  # the rainflow package reports a zero-range half cycle for constant input
            c[(round(float(r), 9), round(float(m), 9))] += float(n)
    return {k: v for k, v in c.items() if v}


def test_rainflow_astm_example():
    cyc = dm.rainflow([-2, 1, -3, 5, -1, 3, -4, 4, -2]).cycles()
    by_range = cyc.groupby("range")["count"].sum().to_dict()
    assert by_range == {3.0: 0.5, 4.0: 1.5, 6.0: 0.5, 8.0: 1.0, 9.0: 0.5}
    assert list(rainflow_pkg.count_cycles([-2, 1, -3, 5, -1, 3, -4, 4, -2])) == sorted(
        by_range.items())


def test_rainflow_agrees_with_the_rainflow_package_on_random_histories():
    rng = np.random.default_rng(20250101)
    for _ in range(400):
        x = rng.normal(size=int(rng.integers(3, 60)))
        if rng.random() < 0.5:
            x = x.round(int(rng.integers(0, 2)))  # ties and plateaus
        ours = dm.rainflow(x).cycles()
        theirs = list(rainflow_pkg.extract_cycles(x))
        assert _aggregate(ours["range"], ours["mean"], ours["count"]) == _aggregate(
            [c[0] for c in theirs], [c[1] for c in theirs], [c[2] for c in theirs]), x


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(-20, 20), min_size=3, max_size=60), st.data())
def test_rainflow_split_in_two_adds_up(values, data):
    x = np.array(values, float)
    k = data.draw(st.integers(1, len(x) - 2))
    t = np.arange(x.size, dtype=np.int64)
    whole = dm.rainflow(x, t)
    a, b = dm.rainflow(x[:k + 1], t[:k + 1]), dm.rainflow(x[k:], t[k:])
    for joined in (a + b, b + a):
        cw, cj = whole.cycles(), joined.cycles()
        assert _aggregate(cw["range"], cw["mean"], cw["count"]) == _aggregate(
            cj["range"], cj["mean"], cj["count"])
        assert np.array_equal(joined.residue, whole.residue)


def test_miner_sum_closed_form():
    # n cycles of the reference range: D = n / N_ref; twice the range: 2^m times more.
    assert dm.miner_sum([10.0] * 7, [1.0] * 7, m=3.0, reference_range=10.0,
                        cycles_at_reference=7.0) == pytest.approx(1.0)
    assert dm.miner_sum([20.0], [0.5], m=3.0, reference_range=10.0) == pytest.approx(4.0)


# --------------------------------------------------------------------------------------
# Synthetic runs
# --------------------------------------------------------------------------------------

def constant_run(revs=10, n_trolleys=4, load_axle_N=120e3, samples_per_rev=3000):
    n = revs * samples_per_rev + 1
    t = np.arange(n, dtype=np.int64) * 2_000_000            # 500 Hz
    theta = np.linspace(0.0, revs * TWO_PI, n)
    fz = np.full((n_trolleys, 2, n), 0.5 * load_axle_N)
    return t, theta, fz


@pytest.mark.parametrize("method,kw,load", [
    ("power", {}, 80e3),
    ("power", {"n": 4.0}, 120e3),
    ("aashto-flexible", {"sn": 3.0, "pt": 2.5}, 30 * KIP),
    ("aashto-rigid", {"slab_thickness_m": 7.0 * INCH, "pt": 2.5}, 30 * KIP),
])
def test_constant_load_gives_passes_times_lef(method, kw, load):
    t, theta, fz = constant_run(load_axle_N=load)
    eq = dm.LoadEquivalency(method=method, **kw)
    res = dm.damage_from_arrays(t, theta, fz, n_stations=360, static_axle_load_N=load,
                                equivalency=eq, with_rainflow=False)
    assert res.report.passes == 10 * 360 * 4
    tab = res.station_table()
    assert (tab.passes == 40).all()
    lef = float(eq(np.array([load]))[0])
    for path in ("inner", "outer", "axle"):
        sub = tab[tab.path == path]
        np.testing.assert_allclose(sub.esal_dynamic, 40 * lef, rtol=1e-13)
        np.testing.assert_allclose(sub.esal_ratio, 1.0, rtol=1e-13)
        assert np.all(np.abs(sub.dlc) < 1e-12)
    tot = res.totals().set_index("path")
    assert tot.loc["axle", "esal_dynamic"] == pytest.approx(14400 * lef, rel=1e-13)
    if load == 80e3:  # LEF = 1 exactly: the sum is exact
        assert tot.loc["inner", "esal_dynamic"] == 14400.0


def test_per_station_headlines_are_the_station_tables_mean_and_max():
    """A constant load that is heavier over stations 100-109: the headline says how much one
    station received (mean, max and where), while the totals add all 360 up."""
    t, theta, fz = constant_run(load_axle_N=80e3)
    station = (np.mod(theta, 2 * np.pi) / (2 * np.pi) * 360).astype(int)
    fz = fz * np.where((station >= 100) & (station < 110), 1.5, 1.0)[None, None, :]
    res = dm.damage_from_arrays(t, theta, fz, n_stations=360, static_axle_load_N=80e3, with_rainflow=False)
    head = res.station_headlines().set_index("path")
    tab = res.station_table()
    for path in ("inner", "outer", "axle"):
        sub = tab[tab.path == path]
        assert head.loc[path, "passes_mean"] == pytest.approx(sub.passes.mean())
        assert head.loc[path, "esal_dynamic_mean"] == pytest.approx(sub.esal_dynamic.mean(), rel=1e-12)
        assert head.loc[path, "esal_dynamic_max"] == pytest.approx(sub.esal_dynamic.max(), rel=1e-12)
        worst = sub.loc[sub.esal_dynamic.idxmax()]
        assert head.loc[path, "esal_dynamic_max_station"] == worst.station
        assert worst.esal_dynamic > 1.9 * sub.esal_dynamic.min()    # one trolley in four 1.5x heavier: (3 + 1.5^4) / 4
    assert head.loc["axle", "esal_dynamic_mean"] * 360 == pytest.approx(
        res.totals().set_index("path").loc["axle", "esal_dynamic"], rel=1e-12)
    assert res.summary()["per_station"][2]["path"] == "axle"


def test_load_interpolated_at_the_station_angle_not_the_nearest_sample():
    # Irregular speed and load linear in the wheel angle: the interpolated load at each
    # pass is the load at the station's angle.
    rng = np.random.default_rng(3)
    n = 4000
    t = np.cumsum(rng.integers(1_000_000, 3_000_000, n)).astype(np.int64)
    theta = np.cumsum(rng.uniform(0.002, 0.02, n))
    a, b = 50e3, 300.0
    fz = np.stack([np.stack([a + b * (theta + k * TWO_PI / 4)] * 2) for k in range(4)])
    passes, report = dm.find_passes(t, theta, fz, n_stations=360)
    crossing_angle = (passes["crossing"] + 0.5) * TWO_PI / 360
    np.testing.assert_allclose(passes["fz_N"][:, 0], a + b * crossing_angle, rtol=1e-12)
    # pass times lie between the bracketing samples and trolleys are 90 stations apart
    assert np.all(np.diff(passes["t_ns"][passes["trolley"] == 1]) > 0)
    assert set(np.unique(passes["trolley"])) == {1, 2, 3, 4}


def _on_grid_run(loads, n_stations=360):
    """One trolley whose samples fall on station centres: pass loads = the samples."""
    n = loads.shape[-1]
    t = np.arange(n, dtype=np.int64) * 1_000_000
    theta = (np.arange(n) + 0.5) * TWO_PI / n_stations
    return t, theta


@pytest.mark.parametrize("c", [0.1, 0.2])
def test_gaussian_dlc_gives_power_law_ratio(c):
    rng = np.random.default_rng(42)
    n = 200_001
    w = 80e3
    fz = (0.5 * w * (1.0 + c * rng.standard_normal((1, 2, n))))
    t, theta = _on_grid_run(fz)
    res = dm.damage_from_arrays(t, theta, fz, static_axle_load_N=w, with_rainflow=False)
    tot = res.totals().set_index("path")
    expected = 1.0 + 6.0 * c**2 + 3.0 * c**4      # E[(1 + cZ)^4], Z standard normal
    # sampling error of the mean of (1 + cZ)^4 over 2e5 passes: about 4c / sqrt(n)
    tol = 5 * 4 * c * (1 + 3 * c) / math.sqrt(n)
    for path in ("inner", "outer"):
        assert tot.loc[path, "esal_ratio"] == pytest.approx(expected, abs=tol)
        assert tot.loc[path, "dlc"] == pytest.approx(c, rel=0.01)


def test_reversals_stops_creep_gaps_and_exclusions_are_not_passes():
    dt = 1_000_000  # 1 kHz
    seg = []
    # forward 1 rev at 1 rad/s, stop 2 s, creep 1/4 rev at 0.01 rad/s, back 1/4 rev,
    # forward 1 rev.
    seg.append(np.linspace(0, TWO_PI, 6284)[1:])
    seg.append(np.full(2000, TWO_PI))
    n_creep = int(0.25 * TWO_PI / 0.01 * 1000)
    seg.append(TWO_PI + np.linspace(0, 0.25 * TWO_PI, n_creep)[1:])
    seg.append(1.25 * TWO_PI - np.linspace(0, 0.25 * TWO_PI, 1572)[1:])
    seg.append(TWO_PI + np.linspace(0, TWO_PI, 6284)[1:])
    theta = np.concatenate([[0.0]] + seg)
    t = np.arange(theta.size, dtype=np.int64) * dt
    # a 1 s gap in the record during the last revolution: the rig went on turning
    keep = np.ones(theta.size, bool)
    keep[-3000:-2001] = False
    theta, t = theta[keep], t[keep]
    n = theta.size
    fz = np.full((1, 2, n), 40e3)
    excl_start = int(t[1000])          # 0.001..0.5 s into the first revolution
    excl_end = int(t[1500])
    passes, rep = dm.find_passes(t, theta, fz, n_stations=360,
                                 exclude=[(excl_start, excl_end)],
                                 settings=dm.PassSettings(min_speed_radps=0.05))
    assert rep.reverse_crossings == 90
    assert rep.creep_crossings == 90
    assert rep.gap_crossings == pytest.approx(1.0 * 360 / TWO_PI, abs=1)
    assert rep.excluded_crossings == pytest.approx(0.5 * 360 / TWO_PI * 1.0, abs=1)
    total_forward = 360 + 90 + 360           # first rev, creep quarter, last rev
    assert (rep.passes + rep.creep_crossings + rep.gap_crossings + rep.excluded_crossings
            == total_forward)
    assert rep.stopped_ns == pytest.approx(2000 * dt, rel=1e-3)
    assert rep.gap_ns == 1000 * dt
    assert rep.reversals == 1 and rep.stops == 1
    assert passes["t_ns"].size == rep.passes
    assert not np.any(_in(passes["t_ns"], excl_start, excl_end))


def _in(t, a, b):
    return (t >= a) & (t < b)


def test_missing_loads_are_reported_not_counted():
    t, theta, fz = constant_run(revs=1, n_trolleys=1)
    fz[0, 1, 100:200] = np.nan
    passes, rep = dm.find_passes(t, theta, fz)
    assert rep.missing_load_crossings > 0
    assert rep.passes + rep.missing_load_crossings == 360
    assert np.all(np.isfinite(passes["fz_N"]))


def random_run(seed: int, n: int = 3000, n_trolleys: int = 4):
    """Irregular forward motion with reversals, stops and creeping; Gaussian loads."""
    rng = np.random.default_rng(seed)
    speed = np.repeat(rng.choice([1.0, 0.8, 0.02, 0.0, -0.5], size=n // 100 + 1,
                                 p=[0.5, 0.2, 0.1, 0.1, 0.1]), 100)[:n - 1]
    dt = rng.integers(800_000, 1_200_000, n - 1)
    t = np.concatenate([[5_000_000_000], 5_000_000_000 + np.cumsum(dt)]).astype(np.int64)
    theta = np.concatenate([[rng.uniform(-3, 3)], np.cumsum(speed * dt * 1e-9)])
    theta[1:] += theta[0]
    fz = 60e3 * (1 + 0.15 * rng.standard_normal((n_trolleys, 2, n)))
    fy = 5e3 * rng.standard_normal((n_trolleys, 2, n))
    return t, theta, fz, fy


def _tables(res: dm.DamageResult):
    return (res.station_table(), res.totals(), res.load_spectrum_mepdg(),
            res.load_spectrum_kN("axle"), res.lateral_spectrum(), res.rainflow_table(m=4.0))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), frac=st.floats(0.05, 0.95),
       with_exclusion=st.booleans())
def test_damage_of_a_run_split_in_two_is_the_sum(seed, frac, with_exclusion):
    t, theta, fz, fy = random_run(seed, n=2000)
    k = int(frac * (t.size - 1))
    exclude = [(int(t[200]), int(t[700]))] if with_exclusion else []
    eq = dm.LoadEquivalency(method="aashto-flexible", sn=4.0, pt=2.5)
    kw = dict(n_stations=72, static_axle_load_N=120e3, exclude=exclude, equivalency=eq,
              settings=dm.PassSettings(min_speed_radps=0.05))
    whole = dm.damage_from_arrays(t, theta, fz, fy, **kw)
    assert whole.n_passes > 0
    a = dm.damage_from_arrays(t[:k + 1], theta[:k + 1], fz[..., :k + 1], fy[..., :k + 1], **kw)
    b = dm.damage_from_arrays(t[k:], theta[k:], fz[..., k:], fy[..., k:], **kw)
    split_counts = {f: getattr(a.report + b.report, f) for f in dm.REPORT_COUNTS + dm.REPORT_DURATIONS}
    assert split_counts == {f: getattr(whole.report, f) for f in split_counts}
    want = _tables(whole)
    for joined in (a + b, b + a):
        for got, exp in zip(_tables(joined), want):
            assert got.equals(exp), (got, exp)
    assert sum([b, a]).totals().equals(want[1])


def test_adding_results_with_different_equivalency_is_refused():
    t, theta, fz = constant_run(revs=1, n_trolleys=1)
    a = dm.damage_from_arrays(t, theta, fz, static_axle_load_N=120e3, with_rainflow=False)
    b = a.with_equivalency(dm.LoadEquivalency(n=5.0))
    with pytest.raises(InputError, match="equivalency"):
        a + b


def test_load_spectra_bins_and_totals():
    t, theta, fz = constant_run(revs=2, n_trolleys=2, load_axle_N=27_000 * LBF)
    fz[1] = 0.5 * 26_499.0 * LBF      # trolley 2 just below the 27,000 lb category
    res = dm.damage_from_arrays(t, theta, fz, static_axle_load_N=120e3, with_rainflow=False)
    mepdg = res.load_spectrum_mepdg()
    assert list(mepdg.columns[:3]) == ["station", "3000_lb", "4000_lb"]
    assert mepdg.columns[-1] == "40000_lb" and len(mepdg.columns) == 39
    assert (mepdg["27000_lb"] == 2).all() and (mepdg["26000_lb"] == 2).all()
    assert mepdg.drop(columns="station").to_numpy().sum() == res.n_passes
    kn = res.load_spectrum_kN("axle")
    assert kn["count"].sum() == res.n_passes
    assert set(kn.bin_lo_kN) == {int(27_000 * LBF // 1e3), int(26_499 * LBF // 1e3)}
    lat = res.lateral_spectrum()   # no fy given: empty, typed
    assert lat.empty and list(lat.columns) == ["station", "path", "bin_lo_kN", "count"]


def test_sinusoid_on_the_inner_path_shows_in_the_station_esal():
    # The paper's rough road (Figs 15-17): 2.5 m wavelength on the inner (left) track,
    # flat outer track. Inner wheel load modulated in space at the inner radius.
    fac = load_facility()
    r_in = fac.geometry.inner_path_radius_m
    revs, per_rev = 4, 36_000
    n = revs * per_rev + 1
    t = np.arange(n, dtype=np.int64) * 1_000_000
    theta = np.linspace(0.0, revs * TWO_PI, n)
    w = fac.trolley.static_load_N
    fz = np.empty((4, 2, n))
    for k in range(4):
        s = r_in * np.mod(theta + k * TWO_PI / 4, TWO_PI)
        fz[k, 0] = 0.5 * w * (1 + 0.2 * np.sin(TWO_PI * s / 2.5))
        fz[k, 1] = 0.5 * w
    res = dm.damage_from_arrays(t, theta, fz, static_axle_load_N=w, with_rainflow=False)
    tab = res.station_table()
    inner = tab[tab.path == "inner"].esal_dynamic.to_numpy()
    outer = tab[tab.path == "outer"].esal_dynamic.to_numpy()
    centre = (np.arange(360) + 0.5) * TWO_PI / 360
    expected = (1 + 0.2 * np.sin(TWO_PI * r_in * centre / 2.5)) ** 4
    assert np.corrcoef(inner, expected)[0, 1] > 0.999
    assert np.ptp(outer) == pytest.approx(0.0, abs=1e-9 * outer.max())
    # every trolley passes the same station angles: the dynamic/static ratio of the
    # inner path is the mean of (1 + 0.2 sin)^4 over the station centres (about
    # 1 + 3 a^2 + 3 a^4 / 8 = 1.12 for a continuous sinusoid)
    tot = res.totals().set_index("path")
    assert tot.loc["inner", "esal_ratio"] == pytest.approx(expected.mean(), rel=1e-9)
    assert tot.loc["outer", "esal_ratio"] == pytest.approx(1.0, rel=1e-12)
    # the percentiles match numpy's
    st5 = tab[(tab.path == "inner") & (tab.station == 5)]
    loads5 = res.passes["fz_N"][res.passes["station"] == 5, 0]
    assert float(st5["load_p95_N"].iloc[0]) == pytest.approx(np.percentile(loads5, 95), rel=1e-12)


def test_damage_from_runlog_uses_the_hub_topics_present():
    fac = load_facility()
    t, theta, fz, fy = random_run(7, n=4000)
    topics = {SHAFT_STATE: Topic(SHAFT_STATE, t, {"angle_rad": theta})}
    for i in (1, 3):   # only trolleys 1 and 3 carry hub transducers
        for s, side in enumerate(("left", "right")):
            # every second sample: the loads are interpolated onto the shaft's time base
            topics[hub_topic(i, side)] = Topic(hub_topic(i, side), t[::2],
                                               {"fz_N": fz[i - 1, s, ::2], "fy_N": fy[i - 1, s, ::2]})
    log = RunLog(topics=topics, metadata={"run_id": "r1"})
    res = dm.damage_from_runlog(log, fac, source="hub")
    assert res.source == "hub" and res.runs == ("r1",)
    assert set(np.unique(res.passes["trolley"])) == {1, 3}
    assert set(res.rainflow) == {(1, "inner"), (1, "outer"), (3, "inner"), (3, "outer")}
    with pytest.raises(InputError, match="contact"):
        dm.damage_from_runlog(log, fac, source="truth")
    with pytest.raises(InputError, match="source"):
        dm.damage_from_runlog(log, fac, source="guess")


def test_rainflow_table_miner_sum():
    # Each wheel load alternates between 0 and the static wheel load: one full cycle per
    # pair of samples, range = static wheel load -> Miner's sum = cycles (m any).
    n = 201
    fz = np.zeros((1, 2, n))
    fz[..., 1::2] = 60e3
    t = np.arange(n, dtype=np.int64) * 1_000_000
    theta = np.linspace(0, 1.0, n)
    res = dm.damage_from_arrays(t, theta, fz, static_axle_load_N=120e3)
    tab = res.rainflow_table(m=5.0).set_index("path")
    assert tab.loc["inner", "miner_sum"] == pytest.approx(100.0)   # 99 full + 2 halves
    assert tab.loc["inner", "equivalent_range_N"] == pytest.approx(60e3)


def test_bad_inputs():
    t, theta, fz = constant_run(revs=1, n_trolleys=1)
    with pytest.raises(InputError, match="increasing"):
        dm.find_passes(t[::-1].copy(), theta, fz)
    with pytest.raises(InputError, match="shapes"):
        dm.find_passes(t, theta[:-1], fz)
    with pytest.raises(InputError, match="integer"):
        dm.find_passes(t.astype(float), theta, fz)
    with pytest.raises(InputError, match="end_ns"):
        dm.find_passes(t, theta, fz, exclude=[(10, 5)])


def test_chunking_does_not_change_anything(monkeypatch):
    t, theta, fz, fy = random_run(11, n=3000)
    exclude = [(int(t[100]), int(t[400]))]
    ref_passes, ref_report = dm.find_passes(t, theta, fz, fy, n_stations=90, exclude=exclude)
    monkeypatch.setattr(damage_passes, "CHUNK", 37)
    passes, report = dm.find_passes(t, theta, fz, fy, n_stations=90, exclude=exclude)
    assert report == ref_report
    for key in ref_passes:
        assert np.array_equal(passes[key], ref_passes[key])
    assert ref_report.reversals > 0 and ref_report.stops > 0 and ref_report.passes > 0


# --------------------------------------------------------------------------------------
# The simulated rough-road run and the command
# --------------------------------------------------------------------------------------

SAMPLE_RUN = Path(__file__).resolve().parents[1] / "data" / "sample_run.mcap"
needs_sample = pytest.mark.skipif(not SAMPLE_RUN.exists(), reason="data/sample_run.mcap absent")


def _sinusoid_r2(x_m: np.ndarray, y: np.ndarray, wavelength_m: float) -> float:
    """R^2 of the least-squares fit y ~ a + b sin(k x) + c cos(k x), k = 2 pi / wavelength."""
    k = TWO_PI / wavelength_m
    A = np.c_[np.ones_like(x_m), np.sin(k * x_m), np.cos(k * x_m)]
    coef = np.linalg.lstsq(A, y, rcond=None)[0]
    return 1.0 - float(np.sum((y - A @ coef) ** 2) / np.sum((y - y.mean()) ** 2))


@needs_sample
@pytest.mark.parametrize("source", ["hub", "truth"])
def test_rough_road_sample_run_shows_the_inner_sinusoid(source):
    # Scenario rough_road_10kmh (the paper's Figs 15-17): 2.5 m sinusoid on the inner
    # (left) track, flat outer track.
    from aptlab.logs import read_run

    log = read_run(SAMPLE_RUN)
    fac = log.facility or load_facility()
    res = dm.damage_from_runlog(log, fac, source=source)
    assert res.source == source
    tab = res.station_table()
    x_in = None
    r2 = {}
    for path, radius in zip(dm.PATHS, (fac.geometry.inner_path_radius_m,
                                        fac.geometry.outer_path_radius_m)):
        sub = tab[(tab.path == path) & (tab.passes > 0)]
        angle = (sub.station.to_numpy() + 0.5) * TWO_PI / fac.geometry.n_stations
        x_in = fac.geometry.inner_path_radius_m * angle   # the road is laid along the inner path
        r2[path] = _sinusoid_r2(x_in, (sub.esal_dynamic / sub.passes).to_numpy(), 2.5)
    assert r2["inner"] > 0.8 and r2["outer"] < 0.3, r2
    tot = res.totals().set_index("path")
    assert np.isfinite(tot.loc[["inner", "outer"], "esal_ratio"]).all()
    assert tot.loc["inner", "dlc"] > 2 * tot.loc["outer", "dlc"]


@needs_sample
def test_cli_damage_json_and_outputs(tmp_path, capsys):
    import json

    from aptlab.cli import main

    rc = main(["damage", str(SAMPLE_RUN), "--method", "aashto-flexible", "--sn", "3",
               "--pt", "2.5", "--json", "--out", str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["source"] == "hub" and out["equivalency"].startswith("AASHTO 1993 flexible")
    assert {r["path"] for r in out["totals"]} == {"inner", "outer", "axle"}
    for name in ("stations.parquet", "stations.csv", "totals.csv", "spectrum_mepdg_single_axle.csv",
                 "spectrum_lateral_1kN.parquet", "rainflow.csv", "esal_polar.png",
                 "esal_unrolled.png", "load_spectrum.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    import pandas as pd
    st = pd.read_parquet(tmp_path / "stations.parquet")
    assert set(st.path) == {"inner", "outer", "axle"} and len(st) == 3 * 360


@needs_sample
def test_cli_damage_text_and_bad_options(capsys):
    from aptlab.cli import main

    assert main(["damage", str(SAMPLE_RUN), "--top", "3"]) == 0
    text = capsys.readouterr().out
    assert "most damaged stations" in text and "wheel forces from 'hub'" in text
    assert main(["damage", str(SAMPLE_RUN), "--method", "aashto-rigid"]) == 0     # the pipeline file's D
    assert "D = 8 in (203.2 mm)" in capsys.readouterr().out
    assert main(["damage", str(SAMPLE_RUN), "--d-in", "7"]) == 2
    assert main(["damage", str(SAMPLE_RUN), "--source", "fused"]) == 2
    assert "no trolley" in capsys.readouterr().err


def test_vectorized_four_point_rule_equals_the_sequential_stack():
    rng = np.random.default_rng(8)
    for k in range(300):
        x = rng.normal(size=int(rng.integers(4, 2000)))
        if k % 2:
            x = x.round(1)                          # exact ties (quantized sensor data)
        pts = x[dm.reversals(x)]
        r1, m1, s1 = fatigue._four_point(pts.tolist())
        r2, m2, s2 = fatigue._four_point_vectorized(pts, min_batch=1 + k % 16)
        o1, o2 = np.lexsort((m1, r1)), np.lexsort((m2, r2))
        assert np.array_equal(np.asarray(r1)[o1], r2[o2])
        assert np.array_equal(np.asarray(m1)[o1], m2[o2])
        assert np.array_equal(s1, s2)


def test_timeline_cumulates_to_the_station_table():
    t, theta, fz, fy = random_run(3, n=3000)
    res = dm.damage_from_arrays(t, theta, fz, fy, n_stations=90, static_axle_load_N=120e3,
                                with_rainflow=False)
    snaps = np.linspace(t[0], t[-1], 7).astype(np.int64)
    tl = res.timeline(snaps)
    tab = res.station_table()
    assert tl["esal_inner"].shape == (7, 90)
    assert np.all(np.diff(tl["esal_inner"], axis=0) >= 0)
    np.testing.assert_allclose(tl["esal_outer"][-1], tab[tab.path == "outer"].esal_dynamic,
                               rtol=1e-12)
    assert tl["spectrum_counts"].sum() == res.n_passes
    early = res.passes["t_ns"] <= snaps[2]
    assert tl["esal_inner"][2].sum() == pytest.approx(res._esal_wheel()[early, 0].sum(), rel=1e-12)


def test_tables_round_trip_through_parquet_and_still_add(tmp_path):
    import json

    import pandas as pd

    t, theta, fz, fy = random_run(5, n=2500)
    kw = dict(n_stations=72, static_axle_load_N=120e3,
              equivalency=dm.LoadEquivalency(method="aashto-flexible", sn=4.0))
    k = 1200
    a = dm.damage_from_arrays(t[:k + 1], theta[:k + 1], fz[..., :k + 1], fy[..., :k + 1], **kw)
    b = dm.damage_from_arrays(t[k:], theta[k:], fz[..., k:], fy[..., k:], **kw)
    whole = dm.damage_from_arrays(t, theta, fz, fy, **kw)
    tabs = a.to_tables()
    for name in ("passes", "cycles", "residues"):
        tabs[name].to_parquet(tmp_path / f"{name}.parquet")
    (tmp_path / "meta.json").write_text(json.dumps(tabs["meta"]))
    back = dm.DamageResult.from_tables(
        {name: pd.read_parquet(tmp_path / f"{name}.parquet") for name in ("passes", "cycles", "residues")}
        | {"meta": json.loads((tmp_path / "meta.json").read_text())})
    for got, want in zip(_tables(back + b), _tables(whole)):
        assert got.equals(want)
    with pytest.raises(InputError, match="stored damage result"):
        dm.DamageResult.from_tables({"meta": {}})
