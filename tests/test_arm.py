"""Arm inverse kinematics and computed-torque PID (tandemarm.control.arm)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tandemarm.control import arm as ca
from tandemarm.model import multibody as mb
from tandemarm.sim.integrate import rk4_step

# ----------------------------------------------------------------------------------------
# inverse kinematics


def _random_q(params, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(params.arm.q_min, params.arm.q_max, size=(n, 3))


def test_ik_round_trip(params):
    """FK(IK(FK(q))) = FK(q) to 1e-12 for random q inside the limits (numpy and JAX)."""
    qs = _random_q(params, 300)
    fk = jax.jit(lambda q: mb.end_effector(params.arm, q))
    ikj = jax.jit(lambda p, qr: ca.ik_jax(params.arm, p, qr))
    lo, hi = params.arm.q_min - 1e-9, params.arm.q_max + 1e-9
    worst = 0.0
    for i, q in enumerate(qs):
        p = np.asarray(fk(q))
        q_ref = q if i % 2 else None  # with and without a branch hint
        qi = ca.inverse_kinematics(params.arm, p, q_ref)
        assert np.all(qi >= lo) and np.all(qi <= hi)
        worst = max(worst, float(np.abs(np.asarray(fk(qi)) - p).max()))
        qj, ok = ikj(p, params.arm.q0 if q_ref is None else q_ref)
        assert bool(ok)
        np.testing.assert_allclose(np.asarray(fk(qj)), p, rtol=0, atol=1e-12)
        if q_ref is not None:  # the hint selects the sampled branch itself
            np.testing.assert_allclose(qi, q, rtol=0, atol=1e-6)
    assert worst < 1e-12


@pytest.mark.heavy
def test_ik_jax_vmap_grad(params):
    """ik_jax under vmap, and its Jacobian inverts the arm Jacobian at a regular point."""
    qs = jnp.asarray(_random_q(params, 16, seed=1))
    ps = jax.vmap(lambda q: mb.end_effector(params.arm, q))(qs)
    qi, ok = jax.vmap(lambda p, q: ca.ik_jax(params.arm, p, q))(ps, qs)
    assert bool(jnp.all(ok))
    np.testing.assert_allclose(qi, qs, atol=1e-8)
    q = jnp.array([0.3, 1.0, -1.2])
    p = mb.end_effector(params.arm, q)
    J = jax.jacfwd(lambda q: mb.end_effector(params.arm, q))(q)
    Jik = jax.jacfwd(lambda p: ca.ik_jax(params.arm, p, q)[0])(p)
    np.testing.assert_allclose(Jik @ J, np.eye(3), atol=1e-9)


@pytest.mark.parametrize("point, words", [
    ([0.5, 0.0, 0.0], ["too far", "annulus", "0.5"]),
    ([0.0, 0.0, 0.085], ["too close", "annulus", "0.085"]),
    ([0.0, 0.0, -0.22], ["joint limits", "q2", "-0.22"]),  # straight above the shoulder
    ([0.05, 0.0, 0.08], ["joint limits", "q3", "0.05"]),  # inside q3's fold limit
])
def test_ik_unreachable(params, point, words):
    """Unreachable points raise UnreachableError naming the point and the reason."""
    with pytest.raises(ca.UnreachableError) as exc:
        ca.inverse_kinematics(params.arm, point)
    msg = str(exc.value)
    for w in words:
        assert w in msg, msg
    assert isinstance(exc.value, ValueError)
    _, ok = ca.ik_jax(params.arm, jnp.asarray(point), params.arm.q0)
    assert not bool(ok)


# ----------------------------------------------------------------------------------------
# computed-torque PID on a fixed base

Q_C = np.array([0.0, np.radians(75.0), np.radians(-75.0)])  # centre of the test motion
AMP, FREQ = 0.5, 0.3  # rad, Hz
DT, N_SUB = 0.001, 10  # plant RK4 step; controller every N_SUB steps (Ts = 10 ms, ZOH)


def _reference(t, amp=AMP):
    w = 2 * jnp.pi * FREQ
    s, c = jnp.sin(w * t), jnp.cos(w * t)
    one = jnp.ones(3)
    return jnp.concatenate([Q_C + amp * s * one, amp * w * c * one, -amp * w * w * s * one])


def _fixed_base_accel(params, q, qd, tau, payload):
    """Fixed-base joint dynamics: M_qq q̈ = τ − h_q with the vehicle held (ν_b = ν̇_b = 0)."""
    nu = jnp.concatenate([jnp.zeros(6), qd])
    g_b = jnp.array([0.0, 0.0, params.env.g])
    M, h = mb.mass_and_bias(params, q, nu, g_b, payload)
    return mb.solve_spd(M[6:, 6:], tau - h[6:])


@functools.partial(jax.jit, static_argnames=("t_end",))
def _simulate(params, ctrl, payload, amp=AMP, t_end=4.0):
    n = round(t_end / (DT * N_SUB))

    def f(z, tau):
        return jnp.concatenate([z[3:], _fixed_base_accel(params, z[:3], z[3:], tau, payload)])

    def outer(carry, k):
        z, cs = carry
        t = k * DT * N_SUB
        x = jnp.zeros(18).at[12:18].set(z)
        cs, tau = ctrl.step(params, cs, x, _reference(t, amp))
        z = jax.lax.fori_loop(0, N_SUB, lambda _, zz: rk4_step(f, zz, tau, DT), z)
        return (z, cs), (t, x[12:15], tau)

    z0 = _reference(0.0, amp)[:6]  # on the reference
    _, (t, q, tau) = jax.lax.scan(outer, (z0, ctrl.init(params)), jnp.arange(n))
    return t, q, tau


def _tracking_error(params, ctrl, payload, amp=AMP):
    t, q, tau = _simulate(params, ctrl, payload, amp)
    q_ref = jax.vmap(lambda t: _reference(t, amp))(t)[:, :3]
    err = np.abs(np.asarray(q - q_ref))[np.asarray(t) >= 0.5].max()
    return err, np.abs(np.asarray(tau)).max()


def test_gains_place_poles():
    """K_p, K_d, K_i give the error polynomial (s² + 2ζω s + ω²)(s + ω/5)."""
    kp, kd, ki = ca.ct_gains(15.0, 1.0, 5.0)
    roots = np.roots([1.0, float(kd[0]), float(kp[0]), float(ki[0])])
    np.testing.assert_allclose(np.sort(roots.real), [-15.0, -15.0, -3.0], atol=1e-4)


@pytest.mark.heavy
def test_computed_torque_tracks_fixed_base(params):
    """Exact model: max |q − q_ref| < 1e-3 rad after 0.5 s (0.5 rad, 0.3 Hz on all joints;
    measured 8.0e-4 with the half-sample ZOH compensation, 1.6e-3 without)."""
    err, tau_max = _tracking_error(params, ca.computed_torque(), 0.0)
    assert err < 1e-3, err
    assert tau_max <= params.joint.torque_max + 1e-12


@pytest.mark.heavy
def test_computed_torque_payload_mismatch(params):
    """A 0.2 kg payload unknown to the controller (it doubles joint 3's inertia and gravity
    torque): the integral removes the offset of a held posture to < 1e-4 rad where the PD
    keeps ~0.1 rad; on the sinusoid the error stays bounded, and smaller than the PD's."""
    hold = dict(amp=0.0)
    t, q, _ = _simulate(params, ca.computed_torque(), 0.2, 0.0)
    late = np.abs(np.asarray(q) - Q_C)[np.asarray(t) >= 3.5].max()
    assert late < 1e-4, late
    err_hold_pd, _ = _tracking_error(params, ca.computed_torque(integral_ratio=np.inf), 0.2,
                                     **hold)
    assert err_hold_pd > 0.05, err_hold_pd
    err, tau_max = _tracking_error(params, ca.computed_torque(), 0.2)
    err_pd, _ = _tracking_error(params, ca.computed_torque(integral_ratio=np.inf), 0.2)
    assert err < 0.25 and err < 0.5 * err_pd, (err, err_pd)
    assert tau_max <= params.joint.torque_max + 1e-12


