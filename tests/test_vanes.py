"""Control vanes (``tandemarm.model.vanes``, paper eqs 13–15).

References: symmetry of a symmetric (NACA 0012) section, the finite-span lift slope
a = a0 / (1 + a0/(π e AR)) (Prandtl lifting line), the flat-plate polar past stall
(C_l = C_d,max sin α cos α), finite differences, and eq. (15) evaluated by hand.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tandemarm.model.vanes import vane_force, vane_polar

POLAR = jax.jit(jax.vmap(vane_polar, in_axes=(None, 0)))
DPOLAR = jax.jit(jax.vmap(jax.jacfwd(lambda p, a: jnp.stack(vane_polar(p, a)), argnums=1),
                          in_axes=(None, 0)))
D2POLAR = jax.jit(jax.vmap(jax.jacfwd(jax.jacfwd(lambda p, a: jnp.stack(vane_polar(p, a)),
                                                 argnums=1), argnums=1), in_axes=(None, 0)))
FORCE = jax.jit(jax.vmap(vane_force, in_axes=(None, 0, 0, 0)))


def finite_span_slope(p) -> float:
    vp = p.vane
    return vp.lift_slope_2d / (1 + vp.lift_slope_2d / (math.pi * vp.oswald * vp.aspect_ratio))


def alpha_grid(p) -> np.ndarray:
    s = p.vane.stall
    a = np.linspace(-math.pi, math.pi, 4001)
    return np.concatenate([a, [0.0, s, -s, math.pi / 4, math.pi / 2, -math.pi / 2, 1e-9]])


# ------------------------------------------------------------------------------------------
# polar


def test_polar_symmetry(params):
    a = alpha_grid(params)
    cl, cd = (np.asarray(x) for x in POLAR(params, a))
    cln, cdn = (np.asarray(x) for x in POLAR(params, -a))
    np.testing.assert_allclose(cln, -cl, rtol=0, atol=1e-15)  # C_l odd
    np.testing.assert_allclose(cdn, cd, rtol=0, atol=1e-15)  # C_d even
    assert float(vane_polar(params, 0.0)[0]) == 0.0


def test_polar_drag_at_least_profile_drag(params):
    a = alpha_grid(params)
    _, cd = POLAR(params, a)
    cd0 = params.vane.drag_coefficient_0
    assert np.all(np.asarray(cd) >= cd0 - 1e-15)
    assert float(vane_polar(params, 0.0)[1]) == pytest.approx(cd0, rel=1e-14)
    # drag grows with |α| up to 90° (flat plate broadside)
    a = np.linspace(0.0, math.pi / 2, 500)
    assert np.all(np.diff(np.asarray(POLAR(params, a)[1])) > 0)


def test_polar_slope_at_zero_close_to_finite_span(params):
    """Within 1 % of a0/(1 + a0/(π e AR)) — the implemented value is 0.48 % below it, see
    the strict test below."""
    h = 1e-6
    cl = np.asarray(POLAR(params, np.array([h, -h]))[0])
    slope = (cl[0] - cl[1]) / (2 * h)
    a = finite_span_slope(params)
    assert a == pytest.approx(4.2665, abs=1e-4)  # 5.7/(1 + 5.7/(π·0.9·6))
    assert slope == pytest.approx(a, rel=1e-2)
    # jacfwd agrees with the difference quotient
    assert float(DPOLAR(params, np.array([0.0]))[0, 0]) == pytest.approx(slope, rel=1e-8)


def test_polar_slope_at_zero_equals_finite_span(params):
    h = 1e-6
    cl = np.asarray(POLAR(params, np.array([h, -h]))[0])
    slope = (cl[0] - cl[1]) / (2 * h)
    assert slope == pytest.approx(finite_span_slope(params), rel=1e-6)


def test_polar_linear_range(params):
    a = finite_span_slope(params)
    vp = params.vane
    alpha = np.radians(np.linspace(-2.0, 2.0, 41))
    alpha = alpha[alpha != 0]
    cl, cd = (np.asarray(x) for x in POLAR(params, alpha))
    np.testing.assert_allclose(cl / (a * alpha), 1.0, atol=1e-2)
    # lifting-line induced drag on top of the profile drag
    cd_ref = vp.drag_coefficient_0 + (a * alpha) ** 2 / (math.pi * vp.oswald * vp.aspect_ratio)
    np.testing.assert_allclose(cd, cd_ref, rtol=2e-2)
    # C_l peaks before the stall angle and falls after it
    alpha = np.radians(np.linspace(0.0, 30.0, 301))
    cl = np.asarray(POLAR(params, alpha)[0])
    i = int(np.argmax(cl))
    assert 0.5 * vp.stall < alpha[i] <= vp.stall  # 8.5° for a 10° stall
    assert cl[i] > 0.8 * a * alpha[i]  # C_l,max = 0.54, 86 % of the linear value there


@pytest.mark.parametrize("deg", [30.0, 45.0, 60.0, 90.0, 135.0, -45.0])
def test_polar_flat_plate_past_stall(params, deg):
    vp = params.vane
    x = math.radians(deg)
    cl, cd = (float(v) for v in vane_polar(params, x))
    assert cl == pytest.approx(vp.drag_max * math.sin(x) * math.cos(x), rel=1e-9, abs=1e-12)
    assert cd == pytest.approx(vp.drag_coefficient_0 + vp.drag_max * math.sin(x) ** 2, rel=1e-9)
    if deg == 45.0:
        assert cl == pytest.approx(vp.drag_max / 2, rel=1e-9)  # 0.61 for C_d,max = 1.22


def test_polar_smooth(params):
    a = alpha_grid(params)
    d = np.asarray(DPOLAR(params, a))
    d2 = np.asarray(D2POLAR(params, a))
    assert np.all(np.isfinite(d)) and np.all(np.isfinite(d2))
    # jacfwd against central differences everywhere, through the stall blend
    h = 1e-6
    cl_p, cd_p = (np.asarray(x) for x in POLAR(params, a + h))
    cl_m, cd_m = (np.asarray(x) for x in POLAR(params, a - h))
    np.testing.assert_allclose(d[:, 0], (cl_p - cl_m) / (2 * h), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(d[:, 1], (cd_p - cd_m) / (2 * h), rtol=1e-6, atol=1e-7)
    # no jumps: on a fine grid neighbouring values differ by at most max|C_l'|·step
    fine = np.linspace(-math.pi / 2, math.pi / 2, 20001)
    cl = np.asarray(POLAR(params, fine)[0])
    slope_max = float(np.max(np.abs(np.asarray(DPOLAR(params, fine))[:, 0])))
    assert slope_max < 10.0
    assert np.max(np.abs(np.diff(cl))) <= 1.001 * slope_max * (fine[1] - fine[0])


# ------------------------------------------------------------------------------------------
# vane force, eq. (15)


def test_vane_force_axial_exit_flow(params):
    vp, rho = params.vane, params.env.rho
    delta = np.radians(np.linspace(-25.0, 25.0, 51))
    We = np.full_like(delta, 19.5)
    F = np.asarray(FORCE(params, delta, np.zeros_like(delta), We))
    cl, cd = (np.asarray(x) for x in POLAR(params, delta))
    q = 0.5 * rho * We**2 * vp.span * vp.chord
    np.testing.assert_array_equal(F[:, 0], 0.0)
    np.testing.assert_allclose(F[:, 1], vp.count * q * cl, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(F[:, 2], vp.count * q * cd, rtol=1e-14, atol=1e-14)
    # a deflected vane pushes sideways (+y for δ > 0) and always drags down (+z)
    assert np.all(np.sign(F[:, 1]) == np.sign(delta))
    assert np.all(F[:, 2] > 0)
    # S_v = span · chord = 0.015 m² per vane, two vanes per duct
    assert vp.span * vp.chord == pytest.approx(0.015)
    assert vp.count == 2


def test_vane_force_with_lateral_flow_by_hand(params):
    vp, rho = params.vane, params.env.rho
    rng = np.random.default_rng(5)
    N = 300
    delta = rng.uniform(-0.45, 0.45, N)
    v = rng.uniform(-8.0, 8.0, N)
    w = rng.uniform(5.0, 30.0, N)
    v[:3] = [3.0, -3.0, 5.0]
    w[:3] = [20.0, 20.0, 5.0]
    delta[:3] = [0.0, 0.0, -math.pi / 4]  # the last: α_v = 0, pure drag along the flow
    F = np.asarray(FORCE(params, delta, v, w))
    # eq. (13)–(15) by hand
    ae = np.arctan2(v, w)
    av = ae + delta
    cl, cd = (np.asarray(x) for x in POLAR(params, av))
    q = 0.5 * rho * (v**2 + w**2) * vp.span * vp.chord
    L, D = q * cl, q * cd
    n = vp.count
    ref = np.stack([0 * L, n * (L * np.cos(ae) + D * np.sin(ae)),
                    n * (-L * np.sin(ae) + D * np.cos(ae))], axis=1)
    np.testing.assert_allclose(F, ref, rtol=1e-13, atol=1e-13)
    # the same, seen in the flow frame: drag along the exit flow, lift across it
    e_flow = np.stack([0 * v, v, w], axis=1) / np.hypot(v, w)[:, None]
    e_perp = np.stack([0 * v, w, -v], axis=1) / np.hypot(v, w)[:, None]
    np.testing.assert_allclose(np.sum(F * e_flow, axis=1), n * D, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.sum(F * e_perp, axis=1), n * L, rtol=1e-12, atol=1e-12)
    # α_v = 0 (δ = −α_e): no lift, the force is drag along the flow
    np.testing.assert_allclose(F[2, 1] / F[2, 2], v[2] / w[2], rtol=1e-12)
    # magnitude n q √(C_l² + C_d²)
    np.testing.assert_allclose(np.linalg.norm(F, axis=1), n * q * np.hypot(cl, cd), rtol=1e-12)


def test_vane_force_mirror_symmetry(params):
    rng = np.random.default_rng(9)
    N = 200
    delta = rng.uniform(-0.45, 0.45, N)
    v = rng.uniform(-8.0, 8.0, N)
    w = rng.uniform(5.0, 30.0, N)
    F = np.asarray(FORCE(params, delta, v, w))
    Fm = np.asarray(FORCE(params, -delta, -v, w))
    np.testing.assert_allclose(Fm[:, 1], -F[:, 1], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(Fm[:, 2], F[:, 2], rtol=1e-13, atol=1e-13)
    # dynamic pressure: doubling the speed quadruples the force (angles unchanged)
    F2 = np.asarray(FORCE(params, delta, 2 * v, 2 * w))
    np.testing.assert_allclose(F2, 4 * F, rtol=1e-13, atol=1e-13)


def test_vane_force_jacobian_finite_in_flow(params):
    J = jax.jacfwd(lambda x: vane_force(params, x[0], x[1], x[2]))
    for x in ([0.0, 0.0, 19.5], [0.2, -3.0, 15.0], [-0.4, 6.0, 8.0]):
        Jx = np.asarray(J(jnp.array(x)))
        assert np.all(np.isfinite(Jx))
        h = 1e-6
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            fd = (np.asarray(vane_force(params, *(np.array(x) + e)))
                  - np.asarray(vane_force(params, *(np.array(x) - e)))) / (2 * h)
            np.testing.assert_allclose(Jx[:, k], fd, rtol=1e-6, atol=1e-7)


def test_vane_force_jacobian_at_zero_exit_flow(params):
    J = np.asarray(jax.jacfwd(lambda x: vane_force(params, 0.1, x[0], x[1]))(jnp.zeros(2)))
    assert np.all(np.isfinite(J))


def test_vane_force_trig_free_form_is_the_written_one(params):
    """cos α_e, sin α_e as w/√(v² + w²), v/√(v² + w²) (the loops compiled as one function)
    give the written form's force (libm's cos and sin of α_e = atan2(v, w)) to rounding,
    over exit flows of every direction and scale and with no flow at all."""
    rng = np.random.default_rng(5)
    n = 500
    v = rng.normal(0, 10, n) * 10.0 ** rng.uniform(-6, 0, n)
    w = rng.normal(10, 10, n)
    v[:3], w[:3] = [0.0, 0.0, 3.0], [0.0, 12.0, 0.0]
    d = rng.normal(0, 0.3, n)
    f = jax.jit(jax.vmap(lambda d, v, w: (vane_force(params, d, v, w),
                                          vane_force(params, d, v, w, trig_free=True))))
    a, b = f(jnp.asarray(d), jnp.asarray(v), jnp.asarray(w))
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)
    assert np.all(np.asarray(b)[0] == 0.0)  # no flow, no force
