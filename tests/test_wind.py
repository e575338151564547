"""Dryden turbulence (MIL-F-8785C, low altitude) and wind composition: tandemarm.env.wind.

References are independent of the module: the spectra and scale laws are restated here from
the specification, the stationary variances and autocorrelation times come from the analytic
Dryden correlation functions, the PSD from scipy.signal.welch, Q_d from quadrature.
"""

from __future__ import annotations

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal

from tandemarm.env import wind

FT, KT = 0.3048, 1852.0 / 3600.0

# A short-correlation configuration: many independent samples per second of series.
SEV, H, V = "moderate", 1.0, 30.0  # [-], [m], [m/s]
N_LONG = 2_000_000
Z = 4.5  # tolerance in standard errors (deterministic seeds; ~1e-5 false-alarm rate each)


def spec_scales(severity: str, h_m: float) -> tuple[np.ndarray, np.ndarray]:
    """σ [m/s], L [m] of u, v, w restated from MIL-F-8785C (feet and knots inside)."""
    w20 = {"light": 15.0, "moderate": 30.0, "severe": 45.0}[severity]
    h = h_m / FT
    sw = 0.1 * w20
    su = sw / (0.177 + 0.000823 * h) ** 0.4
    lu = h / (0.177 + 0.000823 * h) ** 1.2
    return np.array([su, su, sw]) * KT, np.array([lu, lu, h]) * FT


def spec_H(s: np.ndarray, sigma: np.ndarray, L: np.ndarray, V: float) -> np.ndarray:
    """MIL-F-8785C forming filters H_u, H_v, H_w at complex s, shape s.shape + (3,)."""
    s = np.asarray(s)[..., None]
    T = L / V
    hu = sigma * np.sqrt(2 * L / (np.pi * V)) / (1 + T * s)
    hl = sigma * np.sqrt(L / (np.pi * V)) * (1 + np.sqrt(3) * T * s) / (1 + T * s) ** 2
    return np.where(np.arange(3) == 0, hu, hl)


def tau_c(L: np.ndarray, V: float) -> np.ndarray:
    """∫₀^∞ ρ(t)² dt of the Dryden correlations ρ_u = e^{-Vt/L}, ρ_vw = (1 − Vt/2L) e^{-Vt/L}."""
    return np.array([L[0] / (2 * V), 5 * L[1] / (16 * V), 5 * L[2] / (16 * V)])


def rel_se_var(L: np.ndarray, V: float, T_total: float) -> np.ndarray:
    """Relative standard error of mean(g²): √(2/N_eff), N_eff = T_total / (2 τ_c)."""
    return np.sqrt(2.0 / (T_total / (2.0 * tau_c(L, V))))


@pytest.fixture(scope="module")
def long_series() -> dict[float, np.ndarray]:
    return {dt: wind.dryden_series(N_LONG, dt, 11 + i, SEV, H, V)
            for i, dt in enumerate((0.001, 0.01, 0.1))}


# --------------------------------------------------------------------------- spectra, scales

@pytest.mark.parametrize("severity", wind.SEVERITIES)
@pytest.mark.parametrize("h", [0.3, 2.0, 30.0, 150.0, 304.0])
def test_scales_follow_the_specification(severity, h):
    sigma, L = wind.dryden_scales(severity, h)
    s_ref, l_ref = spec_scales(severity, h)
    np.testing.assert_allclose(sigma, s_ref, rtol=1e-13)
    np.testing.assert_allclose(L, l_ref, rtol=1e-13)
    assert L[2] == pytest.approx(h)  # L_w = h


