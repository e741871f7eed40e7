"""The Kalman filter and RTS smoother against filterpy, closed forms and consistency."""

import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter, rts_smoother as fp_rts
from hypothesis import given, settings
from hypothesis import strategies as st

from aptlab.fusion import kalman
from aptlab.fusion.kalman import LinearModel, kalman_filter, lti_scan, rts_smoother


def gauss_markov_model(n_wheels=3, dt=1e-3, seed=0):
    """Per wheel a slow and a fast first-order Gauss-Markov force discrepancy plus a shared
    random-walk bias; measurements: a few combinations, as fusion will use."""
    rng = np.random.default_rng(seed)
    taus = np.concatenate([rng.uniform(0.5, 3.0, n_wheels), rng.uniform(0.01, 0.05, n_wheels)])
    sig = np.concatenate([rng.uniform(1e3, 3e3, n_wheels), rng.uniform(2e3, 5e3, n_wheels)])
    n = 2 * n_wheels + 1
    F = np.eye(n)
    F[np.arange(2 * n_wheels), np.arange(2 * n_wheels)] = np.exp(-dt / taus)
    q = sig**2 * (1 - np.exp(-2 * dt / taus))
    Q = np.diag(np.concatenate([q, [1.0 * dt]]))
    T = np.hstack([np.eye(n_wheels), np.eye(n_wheels), np.zeros((n_wheels, 1))])
    H = np.vstack([T[0] + np.eye(1, n, n - 1)[0],         # wheel 0 measured with a bias
                   T.sum(axis=0),                          # the sum of all (shaft torque-like)
                   T[1] - 0.3 * T[2]])                     # a correlation (tie-rod-like)
    R = np.diag([300.0**2, 800.0**2, 500.0**2])
    return LinearModel(F, H, Q, R), T


def simulate(model, N, seed=1):
    rng = np.random.default_rng(seed)
    n, m = model.dim_x, model.dim_z
    Lq = np.linalg.cholesky(model.Q + 1e-30 * np.eye(n))
    Lr = np.linalg.cholesky(model.R)
    # the initial state is drawn from the filter's stationary prior, so that the
    # filter's statement "x0 ~ N(0, P_prior)" is true and consistency is exact
    x = np.linalg.cholesky(model.steady_state().P_prior) @ rng.standard_normal(n)
    x = np.linalg.solve(model.F, x)
    xs, zs = np.empty((N, n)), np.empty((N, m))
    for k in range(N):
        x = model.F @ x + Lq @ rng.standard_normal(n)
        xs[k] = x
        zs[k] = model.H @ x + Lr @ rng.standard_normal(m)
    return xs, zs


def filterpy_filter(model, x0, P0):
    """filterpy's KalmanFilter on ``model`` with the prior (x0, P0)."""
    kf = KalmanFilter(dim_x=model.dim_x, dim_z=model.dim_z)
    kf.F, kf.H, kf.Q, kf.R = model.F, model.H, model.Q, model.R
    kf.x, kf.P = x0.copy(), P0.copy()
    return kf


def filterpy_run(model, z, x0, P0):
    """filterpy's predict/update loop; a NaN value is left out of that step's update."""
    kf = filterpy_filter(model, x0, P0)
    xs, Ps = [], []
    for zk in z:
        have = ~np.isnan(zk)
        if have.all():
            kf.update(zk)
        elif have.any():
            kf.update(zk[have], R=model.R[np.ix_(have, have)], H=model.H[have])
        xs.append(kf.x.copy()); Ps.append(kf.P.copy())
        kf.predict()
    return np.array(xs), np.array(Ps)


def assert_close_to(actual, expected, rtol=1e-9):
    """Equal to ``rtol`` of the largest magnitude in ``expected`` (states near zero have no
    relative precision of their own)."""
    assert np.abs(actual - expected).max() <= rtol * np.abs(expected).max()


def assert_equals_filterpy(model, z, x0, P0, res, sm):
    """Filtered and smoothed means equal to filterpy's filter and RTS smoother from the same
    prior, to 1e-9; returns filterpy's filtered and smoothed covariances."""
    xs, Ps = filterpy_run(model, z, x0, P0)
    x_fp, P_fp, _, _ = fp_rts(xs, Ps, np.array([model.F] * len(z)), np.array([model.Q] * len(z)))
    assert_close_to(res.x_post, xs)
    assert_close_to(sm.x, x_fp)
    return Ps, P_fp


MODEL, T = gauss_markov_model()
TRUTH, Z = simulate(MODEL, 9000)


