"""Rotation helpers: ZYX Euler angles (φ, θ, ψ), skew matrices, elementary rotations.

All functions are pure JAX and work on scalars and 3-vectors (use ``vmap`` for batches).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

__all__ = ["euler_rate_matrix", "euler_to_rotation", "rot_x", "rot_z", "skew"]


def skew(v: Array) -> Array:
    """Skew-symmetric matrix [v]× with [v]× w = v × w."""
    x, y, z = v[0], v[1], v[2]
    o = jnp.zeros_like(x)
    return jnp.array([[o, -z, y], [z, o, -x], [-y, x, o]])


def rot_x(a: Array) -> Array:
    """Rotation by angle ``a`` [rad] about x (columns: the rotated frame's axes)."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, i = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.array([[i, o, o], [o, c, -s], [o, s, c]])


def rot_z(a: Array) -> Array:
    """Rotation by angle ``a`` [rad] about z."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, i = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.array([[c, -s, o], [s, c, o], [o, o, i]])


def euler_to_rotation(phi: Array, theta: Array, psi: Array) -> Array:
    """Body-to-earth rotation R_b = R_z(ψ) R_y(θ) R_x(φ) (ZYX, the R_b of eq. 1)."""
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    return jnp.array([
        [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
        [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
        [-st, sf * ct, cf * ct],
    ])


def euler_rate_matrix(phi: Array, theta: Array, trig_free: bool = False) -> Array:
    """W(φ, θ) with Φ̇ = W ω_b (the inverse of Q_b of eq. 1); singular at θ = ±90°.

    ``trig_free`` (static): tan θ as sin θ / cos θ, from the sin and cos that R_b also uses
    (no libm tan call; the same to rounding), for the loops compiled as one function
    (:func:`tandemarm.model.ducted_fan.inflow`).
    """
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct = jnp.cos(theta)
    tt = jnp.sin(theta) / ct if trig_free else jnp.tan(theta)
    o, i = jnp.zeros_like(phi), jnp.ones_like(phi)
    return jnp.array([[i, sf * tt, cf * tt], [o, cf, -sf], [o, sf / ct, cf / ct]])
