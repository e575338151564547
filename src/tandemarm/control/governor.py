"""Posture governor: arm references the vanes cannot hold level are reshaped and flagged.

Roll is the vehicle's weakest axis: the vanes' roll moment peaks at 0.92 N m (both ducts,
hover, no wind; :mod:`tandemarm.control.allocation`), while the arm held out sideways has a
static roll moment about the vehicle CG of up to 0.94 N m over Table 2's joint ranges
(docs/paper-audit.md C6). A posture whose moment exceeds what the vanes give can only be
held with the vanes stalled or the vehicle tilting and drifting sideways.

The governor is a scalar reference governor (Gilbert & Kolmanovsky) in joint space: the
governed reference g_k moves from g_{k−1} towards the requested one q_k along the straight
segment,

    g_k = g_{k−1} + λ_k (q_k − g_{k−1}),
    λ_k = max{λ ∈ [0, λ̄_k] : |M_x(g_{k−1} + λ (q_k − g_{k−1}))| ≤ M_lim},

with M_x the vanes' roll moment at the posture's trim (:func:`trim_roll_moment`, below) and
M_lim a fraction of the vanes' moment (a margin for the control and the arm's dynamic
moments). λ̄_k caps each
joint's step at (|q̇_k| + ``v_catch``) T_s: the reference's own motion plus a catch-up speed,
so that when the requested posture becomes feasible again the arm returns to it smoothly,
not in one sample. λ_k is found by bisection (``BISECTIONS`` steps); the segment is one
sample long, so a moment that is not monotone along the line from the rest posture cannot
make the governed reference jump (a projection along that longer line did, by half the
range, and lost the vehicle). Where g_{k−1} itself has become infeasible, beyond
(1 + ``RETREAT_TOL``) M_lim (a payload grasped, or the online limit lowered), the governor
moves it towards the rest posture q₀ (arm hanging straight down, zero moment) at the
catch-up speed instead.

While g_k = q_k the reference passes unchanged with its own q̇, q̈; otherwise the governed
velocity is the step over the sample and the acceleration zero. The scenarios report the
fraction of samples reshaped and the RMS of |g − q|.

The static moment of the arm (body frame, level vehicle): M_x = g Σ m_i y_i, M_y = −g Σ m_i
x_i, with (x_i, y_i) the body-frame position of link i's COM (the payload merged into link
3 at the gripper).

The governor bounds the roll moment the vanes must give *at the hover trim* of the posture
(:func:`trim_roll_moment`), not the level static moment: the vanes' roll moment comes with
their side force F_v at z_v below the CG, which the vehicle can only balance by rolling
(W sin φ = −F_v, W the whole weight); rolled, the arm hanging below adds the moment of its
weight's side component. With R = Σ m_i r_i (body) the moment balance about the CG is
z_v W sin φ = −g R_y cos φ + g R_z sin φ, so

    φ = atan2(−g R_y, z_v W − g R_z),   M_vanes = z_v W sin φ,

≈ M_x / (1 − g R_z / (z_v W)) for small φ: more than the level moment whenever the arm hangs
below the CG (R_z > 0; 1.16× in the median over scenario 2's range, ``tandemarm audit``).
Bounding the level moment lost a 10 % lighter vehicle in scenario 2 (docs/wbc.md).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from tandemarm.model.multibody import arm_kinematics, link_inertias
from tandemarm.params import Params

__all__ = ["BISECTIONS", "GovState", "governor_init", "governor_step", "static_moment",
           "trim_roll_moment"]

BISECTIONS = 10
#: A governed posture counts as infeasible, and retreats, only beyond (1 + this) × the limit:
#: the governor leaves its posture on the limit's edge, and an online limit that moves by a
#: fraction of a per cent must not throw it into retreat (that lost the vehicle, docs/wbc.md).
RETREAT_TOL = 0.02


def static_moment(params: Params, q: Array, payload: Array | float = 0.0) -> Array:
    """Static moment (3,) [N m] of the arm's weight about the vehicle CG, body frame, level
    vehicle (module docstring)."""
    r, _ = _first_moment(params, q, payload)
    return jnp.cross(r, jnp.array([0.0, 0.0, params.env.g]))


def _first_moment(params: Params, q: Array, payload: Array | float) -> tuple[Array, Array]:
    """The arm's first moment Σ m_i r_i [kg m] (body frame, link COMs, payload at the
    gripper) and its mass [kg]."""
    kin = arm_kinematics(params.arm, q)
    li = link_inertias(params.arm, payload)
    com = jnp.stack([kin.o[i + 1] + kin.R[i + 1] @ li.c[i] for i in range(3)])
    return jnp.sum(li.m[:, None] * com, axis=0), jnp.sum(li.m)


def trim_roll_moment(params: Params, q: Array, payload: Array | float = 0.0
                     ) -> tuple[Array, Array]:
    """Roll moment [N m] the vanes give at the hover trim of posture ``q`` (module
    docstring), and the trim's roll angle φ [rad]: the vanes' side force at ``vane.z`` below
    the CG balanced by the roll, the arm's weight taken at that roll."""
    R, m_arm = _first_moment(params, q, payload)
    g = params.env.g
    W = (params.vehicle.mass + m_arm) * g
    a = params.vane.z * W
    phi = jnp.arctan2(-g * R[1], a - g * R[2])
    return a * jnp.sin(phi), phi


