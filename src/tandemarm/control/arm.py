"""Arm control: closed-form inverse kinematics and a computed-torque PID (paper sec. 3, text).

Inverse kinematics
------------------
The arm of Table 2 (standard D-H, a = (a1, a2, a3), α = (90°, 0, 0), d = (d1, 0, 0), Σ0 = Σb
rotated by ``base_yaw`` about z_b at ``base_offset``) places the gripper at

    p_0 = [c1 ρ, s1 ρ, d1 + a2 s2 + a3 s23],     ρ = a1 + a2 c2 + a3 c23

in Σ0 (c1 = cos q1, s23 = sin(q2 + q3), …). So q1 is the azimuth of p_0 (atan2(y0, x0) with
ρ > 0, or that + π with ρ < 0), and (q2, q3) solve the planar 2-link elbow in the plane
(ρ − a1, z0 − d1): cos q3 = (r² − a2² − a3²)/(2 a2 a3), q3 = ±acos, and
q2 = atan2(z0 − d1, ρ − a1) − atan2(a3 s3, a2 + a3 c3). Of the four candidates (two azimuths ×
two elbows), each wrapped by 2π towards the middle of its joint range, those inside
[q_min, q_max] are kept and the one closest (Euclidean, in joint space) to ``q_ref`` is
returned. On the z0 axis (ρ = 0) the azimuth is free; q1 = clip(q_ref[0]) is taken.

* :func:`inverse_kinematics` — NumPy, checks the arm's structure and raises
  :class:`UnreachableError` with the point, its distance from the shoulder and the reachable
  annulus [|a2 − a3|, a2 + a3] (or the joint limits that exclude it).
* :func:`ik_jax` — the same in JAX for ``jit``/``scan``/``vmap``/``grad``: returns
  ``(q, ok)``; no exceptions. For an unreachable point ``ok`` is False and ``q`` is the best
  effort (the arm stretched or folded towards the point, clipped into the limits).

Computed-torque PID (joint space, floating base)
------------------------------------------------
The paper's arm controller "considering the dynamics of the aerial platform": the commanded
joint acceleration

    q̈_cmd = q̈_ref + K_d ė + K_p e + K_i ∫e,     e = q_ref − q,

is turned into torques by the inverse dynamics of the whole floating-base system, evaluated
with the MEASURED vehicle motion,

    τ = rnea(q, ν, [ν̇_b, q̈_cmd], g_b, payload_est)[6:9]          (eqs. 1–3)

i.e. τ = M_qq q̈_cmd + M_qb ν̇_b + h_q(q, ν, g_b): the coupling of the vehicle's velocity,
acceleration and attitude (gravity in Σb) into the joints is cancelled, not left to the PID.
ν̇_b is not measured by the plant state; it is estimated by a backward difference of the
measured ν_b over the sample time, low-passed with time constant ``accel_tau`` (default
0.02 s), or set to zero (``base_accel=False``). On a fixed base both are exact (ν̇_b = 0).

Gains per joint from a natural frequency ω_n and damping ζ, with the integral pole at
ω_i = ω_n / ``integral_ratio``: the error dynamics s³ + K_d s² + K_p s + K_i =
(s² + 2ζω_n s + ω_n²)(s + ω_i), so

    K_d = 2ζω_n + ω_i,   K_p = ω_n² + 2ζω_n ω_i,   K_i = ω_n² ω_i.

Defaults ω_n = 15 rad/s (a decade below the 100 Hz controller rate), ζ = 1, ω_i = ω_n/5.
ZOH compensation (``predict=True``, default): the command is held for a whole sample, so it
is evaluated at the middle of that sample, q + q̇ Ts/2 and the reference advanced by Ts/2
(Taylor, from q̇_ref, q̈_ref); on the fixed-base test this halves the tracking error
(8e-4 against 1.6e-3 rad).
The torque is saturated at ± ``params.joint.torque_max``; anti-windup by conditional
integration: the integral of joint i is frozen in a sample where its unsaturated torque
exceeds the limit and the error would push it further. The integral is updated once per
sample Ts (forward Euler) after the command is computed.

Controller signals (``init(params) -> state``, ``step(params, state, measurement, reference)
-> (state, command)``, pure JAX):

* measurement: the plant state x (18,) of :mod:`tandemarm.model.plant`;
* reference: (9,) [q_ref, q̇_ref, q̈_ref] [rad, rad/s, rad/s²];
* command: joint torques τ (3,) [N m] (the plant's ``joint_mode="torque"`` input u[4:7]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from tandemarm.model import multibody as mb
from tandemarm.model.rotations import euler_to_rotation
from tandemarm.params import ArmParams, Params

__all__ = [
    "ArmCTState",
    "ComputedTorque",
    "UnreachableError",
    "computed_torque",
    "ct_gains",
    "ik_jax",
    "inverse_kinematics",
]

_LIMIT_TOL = 1e-9  # rad, tolerance on the joint limits
_REACH_TOL = 1e-12  # relative tolerance on the reachable annulus


class UnreachableError(ValueError):
    """A gripper position the arm cannot reach (outside the annulus or the joint limits)."""


# ----------------------------------------------------------------------------------------
# inverse kinematics


def _check_structure(arm: ArmParams) -> None:
    alpha, d = np.asarray(arm.alpha, float), np.asarray(arm.d, float)
    if not (abs(alpha[0] - math.pi / 2) < 1e-12 and abs(alpha[1]) < 1e-12
            and abs(alpha[2]) < 1e-12 and abs(d[1]) < 1e-15 and abs(d[2]) < 1e-15):
        raise ValueError("inverse_kinematics: closed form needs α = (90°, 0, 0) and "
                         f"d2 = d3 = 0 (Table 2); got α = {np.degrees(alpha)} deg, d = {d} m")
    a = np.asarray(arm.a, float)
    if a[1] <= 0 or a[2] <= 0:
        raise ValueError(f"inverse_kinematics: needs a2, a3 > 0; got a = {a} m")


def _wrap(xp, q, lo, hi):
    """q shifted by a multiple of 2π towards the middle of [lo, hi]."""
    mid = 0.5 * (lo + hi)
    return q - 2 * math.pi * xp.round((q - mid) / (2 * math.pi))


def _candidates(xp, arm: ArmParams, p_b, q1_free):
    """Four IK candidates (4, 3) (azimuth branch × elbow), shoulder distance r, and cos q3.

    ``q1_free`` is the azimuth used on the z0 axis. Written for ``xp`` = numpy or jax.numpy
    (the square roots and atan2 guarded so that gradients stay finite in every branch).
    """
    a1, a2, a3 = arm.a[0], arm.a[1], arm.a[2]
    d1 = arm.d[0]
    cy, sy = xp.cos(arm.base_yaw), xp.sin(arm.base_yaw)
    pb = p_b - xp.asarray(arm.base_offset, dtype=float)
    x0 = cy * pb[0] + sy * pb[1]  # Σ0 = Σb rotated by base_yaw: p_0 = R_zᵀ p_b
    y0 = -sy * pb[0] + cy * pb[1]
    z0 = pb[2]
    h2 = x0 * x0 + y0 * y0
    on_axis = h2 < 1e-30
    h = xp.sqrt(xp.where(on_axis, 1.0, h2)) * xp.where(on_axis, 0.0, 1.0)
    az = xp.arctan2(xp.where(on_axis, 0.0, y0), xp.where(on_axis, 1.0, x0))
    az = xp.where(on_axis, q1_free, az)
    zz = z0 - d1
    cands, rs = [], []
    for q1, rho in ((az, h), (az + math.pi, -h)):
        x = rho - a1
        r2 = x * x + zz * zz
        rs.append(xp.sqrt(xp.where(r2 > 0, r2, 1.0)) * xp.where(r2 > 0, 1.0, 0.0))
        c3 = (r2 - a2 * a2 - a3 * a3) / (2 * a2 * a3)
        c3c = xp.clip(c3, -1.0, 1.0)
        s3sq = 1.0 - c3c * c3c
        s3 = xp.sqrt(xp.where(s3sq > 0, s3sq, 1.0)) * xp.where(s3sq > 0, 1.0, 0.0)
        small = r2 < 1e-30
        phi = xp.arctan2(xp.where(small, 0.0, zz), xp.where(small, 1.0, x))
        for sgn in (1.0, -1.0):
            q3 = xp.arctan2(sgn * s3, c3c)
            q2 = phi - xp.arctan2(a3 * sgn * s3, a2 + a3 * c3c)
            cands.append((q1, q2, q3))
    lo, hi = xp.asarray(arm.q_min, dtype=float), xp.asarray(arm.q_max, dtype=float)
    Q = xp.stack([xp.stack(c) for c in cands])
    Q = _wrap(xp, Q, lo[None, :], hi[None, :])
    c3_all = (rs[0] ** 2 - a2 * a2 - a3 * a3) / (2 * a2 * a3)
    return Q, rs, c3_all


def inverse_kinematics(arm: ArmParams, p_b, q_ref=None) -> np.ndarray:
    """Joint angles (3,) [rad] that put the gripper at ``p_b`` (Σb, [m]); closed form.

    Of the solutions inside the joint limits, the one closest to ``q_ref`` (default
    ``arm.q0``) is returned.

    Raises
    ------
    UnreachableError
        If ``p_b`` lies outside the reachable annulus |a2 − a3| ≤ r ≤ a2 + a3 around the
        shoulder (r its distance from the Σ1 origin, along the arm plane), or every solution
        violates a joint limit (the message names the joints).
    """
    _check_structure(arm)
    p = np.asarray(p_b, dtype=float).reshape(3)
    if not np.all(np.isfinite(p)):
        raise UnreachableError(f"gripper position p_b = {p.tolist()} m is not finite")
    q_ref = np.asarray(arm.q0 if q_ref is None else q_ref, dtype=float).reshape(3)
    lo, hi = np.asarray(arm.q_min, float), np.asarray(arm.q_max, float)
    a2, a3 = float(arm.a[1]), float(arm.a[2])
    Q, rs, _ = _candidates(np, arm, p, float(np.clip(q_ref[0], lo[0], hi[0])))
    rmin, rmax = abs(a2 - a3), a2 + a3
    pts = np.array2string(p, precision=4)
    valid = []
    for k, r in enumerate(rs):
        if rmin * (1 - _REACH_TOL) - 1e-15 <= r <= rmax * (1 + _REACH_TOL):
            valid += [2 * k, 2 * k + 1]
    if not valid:
        r = rs[0]
        why = "too far" if r > rmax else "too close"
        raise UnreachableError(
            f"gripper position p_b = {pts} m is unreachable ({why}): its distance from the "
            f"shoulder is {r:.6g} m, outside the reachable annulus [|a2 - a3|, a2 + a3] = "
            f"[{rmin:.6g}, {rmax:.6g}] m")
    inside = [k for k in valid
              if np.all(Q[k] >= lo - _LIMIT_TOL) and np.all(Q[k] <= hi + _LIMIT_TOL)]
    if not inside:
        names = sorted({f"q{j + 1} in [{math.degrees(lo[j]):g}, {math.degrees(hi[j]):g}] deg"
                        for k in valid for j in range(3)
                        if not lo[j] - _LIMIT_TOL <= Q[k, j] <= hi[j] + _LIMIT_TOL})
        sols = "; ".join(np.array2string(np.degrees(Q[k]), precision=2) for k in valid)
        raise UnreachableError(
            f"gripper position p_b = {pts} m (distance {rs[0]:.6g} m from the shoulder, inside "
            f"the annulus [{rmin:.6g}, {rmax:.6g}] m) is excluded by the joint limits "
            f"{', '.join(names)}: the solutions {sols} deg all violate them")
    best = min(inside, key=lambda k: float(np.sum((Q[k] - q_ref) ** 2)))
    return Q[best].copy()


def ik_jax(arm: ArmParams, p_b: Array, q_ref: Array) -> tuple[Array, Array]:
    """JAX inverse kinematics: ``(q (3,), ok)`` for a gripper position ``p_b`` in Σb [m].

    Same candidates and branch choice as :func:`inverse_kinematics`, usable in ``jit``,
    ``lax.scan``, ``vmap`` and ``grad`` (differentiable away from branch switches and the
    annulus boundary). ``ok`` is False when the point is outside the reachable annulus or
    every candidate violates a joint limit; ``q`` is then the candidate with the smallest
    limit violation, clipped into the limits (no exception inside ``jit``). The arm's
    structure (α = (90°, 0, 0), d2 = d3 = 0) is assumed, not checked.
    """
    p_b = jnp.asarray(p_b, dtype=float)
    q_ref = jnp.asarray(q_ref, dtype=float)
    lo, hi = jnp.asarray(arm.q_min, dtype=float), jnp.asarray(arm.q_max, dtype=float)
    Q, rs, _ = _candidates(jnp, arm, p_b, jnp.clip(q_ref[0], lo[0], hi[0]))
    a2, a3 = arm.a[1], arm.a[2]
    rmin, rmax = jnp.abs(a2 - a3), a2 + a3
    reach = jnp.stack([(r >= rmin * (1 - _REACH_TOL) - 1e-15) & (r <= rmax * (1 + _REACH_TOL))
                       for r in rs])
    reach = jnp.repeat(reach, 2)
    viol = jnp.sum(jnp.maximum(lo[None, :] - Q, 0.0) + jnp.maximum(Q - hi[None, :], 0.0),
                   axis=1)
    inside = viol <= _LIMIT_TOL
    ok_k = reach & inside
    dist = jnp.sum((Q - q_ref[None, :]) ** 2, axis=1)
    cost = jnp.where(ok_k, dist, 1e6 + 1e3 * viol + dist)
    k = jnp.argmin(cost)
    q = jnp.clip(Q[k], lo, hi)
    return q, jnp.any(ok_k)


# ----------------------------------------------------------------------------------------
# computed-torque PID


def ct_gains(omega_n=15.0, zeta=1.0, integral_ratio=5.0
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K_p, K_d, K_i) (3,) each from ω_n [rad/s], ζ and ω_i = ω_n/``integral_ratio``.

    Error dynamics (s² + 2ζω_n s + ω_n²)(s + ω_i) (module docstring); scalars or (3,) per
    joint. ``integral_ratio = inf`` gives a PD (K_i = 0). NumPy (design time, concrete
    gains): as JAX ops they would each be compiled eagerly at every start.
    """
    w = np.broadcast_to(np.asarray(omega_n, dtype=float), (3,))
    z = np.broadcast_to(np.asarray(zeta, dtype=float), (3,))
    wi = w / np.asarray(integral_ratio, dtype=float)
    return w * w + 2 * z * w * wi, 2 * z * w + wi, w * w * wi