def test_severity_orders_intensities():
    for h in (1.0, 50.0):
        s = [wind.dryden_scales(sev, h)[0] for sev in ("light", "moderate", "severe")]
        assert np.all(s[0] < s[1]) and np.all(s[1] < s[2])
        np.testing.assert_allclose(s[0][2], 0.1 * 15 * KT)  # σ_w = 0.1 W20


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_realisation_and_psd_are_the_forming_filters(axis):
    sigma, L = wind.dryden_scales("severe", 20.0)
    A, B, C = wind.forming_filter(sigma[axis], L[axis], 7.0, "uvw"[axis])
    w = np.logspace(-3, 3, 61)
    H_ss = np.array([(C @ np.linalg.solve(1j * wk * np.eye(2) - A, B))[0, 0] for wk in w])
    np.testing.assert_allclose(H_ss, spec_H(1j * w, sigma, L, 7.0)[:, axis], rtol=1e-11)
    np.testing.assert_allclose(wind.dryden_psd(w, sigma, L, 7.0)[:, axis],
                               np.abs(spec_H(1j * w, sigma, L, 7.0)[:, axis]) ** 2, rtol=1e-12)
    # MIL convention: one-sided PSD per rad/s, ∫₀^∞ Φ dω = σ²
    var = scipy.integrate.quad(lambda x: wind.dryden_psd(x, sigma, L, 7.0)[axis], 0, np.inf,
                               limit=400)[0]
    assert var == pytest.approx(sigma[axis] ** 2, rel=1e-8)


# --------------------------------------------------------------------------- exact discretization

def _blocks(p: wind.DrydenParams, i: int):
    lam, phi12 = float(p.lam[i]), float(p.phi12[i])
    U = np.array([[p.q11[i], p.q12[i]], [0.0, p.q22[i]]])
    Up = np.array([[p.p11[i], p.p12[i]], [0.0, p.p22[i]]])
    return np.array([[lam, phi12], [0.0, lam]]), U @ U.T, Up @ Up.T, np.array([p.c1[i], p.c2[i]])


@pytest.mark.parametrize("dt", [1e-5, 1e-3, 0.02, 0.1, 1.0, 5.0])
def test_discretization_is_exact(dt):
    """Φ = e^{AT}; Q_d = π∫e^{Aτ}BBᵀe^{Aᵀτ}dτ (quadrature); variance σ² for every dt."""
    h, v = 1.0, 30.0  # (V/L) T from 1.9e-5 (u, 1e-5 s) to 150 (w, 5 s): both branches
    p = wind.dryden_params("light", h, dt, v)
    sigma, L = spec_scales("light", h)
    for i in range(3):
        A, B, C = wind.forming_filter(sigma[i], L[i], v, "uvw"[i])
        Phi, Q, P, c = _blocks(p, i)
        np.testing.assert_allclose(Phi, scipy.linalg.expm(A * dt), rtol=1e-12, atol=1e-300)
        Qq = scipy.integrate.quad_vec(
            lambda t, A=A, B=B: math.pi * (scipy.linalg.expm(A * t) @ B @ B.T
                                           @ scipy.linalg.expm(A * t).T), 0.0, dt,
            epsrel=1e-12, epsabs=0.0)[0]
        np.testing.assert_allclose(Q, Qq, rtol=1e-8, atol=1e-12 * np.abs(Qq).max())
        Pd = scipy.linalg.solve_discrete_lyapunov(Phi, Q)  # stationary covariance of the recursion
        np.testing.assert_allclose(Pd, P, rtol=1e-6, atol=1e-9 * np.abs(P).max())
        assert c @ P @ c == pytest.approx(sigma[i] ** 2, rel=1e-12)
        np.testing.assert_allclose(c[None, :], C, rtol=1e-14)


# --------------------------------------------------------------------------- statistics

def test_variance_matches_sigma_for_every_step(long_series):
    sigma, L = spec_scales(SEV, H)
    for dt, g in long_series.items():
        se = rel_se_var(L, V, N_LONG * dt)
        err = (g**2).mean(axis=0) / sigma**2 - 1.0
        assert np.all(np.abs(err) < Z * se), (dt, err, se)


def test_variance_does_not_depend_on_the_step(long_series):
    """dt = 0.001 vs 0.01 (independent series): relative difference within its standard error."""
    sigma, L = spec_scales(SEV, H)
    v1 = (long_series[0.001] ** 2).mean(axis=0) / sigma**2
    v2 = (long_series[0.01] ** 2).mean(axis=0) / sigma**2
    se = np.hypot(rel_se_var(L, V, N_LONG * 0.001), rel_se_var(L, V, N_LONG * 0.01))
    assert np.all(np.abs(v1 - v2) < Z * se), (v1, v2, se)
    # the unscaled-noise mistake would make the variance proportional to dt: factor 10
    assert np.all(np.abs(np.log(v1 / v2)) < 0.1 * math.log(10.0))


