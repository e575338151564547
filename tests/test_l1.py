"""Tests of the L1 adaptive auxiliary loop (section 3.2, eqs. 29–56), `tandemarm.control.l1`.

The plant is the linear inner closed loop (29) of the printed gains (K_f columns 1↔3 swapped,
ψ left to the outer loop), integrated by RK4 at Ts/10 between controller samples.
"""

from __future__ import annotations

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tandemarm
from tandemarm import published as pub
from tandemarm.control import l1

G_STD = 9.80665


@pytest.fixture(scope="module")
def loop():
    return l1.paper_inner_loop()


@pytest.fixture(scope="module")
def des(loop):
    return l1.design(loop)


@pytest.fixture(scope="module")
def f_arm(loop):
    """The 0.5 kg payload grasped at the 0.39 m reach, laterally: its weight and roll moment."""
    p = tandemarm.load_params()
    m = p.arm.payload_max
    reach = float(np.sum(np.abs(p.arm.a)) + np.sum(np.abs(p.arm.d)))
    return l1.wrench_to_f(p, [0.0, 0.0, m * G_STD], [reach * m * G_STD, 0.0, 0.0],
                          loop.state_names)


def _simulate(d, params, f_fun, T, *, use_l1=True, n_sub=10):
    """Closed loop of the sampled L1 block on the linear inner loop; returns arrays per sample."""
    A, B = jnp.asarray(d.A), jnp.asarray(d.B)
    Ts = float(params.Ts)
    dt = Ts / n_sub
    n_steps = round(T / Ts)

    def rhs(x, u, t):
        return A @ x + B @ u + f_fun(t)

    def body(carry, k):
        x, st = carry
        t = k * Ts
        if use_l1:
            st, u = l1.step(params, st, x, jnp.zeros(4))
        else:
            u = jnp.zeros(4)

        def sub(x, j):
            tt = t + j * dt
            k1 = rhs(x, u, tt)
            k2 = rhs(x + dt / 2 * k1, u, tt + dt / 2)
            k3 = rhs(x + dt / 2 * k2, u, tt + dt / 2)
            k4 = rhs(x + dt * k3, u, tt + dt)
            return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

        x_new, _ = jax.lax.scan(sub, x, jnp.arange(n_sub))
        return (x_new, st), (x, st.f_hat, f_fun(t))

    carry0 = (jnp.zeros(d.A.shape[0]), l1.init(params))
    _, (xs, fh, fs) = jax.jit(lambda c: jax.lax.scan(body, c, jnp.arange(n_steps)))(carry0)
    return np.asarray(xs), np.asarray(fh), np.asarray(fs)


