"""State estimator of the whole-body controller: IMU-aided Kalman filters on the sensor model.

The sensor model (:mod:`tandemarm.sim.closed_loop`, ``params.sensor``) measures, every sample
``T_s``, the state plus white noise — position σ_p (1 cm), attitude σ_Φ (0.2°), body velocity
σ_v (2 cm/s), body rates σ_g (gyro, 0.064°/s), joint angles and rates — and the IMU's
accelerometer gives the specific force averaged over the last sample (a delta-velocity
output, ``imu_block``), with white noise σ_a = ``accel_noise_density`` √``bandwidth``
(0.019 m/s²). Taken raw, the 1 cm position noise alone moves a gripper that is held in the
earth frame by about a centimetre. The filters below bring it to a fraction of a millimetre,
because the IMU knows the acceleration far better than the position fixes know the position.

One error-state Kalman filter of 9 states, e = [δp, δv, δθ] (earth-frame position and
velocity errors, and the small earth-frame rotation of the attitude error, R = (I + [δθ]×) R̂)
Propagation, with the IMU's specific force f_k over [t_{k−1}, t_k] resolved by the attitude
    prior R̂⁻_k (a_k = R̂⁻_k f_k + g e_z, exact for an acceleration constant over the sample)
    and the gyro by the trapezoid rule (Φ⁻ = Φ + T_s W(Φ) (ω_{k−1} + ω_k)/2, W the
    Euler-rate matrix of eq. 1):

        p⁻ = p + T_s v + T_s²/2 a,   v⁻ = v + T_s a,
        δθ⁻ = δθ + w_θ,   δv⁻ = δv − T_s [a_f]× δθ⁻ − T_s R̂ w_a,   a_f = R̂⁻ f,

    (δp likewise with T_s²/2), w_a the accelerometer's noise (σ_a), w_θ the gyro's over a
    sample (T_s σ_g: the trapezoid's increments of white gyro noise are correlated from one
    sample to the next, and their sum drifts like T_s² σ_g² per sample, not half of it). The
    term [a_f]× δθ is the specific force resolved by a wrong attitude: an attitude error is an
    acceleration error g δθ that persists for seconds. Two separate filters (translation,
    attitude) treat it as white noise and are overconfident: their translational NEES was
    up to 50 % above its χ² mean (tests/test_estimator.py), this filter's is not.
Update with the position fix (σ_p), the body velocity rotated into the earth frame
    (R̂⁻ y_v = v + [R̂⁻ y_v]× δθ + noise, σ_v) and the attitude fix (Euler angles, σ_Φ:
    ΔΦ = W(Φ̂) R̂ᵀ δθ + noise); the error is then injected into the nominal state.
    Through [a_f]× the position and velocity fixes also observe the tilt: at hover the roll and
    pitch estimates are better than the gyro and the attitude fix alone give.
Rates and joints
    The gyro's σ_g and the encoders' 0.025° are passed through: filtering them changes the
    gripper by micrometres (docs/wbc.md, "Estimator").

The covariance is propagated with the state (a time-varying Kalman filter, started from the
first measurement with its covariance), so the estimate is consistent from the first sample:
the normalised estimation error squared (NEES) of a noisy hover or a moving flight has the χ²
mean of its dimension (tests/test_estimator.py). At hover the covariance converges to the
discrete Riccati solution of the hover model (:func:`steady_gains`).

Besides the state, the estimator returns the measured accelerations over the last sample:
v̇_b = R̂ᵀ a − ω × v_b and ω̇ = (ω_k − ω_{k−1}) / T_s, which the controller's disturbance
observer compares with the wrench it commanded (:mod:`tandemarm.control.wbc`).

Sensor latency (``--delay``) delays every measurement alike; the filter then estimates the
state one latency ago (no forward prediction; the scored scenarios run without latency).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from tandemarm.model.multibody import inv3, solve_spd
from tandemarm.model.rotations import euler_rate_matrix, euler_to_rotation
from tandemarm.params import Params

__all__ = ["EstState", "EstimatorParams", "estimator_params", "imu_sigma", "init", "nees",
           "steady_gains", "step"]


def imu_sigma(params: Params) -> float:
    """Per-sample standard deviation [m/s²] of the accelerometer's specific force:
    ``accel_noise_density`` × √``bandwidth`` (the gyro's convention in ``sensor_sigma``)."""
    s = params.sensor
    return float(s.accel_noise_density) * math.sqrt(float(s.bandwidth))


@dataclass(frozen=True)
class EstimatorParams:
    """Noise figures the filters assume (SI units, per sample) and the sample time [s]."""

    ts: float
    sigma_p: float  # m, position fix
    sigma_v: float  # m/s, velocity
    sigma_a: float  # m/s², accelerometer (specific force over one sample)
    sigma_att: float  # rad, attitude
    sigma_g: float  # rad/s, gyro
    g: float  # m/s²


jax.tree_util.register_dataclass(
    EstimatorParams, data_fields=["ts", "sigma_p", "sigma_v", "sigma_a", "sigma_att",
                                  "sigma_g", "g"], meta_fields=[])


def estimator_params(params: Params, ts: float | None = None) -> EstimatorParams:
    """The filters' noise model from ``params.sensor`` (module docstring)."""
    s = params.sensor
    return EstimatorParams(
        ts=float(s.sample_time if ts is None else ts), sigma_p=float(s.position_noise),
        sigma_v=float(s.velocity_noise), sigma_a=imu_sigma(params),
        sigma_att=float(s.attitude_noise),
        sigma_g=float(s.gyro_noise_density) * math.sqrt(float(s.bandwidth)),
        g=float(params.env.g))


class EstState(NamedTuple):
    """Filter state: estimates, the error covariance, the previous gyro sample."""

    p: Array  # (3,) m, earth-frame position
    v: Array  # (3,) m/s, earth-frame velocity
    att: Array  # (3,) rad, ZYX Euler angles
    P: Array  # (9, 9) covariance of [δp, δv, δθ]
    w_prev: Array  # (3,) rad/s, last gyro sample
    started: Array  # bool, a measurement has been taken


def _mm(A: Array, B: Array) -> Array:
    """A B as elementwise products summed (no ``dot``): XLA:CPU computes a 9×9 ``dot`` of
    float64 by a call into Eigen, and a loop that holds one cannot be compiled as one
    function (``SmallWhileLoopHoistingPass``, :mod:`tandemarm.xla`); this form fuses."""
    return jnp.sum(A[:, :, None] * B[None, :, :], axis=1)


def init() -> EstState:
    """Empty filter: the first measurement initialises it (:func:`step`)."""
    z3 = jnp.zeros(3)
    return EstState(z3, z3, z3, jnp.zeros((9, 9)), z3, jnp.asarray(False))


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def _skew(u: Array) -> Array:
    o = jnp.zeros_like(u[0])
    return jnp.array([[o, -u[2], u[1]], [u[2], o, -u[0]], [-u[1], u[0], o]])


def _att_jacobian(att: Array) -> tuple[Array, Array]:
    """Rotation R(Φ) and J = W(Φ) Rᵀ, the Euler angles' change for a small earth-frame
    rotation δθ (ΔΦ = J δθ)."""
    R = euler_to_rotation(att[0], att[1], att[2])
    return R, euler_rate_matrix(att[0], att[1]) @ R.T


def step(ep: EstimatorParams, state: EstState, y: Array, imu: Array
         ) -> tuple[EstState, Array, Array]:
    """One sample: measurement ``y`` (18, the state's layout) and the IMU's specific force
    ``imu`` (3,) [m/s², body frame] → ``(state, x̂ (18,), [v̇_b, ω̇_b] (6,))``."""
    ts = ep.ts
    w = y[9:12]
    started = state.started
    I3, Z3 = jnp.eye(3), jnp.zeros((3, 3))
    # --- propagation (module docstring)
    att_pred = state.att + ts * euler_rate_matrix(state.att[0], state.att[1]) @ (
        0.5 * (state.w_prev + w))
    R_pred, J = _att_jacobian(att_pred)
    a_f = R_pred @ imu
    a = a_f + jnp.array([0.0, 0.0, ep.g])
    p_pred = state.p + ts * state.v + 0.5 * ts * ts * a
    v_pred = state.v + ts * a
    A = _skew(a_f)
    F = jnp.block([[I3, ts * I3, -0.5 * ts * ts * A], [Z3, I3, -ts * A], [Z3, Z3, I3]])
    G = jnp.block([[-0.5 * ts * ts * A, -0.5 * ts * ts * R_pred], [-ts * A, -ts * R_pred],
                   [I3, Z3]])
    Qw = jnp.diag(jnp.concatenate([jnp.full(3, (ts * ep.sigma_g) ** 2),
                                   jnp.full(3, ep.sigma_a ** 2)]))
    P_pred = _mm(_mm(F, state.P), F.T) + _mm(_mm(G, Qw), G.T)
    # --- update with [p, R̂⁻ v_b, Φ]
    u = R_pred @ y[6:9]
    H = jnp.block([[I3, Z3, Z3], [Z3, I3, _skew(u)], [Z3, Z3, J]])
    Rm = jnp.diag(jnp.concatenate([jnp.full(3, ep.sigma_p ** 2), jnp.full(3, ep.sigma_v ** 2),
                                   jnp.full(3, ep.sigma_att ** 2)]))
    innov = jnp.concatenate([y[0:3] - p_pred, u - v_pred, _wrap(y[3:6] - att_pred)])
    HP = _mm(H, P_pred)
    S = _mm(HP, H.T) + Rm
    # P Hᵀ S⁻¹ (S, P symmetric; S positive definite: Gauss-Jordan, no LAPACK call in the loop)
    K = solve_spd(S, HP).T
    e = K @ innov
    IKH = jnp.eye(9) - _mm(K, H)
    P = _mm(_mm(IKH, P_pred), IKH.T) + _mm(_mm(K, Rm), K.T)  # Joseph form
    P = 0.5 * (P + P.T)
    att = att_pred + euler_rate_matrix(att_pred[0], att_pred[1]) @ (R_pred.T @ e[6:9])
    att = att.at[2].set(_wrap(att[2]))
    p, v = p_pred + e[0:3], v_pred + e[3:6]
    # --- first sample: the measurement itself, with its covariance (δθ = J⁻¹ ΔΦ,
    # J⁻¹ = R W⁻¹; the velocity resolved by the measured attitude carries its error)
    R0, J0 = _att_jacobian(y[3:6])
    Ji = inv3(J0)
    Pt = ep.sigma_att ** 2 * Ji @ Ji.T
    u0 = R0 @ y[6:9]
    Su = _skew(u0)
    P0 = jnp.block([[ep.sigma_p ** 2 * I3, Z3, Z3],
                    [Z3, ep.sigma_v ** 2 * I3 + Su @ Pt @ Su.T, -Su @ Pt],
                    [Z3, -(Su @ Pt).T, Pt]])
    p = jnp.where(started, p, y[0:3])
    v = jnp.where(started, v, u0)
    att = jnp.where(started, att, y[3:6])
    P = jnp.where(started, P, P0)
    R = euler_to_rotation(att[0], att[1], att[2])
    v_b = R.T @ v
    vdot_b = R.T @ a - jnp.cross(w, v_b)
    wdot = jnp.where(started, (w - state.w_prev) / ts, 0.0)
    xhat = jnp.concatenate([p, att, v_b, w, y[12:18]])
    acc = jnp.concatenate([jnp.where(started, vdot_b, 0.0), wdot])
    return EstState(p, v, att, P, w, jnp.asarray(True)), xhat, acc


def nees(state: EstState, x_true: Array) -> tuple[Array, Array]:
    """Normalised estimation errors squared of the filter ``state`` against the true plant
    state ``x_true`` (18,): translation (6 dof: earth p, v) and attitude (3 dof, δθ)."""
    R = euler_to_rotation(x_true[3], x_true[4], x_true[5])
    e = jnp.concatenate([x_true[0:3] - state.p, R @ x_true[6:9] - state.v])
    n_t = e @ jnp.linalg.solve(state.P[:6, :6], e)
    _, J = _att_jacobian(state.att)
    ea = jnp.linalg.solve(J, _wrap(x_true[3:6] - state.att))
    return n_t, ea @ jnp.linalg.solve(state.P[6:, 6:], ea)


def steady_gains(ep: EstimatorParams) -> dict[str, np.ndarray]:
    """Steady-state posterior covariance P (9, 9) of [δp, δv, δθ] and gain K (9, 9) at a
    level hover (the discrete Riccati equation of the hover model, SciPy), and the standard
    deviations they give (position [m], velocity [m/s], attitude [rad], per axis); for docs
    and tests (the filter itself propagates its covariance)."""
    import scipy.linalg  # lazy (heavy): SciPy (~0.2 s), kept off the CLI's start

    ts = ep.ts
    I3, Z3 = np.eye(3), np.zeros((3, 3))
    A = np.array([[0.0, ep.g, 0.0], [-ep.g, 0.0, 0.0], [0.0, 0.0, 0.0]])  # [a_f]×, a_f = −g e_z
    F = np.block([[I3, ts * I3, -0.5 * ts * ts * A], [Z3, I3, -ts * A], [Z3, Z3, I3]])
    G = np.block([[-0.5 * ts * ts * A, -0.5 * ts * ts * I3], [-ts * A, -ts * I3], [I3, Z3]])
    Qw = np.diag([(ts * ep.sigma_g) ** 2] * 3 + [ep.sigma_a ** 2] * 3)
    Rm = np.diag([ep.sigma_p ** 2] * 3 + [ep.sigma_v ** 2] * 3 + [ep.sigma_att ** 2] * 3)
    Pm = scipy.linalg.solve_discrete_are(F.T, np.eye(9), G @ Qw @ G.T, Rm)  # prior
    K = Pm @ np.linalg.inv(Pm + Rm)
    P = (np.eye(9) - K) @ Pm
    sd = np.sqrt(np.diag(P))
    return {"P": P, "K": K, "sigma_position": sd[0:3], "sigma_velocity": sd[3:6],
            "sigma_attitude": sd[6:9]}