def _band_ratios(f, P, ref, edges):
    out = []
    for lo, hi in itertools.pairwise(edges):
        m = (f >= lo) & (f < hi)
        if m.any():
            out.append(((P[m] / ref[m]).mean(), m.sum()))
    return out


def test_welch_psd_matches_forming_filters(long_series):
    """One-sided Welch PSD [(m/s)²/Hz] vs 2π |H(j2πf)|² (one-sided per rad/s → per Hz).

    The sampled process is exact, so its PSD is |H|² folded about fs, P(f) = 2π Σ_k
    |H(j2π(f − k fs))|², compared from 4 bins above DC up to 0.95 Nyquist; |H|² alone is
    compared where the folding adds < 1 % (below ≈ fs/30 here), with a 1 % allowance.
    """
    dt = 0.01
    fs, nper = 1.0 / dt, 2**13
    sigma, L = spec_scales(SEV, H)
    f, P = scipy.signal.welch(long_series[dt], fs=fs, nperseg=nper, detrend=False, axis=0)
    n_seg = 2 * N_LONG // nper - 1  # Hann, 50 % overlap
    f, P = f[1:], P[1:]
    plain = 2 * np.pi * np.abs(spec_H(1j * 2 * np.pi * f, sigma, L, V)) ** 2
    folded = sum(2 * np.pi * np.abs(spec_H(1j * 2 * np.pi * (f - k * fs), sigma, L, V)) ** 2
                 for k in range(-1000, 1001))  # truncation < 3e-4 of the folded PSD
    edges = np.geomspace(4 * fs / nper, 0.95 * fs / 2, 13)  # log-spaced bands
    for axis in range(3):
        alias_free = np.abs(folded[:, axis] / plain[:, axis] - 1.0) < 0.01
        for ref, keep, allow in ((folded, f > 0, 0.0), (plain, alias_free, 0.01)):
            for ratio, m in _band_ratios(f[keep], P[keep, axis], ref[keep, axis], edges):
                # Welch: each bin ~ χ²/dof with dof ≈ 2 n_seg / 1.06 (Hann, 50 %); Hann makes
                # neighbouring bins correlated: ≈ m / 2 independent bins in a band of m
                se = math.sqrt(1.06 / n_seg / max(m / 2.0, 1.0))
                assert abs(ratio - 1.0) < Z * se + allow, (axis, ratio, m, se)


def test_frozen_turbulence_scaling():
    """Gusts depend on V dt / L only: twice the speed at half the step gives the same samples."""
    a = wind.dryden_series(500, 0.02, 5, "severe", 10.0, 5.0)
    b = wind.dryden_series(500, 0.01, 5, "severe", 10.0, 10.0)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- reproducibility

def test_same_seed_same_series_different_seed_differs():
    a = wind.dryden_series(5000, 0.01, 42, "light", 3.0)
    b = wind.dryden_series(5000, 0.01, 42, "light", 3.0)
    c = wind.dryden_series(5000, 0.01, 43, "light", 3.0)
    assert np.array_equal(a, b)
    assert not np.any(a == c)
    np.testing.assert_array_equal(wind.dryden_series(100, 0.01, 42, "light", 3.0), a[:100])


