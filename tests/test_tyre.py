"""Fiala tyre: hand-computed points of Chrono's FialaPatchForces, properties, edge cases.

The hand points use one tyre of the reference facility: C_alpha = 450 kN/rad,
C_s = 800 kN, mu_max = 0.8, mu_min = 0.7, W = 0.385 m, at Fz = 60 kN. Each value is
worked out in the comment next to it from the equations in ``fiala_forces``' Notes
(Chrono ChFialaTire.cpp, FialaPatchForces). They are exact decimal arithmetic, so the
tolerance is float round-off (rel 1e-12), not a modelling tolerance.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aptlab.errors import ConfigError, InputError
from aptlab.facility import load_facility
from aptlab.tyre import (TRUCK_CORNERING_STIFFNESS_RATIO_2X, FialaParams,
                         cornering_stiffness_N_per_rad, fiala_forces, fiala_forces_scalar,
                         normal_force_N, relax, rolling_resistance_coefficient, sine_step,
                         slip_quantities, step_params, step_tyres, transient_slip)

FZ = 60e3
EXACT = dict(rel=1e-12, abs=1e-9)


@pytest.fixture(scope="module")
def p():
    return FialaParams.from_facility(load_facility())


def test_from_facility_halves_the_axle(p):
    assert p.cornering_stiffness_N_per_rad == 450e3
    assert p.longitudinal_stiffness_N == 800e3
    assert (p.mu_max, p.mu_min, p.width_m, p.unloaded_radius_m) == (0.8, 0.7, 0.385, 0.535)
    assert p.nominal_load_N == pytest.approx(60e3)
    assert p.relaxation_length_m == 0.5
    assert (p.rolling_resistance_f0, p.rolling_resistance_K_s2_per_m2) == (0.006, 2.98e-6)


# --- pure longitudinal slip ------------------------------------------------------------

def test_pure_longitudinal_elastic(p):
    # kappa = 0.01: SsA = 0.01, U = 0.8 - 0.1*0.01 = 0.799,
    # S_cr = 0.799*60e3/(2*800e3) = 0.0299625 > 0.01 -> Fx = C_s kappa = 8000 N
    f = fiala_forces(p, FZ, 0.01, 0.0)
    assert float(f.mu) == pytest.approx(0.799, **EXACT)
    assert float(f.critical_slip_ratio) == pytest.approx(0.0299625, **EXACT)
    assert float(f.fx_N) == pytest.approx(8000.0, **EXACT)
    assert float(f.fy_N) == 0.0 and float(f.mz_Nm) == 0.0 and not bool(f.lifted)


def test_pure_longitudinal_beyond_critical(p):
    # kappa = 0.05: U = 0.795, U Fz = 47700, S_cr = 0.0298125 < 0.05 (sliding):
    # Fx = 47700 - 47700^2/(4*0.05*800e3) = 47700 - 14220.5625 = 33479.4375 N
    assert float(fiala_forces(p, FZ, 0.05, 0.0).fx_N) == pytest.approx(33479.4375, **EXACT)
    # braking, kappa = -0.2: U = 0.78, U Fz = 46800,
    # Fx = -(46800 - 46800^2/(4*0.2*800e3)) = -(46800 - 3422.25) = -43377.75 N
    assert float(fiala_forces(p, FZ, -0.2, 0.0).fx_N) == pytest.approx(-43377.75, **EXACT)
    # locked wheel, kappa = -1: SsA = 1, U = mu_min = 0.7, U Fz = 42000,
    # Fx = -(42000 - 42000^2/(4*800e3)) = -(42000 - 551.25) = -41448.75 N
    assert float(fiala_forces(p, FZ, -1.0, 0.0).fx_N) == pytest.approx(-41448.75, **EXACT)


def test_longitudinal_continuous_at_critical_slip(p):
    # at |kappa| = S_cr both branches give U Fz / 2 (with U evaluated at that kappa)
    k = 0.029  # just below S_cr = 0.0299...
    s = np.array([k, 0.02995, 0.0299625 - 1e-12, 0.0299625 + 1e-12, 0.0301])
    fx = fiala_forces(p, FZ, s, 0.0).fx_N
    assert np.all(np.diff(fx) > 0)           # still rising through the critical slip
    assert abs(fx[3] - fx[2]) < 1e-3         # no jump


# --- pure side slip -------------------------------------------------------------------

def test_pure_side_slip_elastic(p):
    # tan(alpha) = 0.05: SsA = 0.05, U = 0.795, U Fz = 47700,
    # tan(alpha_cr) = 3*47700/450e3 = 0.318, H = 1 - 0.05/0.318 = 0.8427672955974843
    # Fy = -47700 (1 - H^3) = -19147.680, Mz = 47700*0.385*(1-H)*H^3 = 1728.403
    a = math.atan(0.05)
    h = 1.0 - 0.05 / 0.318
    f = fiala_forces(p, FZ, 0.0, a)
    assert h == pytest.approx(0.8427672955974843, rel=1e-15)
    assert float(f.fy_N) == pytest.approx(-47700.0 * (1.0 - h**3), **EXACT)
    assert float(f.fy_N) == pytest.approx(-19147.680, abs=1e-3)
    assert float(f.mz_Nm) == pytest.approx(47700.0 * 0.385 * (1.0 - h) * h**3, **EXACT)
    assert float(f.mz_Nm) == pytest.approx(1728.403, abs=1e-3)
    assert float(f.critical_slip_angle_rad) == pytest.approx(math.atan(0.318), **EXACT)
    assert float(f.fx_N) == 0.0


def test_pure_side_slip_beyond_critical(p):
    # tan(alpha) = 0.5: U = 0.75, U Fz = 45000, tan(alpha_cr) = 3*45000/450e3 = 0.3 < 0.5
    # -> full sliding: Fy = -45000 N, Mz = 0
    f = fiala_forces(p, FZ, 0.0, math.atan(0.5))
    assert float(f.fy_N) == pytest.approx(-45000.0, **EXACT)
    assert float(f.mz_Nm) == 0.0
    # negative angle: mirror image
    f = fiala_forces(p, FZ, 0.0, -math.atan(0.5))
    assert float(f.fy_N) == pytest.approx(45000.0, **EXACT)


def test_linear_range_and_trail(p):
    # d Fy/d alpha = -C_alpha at alpha = 0; the relative deviation is about
    # x = C_alpha tan(alpha)/(3 U Fz) = 3.1e-4 at alpha = 1e-4 rad (1 - H^3 = 3x - 3x^2 + x^3)
    for fz in (20e3, 60e3, 100e3):
        a = 1e-4
        f = fiala_forces(p, fz, 0.0, a)
        x = 450e3 * math.tan(a) / (3 * 0.8 * fz)
        assert float(f.fy_N) == pytest.approx(-450e3 * a, rel=2 * x)
        # pneumatic trail -> W/3 at small slip (ADAMS/Chrono use the width)
        assert float(-f.mz_Nm / f.fy_N) == pytest.approx(0.385 / 3, rel=3 * x)
    # fy = -C_alpha * alpha is the tangent: at 1 deg, x = 0.05467, U = 0.79825 and
    # 1 - H^3 = 3x - 3x^2 + x^3 = 0.15521, so fy = -7434 N, 5.4 % below -7854 N
    f = fiala_forces(p, FZ, 0.0, math.radians(1.0))
    assert float(f.fy_N) == pytest.approx(-7433.7, abs=0.5)
    assert 0.94 < float(f.fy_N) / (-450e3 * math.radians(1.0)) < 0.95


def test_longitudinal_linear_range(p):
    assert float(fiala_forces(p, FZ, 1e-6, 0.0).fx_N) == pytest.approx(0.8, **EXACT)
    assert float(fiala_forces(p, FZ, -1e-6, 0.0).fx_N) == pytest.approx(-0.8, **EXACT)


# --- combined slip --------------------------------------------------------------------

def test_combined_slip(p):
    # kappa = 0.03, tan(alpha) = 0.04: SsA = 0.05, U = 0.795, U Fz = 47700
    # S_cr = 0.0298125 < 0.03 -> sliding: Fx = 47700 - 47700^2/(4*0.03*800e3) = 23999.0625
    # tan(alpha_cr) = 0.318 -> elastic: H = 1 - 0.04/0.318, Fy = -47700 (1 - H^3)
    f = fiala_forces(p, FZ, 0.03, math.atan(0.04))
    h = 1.0 - 0.04 / 0.318
    assert float(f.mu) == pytest.approx(0.795, **EXACT)
    assert float(f.fx_N) == pytest.approx(23999.0625, **EXACT)
    assert float(f.fy_N) == pytest.approx(-47700.0 * (1 - h**3), **EXACT)
    assert float(f.mz_Nm) == pytest.approx(47700.0 * 0.385 * (1 - h) * h**3, **EXACT)


def test_combined_slip_saturated_friction(p):
    # kappa = 0.8, tan(alpha) = 0.6: SsA = min(1, 1.0) = 1 -> U = mu_min = 0.7, U Fz = 42000
    # Fx = 42000 - 42000^2/(4*0.8*800e3) = 42000 - 689.0625 = 41310.9375
    # tan(alpha_cr) = 3*42000/450e3 = 0.28 < 0.6 -> Fy = -42000 (Chrono's weak coupling:
    # the resultant exceeds U Fz)
    f = fiala_forces(p, FZ, 0.8, math.atan(0.6))
    assert float(f.fx_N) == pytest.approx(41310.9375, **EXACT)
    assert float(f.fy_N) == pytest.approx(-42000.0, **EXACT)
    assert math.hypot(float(f.fx_N), float(f.fy_N)) > 0.7 * FZ


def test_friction_falls_linearly_with_combined_slip(p):
    k = np.linspace(0.0, 1.5, 16)
    mu = fiala_forces(p, FZ, k, 0.0).mu
    np.testing.assert_allclose(mu, 0.8 - 0.1 * np.minimum(k, 1.0), rtol=1e-14)


# --- lift-off, rolling resistance -----------------------------------------------------

def test_lift_off(p):
    fz = np.array([-1000.0, 0.0, 1e-9, 60e3])
    f = fiala_forces(p, fz, 0.2, 0.1, speed_mps=10.0)
    np.testing.assert_array_equal(f.lifted, [True, True, False, False])
    for arr in (f.fx_N, f.fy_N, f.mz_Nm, f.my_Nm, f.mu):
        assert arr[0] == 0.0 and arr[1] == 0.0
    assert f.fx_N[3] > 0 and f.fy_N[3] < 0 and f.my_Nm[3] < 0
    # a barely touching tyre gives barely any force
    assert abs(f.fx_N[2]) < 1e-8 and abs(f.fy_N[2]) < 1e-8


def test_rolling_resistance_moment(p):
    # V = 10 m/s: f = 0.006 + 2.98e-6*100 = 0.006298; My = -f r Fz = -0.006298*0.535*60e3
    f = fiala_forces(p, FZ, 0.0, 0.0, speed_mps=10.0)
    assert float(f.my_Nm) == pytest.approx(-202.1658, **EXACT)
    # free-rolling balance fx = my / r: a drag of f Fz = 377.88 N (paper eq 4)
    assert float(f.my_Nm) / 0.535 == pytest.approx(-0.006298 * FZ, **EXACT)
    # reversing flips it; lever override; no speed -> no moment
    assert float(fiala_forces(p, FZ, 0.0, 0.0, speed_mps=-10.0).my_Nm) == pytest.approx(202.1658)
    assert float(fiala_forces(p, FZ, 0.0, 0.0, speed_mps=10.0, rolling_radius_m=0.5).my_Nm) \
        == pytest.approx(-0.006298 * 0.5 * FZ, **EXACT)
    assert float(fiala_forces(p, FZ, 0.0, 0.0).my_Nm) == 0.0
    assert rolling_resistance_coefficient(p, 13.0) == pytest.approx(0.006 + 2.98e-6 * 169)


def test_rolling_resistance_fades_in_at_low_speed(p):
    v = np.array([0.0, 0.1, 0.125, 0.3125, 0.5, 0.7])
    my = fiala_forces(p, FZ, 0.0, 0.0, speed_mps=v).my_Nm
    full = -(0.006 + 2.98e-6 * v**2) * 0.535 * FZ
    # ChFunctionSineStep: 0 below 0.125 m/s, 1/2 at the midpoint 0.3125, 1 from 0.5 m/s
    np.testing.assert_allclose(my / full, [0.0, 0.0, 0.0, 0.5, 1.0, 1.0], atol=1e-15)
    assert sine_step(0.3125 + 0.0375, 0.125, 0.0, 0.5, 1.0) == pytest.approx(
        0.6 - math.sin(2 * math.pi * 0.6) / (2 * math.pi))


# --- load-dependent cornering stiffness -----------------------------------------------

def test_load_dependent_cornering_stiffness(p):
    r = TRUCK_CORNERING_STIFFNESS_RATIO_2X
    assert r == pytest.approx(1.851161, abs=1e-6)      # 2*6.8505/7.4013 (GuessTruck80Par)
    c = cornering_stiffness_N_per_rad(p, np.array([0.0, 60e3, 120e3, 30e3, -5.0]))
    # through (0, 0), (Fz_N, C1), (2 Fz_N, r C1); at Fz_N/2: 0.5 (2 - r/2 - (1 - r/2)/2) C1
    np.testing.assert_allclose(c, [0.0, 450e3, r * 450e3,
                                   0.5 * (2 - r / 2 - (1 - r / 2) * 0.5) * 450e3, 0.0],
                               rtol=1e-14)
    assert np.all(np.diff(cornering_stiffness_N_per_rad(p, np.linspace(1, 2e6, 500))) >= 0)
    # the small-angle slope of fiala_forces follows it
    for fz in (30e3, 120e3):
        a = 1e-5
        fy = fiala_forces(p, fz, 0.0, a, load_dependent=True).fy_N
        assert float(fy) == pytest.approx(-cornering_stiffness_N_per_rad(p, fz) * a, rel=1e-3)
    # constant law by default, as ADAMS/Chrono
    assert float(fiala_forces(p, 120e3, 0.0, 1e-5).fy_N) == pytest.approx(-4.5, rel=1e-3)


# --- properties -----------------------------------------------------------------------

finite_fz = st.floats(-1e4, 2e5)
finite_k = st.floats(-3.0, 3.0)
finite_a = st.floats(-1.5, 1.5)


@settings(max_examples=150, deadline=None)
@given(finite_fz, finite_k, finite_a, st.booleans())
def test_odd_even_symmetries(fz, k, a, ld):
    p = FialaParams(0.535, 0.385, 450e3, 800e3, 0.8, 0.7)
    f = fiala_forces(p, fz, k, a, load_dependent=ld)
    g = fiala_forces(p, fz, -k, -a, load_dependent=ld)
    h = fiala_forces(p, fz, k, -a, load_dependent=ld)
    assert float(g.fx_N) == -float(f.fx_N) and float(g.fy_N) == -float(f.fy_N)
    assert float(g.mz_Nm) == -float(f.mz_Nm)
    assert float(h.fx_N) == float(f.fx_N) and float(h.fy_N) == -float(f.fy_N)
    assert float(h.mz_Nm) == -float(f.mz_Nm)


@settings(max_examples=150, deadline=None)
@given(finite_fz, finite_k, finite_a, st.booleans())
def test_forces_oppose_slip_and_respect_friction(fz, k, a, ld):
    p = FialaParams(0.535, 0.385, 450e3, 800e3, 0.8, 0.7)
    f = fiala_forces(p, fz, k, a, load_dependent=ld)
    fx, fy, mz, mu = float(f.fx_N), float(f.fy_N), float(f.mz_Nm), float(f.mu)
    assert fx * k >= 0.0                   # driving slip drives
    assert fy * a <= 0.0                   # patch sliding left -> force to the right
    assert mz * a >= 0.0                   # aligning
    load = max(fz, 0.0)
    assert abs(fx) <= mu * load * (1 + 1e-12) and abs(fy) <= mu * load * (1 + 1e-12)
    assert 0.7 * (load > 0) <= mu <= 0.8


@settings(max_examples=200, deadline=None)
@given(finite_fz, finite_k, finite_a, st.floats(-20, 20), st.booleans())
def test_scalar_path_equals_vectorized(fz, k, a, v, ld):
    p = FialaParams(0.535, 0.385, 450e3, 800e3, 0.8, 0.7, 0.006, 2.98e-6)
    f = fiala_forces(p, fz, k, a, speed_mps=v, load_dependent=ld)
    fx, fy, mz, my, lifted = fiala_forces_scalar(p, fz, k, a, v, ld)
    assert lifted == bool(f.lifted)
    for s, arr in ((fx, f.fx_N), (fy, f.fy_N), (mz, f.mz_Nm), (my, f.my_Nm)):
        assert s == pytest.approx(float(arr), rel=1e-12, abs=1e-9)


@pytest.mark.parametrize("steady", [False, True])
def test_compiled_step_is_the_scalar_functions(steady):
    """step_tyres (numba) = normal_force_N + transient_slip + fiala_forces_scalar, per wheel,
    lifted wheels and v_x = 0 included."""
    import dataclasses
    rng = np.random.default_rng(7)
    nw, dt = 64, 1e-3
    p = dataclasses.replace(FialaParams.from_facility(load_facility()), relaxation_length_m=0.4)
    r0 = p.unloaded_radius_m
    k_z = p.radial_stiffness_N_per_m * rng.uniform(0.7, 1.3, nw)
    wheel = np.array([r0 - rng.uniform(-0.01, 0.08, nw),        # gap: some wheels lifted
                      rng.normal(0.0, 0.1, nw),                # closing rate
                      np.where(rng.random(nw) < 0.1, 0.0, rng.uniform(-12.0, 12.0, nw)),
                      rng.normal(0.0, 0.3, nw),
                      rng.uniform(-30.0, 30.0, nw)])
    slip0 = rng.normal(0.0, 0.05, (2, nw))
    slip, out = slip0.copy(), np.zeros((7, nw))
    step_tyres(step_params(p), k_z, wheel, slip, steady, dt, out)
    gap, rate, vx, vy, spin = wheel
    depth = r0 - gap
    r_e = np.where(depth > 0.0, r0 - depth, r0)
    sigma = 0.0 if steady else p.relaxation_length_m
    kappa = transient_slip(slip0[0], spin * r_e - vx, vx, sigma, dt)
    tana = transient_slip(slip0[1], vy, vx, sigma, dt)
    assert np.allclose(slip, [kappa, tana], rtol=1e-12, atol=1e-15)
    assert np.array_equal(out[6], r_e) and np.array_equal(out[5], np.arctan(slip[1]))
    for j in range(nw):
        fz = float(normal_force_N(dataclasses.replace(p, radial_stiffness_N_per_m=k_z[j]),
                                  depth[j], rate[j]))
        assert out[0, j] == pytest.approx(fz, rel=1e-12, abs=1e-6)
        ref = fiala_forces_scalar(p, out[0, j], slip[0, j], out[5, j], vx[j], False, r_e[j])
        assert tuple(out[1:5, j]) == ref[:4]                   # the same source, compiled
    assert np.all(out[:5, depth <= 0.0] == 0.0) and np.isfinite(out).all()


def test_no_nan_on_a_grid_with_zeros(p):
    fz = np.array([-1.0, 0.0, 5e-324, 1e-300, 1e-9, 1.0, 60e3, 1e7])
    k = np.array([-1e6, -1.0, -1e-300, 0.0, 1e-300, 0.03, 1.0, 1e6])
    a = np.array([-np.pi / 2, -1.0, 0.0, 1e-300, 0.1, np.pi / 2, 3.0])
    v = np.array([-10.0, -0.2, 0.0, 0.2, 10.0])
    FZ_, K_, A_, V_ = np.meshgrid(fz, k, a, v, indexing="ij")
    for ld in (False, True):
        f = fiala_forces(p, FZ_, K_, A_, speed_mps=V_, load_dependent=ld)
        for arr in (f.fx_N, f.fy_N, f.mz_Nm, f.my_Nm, f.mu, f.critical_slip_ratio,
                    f.critical_slip_angle_rad):
            assert arr.shape == FZ_.shape and np.isfinite(arr).all()
        assert np.array_equal(f.lifted, FZ_ <= 0)
        for i in np.ndindex(2, 3, 2, 2):       # a sample of the scalar path too
            out = fiala_forces_scalar(p, FZ_[i], K_[i], A_[i], V_[i], ld)
            assert all(math.isfinite(x) for x in out[:4])
    kap, alp = slip_quantities(np.array([0.0, 0.0, 1e-300, -2.0]), np.array([0.0, 1.0, 1.0, 0.0]),
                               np.array([0.0, 10.0, 1.0, 0.0]), 0.5)
    assert np.isfinite(kap).all() and np.isfinite(alp).all()
    assert kap[0] == kap[1] == 0.0 and alp[1] == 0.0


def test_non_finite_input_is_an_error(p):
    with pytest.raises(InputError, match="slip_ratio"):
        fiala_forces(p, FZ, np.nan, 0.0)
    with pytest.raises(InputError, match="fz_N"):
        fiala_forces(p, np.inf, 0.0, 0.0)
    with pytest.raises(ConfigError, match="mu_min"):
        FialaParams(0.5, 0.3, 1e5, 1e5, 0.5, 0.6)
    with pytest.raises(ConfigError, match="width_m"):
        FialaParams(0.5, 0.0, 1e5, 1e5, 0.8, 0.7)


# --- kinematics -----------------------------------------------------------------------

def test_slip_quantities_signs():
    # driving: spins faster than it rolls -> kappa > 0 -> fx > 0
    k, a = slip_quantities(10.0, 0.0, 22.0, 0.5)
    assert float(k) == pytest.approx(0.1) and float(a) == 0.0
    # locked wheel -> -1; reversing and driving backwards -> kappa > 0 means |omega r| > |vx|
    assert float(slip_quantities(10.0, 0.0, 0.0, 0.5)[0]) == -1.0
    assert float(slip_quantities(-10.0, 0.0, -22.0, 0.5)[0]) == pytest.approx(-0.1)
    # moving left of the heading -> alpha > 0 -> fy < 0 (to the right)
    k, a = slip_quantities(10.0, 1.0, 20.0, 0.5)
    assert float(a) == pytest.approx(math.atan(0.1)) and float(k) == 0.0
    p = FialaParams(0.5, 0.385, 450e3, 800e3, 0.8, 0.7)
    assert float(fiala_forces(p, FZ, k, a).fy_N) < 0
    # reversing: alpha uses |vx|, so a leftward slide still pushes right
    assert float(slip_quantities(-10.0, 1.0, -20.0, 0.5)[1]) == pytest.approx(math.atan(0.1))
    # min_speed bounds the slip at standstill
    assert float(slip_quantities(0.0, 0.0, 1.0, 0.5, min_speed_mps=0.5)[0]) == pytest.approx(1.0)


def test_normal_force():
    p = FialaParams(0.5, 0.385, 450e3, 800e3, 0.8, 0.7, radial_stiffness_N_per_m=1.2e6,
                    radial_damping_Ns_per_m=2e3)
    fz = normal_force_N(p, np.array([0.05, 0.05, -0.01, 0.001]), np.array([0.1, 0.0, 0.0, -1.0]))
    np.testing.assert_allclose(fz, [60200.0, 60000.0, 0.0, 0.0])   # last: 1200 - 2000 < 0


# --- relaxation -----------------------------------------------------------------------

def test_relax_is_exact_for_any_step():
    # sigma y' = |v| (target - y): y(t) = target + (y0 - target) exp(-|v| t / sigma)
    y = 0.0
    for _ in range(100):
        y = relax(y, 1000.0, 2.0, 0.5, 1e-3)
    closed = 1000.0 * (1 - math.exp(-2.0 * 0.1 / 0.5))
    assert float(y) == pytest.approx(closed, rel=1e-12)
    assert float(relax(0.0, 1000.0, 2.0, 0.5, 0.1)) == pytest.approx(closed, rel=1e-12)
    assert float(relax(5.0, 1000.0, 0.0, 0.5, 0.1)) == 5.0        # no travel, no change
    assert float(relax(5.0, 1000.0, 3.0, 0.0, 0.1)) == 1000.0     # sigma = 0: no lag


def test_transient_slip_closed_form_and_standstill():
    # sigma q' + |v| q = w: q(t) = q0 e^{-|v|t/sigma} + (w/|v|)(1 - e^{-|v|t/sigma})
    sigma, v, w = 0.5, 3.0, 0.3
    q = 0.02
    for _ in range(250):
        q = transient_slip(q, w, v, sigma, 2e-3)
    e = math.exp(-v * 0.5 / sigma)
    assert float(q) == pytest.approx(0.02 * e + w / v * (1 - e), rel=1e-12)
    # standstill: q grows by w dt / sigma (no division by v)
    assert float(transient_slip(0.1, 0.3, 0.0, sigma, 0.01)) == pytest.approx(0.1 + 0.3 * 0.01 / 0.5)
    assert float(transient_slip(0.1, 0.3, 1e-15, sigma, 0.01)) == pytest.approx(0.106, rel=1e-12)
    # sigma = 0: the steady slip of slip_quantities
    assert float(transient_slip(0.7, 0.3, 3.0, 0.0, 0.01)) == pytest.approx(0.1)
    assert float(transient_slip(0.7, 0.3, 0.0, 0.0, 0.01)) == 0.0


def _free_wheel(params, transient, steps=3000):
    """A driven free-spinning wheel at 10 km/h, explicit 1 ms steps as in the twin."""
    v, inertia, r, torque, dt = 10 / 3.6, 20.0, 0.5, 1000.0, 1e-3
    omega, q, fx = v / r, 0.0, np.empty(steps)
    for i in range(steps):
        if transient:
            q = float(transient_slip(q, omega * r - v, v, params.relaxation_length_m, dt))
        else:
            q = float(slip_quantities(v, 0.0, omega, r)[0])
        fx[i] = fiala_forces_scalar(params, 60e3, q, 0.0)[0]
        omega += dt / inertia * (torque - r * fx[i])
    return fx


def test_transient_slip_cures_free_wheel_chatter():
    # spin time constant I v/(r^2 C_s) = 0.28 ms < dt/2: the instantaneous slip
    # chatters (twin.md 2.3 item 4 measured 70 kN p-p); the relaxation-length slip settles
    p = FialaParams(0.5, 0.385, 450e3, 800e3, 0.8, 0.7, relaxation_length_m=0.5)
    chatter = _free_wheel(p, transient=False)[-500:]
    settled = _free_wheel(p, transient=True)[-500:]
    assert np.ptp(chatter) > 30e3
    assert np.mean(settled) == pytest.approx(2000.0, rel=1e-3)   # torque / radius
    assert np.ptp(settled) < 20.0