def _sine_fit(t, y, omega):
    """Complex amplitude of y(t) at ω by least squares (columns of y separately)."""
    M = np.column_stack([np.cos(omega * t), np.sin(omega * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(M, y, rcond=None)
    return coef[0] - 1j * coef[1]  # y ≈ Re(a e^{jωt})


# ----------------------------------------------------------------------------------------
# structure, realization, norms


def test_relative_degrees_and_realization(des):
    # u, v through the attitude (3), w and r directly (1); no finite transmission zeros
    assert des.rel_degree == (3, 3, 1, 1)
    assert des.zeros.size == 0
    # H1⁻¹ polynomial of degree 3, F1 polynomial of degree 2
    assert des.H1inv_poly.shape[0] == 4 and des.F1_poly.shape[0] == 3
    # C(s)F1(s): proper (biproper), minimal, stable, and equal to the direct evaluation
    assert des.cf1_excess == 0
    assert np.abs(des.cf1.D).max() > 1e-3
    assert des.cf1.nstates == 8
    assert control.minreal(des.cf1, verbose=False).nstates == 8
    assert des.cf1_hsv_ratio > 1e-4
    assert np.max(np.linalg.eigvals(des.cf1.A).real) < 0
    assert l1.cf1_realization_error(des, np.logspace(-3, 3, 300)) < 1e-8
    # with the paper's second-order C(s), C(s)H1⁻¹ is improper (grows like s)
    assert des.c_h1inv_excess == 1


def test_h1_inverse_matches_direct(des):
    n = des.A.shape[0]
    for w in np.logspace(-2, 2, 25):
        s = 1j * w
        H1 = des.C @ np.linalg.solve(s * np.eye(n) - des.A, des.B)
        Pi = sum(des.H1inv_poly[k] * s**k for k in range(des.H1inv_poly.shape[0]))
        assert np.linalg.norm(Pi @ H1 - np.eye(4)) < 1e-9


def test_higher_order_filter_makes_c_h1inv_proper(loop):
    d = l1.design(loop, lowpass=l1.lowpass_filter(4, extra_order=1))
    assert d.c_h1inv_excess == 0
    assert l1.cf1_realization_error(d) < 1e-8
    assert d.cf1_hsv_ratio > 1e-5
    c = l1.l1_conditions(d)
    assert np.isfinite(c["C_H1inv"]) and c["C_H1inv"] > 1.0


def test_zero_dynamics_branch_random_system():
    """A generic square system with Σr < n: the strictly proper part of F1 (poles at the
    transmission zeros) against direct evaluation."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        n, m = 6, 2
        A = rng.normal(size=(n, n))
        A -= (np.max(np.linalg.eigvals(A).real) + 1.0) * np.eye(n)
        B, C = rng.normal(size=(n, m)), rng.normal(size=(m, n))
        z = control.zeros(control.ss(A, B, C, 0))
        if z.size == n - 2 and np.all(z.real < -0.1):
            break
    d = l1.design((A, B, C), lowpass=l1.lowpass_filter(2))
    assert d.rel_degree == (1, 1)
    assert np.allclose(np.sort_complex(d.zeros), np.sort_complex(z), atol=1e-8)
    assert l1.cf1_realization_error(d) < 1e-8
    assert d.cf1.nstates == 4 + 4 and d.cf1_hsv_ratio > 1e-8


def test_rhp_zero_rejected():
    # (s − 1)/((s + 1)(s + 2)): a zero at +1 makes H1⁻¹ unstable
    sys = control.ss(control.tf([1.0, -1.0], [1.0, 3.0, 2.0]))
    with pytest.raises(ValueError, match=r"transmission zero"):
        l1.design((sys.A, sys.B, sys.C), lowpass=l1.lowpass_filter(1))


def test_l1_norm_against_closed_form():
    # ω²/(s² + 2ζω s + ω²): ∫|g| = (1 + q)/(1 − q), q = exp(−π ζ/√(1 − ζ²))
    q = np.exp(-np.pi * 0.6 / np.sqrt(1 - 0.36))
    exact = (1 + q) / (1 - q)
    val, err = l1.l1_norm(l1.lowpass_filter(4), return_error=True)
    assert val == pytest.approx(exact, rel=1e-6)
    assert err < 1e-5
    # 1/(s + 2): 1/2; with D = 0.3 added: 0.8
    assert l1.l1_norm(([[-2.0]], [[1.0]], [[1.0]], [[0.3]])) == pytest.approx(0.8, rel=1e-7)


def test_conditions_39(des):
    c = l1.l1_conditions(des)
    assert c["C_H1inv"] == np.inf and c["C_H1inv_improper_degree"] == 1
    assert np.isfinite(c["H0_I_BCF1"]) and np.isfinite(c["H_C_H1inv_C"])
    # the reference system's L1 gain bounds its H∞ gain (peak gain ≤ L1 gain)
    s = des.cf1
    n = des.A.shape[0]
    for w in np.logspace(-2, 2, 30):
        G = np.asarray(s.C) @ np.linalg.solve(1j * w * np.eye(s.nstates) - np.asarray(s.A),
                                              np.asarray(s.B)) + np.asarray(s.D)
        T = np.linalg.solve(1j * w * np.eye(n) - des.A, np.eye(n) - des.B @ G)
        assert np.abs(T).sum(axis=1).max() <= c["H0_I_BCF1"] * (1 + 1e-6)


# ----------------------------------------------------------------------------------------
# disturbance estimation and compensation


def test_step_disturbance_estimated_and_compensated(des, f_arm):
    bound = l1.arm_disturbance_bound()
    assert np.linalg.norm(f_arm) < bound.theta_max
    p = l1.discretize(des, 0.01, theta_max=bound.theta_max)
    fj = jnp.asarray(f_arm)

    def f(t):
        return fj * (t >= 0.5)

    xs, fh, _ = _simulate(des, p, f, 12.0)
    x0, _, _ = _simulate(des, p, f, 12.0, use_l1=False)
    # estimate converges to f (the implicit gradient law is unbiased for constant f)
    assert np.linalg.norm(fh[-1] - f_arm) < 1e-6 * np.linalg.norm(f_arm)
    # output error: without the loop y → −C A⁻¹ f, with it → 0 (C(0) = I)
    y, y0 = xs @ des.C.T, x0 @ des.C.T
    y0_ss = -des.C @ np.linalg.solve(des.A, f_arm)
    assert np.allclose(y0[-1], y0_ss, rtol=1e-3, atol=1e-6)
    assert np.linalg.norm(y[-1]) < 1e-4 * np.linalg.norm(y0[-1])
    k = slice(60, None)
    ratio = np.sqrt((y[k] ** 2).sum() / (y0[k] ** 2).sum())
    assert ratio < 0.1  # measured ≈ 0.06: the arm's step is rejected ≥ 10× in RMS


def test_sine_disturbance_estimated_and_compensated(des, f_arm):
    omega = 2 * np.pi * 0.2
    p = l1.discretize(des, 0.01, theta_max=l1.arm_disturbance_bound().theta_max)
    fj = jnp.asarray(f_arm)

    def f(t):
        return fj * jnp.sin(omega * t)

    T = 20.0
    xs, fh, fs = _simulate(des, p, f, T)
    x0, _, _ = _simulate(des, p, f, T, use_l1=False)
    t = np.arange(xs.shape[0]) * 0.01
    k = t >= 10.0
    # predicted f̂ error of the continuous law, f̃ = −(sI − A) s (s²I − sA + ΓP)⁻¹ f (phasor
    # of f0 sin ωt: −j f0), and the sampled estimate lags by half a sample (it is the
    # interval's average): f̂ ≈ (f + f̃) e^{−jωTs/2}
    s = 1j * omega
    n = des.A.shape[0]
    f_ph = -1j * f_arm
    ft_cont = -(s * np.eye(n) - des.A) @ np.linalg.solve(
        s * s * np.eye(n) - s * des.A + des.gamma * des.P, s * f_ph)
    ft_pred = (f_ph + ft_cont) * np.exp(-0.5j * omega * 0.01) - f_ph
    ft_meas = _sine_fit(t[k], fh[k] - fs[k], omega)
    assert np.linalg.norm(ft_meas - ft_pred) < 0.03 * np.linalg.norm(ft_pred)
    assert np.linalg.norm(ft_meas) < 0.3 * np.linalg.norm(f_arm)  # the estimate tracks f
    # compensated output: y = C H0 [f − B_ad C(s)F1(s) f̂]; for C(s) = c(s) I the ideal
    # (f̂ = f) reference system gives y_ref = (1 − c(s)) C H0 f
    y, y0 = xs @ des.C.T, x0 @ des.C.T
    ratio = np.sqrt((y[k] ** 2).sum() / (y0[k] ** 2).sum())
    c = 25.0 / (s * s + 6 * s + 25.0)
    assert ratio == pytest.approx(abs(1 - c), rel=0.1)
    assert ratio < 0.4  # a 0.2 Hz arm disturbance is attenuated ≥ 2.5× (the margin measured)


def test_piecewise_constant_law_bias(des, f_arm):
    """f̂ = −Φ⁻¹ e^{A Ts} x̃ converges to e^{A_ad Ts} f for a constant f (deadbeat error map)."""
    p = l1.discretize(des, 0.01, law="piecewise_constant")
    fj = jnp.asarray(f_arm)
    _, fh, _ = _simulate(des, p, lambda t: fj, 2.0)
    E = np.asarray(p.E)
    assert np.linalg.norm(fh[-1] - E @ f_arm) < 1e-6 * np.linalg.norm(f_arm)
    assert np.linalg.norm(fh[-1] - f_arm) > 0.01 * np.linalg.norm(f_arm)
    assert l1.spectral_radius(des, [0.001, 0.01, 0.1], law="piecewise_constant").max() < 1e-6


# ----------------------------------------------------------------------------------------
# estimation error vs Γ (eq. 51), continuous-time law simulated finely


def _peak_error(des, f, gamma, n_steps=20000):
    """RK4 of plant + predictor (31) + law (36) with a step f at t = 0; peak ‖x̃‖₂, ‖x̃‖_P."""
    A, P = jnp.asarray(des.A), jnp.asarray(des.P)
    rhs = l1.continuous_law(des, gamma=gamma)
    fj = jnp.asarray(f)
    dt = min(0.1 / np.sqrt(gamma * np.linalg.eigvalsh(des.P)[-1]), 2e-4)

    def F(s):
        x, xh, fh = s
        dxh, dfh = rhs(xh, fh, x, jnp.zeros(4))
        return A @ x + fj, dxh, dfh

    def body(s, _):
        k1 = F(s)
        k2 = F(tuple(a + dt / 2 * b for a, b in zip(s, k1, strict=True)))
        k3 = F(tuple(a + dt / 2 * b for a, b in zip(s, k2, strict=True)))
        k4 = F(tuple(a + dt * b for a, b in zip(s, k3, strict=True)))
        s = tuple(a + dt / 6 * (b + 2 * c + 2 * e + g)
                  for a, b, c, e, g in zip(s, k1, k2, k3, k4, strict=True))
        e = s[1] - s[0]
        return s, (jnp.linalg.norm(e), jnp.sqrt(e @ P @ e))

    z = jnp.zeros(A.shape[0])
    _, (e2, eP) = jax.jit(lambda s: jax.lax.scan(body, s, None, length=n_steps))((z, z, z))
    return float(e2.max()), float(eP.max())


def test_estimation_error_scales_as_inverse_sqrt_gamma(des, f_arm):
    gammas = np.array([1e2, 1e3, 1e4, 1e5, 3e5, 1e6])
    res = np.array([_peak_error(des, f_arm, g) for g in gammas])
    e2, eP = res[:, 0], res[:, 1]
    lam = np.linalg.eigvalsh(des.P)
    F = np.linalg.norm(f_arm)
    # (51) with θ_max = F, d_F = 0 holds everywhere
    b51 = l1.performance_bounds(des, F, 0.0, gamma=gammas, norms=l1.l1_conditions(des))
    assert np.all(e2 <= b51["x_tilde"])
    # sharp form: V(t) ≤ V(0) = ‖f‖²/Γ, so √Γ ‖x̃‖_P ≤ ‖f‖, approached as Γ grows
    assert np.all(np.sqrt(gammas) * eP <= F * (1 + 1e-6))
    assert np.sqrt(gammas[-1]) * eP[-1] > 0.9 * F
    # slope −1/2 on log-log where √(Γ λ_min(P)) ≫ ‖A_ad‖ (Γ ≥ 1e5 here)
    big = gammas >= 1e5
    assert np.sqrt(gammas[big].min() * lam[0]) > 2 * np.max(np.abs(np.linalg.eigvals(des.A)))
    slope = np.polyfit(np.log(gammas[big]), np.log(e2[big]), 1)[0]
    assert slope == pytest.approx(-0.5, abs=0.05)
    # at the paper's Γ ~ 1e3 the damping of A_ad still matters: the decay is slower
    slope_low = np.polyfit(np.log(gammas[:3]), np.log(e2[:3]), 1)[0]
    assert -0.4 < slope_low < -0.1


# ----------------------------------------------------------------------------------------
# sampled-law stability


def test_stability_limits(des):
    lam_max = np.linalg.eigvalsh(des.P)[-1]
    ts_semi = l1.stability_limit(des, integrator="semi_implicit")
    # derived limit 2/√(Γ λ_max(P)) (E ≈ I, Φ ≈ Ts on the stiffest direction)
    assert ts_semi == pytest.approx(2 / np.sqrt(des.gamma * lam_max), rel=0.02)
    assert ts_semi > 0.01  # the default Ts is inside
    assert l1.stability_limit(des, integrator="explicit") < 1e-4
    assert l1.stability_limit(des, integrator="implicit") == np.inf
    assert l1.stability_limit(des, law="piecewise_constant") == np.inf
    # the closed-loop sample map (plant ZOH + controller, linearized by JAX) has the spectral
    # radius of the error map: the loop is stable iff the error map is
    for integ, Ts in (("semi_implicit", 0.02), ("semi_implicit", 0.03), ("implicit", 0.05)):
        p = l1.discretize(des, Ts, integrator=integ)
        E, PhiB = np.asarray(p.E), np.asarray(p.PhiB)
        st0 = l1.init(p)
        n = des.A.shape[0]

        def full(v, p=p, E=E, PhiB=PhiB, st0=st0, n=n):
            x, xb, fh, z = v[:n], v[n:2 * n], v[2 * n:3 * n], v[3 * n:]
            st, u = l1.step(p, st0._replace(x_bar=xb, f_hat=fh, z=z), x, jnp.zeros(4))
            return jnp.concatenate([E @ x + PhiB @ u, st.x_bar, st.f_hat, st.z])

        J = np.asarray(jax.jacfwd(full)(jnp.zeros(3 * n + p.Az.shape[0])))
        rho_cl = np.max(np.abs(np.linalg.eigvals(J)))
        rho_err = l1.spectral_radius(des, Ts, integrator=integ)
        rho_rest = max(np.max(np.abs(np.linalg.eigvals(E))),
                       np.max(np.abs(np.linalg.eigvals(np.asarray(p.Az)))))
        assert rho_cl == pytest.approx(max(rho_err, rho_rest), rel=1e-6)


def test_discrete_law_bounded_below_limit_diverges_above(des, f_arm):
    ts_semi = l1.stability_limit(des, integrator="semi_implicit")
    fj = jnp.asarray(f_arm)

    def run(Ts, integrator, T=6.0):
        p = l1.discretize(des, Ts, integrator=integrator)  # no projection: see the dynamics
        _, fh, fs = _simulate(des, p, lambda t: fj, T)
        return np.linalg.norm(fh - fs, axis=1)

    ok = run(0.01, "implicit")  # the default: Γ = 1000, Ts = 0.01 s
    # bounded by its initial value and converging (the slowest error mode, ≈ −0.08 s⁻¹, comes
    # from the weakly damped u, v rows of A_ad)
    assert ok.max() <= np.linalg.norm(f_arm) * (1 + 1e-9) and ok[-1] < 1e-3 * ok[0]
    below = run(0.9 * ts_semi, "semi_implicit")
    assert np.all(np.isfinite(below)) and below[-1] < 0.05 * below[0]
    above = run(1.2 * ts_semi, "semi_implicit")
    assert above[-1] > 1e6 * above[0]  # grows geometrically (ρ ≈ 3.4)
    far = run(4.0 * ts_semi, "implicit")  # the implicit law is bounded far beyond
    assert far.max() <= np.linalg.norm(f_arm) * (1 + 1e-9) and far[-1] < 1e-3 * far[0]


def test_projection_keeps_estimate_bounded(des, f_arm):
    th, eps = 5.0, 0.1
    rng = np.random.default_rng(0)
    for _ in range(50):
        theta = jnp.asarray(rng.normal(size=8))
        theta = theta * (th * rng.uniform(0.5, 1.0) / jnp.linalg.norm(theta))
        y = jnp.asarray(rng.normal(size=8))
        pr = l1.projection(theta, y, th, eps)
        fval = float(((eps + 1) * theta @ theta - th**2) / (eps * th**2))
        if fval <= 0 or theta @ y <= 0:
            assert np.allclose(pr, y)
        else:  # outward component scaled by (1 − f): tangent on the boundary f = 1
            assert float(theta @ pr) == pytest.approx(float(theta @ y) * (1 - fval), abs=1e-12)
    # unstable semi-implicit sample time: the projection still bounds the estimate
    ts = 1.2 * l1.stability_limit(des, integrator="semi_implicit")
    p = l1.discretize(des, ts, integrator="semi_implicit", theta_max=30.0)
    fj = jnp.asarray(f_arm)
    _, fh, _ = _simulate(des, p, lambda t: fj, 3.0)
    assert np.all(np.linalg.norm(fh, axis=1) <= 30.0 * (1 + 1e-12))
    assert np.linalg.norm(fh, axis=1).max() > 29.0  # it does reach the bound


def test_vmap_matches_single(des, f_arm):
    p = l1.discretize(des, 0.01)
    xs = jnp.asarray(np.random.default_rng(1).normal(size=(5, 40, 8)))
    refs = jnp.ones((5, 40, 4)) * 0.1

    def run(meas, ref):
        def body(st, mr):
            st, u = l1.step(p, st, mr[0], mr[1])
            return st, u
        return jax.lax.scan(body, l1.init(p), (meas, ref))[1]

    batched = jax.jit(jax.vmap(run))(xs, refs)
    single = run(xs[3], refs[3])
    assert np.allclose(batched[3], single, rtol=1e-12, atol=1e-12)
    # the full 9-state measurement is accepted (ψ ignored)
    x9 = jnp.concatenate([xs[0, 0], jnp.array([1.0])])
    u9 = l1.step(p, l1.init(p), x9, refs[0, 0])[1]
    u8 = l1.step(p, l1.init(p), xs[0, 0], refs[0, 0])[1]
    assert np.allclose(u9, u8)


def test_arm_bound_and_bounds(des):
    b = l1.arm_disturbance_bound()
    p = tandemarm.load_params()
    m = float(np.sum(p.arm.link_mass)) + p.arm.payload_max
    assert m == pytest.approx(1.4)
    # the payload's weight alone is a lower bound of the force bound
    assert b.force > p.arm.payload_max * p.env.g
    assert b.theta_max >= np.max(b.f_max) / 1.2
    pb = l1.performance_bounds(des, b.theta_max, b.d_F, gamma=[1e3, 4e3],
                               theta_max=b.theta_max)
    assert pb["x_tilde"][0] / pb["x_tilde"][1] == pytest.approx(2.0)
    assert np.all(np.isinf(pb["u_ref_minus_u"]))  # (55) with the improper C(s)H1⁻¹


# ----------------------------------------------------------------------------------------
# bad input


def test_bad_inputs(loop, des):
    with pytest.raises(ValueError, match="strictly proper"):
        l1.design(loop, lowpass=control.ss(-np.eye(4), np.eye(4), np.eye(4), 0.1 * np.eye(4)))
    with pytest.raises(ValueError, match="strictly proper"):
        l1.design(loop, lowpass=control.tf([[[1.0, 5.0] if i == j else [0.0] for j in range(4)]
                                            for i in range(4)],
                                           [[[1.0, 5.0] if i == j else [1.0] for j in range(4)]
                                            for i in range(4)]))
    with pytest.raises(ValueError, match=r"C\(0\) = I"):
        lp = l1.lowpass_filter(4)
        l1.design(loop, lowpass=2.0 * lp)
    with pytest.raises(ValueError, match="stable"):
        l1.design(loop, lowpass=control.ss(np.diag([1.0, -2, -2, -2]), np.diag([-1.0, 2, 2, 2]),
                                           np.eye(4), 0))
    for g in (0.0, -1000.0, np.nan):
        with pytest.raises(ValueError, match="Γ"):
            l1.design(loop, gamma=g)
    # the printed K_f does not stabilize (audit M2): A_ad has an eigenvalue ≈ +0.94
    with pytest.raises(ValueError, match="not Hurwitz"):
        l1.design(l1.paper_inner_loop(kf_variant="printed"))
    # ψ kept with a zero ψ column in K_b: eigenvalue 0
    Kb = np.array(pub.KB)
    Kb[:, 8] = 0.0
    with pytest.raises(ValueError, match="not Hurwitz"):
        l1.design(l1.inner_loop(pub.A, pub.B, pub.C, Kb, pub.kf_variant("swap_columns_13")))
    # ψ kept with the printed K_b: Hurwitz (−7e-5) but an invariant zero at s = 0
    with pytest.raises(ValueError, match="transmission zero"):
        l1.design(l1.paper_inner_loop(drop_states=()))
    with pytest.raises(ValueError, match="Ts"):
        l1.discretize(des, 0.0)
    with pytest.raises(ValueError, match="cannot drop"):
        l1.paper_inner_loop(drop_states=("u",))


def test_runtime_loads_without_the_design_tools():
    """The in-loop controller and the Dryden series import neither python-control nor SciPy's
    signal (1-3 s of a CLI start); the design names still resolve, loading their modules."""
    import subprocess
    import sys

    code = ("import sys, tandemarm.cli, tandemarm.sim.composite_loop, tandemarm.env.wind\n"
            "from tandemarm.control.l1 import L1Params, init, step\n"
            "print('control' in sys.modules, 'scipy.signal' in sys.modules)\n"
            "from tandemarm.control.l1 import design, lowpass_filter\n"
            "print('control' in sys.modules, 'scipy.signal' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == ["False", "False", "True", "True"]
    assert {"design", "step", "L1Params", "stability_limit"} <= set(dir(l1))
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        l1.nonexistent  # noqa: B018
