"""The fast multibody paths (composite-body mass matrix, one-pass bias, prescribed-joint solve)
against the general RNEA-over-directions path they replaced (``multibody._mass_and_bias_rnea``),
to round-off, over random postures, velocities, gravity directions and payloads; under
``jit``, ``vmap`` and ``jacfwd``."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tandemarm
from tandemarm.model import multibody as mb

P = tandemarm.load_params()


def _reference_fd(params, q, nu, Q, g_b, payload):
    M, h = mb._mass_and_bias_rnea(params, q, nu, g_b, payload)
    return jnp.linalg.solve(M, Q - h)


def _reference_prescribed(params, q, nu, qdd, W_b, g_b, payload):
    M, h = mb._mass_and_bias_rnea(params, q, nu, g_b, payload)
    r0 = h + M[:, 6:] @ qdd
    a6 = jnp.linalg.solve(M[:6, :6], W_b - r0[:6])
    return jnp.concatenate([a6, qdd]), r0[6:] + M[6:, :6] @ a6


def _cases(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield dict(q=jnp.asarray(rng.uniform(-2.5, 2.5, 3)), nu=jnp.asarray(rng.normal(size=9)),
                   g_b=jnp.asarray(rng.normal(size=3) * 5.0),
                   payload=jnp.asarray(rng.uniform(0.0, 0.5)),
                   Q=jnp.asarray(rng.normal(size=9) * 10.0), qdd=jnp.asarray(rng.normal(size=3)),
                   W_b=jnp.asarray(rng.normal(size=6) * 10.0))


def _rel(a, b) -> float:
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))


_mh = jax.jit(mb.mass_and_bias)
_mh_ref = jax.jit(mb._mass_and_bias_rnea)
_fd = jax.jit(mb.forward_dynamics)
_fd_ref = jax.jit(_reference_fd)
_fdp = jax.jit(mb.forward_dynamics_prescribed)
_fdp_ref = jax.jit(_reference_prescribed)


def test_mass_and_bias_equals_rnea_directions():
    for c in _cases(20):
        M, h = _mh(P, c["q"], c["nu"], c["g_b"], c["payload"])
        M0, h0 = _mh_ref(P, c["q"], c["nu"], c["g_b"], c["payload"])
        assert _rel(M, M0) < 1e-13
        assert _rel(h, h0) < 1e-13
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-15 * float(jnp.max(jnp.abs(M))))


def test_forward_dynamics_equals_general_path():
    for c in _cases(20, seed=1):
        args = (c["q"], c["nu"], c["Q"], c["g_b"], c["payload"])
        assert _rel(_fd(P, *args), _fd_ref(P, *args)) < 1e-12


def test_prescribed_equals_general_path():
    for c in _cases(20, seed=2):
        args = (c["q"], c["nu"], c["qdd"], c["W_b"], c["g_b"], c["payload"])
        a, tau = _fdp(P, *args)
        a0, tau0 = _fdp_ref(P, *args)
        assert _rel(a, a0) < 1e-12
        assert _rel(tau, tau0) < 1e-12
        np.testing.assert_array_equal(a[6:], c["qdd"])


@pytest.mark.heavy
@pytest.mark.parametrize("which", ["torque", "prescribed"])
def test_fast_paths_vmap_and_jacfwd(which):
    cs = list(_cases(4, seed=3))
    q = jnp.stack([c["q"] for c in cs])
    nu = jnp.stack([c["nu"] for c in cs])
    g = jnp.stack([c["g_b"] for c in cs])
    if which == "torque":
        u = jnp.stack([c["Q"] for c in cs])

        def f(q, nu, u, g):
            return mb.forward_dynamics(P, q, nu, u, g, 0.1)

        def f0(q, nu, u, g):
            return _reference_fd(P, q, nu, u, g, 0.1)
    else:
        u = jnp.stack([c["qdd"] for c in cs])

        def f(q, nu, u, g):
            return mb.forward_dynamics_prescribed(P, q, nu, u, jnp.ones(6), g, 0.1)[0]

        def f0(q, nu, u, g):
            return _reference_prescribed(P, q, nu, u, jnp.ones(6), g, 0.1)[0]
    out = jax.jit(jax.vmap(f))(q, nu, u, g)
    out0 = jax.vmap(f0)(q, nu, u, g)
    assert _rel(out, out0) < 1e-12
    J = jax.jit(jax.jacfwd(f, argnums=(0, 1)))(q[0], nu[0], u[0], g[0])
    J0 = jax.jacfwd(f0, argnums=(0, 1))(q[0], nu[0], u[0], g[0])
    for a, b in zip(J, J0, strict=True):
        assert _rel(a, b) < 1e-10


@pytest.mark.parametrize("solver", mb.SOLVERS)
def test_forward_dynamics_added_joint_inertia_and_precomputed_links(solver):
    """``joint_inertia_add`` solves (M + diag(0₆, d)) ν̇ = Q − h (the closed loop's implicit
    servo damping), by either solver; precomputed link inertias give the same ν̇ as the
    payload mass."""
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = jnp.asarray(rng.uniform(-1.5, 1.5, 3))
        nu = jnp.asarray(rng.standard_normal(9))
        Q = jnp.asarray(rng.standard_normal(9))
        g = jnp.asarray(rng.standard_normal(3) * 3.0)
        d = jnp.asarray(rng.uniform(0.0, 1e-2, 3))
        pay = float(rng.uniform(0.0, 0.2))
        M, h = mb._mass_and_bias_rnea(P, q, nu, g, pay)
        ref = np.linalg.solve(np.asarray(M) + np.diag(np.r_[np.zeros(6), d]), Q - h)
        got = mb.forward_dynamics(P, q, nu, Q, g, pay, d, solver)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)
        li = mb.link_inertias(P.arm, pay)
        np.testing.assert_array_equal(mb.forward_dynamics(P, q, nu, Q, g, li, solver=solver),
                                      mb.forward_dynamics(P, q, nu, Q, g, pay, solver=solver))
    with pytest.raises(ValueError, match="solver"):
        mb.forward_dynamics(P, q, nu, Q, g, solver="lu")


def test_fenced_stages_give_the_same_mass_matrix_and_bias():
    """The materialised stages of the one-function solver (``mass_and_bias(fence=True)``,
    what ``"gauss-jordan-fenced"`` uses) are the same M and h as the barriers' form, to
    rounding, under ``jit`` as in a loop and against Pinocchio-checked RNEA columns."""
    rng = np.random.default_rng(11)
    f0 = jax.jit(lambda q, nu, g: mb.mass_and_bias(P, q, nu, g, 0.1))
    f1 = jax.jit(lambda q, nu, g: mb.mass_and_bias(P, q, nu, g, 0.1, fence=True))
    for _ in range(5):
        q = jnp.asarray(rng.uniform(-1.5, 1.5, 3))
        nu = jnp.asarray(rng.standard_normal(9))
        g = jnp.asarray(rng.standard_normal(3) * 3.0)
        M0, h0 = f0(q, nu, g)
        M1, h1 = f1(q, nu, g)
        Mr, hr = mb._mass_and_bias_rnea(P, q, nu, g, 0.1)
        np.testing.assert_allclose(M1, M0, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(h1, h0, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(M1, Mr, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(h1, hr, rtol=1e-12, atol=1e-12)


def test_fence_tree_hands_back_the_same_tree_and_derivative():
    """``xla.fence_tree`` (one materialised array) returns the tree it was given, leaf for
    leaf and bit for bit, scalars broadcast with arrays of one shape, and its derivative is
    the identity (a + 0·a), so a fenced model has the Jacobians of the unfenced one."""
    from tandemarm import xla

    tree = {"a": (jnp.float64(1.5), jnp.array([2.0, -3.0])), "b": jnp.array([0.1, 7.0])}
    out = jax.jit(xla.fence_tree)(tree)
    assert jax.tree.structure(out) == jax.tree.structure(tree)
    for got, want in zip(jax.tree.leaves(out), jax.tree.leaves(tree), strict=True):
        np.testing.assert_array_equal(got, jnp.broadcast_to(want, (2,)))
    J = jax.jacfwd(lambda x: xla.fence_tree((x[0], x[1] * x[2]))[1])(jnp.array([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(J, [0.0, 3.0, 2.0])


def test_one_function_plant_is_the_written_one():
    """The plant as a loop compiled as one function evaluates it (the fenced block solve and
    the trig-free lip deflection, vane angle and Euler rates) is the written plant (Gauss-
    Jordan, libm's trig of every angle) to rounding, at random states in flight (wind, tilt,
    arm motion, rotor speeds around hover) and at the hover trim, with its aerodynamics."""
    from tandemarm.model.plant import Env, aero_wrench, plant_actuated
    from tandemarm.trim import hover_trim

    tr = hover_trim(P)
    rng = np.random.default_rng(3)
    n = 41
    x = np.tile(np.asarray(tr.x, float), (n, 1))
    x[1:, 3:6] += rng.normal(0, 0.3, (n - 1, 3))
    x[1:, 6:12] += rng.normal(0, 3.0, (n - 1, 6)) * 10.0 ** rng.uniform(-9, 0, (n - 1, 1))
    x[1:, 12:15] += rng.normal(0, 0.5, (n - 1, 3))
    x[1:, 15:18] += rng.normal(0, 1.0, (n - 1, 3))
    live = (np.arange(n) > 0)[:, None]  # row 0: the hover trim itself
    om = np.asarray(tr.omega) * (1 + 0.1 * rng.standard_normal((n, 4)) * live)
    de = rng.normal(0, 0.2, (n, 2)) * live
    wind = rng.normal(0, 4, (n, 3)) * live
    uj = rng.normal(0, 0.5, (n, 3))

    def both(x, om, de, wind, uj):
        env = Env(wind, jnp.asarray(0.1))
        return (plant_actuated(P, x, om, de, uj, env)[0],
                plant_actuated(P, x, om, de, uj, env, solver=mb.ONE_FUNCTION_SOLVER)[0],
                aero_wrench(P, x, om, de, env), aero_wrench(P, x, om, de, env, trig_free=True))

    ref, one, a0, a1 = jax.jit(jax.vmap(both))(*(jnp.asarray(v) for v in (x, om, de, wind, uj)))
    np.testing.assert_allclose(one, ref, rtol=1e-11, atol=1e-12)
    for u, v in zip(a0, a1, strict=True):
        np.testing.assert_allclose(np.asarray(v), np.asarray(u), rtol=1e-12, atol=1e-12)