@pytest.mark.heavy
def test_computed_torque_saturates_and_antiwindup(params):
    """A large step: torques stay at ± torque_max; the integral is frozen while saturated."""
    p = params.replace(**{"joint.torque_max": 1.0})
    ctrl = ca.computed_torque()
    state = ctrl.init(p)
    x = jnp.zeros(18).at[12:15].set(Q_C)
    ref = jnp.concatenate([Q_C + 1.0, jnp.zeros(6)])
    state, tau = jax.jit(ctrl.step)(p, state, x, ref)
    np.testing.assert_allclose(np.abs(np.asarray(tau)), 1.0, atol=0)
    assert np.all(np.asarray(state.integral) == 0.0)


@pytest.mark.heavy
def test_computed_torque_cancels_platform_motion(params):
    """With the measured base motion, τ equals the floating-base inverse dynamics at q̈_cmd
    (ZOH prediction off so that the joint state enters as measured)."""
    ctrl = ca.computed_torque(predict=False)
    x = jnp.zeros(18).at[3:6].set([0.1, -0.2, 0.3]).at[6:12].set(
        [0.5, -0.3, 0.2, 0.4, -0.1, 0.3]).at[12:15].set(Q_C).at[15:18].set([0.2, -0.1, 0.3])
    ref = jnp.concatenate([x[12:15], x[15:18], jnp.array([1.0, -2.0, 0.5])])
    s0 = ctrl.init(params)
    s1, _ = ctrl.step(params, s0, x, ref)
    acc = jnp.array([0.3, -0.2, 0.1, 0.5, -0.4, 0.2])
    x2 = x.at[6:12].add(acc * ctrl.ts)
    s2, tau = ctrl.step(params, s1, x2, ref)
    a = ctrl.ts / (ctrl.accel_tau + ctrl.ts)
    np.testing.assert_allclose(s2.nudot_b, a * acc, atol=1e-12)
    from tandemarm.model.rotations import euler_to_rotation

    g_b = euler_to_rotation(*x[3:6]).T @ jnp.array([0.0, 0.0, params.env.g])
    nu = jnp.concatenate([x2[6:12], x2[15:18]])
    expect = mb.rnea(params, x2[12:15], nu, jnp.concatenate([a * acc, ref[6:9]]), g_b)[6:9]
    np.testing.assert_allclose(tau, expect, atol=1e-12)
