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
import numpy as np
from jax import Array

from tandemarm import xla
from tandemarm.model.rotations import rot_x, rot_z
from tandemarm.params import ArmParams, Params

__all__ = [
    "ONE_FUNCTION_SOLVER",
    "SOLVERS",
    "ArmKinematics",
    "LinkInertia",
    "arm_kinematics",
    "bias_forces",
    "end_effector",
    "forward_dynamics",
    "forward_dynamics_prescribed",
    "gripper_jacobian",
    "gripper_wrench",
    "inv3",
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


def gripper_jacobian(arm: ArmParams, q: Array) -> Array:
    """∂p_ee/∂q (3, 3) of the gripper position in Σb [m/rad], closed form: column i is
    z_{i−1} × (p_ee − o_{i−1}) (joint i turns about z_{i−1}, standard D-H)."""
    kin = arm_kinematics(arm, q)
    p = kin.o[3]
    return jnp.stack([jnp.cross(kin.R[i][:, 2], p - kin.o[i]) for i in range(3)], axis=1)


def gripper_wrench(arm: ArmParams, q: Array, f_b: Array) -> tuple[Array, Array]:
    """Generalised force of a force ``f_b`` (3,) [N] on the gripper, in Σb.

    The gripper's velocity is v_b + ω_b × p_ee + J q̇ (J = :func:`gripper_jacobian`), so the
    force acts on ν = [v_b, ω_b, q̇] as the transpose: ``([f_b, p_ee × f_b] (6,), Jᵀ f_b (3,))``
    (force on the vehicle [N], moment about its CG [N m], joint torques [N m]).
    """
    p = end_effector(arm, q)
    return jnp.concatenate([f_b, jnp.cross(p, f_b)]), gripper_jacobian(arm, q).T @ f_b


def link_inertias(arm: ArmParams, payload: Array | float | LinkInertia = 0.0) -> LinkInertia:
    """Link inertias with a point payload [kg] merged into link 3 at the Σ3 origin.

    A :class:`LinkInertia` passed as ``payload`` is returned as is: every function here that
    takes a payload also takes the result of this one, precomputed (the closed loop merges
    the payload once per controller sample instead of at every plant evaluation).
    """
    if isinstance(payload, LinkInertia):
        return payload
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


# ----------------------------------------------------------------------------------------
# The hot path: RNEA on tuples of scalars (3-vectors as (x, y, z), 3×3 matrices as rows).
# Elementwise scalar code keeps every quantity a plain array over the batch (structure of
# arrays under ``vmap``). The optimisation barriers mark the stages; XLA:CPU removes them
# before fusion, so what keeps it from recomputing shared expressions in many kernels is the
# assembly of results (:func:`_stack`) and the materialisation by
# :func:`tandemarm.xla.fence`.

_barrier = jax.lax.optimization_barrier


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scl(s, a):
    return (s * a[0], s * a[1], s * a[2])


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _mvt(M, v):
    """M v, M given by rows."""
    return (_dot(M[0], v), _dot(M[1], v), _dot(M[2], v))


def _mtvt(M, v):
    """Mᵀ v, M given by rows."""
    return (M[0][0] * v[0] + M[1][0] * v[1] + M[2][0] * v[2],
            M[0][1] * v[0] + M[1][1] * v[1] + M[2][1] * v[2],
            M[0][2] * v[0] + M[1][2] * v[1] + M[2][2] * v[2])


def _mmt(A, B):
    return tuple(tuple(A[i][0] * B[0][j] + A[i][1] * B[1][j] + A[i][2] * B[2][j]
                       for j in range(3)) for i in range(3))


def _t3(x):
    return (x[0], x[1], x[2])


def _t33(X):
    return tuple(tuple(X[i, j] for j in range(3)) for i in range(3))


def _stage(fence: bool):
    """What marks a stage of the tuple-form dynamics: an optimisation barrier (kernel by
    kernel, the default) or, with ``fence``, :func:`tandemarm.xla.fence_tree`: in a loop
    that XLA:CPU compiles as one function the fusion copies the scalar expressions behind a
    stage's outputs into every consumer (the barriers are removed before fusion), e.g.
    cos q_i into each of the ≈ 280 places that read a link rotation."""
    return xla.fence_tree if fence else _barrier


def _kinematics_t(arm: ArmParams, q, fence: bool = False):
    """Tuple form of :func:`arm_kinematics`: rotations (rows) and origins of Σ0..Σ3 in Σb.
    ``fence``: the stages materialised (:func:`_stage`), cos q and sin q first."""
    stage = _stage(fence)
    cy, sy = jnp.cos(arm.base_yaw), jnp.sin(arm.base_yaw)
    zero = 0.0 * cy
    R = [((cy, -sy, zero), (sy, cy, zero), (zero, zero, zero + 1.0))]
    o = [_t3(jnp.asarray(arm.base_offset, dtype=float))]
    trig = [(jnp.cos(q[i]), jnp.sin(q[i])) for i in range(3)]
    if fence:
        trig = xla.fence_tree(trig)
    for i in range(3):
        ct, st = trig[i]
        ca, sa = jnp.cos(arm.alpha[i]), jnp.sin(arm.alpha[i])
        Rl = ((ct, -st * ca, st * sa), (st, ct * ca, -ct * sa), (0.0 * ct, sa + 0.0 * ct,
                                                                 ca + 0.0 * ct))
        on = _add(o[-1], _mvt(R[-1], (arm.a[i] * ct, arm.a[i] * st, arm.d[i] + 0.0 * ct)))
        on, Rn = stage((on, _mmt(R[-1], Rl)))
        o.append(on)
        R.append(Rn)
    return R, o


def _rnea_t(params: Params, q, v, w, qd, vd, wd, qdd, g_b, payload, kin=None,
            fence: bool = False):
    """RNEA, eqs (1)–(3), on tuples; the accelerations may carry a trailing axis of
    directions (one RNEA pass gives h and columns of M). ``kin``: the link frames of
    :func:`_kinematics_t` if already computed; ``fence``: see :func:`_stage`."""
    stage = _stage(fence)
    R, o = _kinematics_t(params.arm, q, fence) if kin is None else kin
    li = link_inertias(params.arm, payload)
    # outward pass, eq. (1): base, then links (vectors in Σb, inertial derivatives)
    a0 = _sub(_add(vd, _cross(w, v)), g_b)  # CG acceleration, gravity as a uniform −g
    a_prev = _add(a0, _add(_cross(wd, o[0]), _cross(w, _cross(w, o[0]))))
    w_prev, wd_prev = w, wd
    F, N, rc, r = [], [], [], []
    for i in range(3):
        z = (R[i][0][2], R[i][1][2], R[i][2][2])  # joint axis z_{i−1}
        wi = _add(w_prev, _scl(qd[i], z))
        wdi = _add(_add(wd_prev, _scl(qdd[i], z)), _scl(qd[i], _cross(w_prev, z)))
        ri = _sub(o[i + 1], o[i])  # joint point (origin i−1) to origin i
        ai = _add(a_prev, _add(_cross(wdi, ri), _cross(wi, _cross(wi, ri))))
        Ri = R[i + 1]
        rho = _mvt(Ri, _t3(li.c[i]))
        aci = _add(ai, _add(_cross(wdi, rho), _cross(wi, _cross(wi, rho))))
        Ic = _t33(li.I[i])
        Iw = _mvt(Ri, _mvt(Ic, _mtvt(Ri, wi)))
        Iwd = _mvt(Ri, _mvt(Ic, _mtvt(Ri, wdi)))
        Fi = _scl(li.m[i], aci)  # eq. (2), F_i
        Ni = _add(Iwd, _cross(wi, Iw))  # eq. (2), M_i about the COM
        Fi, Ni, wi, wdi, ai = stage((Fi, Ni, wi, wdi, ai))
        F.append(Fi)
        N.append(Ni)
        rc.append(_add(ri, rho))  # joint point to COM
        r.append(ri)
        w_prev, wd_prev, a_prev = wi, wdi, ai
    # inward pass, eq. (3): force f_i and moment n_i (about joint point i−1) on link i
    f_next = (0.0, 0.0, 0.0)
    n_next = (0.0, 0.0, 0.0)
    tau = [None, None, None]
    for i in (2, 1, 0):
        f_i = _add(F[i], f_next)
        n_i = _add(_add(N[i], _cross(rc[i], F[i])), _add(n_next, _cross(r[i], f_next)))
        f_i, n_i = stage((f_i, n_i))
        tau[i] = _dot(n_i, (R[i][0][2], R[i][1][2], R[i][2][2]))
        f_next, n_next = f_i, n_i
    # vehicle, eqs (2)–(3): own inertia plus the arm's reaction at the arm base
    Ib = _t33(jnp.asarray(params.vehicle.inertia, dtype=float))
    Fb = _add(_scl(params.vehicle.mass, a0), f_next)
    Mb = _add(_add(_mvt(Ib, wd), _cross(w, _mvt(Ib, w))), _add(n_next, _cross(o[0], f_next)))
    return (*Fb, *Mb, *tau)


def _rnea_dirs(params: Params, q: Array, nu: Array, acc: Array, g_b: Array,
               payload: Array | float) -> Array:
    """RNEA for the accelerations in the columns of ``acc`` (9, n) → (9, n)."""
    nd = tuple(acc[i] for i in range(9))
    out = _rnea_t(params, _t3(q), _t3(nu), _t3(nu[3:6]), _t3(nu[6:9]), nd[0:3], nd[3:6],
                  nd[6:9], _t3(g_b), payload)
    n = acc.shape[1:]
    return jnp.stack([jnp.broadcast_to(x, n) for x in out])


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
    return _rnea_dirs(params, q, nu, nudot[:, None], g_b, payload)[:, 0]


_DIRS9 = np.concatenate([np.zeros((9, 1)), np.eye(9)], axis=1)


def _quad(a, I, b):
    """aᵀ I b for a 3×3 I given by rows."""
    return _dot(a, _mvt(I, b))


class _MassBlocks(NamedTuple):
    """M(q) by blocks (tuples of scalars): for ν = [v_b, ω_b, q̇]

    M = [[m_t E, −[c]×, B_v], [[c]×, J, B_ω], [B_vᵀ, B_ωᵀ, D]]

    with m_t the total mass, c = Σ m_k p_k its first moment about the vehicle CG, J the
    total inertia about the vehicle CG; B_v[j], B_ω[j] the columns of joint j.
    """

    mt: object
    c: tuple
    J: tuple
    Bv: tuple
    Bw: tuple
    D: tuple


def _crba_t(params: Params, R, o, li: LinkInertia, fence: bool = False) -> _MassBlocks:
    """Mass matrix by composite bodies, M = Σ_k J_kᵀ diag(m_k E, I_k) J_k (eqs 1–3).

    Eqs (1)–(3) are linear in ν̇; their ν̇-coefficient is the kinetic-energy metric of the
    bodies' Jacobians. For link i (COM p_i, inertia I_i in Σb) the joint columns are
    J_v,ij = z_{j−1} × (p_i − o_{j−1}), J_ω,ij = z_{j−1} (j ≤ i), and the base columns
    J_v = [E, −[p_i]×], J_ω = [0, E]; the vehicle adds m_b E and I_b. ``fence``: see
    :func:`_stage`.
    """
    stage = _stage(fence)
    veh = params.vehicle
    Ib = _t33(jnp.asarray(veh.inertia, dtype=float))
    z = [(R[i][0][2], R[i][1][2], R[i][2][2]) for i in range(3)]
    p, Iw = [], []
    for i in range(3):
        Ri = R[i + 1]
        p.append(_add(o[i + 1], _mvt(Ri, _t3(li.c[i]))))
        RI = _mmt(Ri, _t33(li.I[i]))  # R I Rᵀ by rows
        Iw.append(tuple(tuple(_dot(RI[a], Ri[b]) for b in range(3)) for a in range(3)))
    p, Iw = stage((tuple(p), tuple(Iw)))
    # joint columns of each link's Jacobian: Jv[i][j], j ≤ i
    Jv = stage(tuple(tuple(_cross(z[j], _sub(p[i], o[j])) for j in range(i + 1))
                        for i in range(3)))
    m = [li.m[i] for i in range(3)]
    mt = veh.mass + m[0] + m[1] + m[2]
    c = _add(_add(_scl(m[0], p[0]), _scl(m[1], p[1])), _scl(m[2], p[2]))
    # J = I_b + Σ (I_i + m_i ((p·p) E − p pᵀ))
    J = [[Ib[a][b] for b in range(3)] for a in range(3)]
    for i in range(3):
        pp = _dot(p[i], p[i])
        for a in range(3):
            for b in range(3):
                J[a][b] = J[a][b] + Iw[i][a][b] + m[i] * ((pp if a == b else 0.0)
                                                           - p[i][a] * p[i][b])
    # base-joint columns: linear and angular momentum (about the vehicle CG) of the links
    # i ≥ j for a unit q̇_j
    Bv, Bw = [], []
    for j in range(3):
        lin = _scl(m[j], Jv[j][j])
        ang = _add(_scl(m[j], _cross(p[j], Jv[j][j])), _mvt(Iw[j], z[j]))
        for i in range(j + 1, 3):
            lin = _add(lin, _scl(m[i], Jv[i][j]))
            ang = _add(ang, _add(_scl(m[i], _cross(p[i], Jv[i][j])), _mvt(Iw[i], z[j])))
        Bv.append(lin)
        Bw.append(ang)
    D = [[None] * 3 for _ in range(3)]
    for j in range(3):
        for k in range(j, 3):
            acc = sum(m[i] * _dot(Jv[i][j], Jv[i][k]) + _quad(z[j], Iw[i], z[k])
                      for i in range(k, 3))
            D[j][k] = D[k][j] = acc
    return stage(_MassBlocks(mt, c, tuple(tuple(r) for r in J), tuple(Bv), tuple(Bw),
                                tuple(tuple(r) for r in D)))


def _mass_rows(Mb: _MassBlocks):
    """The 9 rows of M from its blocks."""
    zero = 0.0 * Mb.mt
    c = Mb.c
    cx = ((zero, -c[2], c[1]), (c[2], zero, -c[0]), (-c[1], c[0], zero))  # [c]×
    rows = []
    for a in range(3):
        rows.append([Mb.mt if b == a else zero for b in range(3)]
                    + [-cx[a][b] for b in range(3)] + [Mb.Bv[j][a] for j in range(3)])
    for a in range(3):
        rows.append(list(cx[a]) + list(Mb.J[a]) + [Mb.Bw[j][a] for j in range(3)])
    for j in range(3):
        rows.append(list(Mb.Bv[j]) + list(Mb.Bw[j]) + list(Mb.D[j]))
    return rows


def _inv3(A):
    """Inverse of a 3×3 matrix (rows) by its adjugate."""
    (a, b, c), (d, e, f), (g, h, i) = A
    co = ((e * i - f * h, c * h - b * i, b * f - c * e),
          (f * g - d * i, a * i - c * g, c * d - a * f),
          (d * h - e * g, b * g - a * h, a * e - b * d))
    inv_det = 1.0 / (a * co[0][0] + b * co[1][0] + c * co[2][0])
    return tuple(tuple(x * inv_det for x in r) for r in co)


def _base_solve(Mb: _MassBlocks, Icom_inv, r1, r2):
    """[x1; x2] = A⁻¹ [r1; r2] for the base block A = [[m_t E, −[c]×], [[c]×, J]].

    Eliminating x1 = (r1 + c × x2)/m_t leaves I_com x2 = r2 − c × r1/m_t with
    I_com = J + [c]×[c]×/m_t the total inertia about the system COM.
    """
    x2 = _mvt(Icom_inv, _sub(r2, _scl(1.0 / Mb.mt, _cross(Mb.c, r1))))
    x1 = _scl(1.0 / Mb.mt, _add(r1, _cross(Mb.c, x2)))
    return x1, x2


def _icom_inv(Mb: _MassBlocks):
    """(J + [c]×[c]×/m_t)⁻¹, [c]×[c]× = c cᵀ − (c·c) E."""
    c, J = Mb.c, Mb.J
    cc = _dot(c, c)
    Ic = tuple(tuple(J[a][b] + (c[a] * c[b] - (cc if a == b else 0.0)) / Mb.mt
                     for b in range(3)) for a in range(3))
    return _inv3(Ic)


def _stack(xs) -> Array:
    """Scalars → vector as Σ_k x_k e_k, not ``jnp.stack``: XLA:CPU does not fuse a concatenate
    of 8 or more operands, and then computes every operand's whole expression in a kernel of
    its own; the sum keeps the assembly in the consumers' fusion (measured 7× faster)."""
    n = len(xs)
    E = np.eye(n)
    return sum(jnp.asarray(x, dtype=float) * E[k] for k, x in enumerate(xs))


def _mass_bias_t(params: Params, q: Array, nu: Array, g_b: Array, payload: Array | float,
                 qdd=(0.0, 0.0, 0.0), fence: bool = False):
    """(mass blocks, RNEA with ν̇ = (0, 0, q̈)) on tuples; q̈ = 0 gives h. ``fence``: see
    :func:`_stage`."""
    qt = _t3(q)
    R, o = _kinematics_t(params.arm, qt, fence)
    li = link_inertias(params.arm, payload)
    Mb = _crba_t(params, R, o, li, fence)
    z3 = (0.0, 0.0, 0.0)
    h = _rnea_t(params, qt, _t3(nu), _t3(nu[3:6]), _t3(nu[6:9]), z3, z3, qdd, _t3(g_b),
                payload, kin=(R, o), fence=fence)
    return Mb, h


def mass_and_bias(params: Params, q: Array, nu: Array, g_b: Array,
                  payload: Array | float = 0.0, fence: bool = False) -> tuple[Array, Array]:
    """(M, h): M(q) by composite bodies (:func:`_crba_t`), h by one RNEA pass with ν̇ = 0.
    ``fence`` (static): the stages materialised for a loop compiled as one function
    (:func:`_stage`); the same values."""
    Mb, h = _mass_bias_t(params, q, nu, g_b, payload, fence=fence)
    E = np.eye(9)
    M = sum(_stack(r)[None, :] * E[:, k:k + 1] for k, r in enumerate(_mass_rows(Mb)))
    return M, _stack(h)


def _mass_and_bias_rnea(params: Params, q: Array, nu: Array, g_b: Array,
                        payload: Array | float = 0.0) -> tuple[Array, Array]:
    """(M, h) from one RNEA pass over ν̇ ∈ {0, e_1, …, e_9}: M e_j = rnea(e_j) − rnea(0).

    The general (slower) path; kept as the reference for :func:`mass_and_bias`.
    """
    out = _rnea_dirs(params, q, nu, jnp.asarray(_DIRS9), g_b, payload)
    h = out[:, 0]
    return out[:, 1:] - h[:, None], h


def mass_matrix(params: Params, q: Array, payload: Array | float = 0.0) -> Array:
    """Joint-space mass matrix M(q) (9×9) = ∂Q/∂ν̇ of :func:`rnea` (RNEA is linear in ν̇)."""
    return mass_and_bias(params, q, jnp.zeros(9), jnp.zeros(3), payload)[0]


def bias_forces(params: Params, q: Array, nu: Array, g_b: Array,
                payload: Array | float = 0.0) -> Array:
    """h(q, ν, g_b): Coriolis, centrifugal and gravity terms (9,) [N, N m]."""
    return rnea(params, q, nu, jnp.zeros(9), g_b, payload)


def solve_spd(M: Array, b: Array) -> Array:
    """Solve M x = b for a small symmetric positive-definite M (Gauss–Jordan, no pivoting);
    ``b`` (n,) or (n, k), ``x`` of its shape.

    Unrolled over the n columns; each column is one rank-1 update of the whole [M | b],
    A ← A − (A[:, k] − e_k) A[k, :] / A[k, k] (row k becomes the pivot row, the others lose
    their column k), a single fused kernel on XLA:CPU, faster inside ``jit``/``scan``/``vmap``
    than LAPACK calls or scalar Cholesky, and no custom call: a loop that holds it can be
    compiled as one function (:mod:`tandemarm.xla`; ``jnp.linalg.solve`` is LAPACK's). Without
    pivoting it relies on M being positive definite (mass matrices, covariances are).
    """
    n = M.shape[0]
    vec = b.ndim == 1
    A = jnp.concatenate([M, b[:, None] if vec else b], axis=1)
    e = np.eye(n)
    for k in range(n):
        A = A - (A[:, k] - e[k])[:, None] * (A[k] / A[k, k])[None, :]
    return A[:, n] if vec else A[:, n:]


def inv3(A: Array) -> Array:
    """Inverse of a 3×3 matrix by its adjugate, without a LAPACK call (:func:`solve_spd`);
    for the well-conditioned small matrices of a controller (an Euler-rate matrix away from
    θ = ±90°, a damped Jacobian product)."""
    a, b, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 0], A[1, 1], A[1, 2]
    g, h, i = A[2, 0], A[2, 1], A[2, 2]
    co = jnp.array([[e * i - f * h, c * h - b * i, b * f - c * e],
                    [f * g - d * i, a * i - c * g, c * d - a * f],
                    [d * h - e * g, b * g - a * h, a * e - b * d]])
    return co / (a * co[0, 0] + b * co[1, 0] + c * co[2, 0])