def test_jax_scan_reproduces_numpy_series():
    n, dt, seed = 20_000, 0.005, 7
    p = wind.dryden_params("severe", 2.5, dt, wind.convection_speed(0.0))
    z0, xi = wind.gust_noise(n, seed)

    traces = []

    @jax.jit
    def run(p, z0, xi):
        traces.append(1)  # a side effect at trace time: counts the traces (compilations)
        return jax.lax.scan(lambda x, e: wind.gust_step(x, e, p), wind.gust_init(p, z0), xi)[1]

    g = np.asarray(run(p, jnp.asarray(z0), jnp.asarray(xi)))
    ref = wind.dryden_series(n, dt, seed, "severe", 2.5, wind.V_REF)
    np.testing.assert_allclose(g, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    # new parameters are traced arrays: no recompilation
    p2 = wind.dryden_params("light", 40.0, dt, 12.0)
    run(p2, jnp.asarray(z0), jnp.asarray(xi))
    assert len(traces) == 1


def test_key_driven_generator_is_stationary():
    """Keys (jax.random) instead of NumPy normals: ensemble variance σ² at steps 0 and 200."""
    n_runs, dt = 4000, 0.01
    p = wind.dryden_params("moderate", 5.0, dt, 8.0)

    def one(key):
        k0, k1 = jax.random.split(key)
        x0 = wind.gust_init(p, k0)
        return jax.lax.scan(lambda x, k: wind.gust_step(x, k, p), x0,
                            jax.random.split(k1, 201))[1][jnp.array([0, 200])]

    g = np.asarray(jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(3), n_runs)))
    var = (g**2).mean(axis=0) / np.asarray(p.sigma) ** 2  # (2, 3)
    se = math.sqrt(2.0 / n_runs)  # independent runs
    assert np.all(np.abs(var - 1.0) < Z * se), var


# --------------------------------------------------------------------------- composition, hover

def test_convection_speed():
    assert wind.convection_speed(0.0) == wind.V_REF
    assert wind.convection_speed(2.0) == wind.V_REF
    assert wind.convection_speed(9.0) == 9.0
    assert wind.convection_speed(1.0, v_ref=0.5) == 1.0


def test_wind_composition_and_heading():
    g = jnp.array([1.0, 2.0, 3.0])
    # calm air: u north, v east, w down
    np.testing.assert_allclose(wind.wind_ned(jnp.zeros(3), g), [1.0, 2.0, 3.0])
    # steady wind toward the east: u east, v south
    np.testing.assert_allclose(wind.wind_ned(jnp.array([0.0, 4.0, 0.0]), g),
                               [-2.0, 5.0, 3.0], atol=1e-15)
    # along a given heading, norm preserved
    out = wind.wind_axes_to_ned(g, 0.7)
    assert float(jnp.linalg.norm(out)) == pytest.approx(float(jnp.linalg.norm(g)))
    assert float(out[0] * jnp.sin(0.7) - out[1] * jnp.cos(0.7)) == pytest.approx(-2.0)
    a = wind.dryden_series(50, 0.01, 1, "light", 3.0)
    b = wind.dryden_series(50, 0.01, 1, "light", 3.0, heading=np.pi / 2)
    np.testing.assert_allclose(b, np.column_stack([-a[:, 1], a[:, 0], a[:, 2]]), atol=1e-14)


# --------------------------------------------------------------------------- bad input

@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(altitude=-1.0), r"altitude must be in \(0, 304\.8\) m"),
    (dict(altitude=0.0), "altitude"),
    (dict(altitude=304.8), "1000 ft"),
    (dict(altitude=float("nan")), "altitude must be finite"),
    (dict(severity="extreme"), "severity must be one of light, moderate, severe"),
    (dict(dt=0.0), r"dt must be > 0 s"),
    (dict(dt=-0.01), "dt"),
    (dict(V=0.0), r"V must be > 0 m/s"),
    (dict(V=-3.0), "V"),
    (dict(n=0), "n must be an integer >= 1"),
    (dict(seed=-1), "seed must be a non-negative integer"),
    (dict(seed=1.5), "seed"),
])
def test_bad_input_raises(kwargs, match):
    args = dict(n=10, dt=0.01, seed=0, severity="light", altitude=2.0, V=5.0) | kwargs
    with pytest.raises(ValueError, match=match):
        wind.dryden_series(**args)


def test_bad_input_raises_elsewhere():
    with pytest.raises(ValueError, match="airspeed must be >= 0"):
        wind.convection_speed(-1.0)
    with pytest.raises(ValueError, match="v_ref must be > 0"):
        wind.convection_speed(1.0, v_ref=0.0)
    with pytest.raises(ValueError, match="altitude"):
        wind.dryden_params("light", 400.0, 0.01)
    with pytest.raises(ValueError, match="severity"):
        wind.dryden_scales(3, 2.0)