class ArmCTState(NamedTuple):
    """State of the computed-torque PID."""

    integral: Array  # (3,) ∫e dt [rad s]
    nu_b_prev: Array  # (6,) previous measured [v_b, ω_b] (for the base-acceleration estimate)
    nudot_b: Array  # (6,) estimated base acceleration [v̇_b, ω̇_b]
    started: Array  # bool: a previous measurement exists (no difference on the first sample)


@dataclass(frozen=True)
class ComputedTorque:
    """Computed-torque PID of the arm; ``init`` / ``step`` as the package's controllers.

    Numeric fields are pytree leaves (traceable, no recompile when they change);
    ``base_accel`` is static.
    """

    kp: Array  # (3,) [1/s²]
    kd: Array  # (3,) [1/s]
    ki: Array  # (3,) [1/s³]
    ts: float = 0.01  # s, sample time (integral and base-acceleration difference)
    payload: float = 0.0  # kg, payload assumed by the controller's model
    accel_tau: float = 0.02  # s, low-pass time constant of the base-acceleration estimate
    base_accel: bool = field(default=True, metadata=dict(static=True))
    predict: bool = field(default=True, metadata=dict(static=True))

    def init(self, params: Params) -> ArmCTState:
        """Zero integral, no base-acceleration estimate yet."""
        del params
        z6 = jnp.zeros(6)
        return ArmCTState(jnp.zeros(3), z6, z6, jnp.asarray(False))

    def step(self, params: Params, state: ArmCTState, measurement: Array,
             reference: Array) -> tuple[ArmCTState, Array]:
        """One sample: measurement x (18,), reference [q_ref, q̇_ref, q̈_ref] (9,) → τ (3,)."""
        x = jnp.asarray(measurement, dtype=float)
        ref = jnp.asarray(reference, dtype=float)
        q, qd = x[12:15], x[15:18]
        nu_b = x[6:12]
        nu = jnp.concatenate([nu_b, qd])
        R = euler_to_rotation(x[3], x[4], x[5])
        g_b = R.T @ jnp.array([0.0, 0.0, params.env.g])  # R_bᵀ [0 0 g], z down
        if self.base_accel:
            raw = (nu_b - state.nu_b_prev) / self.ts
            a = self.ts / (self.accel_tau + self.ts)
            nudot_b = jnp.where(state.started, state.nudot_b + a * (raw - state.nudot_b), 0.0)
        else:
            nudot_b = jnp.zeros(6)
        q_r, qd_r, qdd_r = ref[0:3], ref[3:6], ref[6:9]
        if self.predict:  # ZOH compensation: evaluate at the middle of the held sample
            h = 0.5 * self.ts
            q = q + h * qd
            q_r = q_r + h * qd_r + 0.5 * h * h * qdd_r
            qd_r = qd_r + h * qdd_r
        e = q_r - q
        ed = qd_r - qd
        qdd_cmd = qdd_r + self.kd * ed + self.kp * e + self.ki * state.integral
        tau_u = mb.rnea(params, q, nu, jnp.concatenate([nudot_b, qdd_cmd]), g_b,
                        self.payload)[6:9]
        tmax = params.joint.torque_max
        tau = jnp.clip(tau_u, -tmax, tmax)
        windup = (jnp.abs(tau_u) > tmax) & (e * tau_u > 0)
        integral = state.integral + jnp.where(windup, 0.0, self.ts * e)
        return ArmCTState(integral, nu_b, nudot_b, jnp.asarray(True)), tau


jax.tree_util.register_dataclass(
    ComputedTorque, data_fields=["kp", "kd", "ki", "ts", "payload", "accel_tau"],
    meta_fields=["base_accel", "predict"])


def computed_torque(omega_n=15.0, zeta=1.0, integral_ratio=5.0, *, ts: float = 0.01,
                    payload: float = 0.0, accel_tau: float = 0.02,
                    base_accel: bool = True, predict: bool = True) -> ComputedTorque:
    """Build a :class:`ComputedTorque` with gains from :func:`ct_gains`."""
    if not ts > 0:
        raise ValueError(f"ts = {ts} s: must be > 0")
    if not accel_tau >= 0:
        raise ValueError(f"accel_tau = {accel_tau} s: must be >= 0")
    kp, kd, ki = ct_gains(omega_n, zeta, integral_ratio)
    return ComputedTorque(kp, kd, ki, ts, payload, accel_tau, base_accel, predict)