def test_steady_path_equals_filterpy_from_the_stationary_prior():
    res = kalman_filter(MODEL, Z, C=T)
    assert res.steady_fraction == 1.0
    P0 = res.steady.P_prior
    xs, Ps = filterpy_run(MODEL, Z[:1500], np.zeros(MODEL.dim_x), P0)
    assert_close_to(res.x_post[:1500], xs)
    np.testing.assert_allclose(res.var_post[:1500], np.einsum("ij,kjl,il->ki", T, Ps, T), rtol=1e-9)


def test_time_varying_path_equals_filterpy_with_gaps_and_a_cold_start():
    z = Z[:1500].copy()
    z[200:260] = np.nan              # a dropout of every channel
    z[700:900, 1] = np.nan           # one channel lost
    x0, P0 = np.full(MODEL.dim_x, 500.0), np.eye(MODEL.dim_x) * 1e7
    res = kalman_filter(MODEL, z, x0, P0)
    xs, Ps = filterpy_run(MODEL, z, x0, P0)
    assert_close_to(res.x_post, xs)
    np.testing.assert_allclose(res.var_post, np.einsum("kii->ki", Ps), rtol=1e-8)


def test_smoother_equals_filterpy_rts_on_a_gap_free_segment():
    z = Z[:1200]
    P0 = MODEL.steady_state().P_prior
    res = kalman_filter(MODEL, z)
    sm = rts_smoother(res)
    _, P_fp = assert_equals_filterpy(MODEL, z, np.zeros(MODEL.dim_x), P0, res, sm)
    np.testing.assert_allclose(sm.var, np.einsum("kii->ki", P_fp), rtol=1e-8)


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 6), st.integers(1, 400), st.integers(0, 10_000))
def test_lti_scan_equals_the_recursion(n, N, seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= 0.97 / max(1e-9, np.abs(np.linalg.eigvals(A)).max())
    u = rng.normal(size=(N, n))
    x0 = rng.normal(size=n)
    ref, x = np.empty((N, n)), x0
    for k in range(N):
        x = A @ x + u[k]
        ref[k] = x
    np.testing.assert_allclose(lti_scan(A, u, x0, block=int(rng.integers(1, 50))), ref,
                               rtol=1e-10, atol=1e-10)   # blocked scan
    np.testing.assert_allclose(lti_scan(A, u, x0), ref, rtol=1e-9, atol=1e-9)  # modal, usually


def test_smoother_equals_filterpy_rts_across_gaps_and_a_cold_start():
    z = Z.copy()
    z[500:540] = np.nan
    z[5000:5100, 2] = np.nan
    x0, P0 = np.full(MODEL.dim_x, 300.0), MODEL.steady_state().P_prior
    res = kalman_filter(MODEL, z, x0, P0)
    assert 0.3 < res.steady_fraction < 0.9       # both paths were used
    sm = rts_smoother(res)
    Ps, P_fp = assert_equals_filterpy(MODEL, z, x0, P0, res, sm)
    # After a gap the steady path takes over once the gain is back to 1e-10; the variance
    # of the slow random-walk bias converges far more slowly than the gain (its time
    # constant is hours), so there the stationary variances are within 1e-6, not 1e-9.
    np.testing.assert_allclose(res.var_post, np.einsum("kii->ki", Ps), rtol=1e-6)
    np.testing.assert_allclose(sm.var, np.einsum("kii->ki", P_fp), rtol=1e-6)


def test_variance_grows_through_a_dropout_and_recovers():
    z = Z[:2000].copy()
    z[1000:1100] = np.nan
    res = kalman_filter(MODEL, z, C=T)
    sigma = np.sqrt(res.var_post[:, 1])
    assert np.all(np.diff(sigma[1000:1100]) > 0)
    assert sigma[1099] > 3 * sigma[999]
    assert sigma[1999] == pytest.approx(sigma[999], rel=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.1, 100.0))
def test_an_update_never_grows_the_covariance(seed, p_scale):
    """Posterior <= prior in the Loewner order, whatever the prior and the missing values."""
    rng = np.random.default_rng(seed)
    z = Z[:30].copy()
    z[rng.random(z.shape) < 0.3] = np.nan
    P0 = MODEL.steady_state().P_prior * p_scale
    res = kalman_filter(MODEL, z, P0=P0, force_time_varying=True)
    for seg in res.segments:
        for P_prior, P_post in zip(seg.P_prior, seg.P_post):
            eig = np.linalg.eigvalsh(P_prior - P_post)
            assert eig.min() >= -1e-9 * np.abs(P_prior).max()


def test_consistency_passes_with_the_true_model_and_flags_q_ten_times_too_small():
    from aptlab.fusion.consistency import check_innovations, coverage, nees_mean
    good = check_innovations(kalman_filter(MODEL, Z))
    assert good.nis_ok, good
    bad_model = LinearModel(MODEL.F, MODEL.H, MODEL.Q / 10.0, MODEL.R)
    bad = check_innovations(kalman_filter(bad_model, Z))
    assert not bad.nis_ok and bad.nis_mean > bad.nis_band[1], bad
    res = kalman_filter(MODEL, Z, C=T)
    sm = rts_smoother(res)
    truth = TRUTH @ T.T
    assert 0.93 <= coverage(sm.y, sm.var, truth) <= 0.975
    assert 0.8 <= nees_mean(res.y_post, res.var_post, truth) <= 1.2