#: Solvers of M ν̇ = Q − h in :func:`forward_dynamics`.
SOLVERS = ("gauss-jordan", "gauss-jordan-fenced", "blocks", "blocks-fenced")
#: The solver of a loop that XLA:CPU compiles as one function (a single closed-loop run and
#: each lane of a batch, :class:`tandemarm.sim.closed_loop.Loop`; :func:`tandemarm.sim.
#: integrate.simulate`): the fastest there (:func:`forward_dynamics`).
ONE_FUNCTION_SOLVER = "blocks-fenced"


def forward_dynamics(params: Params, q: Array, nu: Array, Q: Array, g_b: Array,
                     payload: Array | float = 0.0, joint_inertia_add: Array | None = None,
                     solver: str = "gauss-jordan") -> Array:
    """ν̇ for applied generalised forces Q = [F_b, M_b, τ] (torque-driven joints).

    M by composite bodies and h by one RNEA pass (:func:`_mass_bias_t`), then M ν̇ = Q − h
    by one of four exact solvers (``solver``, static), equal to rounding:

    * ``"gauss-jordan"``: :func:`solve_spd` on the materialised 9×9 [M | Q − h]. Fewer,
      wider XLA kernels: the faster form when XLA:CPU runs the program kernel by kernel
      (under ``vmap``, batched simulation, a lone ``jit`` call), and the default.
    * ``"blocks"``: by blocks, M = [[A, B], [Bᵀ, D]] with A the 6×6 base block: X = A⁻¹ B
      and x_r = A⁻¹ r_b in closed form (:func:`_base_solve`), the joint Schur complement
      S = D − Bᵀ X (3×3, the arm's inertia as seen with the base free; positive definite
      with M, so no pivoting), q̈ = S⁻¹ (r_q − Bᵀ x_r), a = x_r − X q̈. Less arithmetic (no
      9×9 elimination), but many more, smaller kernels.
    * ``"gauss-jordan-fenced"``, ``"blocks-fenced"``: the same with Q and the stages of M, h
      (and of the block solve) materialised (:func:`tandemarm.xla.fence`, :func:`_stage`;
      the same values up to the last bit of a vectorised cos). Inside a loop that XLA:CPU
      compiles as one function (a single run, :mod:`tandemarm.xla`), XLA's fusion otherwise
      copies the expression behind Q (the whole aerodynamic wrench of the plant: the ducted
      fans' Newton solves, the vanes) into the solve, which evaluates it once per use, and
      the link rotations into every place that reads them. There ``"blocks-fenced"`` is
      the fastest (:data:`ONE_FUNCTION_SOLVER`): the plant's RK4 step 5.4 against 9.0 µs
      for ``"gauss-jordan-fenced"``, a BC closed-loop sample 7.9 against 11.8 µs
      (docs/simulation.md, "Speed"; ``benchmarks/bench_fences.py``).

    ``joint_inertia_add`` (3,) [kg m²], optional, is added to the joint diagonal of M: the
    implicit (backward-Euler) treatment of a joint damping b over a step h is
    (M + h b) ν̇ = Q(q̇) − h (see :func:`tandemarm.sim.closed_loop.servo_torque`).
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver = {solver!r}: allowed {SOLVERS}")
    fence = solver.endswith("-fenced")
    if solver.startswith("gauss-jordan"):
        if fence:
            Q = xla.fence(Q)
        M, h = mass_and_bias(params, q, nu, g_b, payload, fence)
        if joint_inertia_add is not None:
            M = M + jnp.diag(jnp.concatenate([jnp.zeros(6), jnp.asarray(joint_inertia_add)]))
        A = xla.fence(jnp.concatenate([M, (Q - h)[:, None]], axis=1))
        return solve_spd(A[:, :9], A[:, 9])
    stage = _stage(fence)
    if fence:
        Q = xla.fence(Q)
    Mb, h = _mass_bias_t(params, q, nu, g_b, payload, fence=fence)
    r = [Q[k] - h[k] for k in range(9)]
    Ici = stage(_icom_inv(Mb))
    X = [_base_solve(Mb, Ici, Mb.Bv[j], Mb.Bw[j]) for j in range(3)]
    xr = _base_solve(Mb, Ici, tuple(r[0:3]), tuple(r[3:6]))
    X, xr = stage((tuple(X), xr))
    add = (0.0, 0.0, 0.0) if joint_inertia_add is None else _t3(joint_inertia_add)
    S = tuple(tuple(Mb.D[j][k] - _dot(Mb.Bv[j], X[k][0]) - _dot(Mb.Bw[j], X[k][1])
                    + (add[j] if j == k else 0.0) for k in range(3)) for j in range(3))
    s = tuple(r[6 + j] - _dot(Mb.Bv[j], xr[0]) - _dot(Mb.Bw[j], xr[1]) for j in range(3))
    qdd = stage(_mvt(_inv3(S), s))
    a1 = tuple(xr[0][a] - sum(X[k][0][a] * qdd[k] for k in range(3)) for a in range(3))
    a2 = tuple(xr[1][a] - sum(X[k][1][a] * qdd[k] for k in range(3)) for a in range(3))
    return _stack((*a1, *a2, *qdd))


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
    # r0 = RNEA(ν̇ = (0, 0, q̈)); then A a = W_b − r0_b with the base block A of M, and
    # τ = r0_q + [B_vᵀ B_ωᵀ] a
    Mb, r0 = _mass_bias_t(params, q, nu, g_b, payload, qdd=_t3(qdd))
    Ici = _barrier(_icom_inv(Mb))
    a1, a2 = _base_solve(Mb, Ici, tuple(W_b[k] - r0[k] for k in range(3)),
                         tuple(W_b[3 + k] - r0[3 + k] for k in range(3)))
    a1, a2 = _barrier((a1, a2))
    tau = [r0[6 + j] + _dot(Mb.Bv[j], a1) + _dot(Mb.Bw[j], a2) for j in range(3)]
    return jnp.concatenate([_stack((*a1, *a2)), qdd]), _stack(tau)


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