class GovState(NamedTuple):
    """Governor state: the last governed posture and whether it exists."""

    g: Array  # (3,) [rad]
    started: Array


def governor_init() -> GovState:
    """No posture yet: the first request initialises it."""
    return GovState(jnp.zeros(3), jnp.asarray(False))


def governor_step(params: Params, state: GovState, q0: Array, qref: Array, payload: Array,
                  m_lim: Array, v_catch: Array, ts: Array
                  ) -> tuple[GovState, Array, Array]:
    """One sample: requested reference ``qref`` (9,) [q, q̇, q̈] → ``(state, governed (9,),
    deviation |g − q| [rad])``.

    ``m_lim`` [N m] bounds |M| of :func:`trim_roll_moment`; ``v_catch`` [rad/s] the catch-up
    speed; ``q0`` (3,) the rest posture; ``ts`` the sample time [s].
    """
    q = qref[0:3]
    prev = jnp.where(state.started, state.g, q)

    def moment(z):
        return jnp.abs(trim_roll_moment(params, z, payload)[0])

    def ok(z):
        return moment(z) <= m_lim

    # an infeasible previous posture (payload grasped, the limit lowered) retreats towards
    # the rest posture
    ok_prev = moment(prev) <= m_lim * (1.0 + RETREAT_TOL)
    target = jnp.where(ok_prev, q, q0)
    dq = target - prev
    cap = (jnp.abs(qref[3:6]) + v_catch) * ts
    lam_cap = jnp.min(jnp.where(jnp.abs(dq) > cap, cap / jnp.maximum(jnp.abs(dq), 1e-12),
                                1.0))
    def bisect(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        good = ok(prev + mid * dq)
        return jnp.where(good, mid, lo), jnp.where(good, hi, mid)

    # (one traced copy of the posture's moment, looped: not BISECTIONS inlined copies)
    lo, _ = jax.lax.fori_loop(0, BISECTIONS, bisect, (jnp.asarray(0.0), lam_cap))
    lam = jnp.where(ok(prev + lam_cap * dq) | ~ok_prev, lam_cap, lo)
    g = prev + lam * dq
    dev = jnp.linalg.norm(g - q)
    passing = dev < 1e-9
    out = jnp.where(passing, qref, jnp.concatenate([g, (g - prev) / ts, jnp.zeros(3)]))
    return GovState(g, jnp.asarray(True)), out, dev
