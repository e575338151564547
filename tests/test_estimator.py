"""The whole-body controller's estimator (issue 13): consistency of its covariance (NEES)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from tandemarm import load_params
from tandemarm.control import estimator as est
from tandemarm.model.rotations import euler_to_rotation
from tandemarm.sim.closed_loop import sensor_sigma


@pytest.fixture(scope="module")
def params():
    return load_params()


def _truth(n: int, ts: float, g: float, moving: bool):
    """True states (n, 18) and the exact specific force over each sample (n, 3): a hover at
    rest, or a smooth 3-D motion with attitude and heading changes (closed-form derivatives;
    the IMU's definition of `imu_block`: the earth-frame velocity change over the sample)."""
    t = np.arange(n) * ts
    x = np.zeros((n, 18))
    x[:, 13] = math.pi / 2
    if moving:
        w = 2 * math.pi * np.array([0.13, 0.11, 0.17])
        amp = np.array([0.4, 0.3, 0.2])
        x[:, 0:3] = amp * np.sin(w * t[:, None])
        ve = amp * w * np.cos(w * t[:, None])
        x[:, 3:6] = np.stack([0.1 * np.sin(1.3 * t), 0.08 * np.sin(0.9 * t + 1.0),
                              0.3 * np.sin(0.4 * t)], axis=1)
        ang_rate = np.stack([0.13 * np.cos(1.3 * t), 0.072 * np.cos(0.9 * t + 1.0),
                             0.12 * np.cos(0.4 * t)], axis=1)  # Euler-angle rates
    else:
        ve = np.zeros((n, 3))
        ang_rate = np.zeros((n, 3))
    R = np.asarray(jax.vmap(lambda a: euler_to_rotation(a[0], a[1], a[2]))(jnp.asarray(
        x[:, 3:6])))
    x[:, 6:9] = np.einsum("nji,nj->ni", R, ve)
    # body rates from the Euler rates: ω = W⁻¹ Φ̇
    from tandemarm.model.rotations import euler_rate_matrix

    W = np.asarray(jax.vmap(lambda a: euler_rate_matrix(a[0], a[1]))(jnp.asarray(x[:, 3:6])))
    x[:, 9:12] = np.linalg.solve(W, ang_rate[..., None])[..., 0]
    acc = np.zeros((n, 3))
    acc[1:] = (ve[1:] - ve[:-1]) / ts
    f = np.einsum("nji,nj->ni", R, acc - np.array([0.0, 0.0, g]))
    return x, f


def _nees_runs(params, moving: bool, n_runs: int = 200, dur: float = 20.0):
    ep = est.estimator_params(params)
    n = round(dur / ep.ts)
    x, f = _truth(n, ep.ts, ep.g, moving)
    sig = sensor_sigma(params)
    rng = np.random.default_rng(7)
    ys = x[None] + rng.standard_normal((n_runs, n, 18)) * sig
    imus = f[None] + rng.standard_normal((n_runs, n, 3)) * est.imu_sigma(params)

    def one(y, imu):
        def body(st, k):
            st, _, _ = est.step(ep, st, y[k], imu[k])
            return st, est.nees(st, jnp.asarray(x)[k])

        return jax.lax.scan(body, est.init(), jnp.arange(n))[1]

    nt, na = jax.jit(jax.vmap(one))(jnp.asarray(ys), jnp.asarray(imus))
    return np.asarray(nt), np.asarray(na), ep


@pytest.mark.heavy
@pytest.mark.parametrize("moving", [False, True], ids=["hover", "moving"])
def test_nees_is_consistent(params, moving):
    """Over 200 noise draws, the run-averaged NEES at instants 2 s apart lies inside the
    two-sided 99.9 % interval of χ²(200·n)/200 (n = 6 translation, 3 attitude): the filter's
    covariance is the error's. A filter whose noise model is off by 30 % fails it."""
    nt, na, ep = _nees_runs(params, moving)
    m = nt.shape[0]
    for vals, dof in ((nt, 6), (na, 3)):
        lo, hi = (scipy.stats.chi2.ppf(q, m * dof) / m for q in (0.0005, 0.9995))
        for t in (1.0, 3.0, 5.0, 7.0, 9.0, 11.0, 13.0, 15.0, 17.0, 19.0):
            k = round(t / ep.ts)
            avg = float(vals[:, k].mean())
            assert lo < avg < hi, (dof, t, avg, lo, hi)


def test_a_wrong_noise_model_is_caught(params):
    """The same test on a filter that assumes 30 % less accelerometer and gyro noise than
    the sensors have: its covariance is too small, and the NEES leaves the interval."""
    import dataclasses

    ep = est.estimator_params(params)
    n_runs = 200
    n = round(10.0 / ep.ts)
    x, f = _truth(n, ep.ts, ep.g, True)
    rng = np.random.default_rng(3)
    ys = x[None] + rng.standard_normal((n_runs, n, 18)) * sensor_sigma(params)
    imus = f[None] + rng.standard_normal((n_runs, n, 3)) * est.imu_sigma(params)
    bad = dataclasses.replace(ep, sigma_a=0.7 * ep.sigma_a, sigma_p=0.7 * ep.sigma_p,
                              sigma_v=0.7 * ep.sigma_v)

    def one(y, imu):
        def body(st, k):
            st, _, _ = est.step(bad, st, y[k], imu[k])
            return st, est.nees(st, jnp.asarray(x)[k])[0]

        return jax.lax.scan(body, est.init(), jnp.arange(n))[1]

    nt = np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(ys), jnp.asarray(imus)))
    hi = scipy.stats.chi2.ppf(0.9995, n_runs * 6) / n_runs
    assert nt[:, -1].mean() > hi


