"""Floating-base multibody dynamics of the vehicle and its 3-DOF arm (paper eqs 1–3).

Generalised velocity ν = [v_b, ω_b, q̇] (9): the vehicle's body-frame velocity of its CG
and angular rate (u v w p q r of eq. 16), and the joint rates. The equations of motion are

    M(q) ν̇ + h(q, ν, g_b) = Q,       Q = [F_b, M_b, τ]

with Q the applied body-frame force and moment on the vehicle (about its CG) and the joint
torques. ``rnea`` evaluates the left side by the recursive Newton–Euler method of eqs (1)–(3):
an outward pass of velocities and accelerations, an inward pass of forces and moments, the
vehicle closing the recursion with the arm's reaction at the arm base. Gravity enters as a
uniform acceleration −g_b of the base (equivalent to the −R_iᵀ m_i g terms of eq. 3).

Kinematics use standard D-H (Table 2): joint i turns about z_{i−1}, and frame i sits at the
far end of link i (see docs/paper-audit.md on the modified-D-H form of eq. 1). All vectors
below are expressed in the vehicle body frame Σb.

The grasped payload is a point mass at the gripper (the Σ3 origin), merged into link 3.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from tandemarm.model.rotations import rot_x, rot_z
from tandemarm.params import ArmParams, Params

__all__ = [
    "ArmKinematics",
    "LinkInertia",
    "arm_kinematics",
    "bias_forces",
    "end_effector",
    "forward_dynamics",
    "forward_dynamics_prescribed",
    "kinetic_energy",
    "link_inertias",
    "mass_and_bias",
    "mass_matrix",
    "momentum",
    "rnea",
    "solve_spd",
]


class ArmKinematics(NamedTuple):
    """Link frames of the arm in Σb: rotations R[i] = R_b^i and origins o[i], i = 0..3."""

    R: Array  # (4, 3, 3)
    o: Array  # (4, 3)


class LinkInertia(NamedTuple):
    """Mass [kg], COM in Σi [m] and inertia about the COM in Σi [kg m²] of links 1..3."""

    m: Array  # (3,)
    c: Array  # (3, 3)
    I: Array  # (3, 3, 3)


def _mv(A: Array, v: Array) -> Array:
    """A v for a 3×3 A as elementwise products: no ``dot`` kernel, fuses on CPU and stays
    elementwise under ``vmap`` (measured 1.7× faster than ``@`` in the RNEA)."""
    return A[:, 0] * v[0] + A[:, 1] * v[1] + A[:, 2] * v[2]


def _mm(A: Array, B: Array) -> Array:
    """A B for 3×3 matrices, elementwise (see :func:`_mv`)."""
    return jnp.stack([_mv(A, B[:, j]) for j in range(3)], axis=1)


def arm_kinematics(arm: ArmParams, q: Array) -> ArmKinematics:
    """Forward kinematics of the D-H arm (Table 2) in the vehicle frame.

    T_{i−1,i} = Rot_z(q_i) Trans_z(d_i) Trans_x(a_i) Rot_x(α_i); Σ0 = Σb rotated by
    ``base_yaw`` about z_b, at ``base_offset``.
    """
    R = [rot_z(jnp.asarray(arm.base_yaw, dtype=float))]
    o = [jnp.asarray(arm.base_offset, dtype=float)]
    for i in range(3):
        Rz = rot_z(q[i])
        Rl = _mm(Rz, rot_x(arm.alpha[i]))
        p_local = jnp.array([arm.a[i] * jnp.cos(q[i]), arm.a[i] * jnp.sin(q[i]), arm.d[i]])
        o.append(o[-1] + _mv(R[-1], p_local))
        R.append(_mm(R[-1], Rl))
    return ArmKinematics(jnp.stack(R), jnp.stack(o))


def end_effector(arm: ArmParams, q: Array) -> Array:
    """Gripper position (Σ3 origin) in the vehicle frame Σb [m]."""
    return arm_kinematics(arm, q).o[3]


def link_inertias(arm: ArmParams, payload: Array | float = 0.0) -> LinkInertia:
    """Link inertias with a point payload [kg] merged into link 3 at the Σ3 origin."""
    m = jnp.asarray(arm.link_mass, dtype=float)
    c = jnp.asarray(arm.link_com, dtype=float)
    I = jnp.asarray(arm.link_inertia, dtype=float)
    mp = jnp.asarray(payload, dtype=float)
    m3 = m[2] + mp
    c3 = m[2] * c[2] / m3
    d_link = c[2] - c3
    d_pay = -c3
    eye = jnp.eye(3)
    I3 = (I[2] + m[2] * (d_link @ d_link * eye - jnp.outer(d_link, d_link))
          + mp * (d_pay @ d_pay * eye - jnp.outer(d_pay, d_pay)))
    return LinkInertia(m.at[2].set(m3), c.at[2].set(c3), I.at[2].set(I3))


def rnea(params: Params, q: Array, nu: Array, nudot: Array, g_b: Array,
         payload: Array | float = 0.0) -> Array:
    """Recursive Newton–Euler, eqs (1)–(3): generalised force Q = M ν̇ + h [N, N m].

    Parameters
    ----------
    q : (3,) joint angles [rad].
    nu : (9,) [v_b (m/s), ω_b (rad/s), q̇ (rad/s)].
    nudot : (9,) [v̇_b (m/s²), ω̇_b (rad/s²), q̈ (rad/s²)]; v̇_b is the derivative of the
        body-frame components (u̇ v̇ ẇ), not the inertial acceleration.
    g_b : (3,) gravity acceleration in Σb [m/s²] (R_bᵀ [0 0 g]); zero to drop gravity.
    payload : grasped mass at the gripper [kg].

    Returns
    -------
    (9,) array [F_b, M_b, τ]: force and moment on the vehicle about its CG in Σb that
    produce ``nudot``, and the joint torques.
    """
    v, w, qd = nu[0:3], nu[3:6], nu[6:9]
    vd, wd, qdd = nudot[0:3], nudot[3:6], nudot[6:9]
    kin = arm_kinematics(params.arm, q)
    li = link_inertias(params.arm, payload)

    # outward pass, eq. (1): base, then links (vectors in Σb, inertial derivatives)
    a0 = vd + jnp.cross(w, v) - g_b  # classical acceleration of the CG, gravity as −g
    w_prev, wd_prev, a_prev, o_prev = w, wd, a0 + jnp.cross(wd, kin.o[0]) + jnp.cross(
        w, jnp.cross(w, kin.o[0])), kin.o[0]
    F, N, rc, r = [], [], [], []
    for i in range(3):
        z = kin.R[i][:, 2]  # joint i axis z_{i-1}
        wi = w_prev + qd[i] * z
        wdi = wd_prev + qdd[i] * z + qd[i] * jnp.cross(w_prev, z)
        ri = kin.o[i + 1] - o_prev  # from joint point (origin i−1) to origin i
        ai = a_prev + jnp.cross(wdi, ri) + jnp.cross(wi, jnp.cross(wi, ri))
        Ri = kin.R[i + 1]
        rho = _mv(Ri, li.c[i])
        aci = ai + jnp.cross(wdi, rho) + jnp.cross(wi, jnp.cross(wi, rho))
        Ib = _mm(_mm(Ri, li.I[i]), Ri.T)
        F.append(li.m[i] * aci)  # eq. (2), F_i
        N.append(_mv(Ib, wdi) + jnp.cross(wi, _mv(Ib, wi)))  # eq. (2), M_i about the COM
        rc.append(ri + rho)  # from joint point to COM
        r.append(ri)
        w_prev, wd_prev, a_prev, o_prev = wi, wdi, ai, kin.o[i + 1]

    # inward pass, eq. (3): force f_i and moment n_i (about joint point i−1) on link i
    f_next = jnp.zeros(3)
    n_next = jnp.zeros(3)
    tau = []
    for i in (2, 1, 0):
        f_i = F[i] + f_next
        n_i = N[i] + jnp.cross(rc[i], F[i]) + n_next + jnp.cross(r[i], f_next)
        tau.append(jnp.sum(n_i * kin.R[i][:, 2]))
        f_next, n_next = f_i, n_i
    tau = jnp.stack(tau[::-1])

    # vehicle, eq. (2)–(3): own inertia plus the arm's reaction at the arm base
    mb = params.vehicle.mass
    Ib = jnp.asarray(params.vehicle.inertia, dtype=float)
    Fb = mb * a0 + f_next
    Mb = _mv(Ib, wd) + jnp.cross(w, _mv(Ib, w)) + n_next + jnp.cross(kin.o[0], f_next)
    return jnp.concatenate([Fb, Mb, tau])


def mass_and_bias(params: Params, q: Array, nu: Array, g_b: Array,
                  payload: Array | float = 0.0) -> tuple[Array, Array]:
    """(M, h) from one RNEA vmapped over ν̇ ∈ {0, e_1, …, e_9}: M e_j = rnea(e_j) − rnea(0)."""
    acc = jnp.concatenate([jnp.zeros((1, 9)), jnp.eye(9)])
    out = jax.vmap(lambda nd: rnea(params, q, nu, nd, g_b, payload))(acc)
    h = out[0]
    return (out[1:] - h).T, h


def mass_matrix(params: Params, q: Array, payload: Array | float = 0.0) -> Array:
    """Joint-space mass matrix M(q) (9×9) = ∂Q/∂ν̇ of :func:`rnea` (RNEA is linear in ν̇)."""
    return mass_and_bias(params, q, jnp.zeros(9), jnp.zeros(3), payload)[0]


def bias_forces(params: Params, q: Array, nu: Array, g_b: Array,
                payload: Array | float = 0.0) -> Array:
    """h(q, ν, g_b): Coriolis, centrifugal and gravity terms (9,) [N, N m]."""
    return rnea(params, q, nu, jnp.zeros(9), g_b, payload)


def solve_spd(M: Array, b: Array) -> Array:
    """Solve M x = b for a small symmetric positive-definite M (Gauss–Jordan, no pivoting).

    Unrolled over the n columns with whole-row updates: a few fused kernels per column,
    faster inside ``jit``/``scan``/``vmap`` than LAPACK calls or scalar Cholesky on CPU.
    Without pivoting it relies on M being positive definite (mass matrices are).
    """
    n = M.shape[0]
    A = jnp.concatenate([M, b[:, None]], axis=1)
    rows = jnp.arange(n)
    for k in range(n):
        piv = A[k] / A[k, k]
        col = jnp.where(rows == k, 0.0, A[:, k])
        A = (A - col[:, None] * piv[None, :]).at[k].set(piv)
    return A[:, n]


def forward_dynamics(params: Params, q: Array, nu: Array, Q: Array, g_b: Array,
                     payload: Array | float = 0.0) -> Array:
    """ν̇ for applied generalised forces Q = [F_b, M_b, τ] (torque-driven joints)."""
    M, h = mass_and_bias(params, q, nu, g_b, payload)
    return solve_spd(M, Q - h)


def forward_dynamics_prescribed(params: Params, q: Array, nu: Array, qdd: Array, W_b: Array,
                                g_b: Array, payload: Array | float = 0.0) -> tuple[Array, Array]:
    """Vehicle accelerations for a prescribed joint motion (position-servo joints).

    Parameters
    ----------
    qdd : (3,) prescribed joint accelerations [rad/s²].
    W_b : (6,) applied force and moment on the vehicle [N, N m] (aerodynamics, in Σb).

    Returns
    -------
    (nudot (9,), tau (3,)): the accelerations (with q̈ = ``qdd``) and the joint torques the
    servos must deliver [N m].
    """
    # one RNEA pass over ν̇ ∈ {(0, q̈), (e_1, q̈), …, (e_6, q̈)}: columns of M_{·b}
    acc = jnp.concatenate([jnp.zeros((1, 6)), jnp.eye(6)])
    out = jax.vmap(lambda a6: rnea(params, q, nu, jnp.concatenate([a6, qdd]), g_b, payload))(acc)
    r0 = out[0]
    Mcols = (out[1:] - r0).T  # (9, 6)
    a6 = solve_spd(Mcols[:6], W_b - r0[:6])
    nudot = jnp.concatenate([a6, qdd])
    tau = r0[6:] + Mcols[6:] @ a6
    return nudot, tau


def _link_velocities(params: Params, q: Array, nu: Array, payload: Array | float):
    """COM positions (Σb), COM velocities and angular rates (inertial, in Σb) of all bodies."""
    v, w, qd = nu[0:3], nu[3:6], nu[6:9]
    kin = arm_kinematics(params.arm, q)
    li = link_inertias(params.arm, payload)
    pos, vel, om, mass, inert = [jnp.zeros(3)], [v], [w], [params.vehicle.mass], [
        jnp.asarray(params.vehicle.inertia, dtype=float)]
    w_prev = w
    v_o = v + jnp.cross(w, kin.o[0])
    for i in range(3):
        z = kin.R[i][:, 2]
        wi = w_prev + qd[i] * z
        ri = kin.o[i + 1] - kin.o[i]
        v_o = v_o + jnp.cross(wi, ri)
        rho = kin.R[i + 1] @ li.c[i]
        pos.append(kin.o[i + 1] + rho)
        vel.append(v_o + jnp.cross(wi, rho))
        om.append(wi)
        mass.append(li.m[i])
        inert.append(kin.R[i + 1] @ li.I[i] @ kin.R[i + 1].T)
        w_prev = wi
    return pos, vel, om, mass, inert


def kinetic_energy(params: Params, q: Array, nu: Array, payload: Array | float = 0.0) -> Array:
    """Total kinetic energy ½ νᵀ M ν of vehicle + arm [J], from the body velocities."""
    _, vel, om, mass, inert = _link_velocities(params, q, nu, payload)
    return sum(0.5 * m * v @ v + 0.5 * w @ I @ w for v, w, m, I in zip(vel, om, mass, inert,
                                                                     strict=True))


def momentum(params: Params, p_earth: Array, R_b: Array, q: Array, nu: Array,
             payload: Array | float = 0.0) -> tuple[Array, Array]:
    """Total linear momentum [kg m/s] and angular momentum about the earth origin [kg m²/s].

    Both in the earth frame: constant in free flight without external forces.
    """
    pos, vel, om, mass, inert = _link_velocities(params, q, nu, payload)
    P = jnp.zeros(3)
    L = jnp.zeros(3)
    for x, v, w, m, I in zip(pos, vel, om, mass, inert, strict=True):
        xe = p_earth + R_b @ x
        pe = R_b @ (m * v)
        P = P + pe
        L = L + jnp.cross(xe, pe) + R_b @ (I @ w)
    return P, L
