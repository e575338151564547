"""Hover trim: the inputs and attitude at which all vehicle accelerations vanish.

Unknowns z = [u_alt u_rol u_pit u_yaw φ θ]; residual = [u̇ v̇ ẇ ṗ q̇ ṙ] of the plant at rest
(zero velocities, joints held: q̇ = q̈ = 0, so the joint servos deliver the holding torques).
Solved by Newton's method on the exact (forward-mode AD) Jacobian.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from tandemarm.model.plant import Env, hover_state, plant_details
from tandemarm.params import Params

__all__ = ["Trim", "TrimError", "hover_trim"]


class TrimError(RuntimeError):
    """No hover trim found (posture or payload beyond what the actuators can balance)."""


@dataclass(frozen=True)
class Trim:
    """A hover trim point (SI units, radians)."""

    x: np.ndarray  # (18,) state
    u: np.ndarray  # (7,) input: u_b and the joint holding torques [N m]
    ub: np.ndarray  # (4,)
    omega: np.ndarray  # (4,) rotor speeds [rad/s]
    delta: np.ndarray  # (2,) vane angles [rad]
    thrust: np.ndarray  # (2,) duct thrusts [N]
    power: float  # shaft power [W]
    joint_torque: np.ndarray  # (3,) [N m]
    residual: float  # max |accel| [m/s², rad/s²]
    iterations: int
    payload: float


@partial(jax.jit, static_argnames=())
def _residual(params: Params, z, q, payload):
    x = hover_state(params, q).at[3].set(z[4]).at[4].set(z[5])
    u = jnp.concatenate([z[0:4], jnp.zeros(3)])
    xdot, _, _ = plant_details(params, x, u, Env(jnp.zeros(3), payload), "prescribed")
    return xdot[6:12]


_jac = jax.jit(jax.jacfwd(_residual, argnums=1))


def hover_trim(params: Params, q: np.ndarray | None = None, payload: float = 0.0, *,
               tol: float = 1e-12, max_iter: int = 50) -> Trim:
    """Hover trim for arm posture ``q`` [rad] (default: initial posture) and ``payload`` [kg].

    Raises
    ------
    TrimError
        If Newton's method does not reach ``tol`` (residual in m/s² and rad/s²).
    """
    qq = jnp.asarray(params.arm.q0 if q is None else q, dtype=float)
    pl = jnp.asarray(payload, dtype=float)
    if not 0.0 <= float(payload) <= float(params.arm.payload_max) + 1e-12:
        raise TrimError(f"payload = {payload:g} kg outside [0, {params.arm.payload_max:g}] kg")
    # seed: the rotor speed at which the duct thrusts carry the weight (coarse search)
    z = jnp.zeros(6)
    W = float((params.vehicle.mass + np.sum(params.arm.link_mass) + payload) * params.env.g)
    best = None
    for ua in np.linspace(0.2, 3.0, 29):
        r = float(_residual(params, z.at[0].set(ua), qq, pl)[2])
        if best is None or abs(r) < best[0]:
            best = (abs(r), ua)
    z = z.at[0].set(best[1])
    res = np.inf
    for it in range(1, max_iter + 1):
        r = _residual(params, z, qq, pl)
        res = float(jnp.max(jnp.abs(r)))
        if res < tol:
            break
        J = _jac(params, z, qq, pl)
        step = jnp.linalg.solve(J, r)
        # damp steps that would tilt by more than 0.3 rad or change u by more than 0.5
        s = jnp.maximum(1.0, jnp.max(jnp.abs(step) / jnp.array([0.5, 0.5, 0.5, 0.5, 0.3, 0.3])))
        z = z - step / s
    else:
        raise TrimError(f"hover trim did not converge: residual {res:.3g} after {max_iter} "
                        f"iterations (weight {W:.1f} N, posture {np.degrees(qq)} deg)")
    x = np.asarray(hover_state(params, qq).at[3].set(z[4]).at[4].set(z[5]))
    u0 = jnp.concatenate([z[0:4], jnp.zeros(3)])
    _, aero, tau = plant_details(params, jnp.asarray(x), u0, Env(jnp.zeros(3), pl), "prescribed")
    u = np.concatenate([np.asarray(z[0:4]), np.asarray(tau)])
    return Trim(x=x, u=u, ub=np.asarray(z[0:4]), omega=np.asarray(aero.omega),
                delta=np.asarray(aero.delta), thrust=np.asarray(aero.thrust),
                power=float(aero.power), joint_torque=np.asarray(tau), residual=res,
                iterations=it, payload=float(payload))