def test_steady_state_matches_the_riccati_solution(params):
    """The propagated covariance of a long hover converges to the discrete Riccati
    solution of the 9-state hover model (SciPy) the docs quote, and the estimate is far
    better than the fixes."""
    ep = est.estimator_params(params)
    st = est.init()
    y = jnp.zeros(18).at[13].set(math.pi / 2)
    imu = jnp.array([0.0, 0.0, -ep.g])
    step = jax.jit(lambda s: est.step(ep, s, y, imu)[0])
    for _ in range(4000):
        st = step(st)
    ref = est.steady_gains(ep)
    np.testing.assert_allclose(np.asarray(st.P), ref["P"], rtol=1e-6, atol=1e-15)
    assert ref["sigma_position"].max() < 0.2 * ep.sigma_p
    # the tilt is observed through the accelerometer and the position fixes: roll and pitch
    # better than yaw, which only the gyro and the attitude fix see
    assert ref["sigma_attitude"][0] < ref["sigma_attitude"][2]


def test_the_loops_linear_algebra_against_numpy():
    """The forms the controller's loop uses instead of ``dot`` and LAPACK (so that XLA:CPU
    compiles the loop as one function, tandemarm.xla): the estimator's products, the
    Gauss-Jordan solve with a matrix right-hand side and the adjugate inverse, against
    NumPy's on random well-conditioned matrices."""
    from tandemarm.model.multibody import inv3, solve_spd

    rng = np.random.default_rng(7)
    for _ in range(20):
        A, B = rng.normal(size=(9, 9)), rng.normal(size=(9, 6))
        np.testing.assert_allclose(est._mm(jnp.asarray(A), jnp.asarray(B)), A @ B,
                                   rtol=0, atol=1e-13)
        S = A @ A.T + 0.1 * np.eye(9)  # positive definite, as an innovation covariance is
        X = np.asarray(solve_spd(jnp.asarray(S), jnp.asarray(B)))
        np.testing.assert_allclose(X, np.linalg.solve(S, B), rtol=1e-9, atol=1e-11)
        x = np.asarray(solve_spd(jnp.asarray(S), jnp.asarray(B[:, 0])))
        np.testing.assert_array_equal(x, X[:, 0])  # a vector is the matrix's first column
        M = rng.normal(size=(3, 3)) + 3 * np.eye(3)
        np.testing.assert_allclose(inv3(jnp.asarray(M)), np.linalg.inv(M), rtol=1e-12,
                                   atol=1e-13)
