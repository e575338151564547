"""The assembled plant ẋ = f(params, x, u, env) (``tandemarm.model.plant``).

References built here, independently of ``tandemarm.model.rotations``:

* the ZYX rotation R = R_z(ψ) R_y(θ) R_x(φ) from elementary rotations in NumPy, and the
  Euler kinematics checked through the defining property Rᵀ Ṙ = [ω]× (Ṙ by central
  differences of R along Φ̇), so ẋ[3:6] is checked without writing W(φ, θ) down again;
* a single rigid body (Newton–Euler in body axes) for the vehicle with the arm made
  negligible (link masses 1e-9 kg, inertias 1e-12 kg m²):
  v̇ = F/m + g_b − ω × v,  ω̇ = I⁻¹ (M − ω × I ω);
* free fall: with the rotors stopped and at rest, every body accelerates with g and nothing
  rotates, whatever the arm posture (uniform gravity exerts no moment about the COM).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tandemarm
from tandemarm.model import multibody as mb
from tandemarm.model.plant import N_INPUT, N_STATE, Env, aero_wrench, hover_state, mixer, plant

P = tandemarm.load_params()
G = P.env.g

_plant_jit = jax.jit(plant, static_argnames="joint_mode")


def _plant(params, x, u, env):
    # always the same call signature and dtypes (one compile, shared with test_trim.py)
    return _plant_jit(params, x, u, env, joint_mode="torque")


_plant_batch = jax.jit(jax.vmap(plant, in_axes=(None, 0, 0, None)))
_plant_jac = jax.jit(jax.jacfwd(plant, argnums=(1, 2)))
_forward_dynamics = jax.jit(mb.forward_dynamics)


@jax.jit
def _aero(params, x, u, env):
    omega, delta = mixer(params, u[0:4])
    return aero_wrench(params, x, omega, delta, env).wrench


def _rot_np(phi: float, theta: float, psi: float) -> np.ndarray:
    """Body-to-earth ZYX rotation from elementary rotations (independent reference)."""
    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    return rz(psi) @ ry(theta) @ rx(phi)


def _random_state(rng: np.random.Generator) -> np.ndarray:
    """A state in flight: moderate velocities, |θ| < 35°, joints inside their limits."""
    x = np.zeros(N_STATE)
    x[0:3] = rng.uniform(-5, 5, 3)
    x[3:6] = rng.uniform([-0.6, -0.6, -np.pi], [0.6, 0.6, np.pi])
    x[6:9] = rng.uniform(-2, 2, 3)
    x[9:12] = rng.uniform(-1, 1, 3)
    x[12:15] = rng.uniform(P.arm.q_min + 0.1, P.arm.q_max - 0.1)
    x[15:18] = rng.uniform(-2, 2, 3)
    return x


def _random_input(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.uniform([0.8, -0.5, -0.5, -0.2], [1.0, 0.5, 0.5, 0.2]),
                           rng.uniform(-0.5, 0.5, 3)])


def _env(rng: np.random.Generator) -> Env:
    return Env(jnp.asarray(rng.uniform(-2, 2, 3)), jnp.asarray(0.2, dtype=float))


# ----------------------------------------------------------------------------------------
# transformations: jit, vmap, jacfwd


def test_plant_jit_shape_and_finite():
    rng = np.random.default_rng(0)
    for _ in range(3):
        xdot = _plant(P, jnp.asarray(_random_state(rng)), jnp.asarray(_random_input(rng)),
                      _env(rng))
        assert xdot.shape == (N_STATE,) and xdot.dtype == jnp.float64
        assert np.all(np.isfinite(np.asarray(xdot)))


def test_plant_vmap_equals_loop():
    rng = np.random.default_rng(1)
    xs = np.stack([_random_state(rng) for _ in range(8)])
    us = np.stack([_random_input(rng) for _ in range(8)])
    env = _env(rng)
    batch = np.asarray(_plant_batch(P, jnp.asarray(xs), jnp.asarray(us), env))
    assert batch.shape == (8, N_STATE)
    loop = np.stack([np.asarray(_plant(P, jnp.asarray(x), jnp.asarray(u), env))
                     for x, u in zip(xs, us, strict=True)])
    np.testing.assert_allclose(batch, loop, rtol=1e-12, atol=1e-12)
    assert np.ptp(batch[:, 6]) > 0  # the rows differ


@pytest.mark.slow  # compiling the forward-mode Jacobian of the plant takes ~15-20 s
def test_plant_jacfwd_matches_central_differences():
    """∂f/∂x (18×18) and ∂f/∂u (18×7) by forward AD against central differences."""
    rng = np.random.default_rng(2)
    x, u, env = _random_state(rng), _random_input(rng), _env(rng)
    Jx, Ju = (np.asarray(J) for J in _plant_jac(P, jnp.asarray(x), jnp.asarray(u), env))
    assert Jx.shape == (N_STATE, N_STATE) and Ju.shape == (N_STATE, N_INPUT)
    assert np.all(np.isfinite(Jx)) and np.all(np.isfinite(Ju))

    def fd(z0, which):
        cols = []
        for k in range(len(z0)):
            h = 1e-6 * max(1.0, abs(z0[k]))
            zp, zm = z0.copy(), z0.copy()
            zp[k] += h
            zm[k] -= h
            args = [(zp, u), (zm, u)] if which == "x" else [(x, zp), (x, zm)]
            fp, fm = (np.asarray(_plant(P, jnp.asarray(a), jnp.asarray(b), env))
                      for a, b in args)
            cols.append((fp - fm) / (2 * h))
        return np.stack(cols, axis=1)

    for J, Jfd, name in ((Jx, fd(x, "x"), "df/dx"), (Ju, fd(u, "u"), "df/du")):
        err = np.max(np.abs(J - Jfd))
        assert err <= 1e-6 * max(1.0, np.max(np.abs(Jfd))), f"{name}: max |AD − FD| = {err:.2e}"


# ----------------------------------------------------------------------------------------
# kinematic rows


def test_kinematic_rows():
    """ẋ[0:3] = R v (earth-frame velocity); Euler rates with Rᵀ Ṙ = [ω]×; ẋ[12:15] = q̇."""
    rng = np.random.default_rng(3)
    for _ in range(4):
        x, u, env = _random_state(rng), _random_input(rng), _env(rng)
        xdot = np.asarray(_plant(P, jnp.asarray(x), jnp.asarray(u), env))
        Phi, v, w = x[3:6], x[6:9], x[9:12]
        R = _rot_np(*Phi)
        np.testing.assert_allclose(xdot[0:3], R @ v, rtol=0, atol=1e-13)
        h = 1e-6
        Rdot = (_rot_np(*(Phi + h * xdot[3:6])) - _rot_np(*(Phi - h * xdot[3:6]))) / (2 * h)
        Wx = R.T @ Rdot
        skew_w = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        np.testing.assert_allclose(Wx, skew_w, rtol=0, atol=1e-8)
        np.testing.assert_array_equal(xdot[12:15], x[15:18])


# ----------------------------------------------------------------------------------------
# rigid-body limit: the arm made negligible

P_NO_ARM = P.replace(**{"arm.link_mass": [1e-9] * 3,
                        "arm.link_inertia": [(1e-12 * np.eye(3)).tolist()] * 3})


def _rigid_body(F, M, v, w, g_b):
    m = P.vehicle.mass
    I = np.asarray(P.vehicle.inertia)
    vdot = F / m + g_b - np.cross(w, v)
    wdot = np.linalg.solve(I, M - np.cross(w, I @ w))
    return vdot, wdot


def test_forward_dynamics_without_arm_is_rigid_body():
    rng = np.random.default_rng(4)
    for _ in range(5):
        x = _random_state(rng)
        F, M = rng.normal(0, 20, 3), rng.normal(0, 2, 3)
        g_b = _rot_np(*x[3:6]).T @ np.array([0.0, 0.0, G])
        nu = np.concatenate([x[6:12], x[15:18]])
        Q = np.concatenate([F, M, np.zeros(3)])
        nudot = np.asarray(_forward_dynamics(P_NO_ARM, jnp.asarray(x[12:15]), jnp.asarray(nu),
                                             jnp.asarray(Q), jnp.asarray(g_b), 0.0))
        vdot, wdot = _rigid_body(F, M, x[6:9], x[9:12], g_b)
        np.testing.assert_allclose(nudot[0:3], vdot, rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(nudot[3:6], wdot, rtol=1e-7, atol=1e-7)


def test_plant_without_arm_is_rigid_body_under_its_aero_wrench():
    """The plant assembles aero + gravity + rigid body: v̇, ω̇ from the aero wrench alone."""
    rng = np.random.default_rng(5)
    for _ in range(3):
        x, u, env = _random_state(rng), _random_input(rng), Env.calm(0.0)
        u[4:7] = 0.0
        xj, uj = jnp.asarray(x), jnp.asarray(u)
        xdot = np.asarray(_plant(P_NO_ARM, xj, uj, env))
        W = np.asarray(_aero(P_NO_ARM, xj, uj, env))
        assert np.linalg.norm(W[0:3]) > 1.0  # the rotors are running
        g_b = _rot_np(*x[3:6]).T @ np.array([0.0, 0.0, G])
        vdot, wdot = _rigid_body(W[0:3], W[3:6], x[6:9], x[9:12], g_b)
        np.testing.assert_allclose(xdot[6:9], vdot, rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(xdot[9:12], wdot, rtol=1e-7, atol=1e-7)


# ----------------------------------------------------------------------------------------
# gravity

FALL_CASES = [((0.0, 0.0, 0.0), None), ((0.3, -0.2, 1.0), None),
              ((0.0, 0.0, 0.0), (0.7, 0.4, -1.2)), ((-0.4, 0.25, 2.0), (-0.5, 1.3, -0.3))]


@pytest.mark.parametrize(("euler", "q"), FALL_CASES)
def test_multibody_free_fall(euler, q):
    """No applied forces, at rest: ν̇ = (g_b, 0, 0) for any attitude and posture."""
    qq = np.asarray(P.arm.q0 if q is None else q)
    g_b = _rot_np(*euler).T @ np.array([0.0, 0.0, G])
    nudot = np.asarray(_forward_dynamics(P, jnp.asarray(qq), jnp.zeros(9), jnp.zeros(9),
                                         jnp.asarray(g_b), 0.3))
    np.testing.assert_allclose(nudot, np.concatenate([g_b, np.zeros(6)]), rtol=0, atol=1e-12)


@pytest.mark.parametrize(("euler", "q"), FALL_CASES)
def test_plant_free_fall_with_rotors_stopped(euler, q):
    """u_b = 0 (Ω = 0, δ = 0), joint torques 0, at rest, calm air: ẇ = g level, no rotation.

    Tilted: v̇ = R_bᵀ [0, 0, g]. With the arm at q0 (straight down) this is the brief's
    "falls with ẇ = g"; the other postures hold too (uniform gravity, no moment).
    """
    x = np.asarray(hover_state(P, None if q is None else jnp.asarray(q))).copy()
    x[3:6] = euler
    xdot = np.asarray(_plant(P, jnp.asarray(x), jnp.zeros(N_INPUT), Env.calm(0.2)))
    g_b = _rot_np(*euler).T @ np.array([0.0, 0.0, G])
    assert np.all(np.isfinite(xdot)), f"non-finite ẋ with the rotors stopped: {xdot}"
    np.testing.assert_allclose(xdot[6:9], g_b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(xdot[9:12], 0.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(xdot[15:18], 0.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(xdot[0:6], 0.0, rtol=0, atol=0)


def test_plant_hover_rotor_speed_balances_weight_roughly():
    """Sanity of signs: at u_alt ≈ 0.9 (Ω ≈ 450 rad/s), level, at rest, ẇ is near zero and
    rises (downward) when u_alt drops."""
    x = jnp.asarray(hover_state(P))
    env = Env.calm(0.0)
    w_lo = float(_plant(P, x, jnp.array([0.8, 0, 0, 0, 0, 0, 0.0]), env)[8])
    w_hi = float(_plant(P, x, jnp.array([1.0, 0, 0, 0, 0, 0, 0.0]), env)[8])
    assert w_lo > 0 > w_hi  # z down: less thrust, accelerate downwards
    assert abs(w_lo) < G and abs(w_hi) < G
