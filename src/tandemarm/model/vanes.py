"""Control vanes (rudders) in the duct outflow, eqs (13)–(15).

The vanes of one duct turn together by δ about hinge axes along x_b and deflect the exit
flow sideways; their lift is a side force below the CG (roll) and their drag pushes down.

Polar: NACA 0012 with a finite-span lift slope a = a0/(1 + a0/(π e AR)), blended smoothly
(over ``stall_width``) into the flat-plate polar C_l = C_d,max sin α cos α,
C_d = C_d0 + C_d,max sin² α past ``stall`` — C^∞ in α, so that linearisation is exact.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jax import Array

from tandemarm.params import Params

__all__ = ["vane_force", "vane_polar"]


def vane_polar(params: Params, alpha: Array, sincos: tuple[Array, Array] | None = None
               ) -> tuple[Array, Array]:
    """Lift and drag coefficients (C_l, C_d) of a vane at angle of attack ``alpha`` [rad];
    ``sincos``: (sin α, cos α) if already known (else computed here)."""
    vp = params.vane
    AR = vp.aspect_ratio
    a = vp.lift_slope_2d / (1 + vp.lift_slope_2d / (math.pi * vp.oswald * AR))
    cl_lin = a * alpha
    cd_lin = vp.drag_coefficient_0 + cl_lin**2 / (math.pi * vp.oswald * AR)
    s, c = (jnp.sin(alpha), jnp.cos(alpha)) if sincos is None else sincos
    cl_fp = vp.drag_max * s * c
    cd_fp = vp.drag_coefficient_0 + vp.drag_max * s * s
    # blend weight 1 before stall, 0 after: smooth in α² (even, so C_l stays odd)
    # (normalised so that w(0) = 1 exactly: the slope at α = 0 is the finite-span a)
    scale = 2 * vp.stall * vp.stall_width
    w = (1 + jnp.tanh((vp.stall**2 - alpha**2) / scale)) / (1 + jnp.tanh(vp.stall**2 / scale))
    return w * cl_lin + (1 - w) * cl_fp, w * cd_lin + (1 - w) * cd_fp


def vane_force(params: Params, delta: Array, v_exit: Array, w_exit: Array,
               trig_free: bool = False) -> Array:
    """Force of one duct's vane set in body axes, eqs (13)–(15) [N].

    Parameters
    ----------
    delta : vane deflection δ [rad].
    v_exit : lateral (y_b) component of the air velocity relative to the vehicle at the duct
        exit [m/s].
    w_exit : axial (z_b, downward) component of the exit flow [m/s].
    trig_free : static. cos α_e and sin α_e as w/√(v² + w²) and v/√(v² + w²) (1 and 0
        without flow) instead of libm's cos and sin of α_e, and those of α_v = α_e + δ by
        the angle sum: the same values to rounding, for the loops compiled as one function
        (:func:`tandemarm.model.ducted_fan.inflow`).
    """
    rho = params.env.rho
    q2 = v_exit**2 + w_exit**2
    flowing = q2 > 0.0
    alpha_e = jnp.where(flowing, jnp.arctan2(jnp.where(flowing, v_exit, 0.0),
                                             jnp.where(flowing, w_exit, 1.0)), 0.0)  # eq. (13)
    alpha_v = alpha_e + delta
    if trig_free:
        q = jnp.sqrt(jnp.where(flowing, q2, 1.0))
        ce = jnp.where(flowing, w_exit / q, 1.0)
        se = jnp.where(flowing, v_exit / q, 0.0)
        # sin, cos of α_v = α_e + δ by the angle sum: δ is an input, held over a plant
        # step, so its sin and cos are computed once a step, not once an evaluation
        c_d, s_d = jnp.cos(delta), jnp.sin(delta)
        cl, cd = vane_polar(params, alpha_v, (se * c_d + ce * s_d, ce * c_d - se * s_d))
    else:
        cl, cd = vane_polar(params, alpha_v)
        ce, se = jnp.cos(alpha_e), jnp.sin(alpha_e)
    L = 0.5 * rho * q2 * params.vane.area * cl  # eq. (14)
    D = 0.5 * rho * q2 * params.vane.area * cd
    n = params.vane.count
    return jnp.stack([jnp.zeros_like(L), n * (L * ce + D * se), n * (-L * se + D * ce)])  # (15)
