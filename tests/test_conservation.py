"""Conservation laws of the floating-base multibody model (``tandemarm.model.multibody``).

Free flight: gravity and aerodynamics off, the arm driven only by internal joint torques.
The dynamics are assembled here from ``multibody.forward_dynamics`` (ν̇ with
Q = [0, 0, τ], g_b = 0) and the kinematics ṗ = R_b v, Φ̇ = W(φ, θ) ω (state layout of
``tandemarm.model.plant``), and integrated with the pure RK4 scan
``tandemarm.sim.integrate.integrate``. The references are exact physical invariants:

* total linear and angular momentum (``multibody.momentum``, earth frame, about the earth
  origin) are constant under internal torques, whatever their time profile (the torques
  are held over each step, which is still an internal action);
* with zero torques the kinetic energy (``multibody.kinetic_energy``) is constant too, and
  RK4's energy error at a fixed time falls as dt⁴.

``momentum`` and ``kinetic_energy`` sum the bodies' momenta from their own velocities; they
do not use the mass matrix or the RNEA, so a wrong Coriolis/centrifugal term, a wrong
reaction at the arm base or a wrong inertia in ``forward_dynamics`` shows up as a drift.
``test_wrong_coriolis_is_detected`` shows that a 0.1 % error in the bias forces breaks the
momentum check by orders of magnitude.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tandemarm
from tandemarm.model import multibody as mb
from tandemarm.model import rotations as rot
from tandemarm.sim.integrate import integrate

P = tandemarm.load_params()
PAYLOAD = 0.2  # kg, exercises the payload merge into link 3
CHUNK = 1000  # steps per compiled scan; longer runs chain chunks (one compile for all)

# τ_i(t) = A sin(2π f_i t + φ_i). A = 0.1 N m rather than 0.3 N m: the distal links are
# light (joint 3 carries ~0.01 kg m²), and 0.3 N m spins them up to ~100 rad/s, which is no
# arm motion worth conserving anything over and needs a far smaller step. With 0.1 N m the
# joint rates stay within ~5 rad/s (the servos' limit is 4.8 rad/s).
TAU_AMP = 0.1
TAU_FREQ = np.array([1.3, 2.1, 2.9])  # Hz
TAU_PHASE = np.array([1.4, 1.7, 2.0])  # rad


def _free_flight(payload, coriolis_scale):
    """ẋ = f(x, τ) without gravity and aerodynamics; ``coriolis_scale`` ≠ 1 corrupts h."""

    def f(x, tau):
        q = x[12:15]
        nu = jnp.concatenate([x[6:12], x[15:18]])
        Q = jnp.concatenate([jnp.zeros(6), tau])
        # forward_dynamics solves M ν̇ = Q − h; adding (1 − s) h gives M ν̇ = Q − s h. With
        # s = 1 the extra term is exactly zero.
        h = mb.bias_forces(P, q, nu, jnp.zeros(3), payload)
        nudot = mb.forward_dynamics(P, q, nu, Q + (1.0 - coriolis_scale) * h, jnp.zeros(3),
                                    payload)
        R = rot.euler_to_rotation(x[3], x[4], x[5])
        return jnp.concatenate([R @ x[6:9], rot.euler_rate_matrix(x[3], x[4]) @ x[9:12],
                                nudot[0:6], x[15:18], nudot[6:9]])

    return f


@jax.jit
def _run_chunk(x0, us, dt, payload, coriolis_scale):
    return integrate(_free_flight(payload, coriolis_scale), x0, us, dt)


def _invariants(x, payload):
    R = rot.euler_to_rotation(x[3], x[4], x[5])
    nu = jnp.concatenate([x[6:12], x[15:18]])
    lin, ang = mb.momentum(P, x[0:3], R, x[12:15], nu, payload)
    return lin, ang, mb.kinetic_energy(P, x[12:15], nu, payload)


_invariants_batch = jax.jit(jax.vmap(_invariants, in_axes=(0, None)))
_invariants_one = jax.jit(_invariants)


def _initial_state() -> jnp.ndarray:
    """Random nonzero velocities (seeded); mostly a yaw spin, so θ stays small (< 10°)."""
    rng = np.random.default_rng(0)
    x0 = np.zeros(18)
    x0[0:3] = [0.1, -0.1, 0.05]  # m
    x0[3:6] = [0.05, -0.03, 0.4]  # rad
    x0[6:9] = rng.uniform(-0.2, 0.2, 3)  # m/s
    x0[9:12] = [0.0, 0.0, 0.8]  # rad/s
    x0[12:15] = np.radians([10.0, 45.0, -60.0])
    x0[15:18] = rng.uniform(-0.5, 0.5, 3)  # rad/s
    return jnp.asarray(x0)


def _simulate(x0, t_end, dt, *, torques=True, coriolis_scale=1.0):
    """Chain compiled chunks of CHUNK steps up to t_end; the trajectory (n + 1, 18)."""
    n_chunks = round(t_end / (CHUNK * dt))
    assert abs(n_chunks * CHUNK * dt - t_end) < 1e-9 * t_end
    x, parts, all_ok = x0, [x0[None]], True
    for c in range(n_chunks):
        t = (c * CHUNK + np.arange(CHUNK)) * dt
        us = (TAU_AMP * np.sin(2 * np.pi * TAU_FREQ * t[:, None] + TAU_PHASE) if torques
              else np.zeros((CHUNK, 3)))
        traj, ok = _run_chunk(x, jnp.asarray(us), dt, PAYLOAD, coriolis_scale)
        all_ok &= bool(np.all(ok))
        parts.append(traj[1:])
        x = traj[-1]
    assert all_ok, "free-flight integration produced a non-finite state"
    return np.asarray(jnp.concatenate(parts))


@pytest.fixture(scope="module")
def torque_driven_run():
    """10 s of arm motion at dt = 5e-4 s: (trajectory, momenta, kinetic energies)."""
    traj = _simulate(_initial_state(), 10.0, 5e-4)
    lin, ang, E = (np.asarray(a) for a in _invariants_batch(jnp.asarray(traj), PAYLOAD))
    return traj, lin, ang, E


def _relative_drift(series: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(series - series[0], axis=1)) / np.linalg.norm(series[0]))


@pytest.mark.heavy
def test_momentum_conserved_under_internal_torques(torque_driven_run):
    """Linear and angular momentum constant over 10 s of arm motion: drift < 1e-8.

    Measured (dt = 5e-4 s, 20 000 RK4 steps): linear 1.6e-12, angular 9.5e-12 relative (at
    dt = 1e-3 s: 2.5e-11 and 1.7e-10, falling as dt⁴ — truncation, not round-off).
    |P| ≈ 1.2 kg m/s, |L| ≈ 0.27 kg m²/s (mostly the vehicle's yaw spin).
    """
    traj, lin, ang, _ = torque_driven_run
    # the test means something: momentum nonzero, arm really moving, away from θ = ±90°
    assert np.linalg.norm(lin[0]) > 0.5 and np.linalg.norm(ang[0]) > 0.1, (lin[0], ang[0])
    assert np.max(np.abs(traj[:, 4])) < np.radians(30.0), "θ too close to the singularity"
    swing = np.ptp(traj[:, 12:15], axis=0)
    assert np.all(swing > np.radians(20.0)), f"arm barely moved: {np.degrees(swing)} deg"
    assert np.max(np.abs(traj[:, 15:18])) > 1.0
    d_lin, d_ang = _relative_drift(lin), _relative_drift(ang)
    print(f"momentum drift over 10 s: linear {d_lin:.2e}, angular {d_ang:.2e}")
    assert d_lin < 1e-8, f"linear momentum drift {d_lin:.3e} (P0 = {lin[0]})"
    assert d_ang < 1e-8, f"angular momentum drift {d_ang:.3e} (L0 = {ang[0]})"


def test_torques_do_work(torque_driven_run):
    """The internal torques change the kinetic energy (the momentum test is not vacuous)."""
    E = torque_driven_run[3]
    assert np.ptp(E) > 1e-3 * E[0], f"kinetic energy barely changes: {E.min()}..{E.max()} J"


def test_wrong_coriolis_is_detected():
    """Negative control: bias forces off by 0.1 % ⇒ momentum drifts far beyond 1e-8 in 1 s."""
    traj = _simulate(_initial_state(), 1.0, 1e-3, coriolis_scale=0.999)
    (lin0, ang0, _), (lin1, ang1, _) = (_invariants_one(jnp.asarray(traj[k]), PAYLOAD)
                                        for k in (0, -1))
    d_lin = float(np.linalg.norm(lin1 - lin0) / np.linalg.norm(lin0))
    d_ang = float(np.linalg.norm(ang1 - ang0) / np.linalg.norm(ang0))
    print(f"with 0.1 % wrong bias forces, 1 s: linear {d_lin:.2e}, angular {d_ang:.2e}")
    assert max(d_lin, d_ang) > 1e-6, (d_lin, d_ang)


def test_kinetic_energy_rk4_order():
    """Zero torques: energy error at t = 10 s for dt, dt/2, dt/4 falls with observed order ≈ 4.

    Measured (dt = 10 ms): errors −3.4e-11, −2.1e-12, −1.3e-13 J (E ≈ 0.20 J); orders 4.02,
    4.02. Truncation, not round-off: that is ~1e-15 J here.
    """
    x0 = _initial_state()
    E0 = float(_invariants_one(x0, PAYLOAD)[2])
    dt0, t_end = 1e-2, 10.0
    errors = []
    for dt in (dt0, dt0 / 2, dt0 / 4):
        traj = _simulate(x0, t_end, dt, torques=False)
        errors.append(float(_invariants_one(jnp.asarray(traj[-1]), PAYLOAD)[2]) - E0)
    errors = np.array(errors)
    orders = np.log2(np.abs(errors[:-1] / errors[1:]))
    print(f"energy errors {errors} J (E0 = {E0:.4g} J), observed orders {orders}")
    assert np.all(np.abs(errors) < 1e-6 * E0), errors  # it is conserved, to O(dt⁴)
    assert np.all((orders > 3.5) & (orders < 4.5)), f"observed orders {orders}"