def oscillator_model(dt=1e-3):
    """A lightly damped 15 Hz mode (position, velocity) and a random-walk bias on the
    position sensor: the steady filter's transition then has a complex pair of modes."""
    w0, zeta = 2 * np.pi * 15.0, 0.05
    Ac = np.array([[0.0, 1.0, 0.0], [-w0**2, -2 * zeta * w0, 0.0], [0.0, 0.0, 0.0]])
    F = scipy.linalg.expm(Ac * dt)
    Q = np.diag([1e-6, 1e2 * dt, 1e-3 * dt])
    H = np.array([[1.0, 0.0, 1.0], [0.0, 1e-2, 0.0]])
    R = np.diag([1e-2**2, 0.5**2])
    return LinearModel(F, H, Q, R)


def filterpy_innovations(model, z, x0, P0):
    """filterpy's residual y and NIS y' S^-1 y at each (complete) step."""
    kf = filterpy_filter(model, x0, P0)
    ys, nis = [], []
    for zk in z:
        kf.update(zk)
        ys.append(kf.y.copy()); nis.append(float(kf.y @ kf.SI @ kf.y))
        kf.predict()
    return np.array(ys), np.array(nis)


def test_complex_modes_filter_and_smoother_equal_filterpy():
    model = oscillator_model()
    ss = model.steady_state()
    A = model.F @ (np.eye(model.dim_x) - ss.K @ model.H)
    assert np.any(np.linalg.eigvals(A).imag != 0)          # the case under test
    _, z = simulate(model, 3000, seed=3)
    res = kalman_filter(model, z)
    assert res.steady_fraction == 1.0
    sm = rts_smoother(res)
    _, P_fp = assert_equals_filterpy(model, z, np.zeros(model.dim_x), ss.P_prior, res, sm)
    np.testing.assert_allclose(sm.var, np.einsum("kii->ki", P_fp), rtol=1e-8)


def test_innovations_and_nis_equal_filterpy():
    z = Z[:1500]
    P0 = MODEL.steady_state().P_prior
    res = kalman_filter(MODEL, z)
    ys, nis = filterpy_innovations(MODEL, z, np.zeros(MODEL.dim_x), P0)
    assert_close_to(res.innovation, ys)
    np.testing.assert_allclose(res.nis, nis, rtol=1e-8)
    assert np.all(res.nis_dof == MODEL.dim_z)


def test_missing_values_leave_nan_innovations_and_zero_nis():
    z = Z[:3000].copy()
    z[500:540] = np.nan
    z[1000:1100, 2] = np.nan
    res = kalman_filter(MODEL, z)
    np.testing.assert_array_equal(np.isnan(res.innovation), np.isnan(z))
    assert np.all(res.nis[500:540] == 0) and np.all(res.nis_dof[500:540] == 0)
    assert np.all(res.nis_dof[1000:1100] == MODEL.dim_z - 1)


def test_outputs_only_smoother_equals_the_outputs_of_the_states():
    z = Z.copy()
    z[4000:4030] = np.nan
    res = kalman_filter(MODEL, z, C=T)
    full, outputs = rts_smoother(res), rts_smoother(res, keep_states=False)
    assert outputs.x is None
    np.testing.assert_allclose(outputs.y, full.x @ T.T, rtol=0, atol=1e-9 * np.abs(full.y).max())
    np.testing.assert_array_equal(outputs.var, full.var)


def test_fallback_without_the_modal_form_equals_filterpy(monkeypatch):
    """Where the eigenvectors are too badly conditioned the steady paths run as a blocked
    scan; forced here on the model of the gaps test."""
    monkeypatch.setattr(kalman, "MODAL_COND_MAX", 0.0)
    z = Z[:3000].copy()
    z[500:540] = np.nan
    x0, P0 = np.full(MODEL.dim_x, 300.0), MODEL.steady_state().P_prior
    res = kalman_filter(MODEL, z, x0, P0)
    assert 0.1 < res.steady_fraction < 0.9          # both paths were used
    sm = rts_smoother(res)
    assert_equals_filterpy(MODEL, z, x0, P0, res, sm)


