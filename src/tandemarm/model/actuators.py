"""Actuator envelopes of the plant: the joint servos' torque–speed line.

The joint servos (Dynamixel XH430, ``params.joint``) are DC motors at their supply voltage:
stall torque τ_s = ``torque_max`` at rest, zero torque at the no-load speed
ω_0 = ``speed_max``, so τ ∈ [−τ_s min(1, 1 + q̇/ω_0), τ_s min(1, 1 − q̇/ω_0)] (the current
limit caps braking at τ_s). The closed loop applies it inside the plant derivative
(:func:`tandemarm.sim.closed_loop.servo_torque`); controllers that know their servos use it
to predict what a torque command will do.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from tandemarm.params import Params

__all__ = ["joint_torque_limits"]


def joint_torque_limits(params: Params, qdot: Array) -> tuple[Array, Array]:
    """Torque–speed envelope of the joint servos (module docstring): (lower, upper) [N m]."""
    ts, w0 = params.joint.torque_max, params.joint.speed_max
    r = qdot / w0
    return -ts * jnp.minimum(1.0, 1.0 + r), ts * jnp.minimum(1.0, 1.0 - r)
