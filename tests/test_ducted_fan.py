"""Ducted coaxial fan (``tandemarm.model.ducted_fan``, paper eqs 4–12), against references
written independently here:

* eq. (10) thrust, and the momentum/energy balances of the implemented reading of eq. (8),
  recomputed in numpy from the returned disc flow W1 (and W2), with the lip deflection of the
  module docstring: α = atan2(V_ax, V_h), α_t = α + k_t(π/2 − α) c(α), c = 1 for α ≥ 0 and
  cos²α for α < 0, V_h,t = |V0| cos α_t;
* the hover closed form, solved by hand (quadratic in the disc flow);
* a blade-element strip-theory quadrature (Gauss–Legendre in r, uniform in ψ: exact for the
  polynomial/trigonometric integrands) for T, Q and the hub moments of ``blade_element``;
* finite differences for the hover Jacobian;
* sign conventions derived from the geometry (NED body axes: x forward, y right, z down).

Envelope of the property tests: |V_a| ≤ 12 m/s in any direction, Ω ∈ [0.3, 1]·omega_max for
each rotor independently. For ``momentum_model = "paper"`` the printed system has no real
solution in part of the climb envelope (see ``test_paper_model_has_no_solution_in_fast_climb``);
its property test covers the region V_ax ≤ PAPER_CLIMB_LAMBDA · Ω_upper R, which holds all
descent and edgewise states and climb up to 1.24 m/s (Ω = 0.3 ω_max) … 4.12 m/s (ω_max).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tandemarm
from tandemarm.model.ducted_fan import SPIN, STILL_AIR, blade_element, ducted_fan, inflow

REL = 1e-10  # agreement of the independent recomputation
RES = 1e-9  # |residual| bound of the solver
PAPER_CLIMB_LAMBDA = 0.03  # V_ax/(Ω_upper R) below which the printed system (8) is solvable
V_MAX = 12.0
BATCH = 32


@pytest.fixture(scope="module")
def paper_params(params):
    return params.replace(**{"duct.momentum_model": "paper"})


def both_models(params):
    return {"consistent": params, "paper": params.replace(**{"duct.momentum_model": "paper"})}


# ------------------------------------------------------------------------------------------
# independent references (numpy)


def ref_inflow(p, V):
    """(a0, V_ax,t, V_h,t, û, v̂) of the deflection law, numpy, vectorised over V[..., 3]."""
    V = np.asarray(V, dtype=float)
    u, v, w = V[..., 0], V[..., 1], V[..., 2]
    a0 = -w
    Vh = np.hypot(u, v)
    # still air (the model's documented convention, STILL_AIR): an edgewise speed below a
    # nanometre per second counts as zero and the inflow angle as +90°; the edgewise flow at
    # the rotor is then the limit of cos α_t / cos α at α → ±90°: 1 − k_t in still air or
    # climb, 1 in descent (c = cos²α → 0 there)
    still_h = Vh <= STILL_AIR
    still = still_h & (np.abs(a0) <= STILL_AIR)
    Vh_m = np.where(still_h, 0.0, Vh)
    Vm = np.sqrt(Vh_m**2 + a0**2)
    alpha = np.where(still, np.pi / 2, np.arctan2(a0, Vh_m))
    c = np.where(alpha >= 0, 1.0, np.cos(alpha) ** 2)
    alpha_t = alpha + p.duct.k_t * (np.pi / 2 - alpha) * c
    with np.errstate(invalid="ignore", divide="ignore"):
        eu = np.where(Vh > 0, u / np.where(Vh > 0, Vh, 1.0), 0.0)
        ev = np.where(Vh > 0, v / np.where(Vh > 0, Vh, 1.0), 0.0)
    kappa_axis = np.where(a0 < -STILL_AIR, 1.0, 1 - p.duct.k_t)
    Vh_t = np.where(still_h, kappa_axis * Vh, Vm * np.cos(alpha_t))
    return a0, Vm * np.sin(alpha_t), Vh_t, eu, ev


def ref_bem_thrust(p, Omega, W, Vh_t):
    """Eq. (10): T = nρcC_aΩ²R³/4 ((2/3+μ²)θ0 − (1+μ²)θ_rw/2 − λ); and a cancellation-free
    scale (the same terms in absolute value)."""
    rp, R = p.rotor, p.duct.radius
    OR = Omega * R
    mu2 = (Vh_t / OR) ** 2
    lam = W / OR
    K = rp.n_blades * p.env.rho * rp.chord * rp.lift_slope * Omega**2 * R**3 / 4
    T = K * ((2 / 3 + mu2) * rp.theta0 - (1 + mu2) * rp.theta_rw / 2 - lam)
    scale = K * ((2 / 3 + mu2) * rp.theta0 + (1 + mu2) * rp.theta_rw / 2 + np.abs(lam))
    return T, scale


def check_against_reference(p, O1, O2, V, s, rel=REL):
    """Assert that the returned state satisfies eq. (10) and the implemented eq. (8)."""
    O1, O2 = np.asarray(O1, float), np.asarray(O2, float)
    W1, W2, We = (np.asarray(x) for x in (s.W1, s.W2, s.We))
    T1, T2, T, mdot = (np.asarray(x) for x in (s.T1, s.T2, s.T, s.mdot))
    a0, _, Vh_t, eu, ev = ref_inflow(p, V)
    rho, S, kd = p.env.rho, math.pi * p.duct.radius**2, p.duct.k_duct
    # blade element thrust of each rotor at its own disc flow
    T1r, sc1 = ref_bem_thrust(p, O1, W1, Vh_t)
    T2r, sc2 = ref_bem_thrust(p, O2, W2, Vh_t)
    np.testing.assert_array_less(np.abs(T1 - T1r), rel * sc1 + 1e-300)
    np.testing.assert_array_less(np.abs(T2 - T2r), rel * sc2 + 1e-300)
    # mass flow at the upper disc (Glauert)
    mdot_r = rho * S * np.sqrt(Vh_t**2 + W1**2)
    np.testing.assert_allclose(mdot, mdot_r, rtol=rel, atol=0)
    if p.duct.momentum_model == "consistent":
        sig = (1 + kd) / 2
        np.testing.assert_array_equal(W2, W1)
        np.testing.assert_allclose(We, W1 / sig, rtol=1e-14, atol=1e-14)
        # energy (8, lines 1 + 2): (T1 + T2) W = ½ ṁ (W_e² − a0²)
        lhs, rhs = (T1r + T2r) * W1, 0.5 * mdot_r * (We**2 - a0**2)
        scale = np.abs(T1r + T2r) * np.abs(W1) + 0.5 * mdot_r * (We**2 + a0**2)
        np.testing.assert_array_less(np.abs(lhs - rhs), rel * scale)
    else:
        # (8) line 1: T1 W1 = ½ ṁ (W1² − a0²); line 2: T2 W2 = ½ ṁ (W_e² − W1²)
        lhs, rhs = T1r * W1, 0.5 * mdot_r * (W1**2 - a0**2)
        scale = np.abs(lhs) + 0.5 * mdot_r * (W1**2 + a0**2)
        np.testing.assert_array_less(np.abs(lhs - rhs), rel * scale)
        lhs, rhs = T2r * W2, 0.5 * mdot_r * (We**2 - W1**2)
        scale = np.abs(lhs) + 0.5 * mdot_r * (We**2 + W1**2)
        np.testing.assert_array_less(np.abs(lhs - rhs), rel * scale)
        # total thrust: the duct share on top of the rotors
        np.testing.assert_allclose(T, (1 + kd) * (T1r + T2r), rtol=0,
                                   atol=float(np.max(rel * (1 + kd) * (sc1 + sc2))))
    # momentum (8, line 3): T = ṁ (W_e − a0)
    np.testing.assert_array_less(np.abs(T - mdot_r * (We - a0)),
                                 rel * mdot_r * (np.abs(We) + np.abs(a0)) + 1e-300)
    # eq. (12) force: ram drag along −(u_t, v_t), thrust along −z_b
    F = np.asarray(s.force)
    k_ram = p.duct.k_ram
    np.testing.assert_allclose(F[..., 0], -k_ram * mdot_r * Vh_t * eu, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(F[..., 1], -k_ram * mdot_r * Vh_t * ev, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(F[..., 2], -T)


# ------------------------------------------------------------------------------------------
# jitted evaluations (compiled once per parameter tree)


# Params is a pytree argument: a change of a numeric field reuses the compiled code, only
# the static choices (momentum_model, hub_moment_axes) and new batch shapes recompile.


def _fm(p, o1, o2, V):
    s = ducted_fan(p, o1, o2, V)
    return jnp.concatenate([s.force, s.moment])


DF = jax.jit(ducted_fan)
_DFV = jax.jit(jax.vmap(ducted_fan, in_axes=(None, 0, 0, 0)))
JAC = jax.jit(jax.jacfwd(_fm, argnums=3))


def run(p, O1, O2, V):
    """ducted_fan over a batch, broadcasting Ω_upper, Ω_lower (N,) and V_a (N, 3).

    Batches are padded to a few fixed sizes so that the tests share compilations.
    """
    V = np.asarray(V, dtype=float)
    n = max(np.size(O1), np.size(O2), V.size // 3)
    m = next((b for b in (128, 512) if n <= b), n)

    def pad(x, shape):
        x = np.broadcast_to(np.asarray(x, dtype=float), shape)
        return np.concatenate([x, np.repeat(x[-1:], m - n, axis=0)])

    s = _DFV(p, pad(O1, (n,)), pad(O2, (n,)), pad(V, (n, 3)))
    return jax.tree_util.tree_map(lambda x: x[:n], s)


def _single(p):
    return lambda o1, o2, V: DF(p, o1, o2, V)


# ------------------------------------------------------------------------------------------
# thrust against rotor speed


CONDITIONS = {
    "hover": (0.0, 0.0, 0.0),
    "forward": (5.0, 0.0, 0.0),
    "sideways": (0.0, -5.0, 0.0),
    "climb": (0.0, 0.0, -2.0),
    "descent": (0.0, 0.0, 3.0),
    "forward_descent": (8.0, 0.0, 2.0),
    "mixed": (3.0, -2.0, -1.0),
}
# the printed system is solvable at every grid speed only where V_ax ≤ 0.03·150·R = 0.74 m/s
PAPER_CONDITIONS = ("hover", "forward", "sideways", "descent", "forward_descent")


@pytest.mark.parametrize("model", ["consistent", "paper"])
def test_thrust_rises_with_rotor_speed(params, model):
    p = both_models(params)[model]
    omega = np.linspace(150.0, 800.0, 66)
    names = CONDITIONS if model == "consistent" else PAPER_CONDITIONS
    for name in names:
        s = run(p, omega, omega, CONDITIONS[name])
        T = np.asarray(s.T)
        assert np.all(np.abs(np.asarray(s.residual)) < RES), name
        assert np.all(np.diff(T) > 0), f"{name}: thrust not increasing in Ω: {T}"
        # ... and so does each rotor's thrust
        assert np.all(np.diff(np.asarray(s.T1)) > 0), name


def test_thrust_rises_with_either_rotor(params):
    """Either rotor alone, the other held, while the varied rotor works as a propeller.

    Not everywhere in the envelope: in the consistent model both discs pass one flow W, and
    a rotor much slower than its partner can sit below Ω_i = W/(2 R c0), the minimum of
    T_i = K(Ω_i² c0 − Ω_i W/R) at fixed W, where its (negative, windmilling) thrust falls as
    it speeds up: at Ω_lower = 838 rad/s, raising Ω_upper from 250 to 265 rad/s lowers the
    duct thrust. Here the varied rotor stays above that speed.
    """
    p = params
    c0 = 2 * p.rotor.theta0 / 3 - p.rotor.theta_rw / 2
    omega = np.linspace(350.0, 838.0, 40)
    V = np.array([2.0, 1.0, 0.5])

    def f(o1, o2):
        return run(p, o1, o2, V)

    for fixed in (400.0, 500.0, 600.0):
        held = np.full_like(omega, fixed)
        for s in (f(omega, held), f(held, omega)):
            assert np.all(np.diff(np.asarray(s.T)) > 0)
            assert np.all(omega > np.asarray(s.W1) / (2 * p.duct.radius * c0))
    # the windmill case described above
    s = f(np.array([250.0, 265.0]), np.array([838.0, 838.0]))
    assert float(s.T[1]) < float(s.T[0])
    assert np.all(np.asarray(s.T1) < 0)


# ------------------------------------------------------------------------------------------
# momentum and blade element agree at the solution


@pytest.mark.parametrize("model", ["consistent", "paper"])
def test_momentum_and_blade_element_agree(params, model):
    p = both_models(params)[model]
    rng = np.random.default_rng(20240611)
    states = [
        (450.0, 450.0, (0.0, 0.0, 0.0)),
        (600.0, 380.0, (0.0, 0.0, 0.0)),
        (500.0, 520.0, (6.0, 0.0, 0.0)),
        (700.0, 650.0, (0.0, 9.0, 0.0)),
        (400.0, 400.0, (0.0, 0.0, 8.0)),
        (820.0, 800.0, (0.0, 0.0, -2.0)),
        (300.0, 700.0, (-4.0, 3.0, 5.0)),
        (500.0, 500.0, (7.0, -7.0, -1.0)),
    ]
    for _ in range(24):
        d = rng.normal(size=3)
        V = tuple(rng.uniform(0, V_MAX) * d / np.linalg.norm(d))
        o1, o2 = rng.uniform(0.3, 1.0, 2) * p.mixer.omega_max
        states.append((o1, o2, V))
    O1 = np.array([s[0] for s in states])
    O2 = np.array([s[1] for s in states])
    V = np.array([s[2] for s in states])
    if model == "paper":  # the solvable region of the printed system
        V[:, 2] = np.maximum(V[:, 2], -PAPER_CLIMB_LAMBDA * O1 * p.duct.radius)
    s = run(p, O1, O2, V)
    check_against_reference(p, O1, O2, V, s)
    assert np.all(np.abs(np.asarray(s.residual)) < RES)
    # the edgewise deflection ratio is the lip law's cos α_t / cos α
    _, _, Vh_t, _, _ = ref_inflow(p, V)
    np.testing.assert_allclose(np.asarray(s.kappa) * np.hypot(V[:, 0], V[:, 1]), Vh_t,
                               rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("trig_free", [False, True])
def test_inflow_against_deflection_law(params, trig_free):
    rng = np.random.default_rng(7)
    V = rng.normal(size=(400, 3)) * 5
    V[:5] = [[0, 0, -3], [0, 0, 3], [4, 0, 0], [0, -4, 0], [0, 0, 0]]
    # below STILL_AIR edgewise: still air, climb and descent (a CI run found the first)
    V[5:8] = [[0, 1e-10, 0], [1e-10, 0, -3], [0, -1e-10, 3]]
    # nearly axial (δ = π/2 − α a few 1e-8: the ratios δ/sin δ and sin ε/ε near 1) and
    # nearly edgewise on either side (α ≈ 0: the branch between the two deflection laws)
    V[8:14] = [[2e-7, 0, -5], [0, 3e-7, 5], [4, 0, -1e-12], [0, 4, 1e-12], [3, 0, 0],
               [1e-8, 1e-8, -1e-8]]
    fl = jax.jit(jax.vmap(lambda v: inflow(params, v, trig_free)))(V)
    a0, Vax_t, Vh_t, eu, ev = ref_inflow(params, V)
    np.testing.assert_allclose(np.asarray(fl.V_ax), a0, rtol=0, atol=0)
    np.testing.assert_allclose(np.asarray(fl.V_ax_t), Vax_t, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(fl.u_t), Vh_t * eu, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(fl.v_t), Vh_t * ev, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(fl.Vh_t2), Vh_t**2, rtol=1e-12, atol=1e-12)
    # pure axial flow is not deflected (climb: the paper's law; descent: c = cos²α = 0)
    np.testing.assert_allclose(np.asarray(fl.V_ax_t[:2]), [3.0, -3.0], rtol=0, atol=1e-15)
    # edgewise flow (α = 0) turns by k_t·π/2 towards the axis
    kt = params.duct.k_t
    np.testing.assert_allclose(np.asarray(fl.V_ax_t[2]), 4 * math.sin(kt * math.pi / 2),
                               rtol=1e-14)
    np.testing.assert_allclose(np.asarray(fl.kappa[2]), math.cos(kt * math.pi / 2), rtol=1e-14)


def test_inflow_trig_free_form_is_the_written_one(params):
    """The trig-free deflection law (one atan2, one sin/cos pair) is the written one (five
    trig calls) to rounding, on the same states as above and 2,000 random ones at every
    scale from 1e-8 to 30 m/s."""
    rng = np.random.default_rng(11)
    V = rng.normal(size=(2000, 3)) * 10.0 ** rng.uniform(-8, 1.5, size=(2000, 1))
    V[:8] = [[0, 0, -3], [0, 0, 3], [4, 0, 0], [0, 0, 0], [0, 1e-10, 0], [1e-10, 0, -3],
             [2e-7, 0, -5], [4, 0, 1e-12]]
    a, b = (jax.jit(jax.vmap(lambda v, tf=tf: inflow(params, v, tf)))(V) for tf in (False, True))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("trig_free", [False, True])
@pytest.mark.parametrize("V", [[0, 0, 0], [0, 0, -3], [0, 0, 3], [2e-7, 0, -5], [4, 0, 0],
                               [1e-10, 0, 0], [3, -1, 2]])
def test_inflow_derivatives_finite(params, V, trig_free):
    """Forward and reverse derivatives of the inflow are finite at its special points, in
    both forms: still air, pure axial climb and descent (δ = 0 or π, ε = 0: the ratios
    sin ε/ε and δ/sin δ at their limit 1), nearly axial, edgewise, and below STILL_AIR
    edgewise (issue 14); and the two modes agree."""
    V = jnp.asarray(V, dtype=float)

    def f(v):
        fl = inflow(params, v, trig_free)
        return jnp.stack([fl.V_ax_t, fl.u_t, fl.v_t, fl.Vh_t2, fl.kappa])

    fwd, rev = np.asarray(jax.jacfwd(f)(V)), np.asarray(jax.jacrev(f)(V))
    assert np.all(np.isfinite(fwd)) and np.all(np.isfinite(rev))
    # one linear map; entries are O(0.1–1), and nearly axial a 1e-9 entry is a difference
    # of two 4e-8 ratios, rounded differently by the two modes
    np.testing.assert_allclose(fwd, rev, rtol=1e-12, atol=1e-9)


# ------------------------------------------------------------------------------------------
# hover limit, by hand


def _hover_by_hand(p, O1, O2):
    """Consistent model at V_a = 0: eq. (10) with μ = 0 and the momentum/energy balance.

    T_i = K Ω_i² c0 − K Ω_i W / R with K = nρcC_aR³/4, c0 = 2θ0/3 − θ_rw/2, a0 = 0, U = W:
    (T1 + T2) W = ½ ρ S W (W/σ)²  ⇒  K c0 (Ω1² + Ω2²) − K (Ω1 + Ω2) W / R = ½ ρ S W² / σ²,
    a quadratic in W with one positive root; T = ρ S W · W/σ.
    """
    rp, R, rho = p.rotor, p.duct.radius, p.env.rho
    S = math.pi * R**2
    sig = (1 + p.duct.k_duct) / 2
    K = rp.n_blades * rho * rp.chord * rp.lift_slope * R**3 / 4
    c0 = 2 * rp.theta0 / 3 - rp.theta_rw / 2
    a = 0.5 * rho * S / sig**2
    b = K * (O1 + O2) / R
    c = -K * c0 * (O1**2 + O2**2)
    W = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    T_rotors = K * c0 * (O1**2 + O2**2) - b * W
    return W, rho * S * W * W / sig, T_rotors


@pytest.mark.parametrize("k_duct", [0.0, 0.3, 0.7, 1.0, 2.0])
@pytest.mark.parametrize(("O1", "O2"), [(450.0, 450.0), (300.0, 300.0), (838.0, 838.0),
                                        (600.0, 400.0)])
def test_hover_closed_form(params, k_duct, O1, O2):
    p = params.replace(**{"duct.k_duct": k_duct})
    s = DF(p, O1, O2, jnp.zeros(3))
    W, T, T_rotors = _hover_by_hand(p, O1, O2)
    assert float(s.W1) == pytest.approx(W, rel=1e-13)
    assert float(s.T) == pytest.approx(T, rel=1e-13)
    assert float(s.T1 + s.T2) == pytest.approx(T_rotors, rel=1e-13)
    # the duct's share in hover is k_duct of the rotors' thrust
    assert float(s.T / (s.T1 + s.T2)) == pytest.approx(1 + k_duct, rel=1e-14)
    # no edgewise force in hover; the thrust points up (−z_b)
    np.testing.assert_array_equal(np.asarray(s.force[:2]), 0.0)
    assert float(s.force[2]) == -float(s.T) < 0
    if O1 == O2:
        # counter-rotating equal rotors: no net moment at all in hover
        np.testing.assert_allclose(np.asarray(s.moment), 0.0, atol=1e-15)


def test_hover_paper_model_by_hand(paper_params):
    """Printed structure at V_a = 0: upper rotor alone by line 1 (T1 = ½ρS W1²), the lower
    rotor on the branch where it produces thrust (the other root of its quadratic has
    T2 < 0), total (1 + k_duct)(T1 + T2)."""
    p = paper_params
    rp, R, rho, kd = p.rotor, p.duct.radius, p.env.rho, p.duct.k_duct
    S = math.pi * R**2
    K = rp.n_blades * rho * rp.chord * rp.lift_slope * R**3 / 4
    c0 = 2 * rp.theta0 / 3 - rp.theta_rw / 2
    for O1, O2 in [(500.0, 500.0), (300.0, 800.0), (800.0, 300.0)]:
        h = 0.5 * rho * S
        W1 = (-K * O1 / R + math.sqrt((K * O1 / R) ** 2 + 4 * h * K * c0 * O1**2)) / (2 * h)
        T1 = K * c0 * O1**2 - K * O1 * W1 / R
        mdot = rho * S * W1

        def f(W2, T1=T1, mdot=mdot, W1=W1, O2=O2):
            T2 = K * c0 * O2**2 - K * O2 * W2 / R
            We = (1 + kd) * (T1 + T2) / mdot
            return T2 * W2 - 0.5 * mdot * (We**2 - W1**2)

        xs = np.linspace(-60.0, 60.0, 7)
        roots = np.sort(np.roots(np.polyfit(xs, [f(x) for x in xs], 2)).real)
        T2_roots = K * c0 * O2**2 - K * O2 * roots / R
        phys = roots[T2_roots > 0]
        assert len(phys) == 1 and np.sum(T2_roots < 0) == 1
        s = DF(p, O1, O2, jnp.zeros(3))
        assert float(s.W1) == pytest.approx(W1, rel=1e-13)
        assert float(s.W2) == pytest.approx(phys[0], rel=1e-10)
        assert float(s.T1) == pytest.approx(T1, rel=1e-13)
        assert float(s.T / (s.T1 + s.T2)) == pytest.approx(1 + kd, rel=1e-14)


def test_hover_thrust_magnitude(params):
    # order of magnitude: both ducts at ~450 rad/s (u_alt ≈ 0.9) carry the 5.5 kg vehicle + arm
    p = params
    W = (p.vehicle.mass + float(np.sum(p.arm.link_mass))) * p.env.g
    T = float(DF(p, 450.0, 450.0, jnp.zeros(3)).T)
    assert 0.8 * W / 2 < T < 1.2 * W / 2


# ------------------------------------------------------------------------------------------
# property test over the envelope

_SPECIAL_DIRS = [(0.0, 0.0, -1.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0),
                 (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (1.0, 1.0, 0.0), (0.0, 0.0, 0.0)]
_unit = st.floats(-1.0, 1.0, allow_nan=False)
_state = st.tuples(
    st.one_of(st.sampled_from(_SPECIAL_DIRS), st.tuples(_unit, _unit, _unit)),
    st.one_of(st.just(0.0), st.just(V_MAX), st.floats(0.0, V_MAX)),
    st.floats(0.3, 1.0),
    st.floats(0.3, 1.0),
)
_batch = st.lists(_state, min_size=BATCH, max_size=BATCH)


def _to_arrays(batch, omega_max):
    d = np.array([b[0] for b in batch], dtype=float)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    d = np.where(n > 0, d / np.where(n > 0, n, 1.0), 0.0)
    V = d * np.array([b[1] for b in batch])[:, None]
    O1 = np.array([b[2] for b in batch]) * omega_max
    O2 = np.array([b[3] for b in batch]) * omega_max
    return O1, O2, V


_ENVELOPE_PARAMS = both_models(tandemarm.load_params())
MAX_RESIDUAL: dict[str, float] = {}


def _envelope_check(p, batch):
    model = p.duct.momentum_model
    O1, O2, V = _to_arrays(batch, p.mixer.omega_max)
    if model == "paper":
        V[:, 2] = np.maximum(V[:, 2], -PAPER_CLIMB_LAMBDA * O1 * p.duct.radius)
    s = run(p, O1, O2, V)
    for leaf in jax.tree_util.tree_leaves(s):
        assert np.all(np.isfinite(np.asarray(leaf)))
    res = float(np.max(np.abs(np.asarray(s.residual))))
    MAX_RESIDUAL[model] = max(MAX_RESIDUAL.get(model, 0.0), res)
    assert res < RES, res
    assert np.all(np.asarray(s.mdot) > 0)
    check_against_reference(p, O1, O2, V, s)


_settings = settings(max_examples=300, deadline=None,
                     suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@_settings
@given(batch=_batch)
def test_envelope_consistent(batch):
    _envelope_check(_ENVELOPE_PARAMS["consistent"], batch)


@_settings
@given(batch=_batch)
def test_envelope_paper_solvable_region(batch):
    _envelope_check(_ENVELOPE_PARAMS["paper"], batch)


@pytest.mark.parametrize("model", ["consistent", "paper"])
def test_envelope_dense_sweep(model):
    """The same checks on 20 000 random states per model (fixed seed)."""
    p = _ENVELOPE_PARAMS[model]
    rng = np.random.default_rng(3)
    N = 20_000
    d = rng.normal(size=(N, 3))
    V = d / np.linalg.norm(d, axis=1, keepdims=True) * V_MAX * rng.random(N)[:, None] ** (1 / 3)
    O1, O2 = (rng.uniform(0.3, 1.0, N) * p.mixer.omega_max for _ in range(2))
    if model == "paper":
        V[:, 2] = np.maximum(V[:, 2], -PAPER_CLIMB_LAMBDA * O1 * p.duct.radius)
    s = run(p, O1, O2, V)
    res = float(np.max(np.abs(np.asarray(s.residual))))
    MAX_RESIDUAL[model] = max(MAX_RESIDUAL.get(model, 0.0), res)
    assert res < RES
    assert np.all(np.asarray(s.mdot) > 0)
    check_against_reference(p, O1, O2, V, s)


def test_paper_model_has_no_solution_in_fast_climb(paper_params):
    """Where the residual of the printed model is large, the printed system really has no
    real solution: with W1 the (unique, positive) root of line 1 in axial climb, the lower
    rotor's energy balance with W_e from the momentum line is a concave quadratic in W2
    whose maximum is negative.

    Equal speeds: the boundary is at V_ax ≈ 0.040 Ω R (1.66 m/s at 0.3 ω_max, 5.5 m/s at
    ω_max); over the envelope it is as low as 0.0333 Ω_upper R (Ω_lower/Ω_upper ≈ 1.3).
    """
    p = paper_params
    rp, R, rho, kd = p.rotor, p.duct.radius, p.env.rho, p.duct.k_duct
    S = math.pi * R**2
    h = 0.5 * rho * S
    K = rp.n_blades * rho * rp.chord * rp.lift_slope * R**3 / 4
    c0 = 2 * rp.theta0 / 3 - rp.theta_rw / 2
    f = _single(p)
    for O, lam_ok, lam_bad in [(251.3, 0.03, 0.045), (500.0, 0.03, 0.045),
                               (837.8, 0.03, 0.045)]:
        assert float(jnp.max(jnp.abs(f(O, O, jnp.array([0.0, 0.0, -lam_ok * O * R])).residual))) \
            < RES
        a0 = lam_bad * O * R
        s = f(O, O, jnp.array([0.0, 0.0, -a0]))
        assert float(jnp.max(jnp.abs(s.residual))) > 1e-3
        # line 1 by hand: K c0 Ω² − K Ω W/R = h (W² − a0²), positive root
        b = K * O / R
        W1 = (-b + math.sqrt(b * b + 4 * h * (K * c0 * O**2 + h * a0**2))) / (2 * h)
        assert float(s.W1) == pytest.approx(W1, rel=1e-12)
        T1 = K * c0 * O**2 - b * W1
        mdot = rho * S * W1

        def g(W2, T1=T1, mdot=mdot, W1=W1, a0=a0, O=O):
            T2 = K * c0 * O**2 - K * O * W2 / R
            We = a0 + (1 + kd) * (T1 + T2) / mdot
            return T2 * W2 - 0.5 * mdot * (We**2 - W1**2)

        xs = np.linspace(-100.0, 100.0, 9)
        A, B, C = np.polyfit(xs, [g(x) for x in xs], 2)
        assert A < 0
        assert C - B * B / (4 * A) < 0  # the maximum over all real W2


# ------------------------------------------------------------------------------------------
# hover Jacobian


@pytest.mark.parametrize("model", ["consistent", "paper"])
@pytest.mark.parametrize("axes", ["rigid", "paper"])
def test_hover_jacobian_finite_and_matches_fd_along_axis(params, model, axes):
    p = params.replace(**{"duct.momentum_model": model, "duct.hub_moment_axes": axes})
    O1, O2 = 470.0, 430.0
    J = np.asarray(JAC(p, O1, O2, jnp.zeros(3)))
    assert J.shape == (6, 3)
    assert np.all(np.isfinite(J))
    h = 1e-4
    s = run(p, O1, O2, [[0.0, 0.0, h], [0.0, 0.0, -h]])
    f = np.concatenate([np.asarray(s.force), np.asarray(s.moment)], axis=1)
    fd = (f[0] - f[1]) / (2 * h)
    np.testing.assert_allclose(J[:, 2], fd, rtol=1e-6, atol=1e-8 * np.max(np.abs(fd)))
    # descending (w > 0) raises the thrust T, and F_z = −T: dF_z/dw < 0
    assert J[2, 2] < 0


@pytest.mark.parametrize(("k_t", "k_ram"), [(0.5, 1.0), (0.3, 0.6), (0.0, 1.0), (0.75, 0.2)])
def test_hover_ram_drag_derivative(params, k_t, k_ram):
    p = params.replace(**{"duct.k_t": k_t, "duct.k_ram": k_ram})
    O1 = O2 = 450.0
    J = np.asarray(JAC(p, O1, O2, jnp.zeros(3)))
    mdot = float(DF(p, O1, O2, jnp.zeros(3)).mdot)
    expected = -k_ram * mdot * (1 - k_t)
    assert J[0, 0] == pytest.approx(expected, rel=1e-12)
    assert J[1, 1] == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose([J[0, 1], J[1, 0], J[0, 2], J[1, 2]], 0.0, atol=1e-14)


def test_hover_jacobian_is_the_near_axial_climb_limit(params):
    """The convention at V_a = 0 (α = π/2): the hover Jacobian is the limit of near-axial
    *climb* perturbations (κ → 1 − k_t), not of descent (κ → 1, c = cos²α) nor of edgewise
    flight (κ = cos(k_t π/2)); the deflection law makes these directional limits differ."""
    p = params
    O = 450.0
    J00 = float(JAC(p, O, O, jnp.zeros(3))[0, 0])
    mdot0 = float(DF(p, O, O, jnp.zeros(3)).mdot)
    h, u = 1e-7, 1e-6
    Fx = np.asarray(run(p, O, O, [[h, 0, -1e-3], [-h, 0, -1e-3], [h, 0, 1e-3], [-h, 0, 1e-3],
                                  [u, 0, 0]]).force[:, 0])
    assert (Fx[0] - Fx[1]) / (2 * h) == pytest.approx(J00, rel=1e-3)  # climb side
    assert (Fx[2] - Fx[3]) / (2 * h) == pytest.approx(-p.duct.k_ram * mdot0, rel=1e-3)  # descent
    # edgewise ray: F_x(u) / u → −k_ram ṁ cos(k_t π/2)
    assert Fx[4] / u == pytest.approx(
        -p.duct.k_ram * mdot0 * math.cos(p.duct.k_t * math.pi / 2), rel=1e-4)


# ------------------------------------------------------------------------------------------
# signs


@pytest.mark.parametrize("model", ["consistent", "paper"])
def test_descent_raises_climb_lowers_thrust(params, model):
    p = both_models(params)[model]
    f = _single(p)
    for O in (300.0, 500.0, 800.0):
        climb = PAPER_CLIMB_LAMBDA * O * p.duct.radius * 0.99
        T_hover = float(f(O, O, jnp.zeros(3)).T)
        T_desc = float(f(O, O, jnp.array([0.0, 0.0, 2.0])).T)
        T_climb = float(f(O, O, jnp.array([0.0, 0.0, -climb])).T)
        assert T_desc > T_hover > T_climb
        # monotone over a grid of axial speeds (climb in the solvable range for "paper")
        w = np.linspace(-climb, V_MAX, 80)
        Vw = np.stack([0 * w, 0 * w, w], axis=1)
        T = np.asarray(run(p, O, O, Vw).T)
        assert np.all(np.diff(T) > 0)
        # also in forward flight
        T_fd = float(f(O, O, jnp.array([5.0, 0.0, 1.0])).T)
        T_fc = float(f(O, O, jnp.array([5.0, 0.0, -0.5 * climb])).T)
        assert T_fd > float(f(O, O, jnp.array([5.0, 0.0, 0.0])).T) > T_fc


@pytest.mark.parametrize("model", ["consistent", "paper"])
def test_ram_drag_opposes_edgewise_motion(params, model):
    p = both_models(params)[model]
    rng = np.random.default_rng(11)
    N = 200
    ang = rng.uniform(0, 2 * np.pi, N)
    sp = rng.uniform(0.5, 10.0, N)
    w = rng.uniform(-1.0, 3.0, N)
    V = np.stack([sp * np.cos(ang), sp * np.sin(ang), w], axis=1)
    O = rng.uniform(300.0, 800.0, N)
    s = run(p, O, O, V)
    F = np.asarray(s.force)
    dot = F[:, 0] * V[:, 0] + F[:, 1] * V[:, 1]
    cross = F[:, 0] * V[:, 1] - F[:, 1] * V[:, 0]
    assert np.all(dot < 0)  # opposes the motion
    np.testing.assert_allclose(cross, 0.0, atol=1e-12 * np.max(np.abs(F)))  # antiparallel
    # pure forward flight: F_x < 0, F_y = 0
    s1 = DF(p, 500.0, 500.0, jnp.array([6.0, 0.0, 0.0]))
    assert float(s1.force[0]) < 0 and float(s1.force[1]) == 0.0
    # no ram drag in purely axial flow
    s2 = DF(p, 500.0, 500.0, jnp.array([0.0, 0.0, 3.0]))
    np.testing.assert_array_equal(np.asarray(s2.force[:2]), 0.0)


@pytest.mark.parametrize("model", ["consistent", "paper"])
def test_yaw_moment_sign(params, model):
    """Upper rotor turns about −z_b, its drag torque reacts on the body about +z_b:
    M_z = Q1 − Q2 (eq. 12), so Ω_upper > Ω_lower gives M_z > 0.

    In the "paper" model the lower rotor works in the upper's accelerated wake (larger λ,
    less torque at the same Ω), so M_z > 0 already at equal speeds and the yaw trim needs
    Ω_upper < Ω_lower; M_z still rises with Ω_upper − Ω_lower.
    """
    p = both_models(params)[model]
    assert SPIN == (-1.0, 1.0)
    f = _single(p)
    split = np.linspace(-150.0, 150.0, 31)

    def g(d, V):
        return run(p, 500.0 + d, 500.0 - d, V).moment[:, 2]

    for V in ((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (0.0, 3.0, 1.0)):
        V = jnp.asarray(V)
        up = f(560.0, 440.0, V)
        assert float(up.moment[2]) > 0
        assert float(up.moment[2]) == pytest.approx(float(up.Q1 - up.Q2), rel=1e-14)
        assert float(up.Q1) > 0 and float(up.Q2) > 0  # drag torques oppose the rotation
        assert np.all(np.diff(np.asarray(g(split, V))) > 0)
        if model == "consistent":
            # one disc flow: the torques are antisymmetric in the split, zero at equal speeds
            down = f(440.0, 560.0, V)
            assert float(down.moment[2]) == pytest.approx(-float(up.moment[2]), rel=1e-12)
            assert float(f(500.0, 500.0, V).moment[2]) == pytest.approx(0.0, abs=1e-15)
        else:
            assert float(f(500.0, 500.0, V).moment[2]) > 0


def test_hub_moments_rigid_vs_paper_axes(params):
    rigid = params
    paper = params.replace(**{"duct.hub_moment_axes": "paper"})
    assert rigid.duct.hub_moment_axes == "rigid"
    Vf = jnp.array([6.0, 0.0, 0.0])
    Vs = jnp.array([0.0, 6.0, 0.0])
    # equal speeds: counter-rotation cancels the hub moments in either reading
    for p in (rigid, paper):
        for V in (Vf, Vs, jnp.array([4.0, -3.0, 1.0])):
            m = np.asarray(DF(p, 500.0, 500.0, V).moment)
            np.testing.assert_allclose(m, 0.0, atol=1e-14)
    # unequal speeds, forward flight: rigid → rolling moment, paper → pitching moment
    mr = np.asarray(DF(rigid, 600.0, 400.0, Vf).moment)
    mp = np.asarray(DF(paper, 600.0, 400.0, Vf).moment)
    assert abs(mr[0]) > 1e-3 and mr[1] == 0.0
    assert abs(mp[1]) > 1e-3 and mp[0] == 0.0
    # the upper rotor (spin about −z_b) dominates: forward flight makes its +y side
    # advancing; more lift at +y rolls the body about −x
    assert mr[0] < 0
    # the paper reading is the rigid one with the axes swapped and the sign of (L1 − L2)
    np.testing.assert_allclose(mp[1], -mr[0], rtol=1e-14)
    assert mr[2] == pytest.approx(mp[2], rel=1e-14)  # yaw unaffected
    # sideways flight: rigid → pitching, paper → rolling
    mr = np.asarray(DF(rigid, 600.0, 400.0, Vs).moment)
    mp = np.asarray(DF(paper, 600.0, 400.0, Vs).moment)
    assert abs(mr[1]) > 1e-3 and mr[0] == 0.0
    assert abs(mp[0]) > 1e-3 and mp[1] == 0.0
    np.testing.assert_allclose(mp[0], -mr[1], rtol=1e-14)


# ------------------------------------------------------------------------------------------
# blade element against strip theory


def _strip_theory(p, Omega, W, ut, vt, spin, nr=8, npsi=16):
    """Quadrature of the small-angle blade element: per blade at radius r and azimuth ψ
    (position (r cos ψ, r sin ψ), moving along spin·(−sin ψ, cos ψ)),
    U_T = Ωr + spin(−u sin ψ + v cos ψ) (air from ahead of the blade), U_P = W,
    dT = ½ρcC_a(θ U_T² − U_P U_T) dr, dQ = ½ρc(C_a(θ U_T U_P − U_P²) + C_d U_T²) r dr,
    moment of −dT ẑ at the blade element: r dT (−sin ψ, cos ψ)."""
    rp, R, rho = p.rotor, p.duct.radius, p.env.rho
    x, wq = np.polynomial.legendre.leggauss(nr)
    r = 0.5 * R * (x + 1)
    wr = 0.5 * R * wq
    psi = 2 * np.pi * np.arange(npsi) / npsi
    rr, pp = np.meshgrid(r, psi, indexing="ij")
    ww = np.broadcast_to(wr[:, None], rr.shape) / npsi  # ψ-average
    theta = rp.theta0 - rp.theta_rw * rr / R
    UT = Omega * rr + spin * (-ut * np.sin(pp) + vt * np.cos(pp))
    UP = W
    dT = 0.5 * rho * rp.chord * rp.lift_slope * (theta * UT**2 - UP * UT)
    dQ = 0.5 * rho * rp.chord * (rp.lift_slope * (theta * UT * UP - UP**2)
                                 + rp.drag_coefficient * UT**2) * rr
    n = rp.n_blades
    T = n * np.sum(ww * dT)
    Q = n * np.sum(ww * dQ)
    L = n * np.sum(ww * rr * dT * -np.sin(pp))
    M = n * np.sum(ww * rr * dT * np.cos(pp))
    return T, Q, L, M


@pytest.mark.parametrize("spin", [-1.0, 1.0])
@pytest.mark.parametrize(("Omega", "W", "ut", "vt"), [
    (500.0, 15.0, 0.0, 0.0), (500.0, 15.0, 6.0, 0.0), (700.0, 20.0, 0.0, -5.0),
    (300.0, 5.0, 3.0, 4.0), (838.0, -2.0, -7.0, 2.0),
])
def test_blade_element_against_strip_theory(params, Omega, W, ut, vt, spin):
    T, Q, L, M = (float(x) for x in blade_element(params, Omega, W, ut, vt, spin))
    Tr, Qr, Lr, Mr = _strip_theory(params, Omega, W, ut, vt, spin)
    scale = abs(Tr) + 1.0
    assert T == pytest.approx(Tr, rel=1e-12, abs=1e-12 * scale)
    assert Q == pytest.approx(Qr, rel=1e-12, abs=1e-13)
    assert L == pytest.approx(Lr, rel=1e-12, abs=1e-13)
    assert M == pytest.approx(Mr, rel=1e-12, abs=1e-13)


def test_blade_element_finite_at_zero_speed(params):
    out = blade_element(params, 0.0, 3.0, 2.0, 1.0, 1.0)
    assert all(np.isfinite(float(x)) for x in out)


@pytest.mark.parametrize(("model", "O1", "O2", "V"), [
    ("consistent", 0.0, 0.0, (0.0, 0.0, 0.0)),
    ("paper", 0.0, 0.0, (0.0, 0.0, 0.0)),
    ("paper", 400.0, 0.0, (0.0, 0.0, 0.0)),
    ("paper", 400.0, 0.0, (0.0, 0.0, -1.0)),
])
def test_stopped_rotor_is_finite(params, model, O1, O2, V):
    s = DF(both_models(params)[model], O1, O2, jnp.asarray(V))
    for leaf in jax.tree_util.tree_leaves(s):
        assert np.all(np.isfinite(np.asarray(leaf)))