def test_a_fully_steady_run_keeps_one_row_of_variances():
    res = kalman_filter(MODEL, Z, C=T)
    assert res.steady_fraction == 1.0
    np.testing.assert_array_equal(res.var_post, np.broadcast_to(res.var_post[0], res.var_post.shape))
    assert not res.var_post.flags.writeable and res.var_post.strides[0] == 0   # no (N, p) array
    assert np.all(res.nis_dof == MODEL.dim_z)
    z = Z.copy()
    z[100, 0] = np.nan                       # one gap: full, writable arrays
    res = kalman_filter(MODEL, z, C=T)
    assert res.var_post.flags.writeable and res.nis_dof[100] == MODEL.dim_z - 1


def test_chunk_boundaries_and_gaps_at_them_equal_filterpy(monkeypatch):
    """Chunks of 7 steps, so that single-row gaps fall on first, middle and last rows of
    chunks, and on the series' last row."""
    monkeypatch.setattr(kalman, "MODAL_CHUNK", 7)
    z = Z.copy()
    z[[2000, 2001, 4318, 6000, 8999], 0] = np.nan   # 4318 = 3317 + 7 * 143: a chunk's first row
    x0, P0 = np.zeros(MODEL.dim_x), MODEL.steady_state().P_prior
    res = kalman_filter(MODEL, z, x0, P0)
    assert sum(s.steady for s in res.segments) >= 3
    sm = rts_smoother(res)
    assert_equals_filterpy(MODEL, z, x0, P0, res, sm)
    np.testing.assert_array_equal(np.isnan(res.innovation), np.isnan(z))


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([0.5, 0.9, 0.999]))
def test_decaying_variance_equals_the_propagated_covariance(seed, radius):
    """The smoothed variance's decay from a segment end, out[J-j] = base + diag(C G^j D G^jT C^T),
    against the step-by-step propagation, to its atol; rows past the decay are base."""
    rng = np.random.default_rng(seed)
    n, p, J = 5, 3, 300
    G = rng.normal(size=(n, n))
    G *= radius / np.abs(np.linalg.eigvals(G)).max()
    B = rng.normal(size=(n, n))
    D, C = B @ B.T, rng.normal(size=(p, n))
    base, atol = rng.uniform(1.0, 2.0, p), np.full(p, 1e-9)
    out = np.empty((J, p))
    kalman._decaying_variance(G, D, C, base, atol, out)
    Dj = D
    for j in range(1, J + 1):                 # each of the n (n + 1) / 2 terms dropped below atol
        Dj = G @ Dj @ G.T
        np.testing.assert_allclose(out[J - j], base + np.einsum("ij,jk,ik->i", C, Dj, C),
                                   rtol=0, atol=n * (n + 1) / 2 * 1e-9)


def test_a_stationary_solution_off_by_rounding_is_refined(monkeypatch):
    """A solver's answer 1e-7 off the Riccati solution (what rounding leaves on an
    ill-conditioned model) is refined by Newton steps to within the tolerance; one 10 %
    off, beyond what two steps can mend, is refused."""
    model, _ = gauss_markov_model()
    exact = kalman.steady_state(model).P_prior
    rng = np.random.default_rng(3)
    solve = scipy.linalg.solve_discrete_are

    def off_by(share):
        E = rng.standard_normal(exact.shape) * share
        return lambda *args: solve(*args) * (1.0 + 0.5 * (E + E.T))

    given = off_by(1e-7)
    start = given(model.F.T, model.H.T, model.Q, model.R)
    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", lambda *args: start)
    refined = kalman.steady_state(model).P_prior
    # to the Lyapunov solver's own precision on a random walk's unit eigenvalue
    assert np.abs(refined - exact).max() <= 0.1 * np.abs(start - exact).max()
    assert np.abs(refined - exact).max() <= 1e-8 * np.abs(exact).max()
    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", off_by(0.1))
    with pytest.raises(kalman.InputError, match="no stationary solution"):
        kalman.steady_state(model)


def test_the_scaled_riccati_solution_is_the_solution(monkeypatch):
    """Solved in states scaled to their spread and scaled back, the stationary covariance
    meets the Riccati equation to its tolerance and equals the direct solution to the
    two solvers' precision on this random walk (1e-8); steady_state takes it where the
    direct solver gives up."""
    model, _ = gauss_markov_model()
    exact = kalman.steady_state(model).P_prior
    scaled = kalman._scaled_riccati(model.F, model.H, model.Q, model.R)
    assert kalman._riccati_gain(model.F, model.H, model.Q, model.R, scaled)[3] <= kalman.RICCATI_RTOL
    assert np.abs(scaled - exact).max() <= 1e-8 * np.abs(exact).max()
    solve = scipy.linalg.solve_discrete_are
    calls = []

    def fails_once(*args):
        calls.append(1)
        if len(calls) == 1:
            raise np.linalg.LinAlgError("too far from generalized Schur form")
        return solve(*args)

    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", fails_once)
    assert np.abs(kalman.steady_state(model).P_prior - exact).max() <= 1e-8 * np.abs(exact).max()
    assert len(calls) == 2
