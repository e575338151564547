"""State estimator of the whole-body controller: IMU-aided Kalman filters on the sensor model.

The sensor model (:mod:`tandemarm.sim.closed_loop`, ``params.sensor``) measures, every sample
``T_s``, the state plus white noise — position σ_p (1 cm), attitude σ_Φ (0.2°), body velocity
σ_v (2 cm/s), body rates σ_g (gyro, 0.064°/s), joint angles and rates — and the IMU's
accelerometer gives the specific force averaged over the last sample (a delta-velocity
output, ``imu_block``), with white noise σ_a = ``accel_noise_density`` √``bandwidth``
(0.019 m/s²). Taken raw, the 1 cm position noise alone moves a gripper that is held in the
earth frame by about a centimetre. The filters below bring it to a fraction of a millimetre,
because the IMU knows the acceleration far better than the position fixes know the position.

Translation (earth frame, one 2-state filter per axis: x_k = [p, v])
    Propagated with the measured acceleration, a_k = R̂_k f_k + g e_z (f_k the IMU's specific
    force over [t_{k−1}, t_k], R̂_k the attitude estimate), exact for an acceleration that is
    constant over the sample:

        p⁻ = p + T_s v + T_s²/2 a,   v⁻ = v + T_s a,
        Q = σ_a,i² [[T_s⁴/4, T_s³/2], [T_s³/2, T_s²]],   σ_a,i² = σ_a² + g² P_Φ (x, y),

    the second term of σ_a,i being the acceleration error of a tilt error (the attitude
    filter's variance P_Φ: large only in the first seconds). Updated with the position fix
    and the velocity measurement rotated into the earth frame (R = diag(σ_p², σ_v²)).
Attitude (ZYX Euler angles, one scalar filter per angle)
    Propagated with the gyro by the trapezoid rule, Φ⁻ = Φ + T_s W(Φ) (ω_{k−1} + ω_k)/2
    (W the Euler-rate matrix, eq. 1), Q = (T_s σ_g)²: the trapezoid's increments of white
    gyro noise are correlated from one sample to the next, and their sum drifts like T_s² σ_g²
    per sample, not half of it. Updated with the attitude measurement (σ_Φ²).
Rates and joints
    The gyro's σ_g and the encoders' 0.025° are passed through: filtering them changes the
    gripper by micrometres (docs/wbc.md, "Estimator").

The covariances are propagated with the state (a time-varying Kalman filter, started from
the first measurement with P = R), so the estimate is consistent from the first sample: the
normalised estimation error squared (NEES) of a noisy hover has the χ² mean of its dimension
(tests/test_estimator.py). At hover the gains converge in about 0.5 s (translation) and 5 s
(attitude: the gyro is that much better than the attitude fixes).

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
    """Filter state: estimates, covariances, the previous gyro sample."""

    p: Array  # (3,) earth position [m]
    v: Array  # (3,) earth velocity [m/s]
    P: Array  # (3, 2, 2) covariance of [p, v] per earth axis
    att: Array  # (3,) φ, θ, ψ [rad]
    Pa: Array  # (3,) variance of each angle [rad²]
    w_prev: Array  # (3,) previous gyro sample [rad/s]
    started: Array  # bool


def init() -> EstState:
    """Empty filter: the first measurement initialises it (:func:`step`)."""
    z3 = jnp.zeros(3)
    return EstState(z3, z3, jnp.zeros((3, 2, 2)), z3, z3, z3, jnp.asarray(False))


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def step(ep: EstimatorParams, state: EstState, y: Array, imu: Array
         ) -> tuple[EstState, Array, Array]:
    """One sample: measurement ``y`` (18, the state's layout) and the IMU's specific force
    ``imu`` (3,) [m/s², body frame] → ``(state, x̂ (18,), [v̇_b, ω̇_b] (6,))``."""
    ts = ep.ts
    w = y[9:12]
    started = state.started
    # --- attitude: gyro-propagated, attitude-fix updated
    ra = ep.sigma_att ** 2
    att_pred = state.att + ts * euler_rate_matrix(state.att[0], state.att[1]) @ (
        0.5 * (state.w_prev + w))
    pa_pred = state.Pa + (ts * ep.sigma_g) ** 2
    ka = pa_pred / (pa_pred + ra)
    att = att_pred + ka * _wrap(y[3:6] - att_pred)
    att = att.at[2].set(_wrap(att[2]))
    pa = (1.0 - ka) * pa_pred
    att = jnp.where(started, att, y[3:6])
    pa = jnp.where(started, pa, ra)
    R = euler_to_rotation(att[0], att[1], att[2])
    # --- translation: IMU-propagated, position fix and velocity updated
    a = R @ imu + jnp.array([0.0, 0.0, ep.g])
    p_pred = state.p + ts * state.v + 0.5 * ts * ts * a
    v_pred = state.v + ts * a
    F = jnp.array([[1.0, ts], [0.0, 1.0]])
    gq = jnp.array([0.5 * ts * ts, ts])
    qa = ep.sigma_a ** 2 + jnp.array([1.0, 1.0, 0.0]) * ep.g ** 2 * jnp.max(pa)
    P_pred = F[None] @ state.P @ F.T[None] + qa[:, None, None] * jnp.outer(gq, gq)[None]
    Rm = jnp.diag(jnp.array([ep.sigma_p ** 2, ep.sigma_v ** 2]))
    z = jnp.stack([y[0:3], R @ y[6:9]], axis=1)  # (3 axes, [p, v])
    xp = jnp.stack([p_pred, v_pred], axis=1)
    S = P_pred + Rm[None]
    K = jnp.linalg.solve(S, jnp.swapaxes(P_pred, 1, 2))  # (P S⁻¹)ᵀ = S⁻¹ P (S, P symmetric)
    K = jnp.swapaxes(K, 1, 2)
    xn = xp + jnp.einsum("aij,aj->ai", K, z - xp)
    IK = jnp.eye(2)[None] - K
    P = IK @ P_pred @ jnp.swapaxes(IK, 1, 2) + K @ Rm[None] @ jnp.swapaxes(K, 1, 2)  # Joseph
    p = jnp.where(started, xn[:, 0], z[:, 0])
    v = jnp.where(started, xn[:, 1], z[:, 1])
    P = jnp.where(started, P, jnp.broadcast_to(Rm, (3, 2, 2)))
    v_b = R.T @ v
    vdot_b = R.T @ a - jnp.cross(w, v_b)
    wdot = jnp.where(started, (w - state.w_prev) / ts, 0.0)
    xhat = jnp.concatenate([p, att, v_b, w, y[12:18]])
    acc = jnp.concatenate([jnp.where(started, vdot_b, 0.0), wdot])
    return EstState(p, v, P, att, pa, w, jnp.asarray(True)), xhat, acc


def nees(state: EstState, x_true: Array) -> tuple[Array, Array]:
    """Normalised estimation errors squared of the filter ``state`` against the true plant
    state ``x_true`` (18,): translation (6 dof: earth p, v) and attitude (3 dof)."""
    R = euler_to_rotation(x_true[3], x_true[4], x_true[5])
    e = jnp.stack([x_true[0:3] - state.p, R @ x_true[6:9] - state.v], axis=1)  # (3, 2)
    n_t = jnp.sum(jnp.einsum("ai,ai->a", e, jnp.linalg.solve(state.P, e[..., None])[..., 0]))
    ea = _wrap(x_true[3:6] - state.att)
    return n_t, jnp.sum(ea * ea / state.Pa)


def steady_gains(ep: EstimatorParams) -> dict[str, np.ndarray]:
    """Steady-state covariances and gains at hover (discrete Riccati equation, SciPy): the
    translation's posterior P (2, 2) and gain K (2, 2), the attitude's P and gain; for docs
    and tests (the filter itself propagates its covariance)."""
    import scipy.linalg

    ts = ep.ts
    F = np.array([[1.0, ts], [0.0, 1.0]])
    gq = np.array([[0.5 * ts * ts], [ts]])
    Q = gq @ gq.T * ep.sigma_a ** 2
    Rm = np.diag([ep.sigma_p ** 2, ep.sigma_v ** 2])
    Pm = scipy.linalg.solve_discrete_are(F.T, np.eye(2), Q, Rm)  # prior
    K = Pm @ np.linalg.inv(Pm + Rm)
    P = (np.eye(2) - K) @ Pm
    qa, ra = (ts * ep.sigma_g) ** 2, ep.sigma_att ** 2
    pm = 0.5 * (qa + math.sqrt(qa * qa + 4 * qa * ra))  # scalar prior: p² − q p − q r = 0
    ka = pm / (pm + ra)
    return {"P_translation": P, "K_translation": K, "P_attitude": (1 - ka) * pm,
            "K_attitude": ka}
