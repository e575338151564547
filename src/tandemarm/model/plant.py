"""The whole nonlinear plant ẋ = f(params, x, u, env) (paper eqs 1–15).

State x (18), SI units, earth frame NED, body frame x forward / y right / z down:

    x[0:3]   p_b = [x y z]      vehicle CG position in the earth frame [m]
    x[3:6]   Φ_b = [φ θ ψ]      ZYX Euler angles [rad]
    x[6:9]   v_b = [u v w]      body-frame velocity of the CG [m/s]
    x[9:12]  ω_b = [p q r]      body rates [rad/s]
    x[12:15] q                  joint angles [rad]
    x[15:18] q̇                  joint rates [rad/s]

Input u (7): u[0:4] = u_b = [u_alt u_rol u_pit u_yaw] (normalised, eq. 16; the mixer maps it
to rotor speeds and vane angles), u[4:7] = joint torques [N m] (``joint_mode="torque"``) or
prescribed joint accelerations [rad/s²] (``joint_mode="prescribed"``, position servos).

``env`` carries the wind (earth frame, [m/s]), the grasped payload [kg] and, optionally, an
external force on the gripper (earth frame, [N]: a contact with a surface).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from tandemarm.model import multibody as mb
from tandemarm.model.ducted_fan import SPIN, ducted_fan
from tandemarm.model.rotations import euler_rate_matrix, euler_to_rotation
from tandemarm.model.vanes import vane_force
from tandemarm.params import Params

__all__ = [
    "JOINT_MODES",
    "N_INPUT",
    "N_STATE",
    "STATE_NAMES",
    "Aero",
    "Env",
    "aero_wrench",
    "hover_state",
    "mixer",
    "plant",
    "plant_actuated",
    "plant_details",
]

N_STATE = 18
N_INPUT = 7
STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r",
               "q1", "q2", "q3", "q1dot", "q2dot", "q3dot")
JOINT_MODES = ("torque", "prescribed")


class Env(NamedTuple):
    """Exogenous conditions: wind velocity in the earth frame [m/s], payload mass [kg] and an
    optional external force on the gripper ``f_ee`` (3,) [N], earth frame (None: none).

    ``payload`` may also be the link inertias with the payload merged in
    (:func:`tandemarm.model.multibody.link_inertias`), computed once for many evaluations.
    """

    wind: Array
    payload: Array
    f_ee: Array | None = None

    @staticmethod
    def calm(payload: float = 0.0) -> Env:
        """No wind, the given payload [kg]."""
        return Env(jnp.zeros(3), jnp.asarray(payload, dtype=float))


class Aero(NamedTuple):
    """Aerodynamic breakdown at a state (body axes)."""

    wrench: Array  # (6,) total force [N] and moment about the CG [N m], gravity excluded
    omega: Array  # (4,) rotor speeds [rad/s]: front upper, front lower, rear upper, rear lower
    delta: Array  # (2,) vane deflections [rad]: front, rear
    thrust: Array  # (2,) duct thrusts [N]
    torque: Array  # (4,) rotor drag torques [N m]
    power: Array  # shaft power of the four rotors [W]
    residual: Array  # (2, 3) momentum-equation residuals of each duct
    vortex_ring: Array  # (2,) 1 where a duct descends into its own wake (below), else 0


def mixer(params: Params, ub: Array) -> tuple[Array, Array]:
    """Map u_b = [u_alt u_rol u_pit u_yaw] to rotor speeds (4,) [rad/s] and vanes (2,) [rad].

    Ω = Ω_alt u_alt ± Ω_pit u_pit ± Ω_yaw u_yaw (+ front, − rear; + upper, − lower);
    δ_front = δ_rear = δ_rol u_rol. Pitch by the front/rear thrust difference, yaw by the
    upper/lower torque difference, roll by the vanes (sec. 2.1).
    """
    mx = params.mixer
    alt = mx.omega_alt * ub[0]
    pit = mx.omega_pit * ub[2]
    yaw = mx.omega_yaw * ub[3]
    omega = jnp.stack([alt + pit + yaw, alt + pit - yaw, alt - pit + yaw, alt - pit - yaw])
    d = -mx.delta_rol * ub[1]  # δ > 0 pushes +y below the CG (roll −): u_rol > 0 rolls right
    return omega, jnp.stack([d, d])


def aero_wrench(params: Params, x: Array, omega: Array, delta: Array, env: Env,
                trig_free: bool = False) -> Aero:
    """Ducted fans (4–12), vanes (13–15), fuselage drag and rotor gyroscopic moment.

    Returns the force and moment about the vehicle CG in body axes, gravity excluded.
    ``trig_free`` (static): the lip deflection and the vanes' exit-flow angle with fewer
    libm calls, the same values to rounding (:func:`tandemarm.model.ducted_fan.inflow`).

    Rotor speeds below zero are taken as zero: a fixed-pitch rotor on a one-way speed
    controller does not reverse, a negative command stops it (the momentum model would give a
    negative speed positive thrust). ``vortex_ring`` flags a duct in axial descent between
    0.25 and 2 times its hover induced velocity v_h = √(W / (4ρS)) (W the weight of vehicle
    and arm, shared by two ducts): the vortex-ring and turbulent-wake states, where momentum
    theory (eqs 8–9) does not hold and the forces are the model's extrapolation (Leishman,
    *Principles of Helicopter Aerodynamics*, 2nd ed., §2.13; the boundaries are those of an
    open rotor).
    """
    omega = jnp.maximum(omega, 0.0)
    phi, theta, psi = x[3], x[4], x[5]
    v, w = x[6:9], x[9:12]
    R = euler_to_rotation(phi, theta, psi)
    wind_b = R.T @ env.wind
    J = params.rotor.inertia
    # both ducts at once (vmapped over the duct index: one set of kernels for the pair)
    r_d = jnp.stack([jnp.array([params.duct.x[k], 0.0, params.duct.z]) for k in range(2)])
    r_v = r_d.at[:, 2].set(params.vane.z)
    Va = v[None, :] + jnp.cross(w[None, :], r_d) - wind_b[None, :]  # eq. (4), duct centres
    Vv = v[None, :] + jnp.cross(w[None, :], r_v) - wind_b[None, :]  # at the vanes
    om_u, om_l = omega[0::2], omega[1::2]
    weight = (params.vehicle.mass + jnp.sum(params.arm.link_mass)) * params.env.g
    v_h = jnp.sqrt(weight / (4.0 * params.env.rho * params.duct.disc_area))

    def one_duct(ou, ol, va, vv, d, rd, rv):
        st = ducted_fan(params, ou, ol, va, trig_free)
        # vanes in the exit flow: axial W_e, lateral air velocity of the deflected stream
        Fv = vane_force(params, d, -st.kappa * vv[1], st.We, trig_free)
        Fk = st.force + Fv
        # thrust acts at the duct centre, the momentum (ram) drag at the inlet lip
        F_ram = st.force.at[2].set(0.0)
        Mk = (st.moment + jnp.cross(rd, st.force) + jnp.cross(rv, Fv)
              + jnp.cross(jnp.array([0.0, 0.0, params.duct.z_lip]), F_ram))
        vrs = ((va[2] > 0.25 * v_h) & (va[2] < 2.0 * v_h)).astype(va.dtype)
        return Fk, Mk, st.T, jnp.stack([st.Q1, st.Q2]), st.residual, vrs

    Fk, Mk, thrust, torque, resid, vrs = jax.vmap(one_duct)(om_u, om_l, Va, Vv, delta, r_d,
                                                            r_v)
    F = jnp.sum(Fk, axis=0)
    M = jnp.sum(Mk, axis=0)
    # gyroscopic moment of the spinning rotors: −ω × Σ J_r s_i Ω_i e_z (spin-up reaction
    # omitted: Ω is an input, no motor dynamics)
    h_rot = J * jnp.sum(SPIN[0] * om_u + SPIN[1] * om_l)
    M = M - jnp.cross(w, jnp.array([0.0, 0.0, 1.0])) * h_rot
    torque = torque.reshape(4)
    # fuselage drag on the drag areas (S_x, S_y, S_z), at the CG
    Vf = v - wind_b
    F = F - 0.5 * params.env.rho * params.fuselage.drag_area * jnp.abs(Vf) * Vf
    return Aero(jnp.concatenate([F, M]), omega, delta, thrust, torque,
                jnp.sum(torque * omega), resid, vrs)


def _dynamics(params: Params, x: Array, u: Array, env: Env, joint_mode: str,
              solver: str = "gauss-jordan"):
    omega, delta = mixer(params, u[0:4])
    return _dynamics_actuated(params, x, omega, delta, u[4:7], env, joint_mode, solver=solver)


def _dynamics_actuated(params: Params, x: Array, omega: Array, delta: Array, uj: Array,
                       env: Env, joint_mode: str, joint_inertia_add: Array | None = None,
                       solver: str = "gauss-jordan"):
    if joint_mode not in JOINT_MODES:
        raise ValueError(f"joint_mode = {joint_mode!r}: allowed {JOINT_MODES}")
    if joint_inertia_add is not None and joint_mode != "torque":
        raise ValueError("joint_inertia_add applies to torque-driven joints only "
                         f"(joint_mode = {joint_mode!r})")
    phi, theta, psi = x[3], x[4], x[5]
    R = euler_to_rotation(phi, theta, psi)
    g_b = R.T @ jnp.array([0.0, 0.0, params.env.g])
    q = x[12:15]
    nu = jnp.concatenate([x[6:12], x[15:18]])
    # a fenced solver means a loop compiled as one function: there the trig-free forms too
    trig_free = solver.endswith("-fenced")
    aero = aero_wrench(params, x, omega, delta, env, trig_free)
    W_b = aero.wrench
    tau_ext = None
    if env.f_ee is not None:  # a force on the gripper: generalised force Jᵀ f (body frame)
        # computed only where the force is not zero (a branch in a loop compiled as one
        # function; both sides under vmap): zero adds exactly nothing to W_b and the torques
        f_b = R.T @ env.f_ee
        w_ext, tau_ext = jax.lax.cond(
            jnp.any(env.f_ee != 0.0), lambda: mb.gripper_wrench(params.arm, q, f_b),
            lambda: (jnp.zeros(6), jnp.zeros(3)))
        W_b = W_b + w_ext
    if joint_mode == "torque":
        Q = jnp.concatenate([W_b, uj if tau_ext is None else uj + tau_ext])
        nudot = mb.forward_dynamics(params, q, nu, Q, g_b, env.payload, joint_inertia_add,
                                    solver)
        tau = uj
    else:
        nudot, tau = mb.forward_dynamics_prescribed(params, q, nu, uj, W_b, g_b,
                                                    env.payload)
        if tau_ext is not None:  # the servos also hold the external force
            tau = tau - tau_ext
    pdot = R @ x[6:9]
    Phidot = euler_rate_matrix(phi, theta, trig_free) @ x[9:12]
    xdot = jnp.concatenate([pdot, Phidot, nudot[0:6], x[15:18], nudot[6:9]])
    return xdot, aero, tau


def plant(params: Params, x: Array, u: Array, env: Env, joint_mode: str = "torque",
          solver: str = "gauss-jordan") -> Array:
    """ẋ = f(params, x, u, env) of the vehicle + arm (18 states, 7 inputs; module docstring).

    Pure and traceable: use it under ``jit``, ``vmap``, ``jacfwd``. ``joint_mode`` is static,
    and so is ``solver`` (torque mode): the linear solver of
    :func:`tandemarm.model.multibody.forward_dynamics`, all exact; the default is the
    fastest kernel by kernel (``vmap``, ``jacfwd``), ``"blocks-fenced"`` inside a
    loop that XLA:CPU compiles as one function (:func:`tandemarm.sim.integrate.simulate`).
    A fenced solver (``"…-fenced"``) also takes the trig-free forms of the lip deflection,
    the vanes' exit-flow angle and the Euler rates (``aero_wrench``'s ``trig_free``; the
    same values to rounding): in such a loop libm's trig is a third of the plant's time.
    """
    return _dynamics(params, x, u, env, joint_mode, solver)[0]


def plant_actuated(params: Params, x: Array, omega: Array, delta: Array, uj: Array, env: Env,
                   joint_mode: str = "torque", joint_inertia_add: Array | None = None,
                   solver: str = "gauss-jordan") -> tuple[Array, Aero, Array]:
    """(ẋ, aerodynamic breakdown, joint torques [N m]) with the actuators given directly.

    ``omega`` (4,) rotor speeds [rad/s] and ``delta`` (2,) vane angles [rad] (e.g. the
    :func:`mixer` output after the closed loop's saturation), ``uj`` (3,) joint torques [N m]
    or accelerations [rad/s²] by ``joint_mode``. :func:`plant` is this after the mixer.
    ``joint_inertia_add`` (3,) [kg m²] (torque mode only) is added to the joints' diagonal
    of the mass matrix: the implicit treatment of a stiff joint damping in an explicit
    integrator (:func:`tandemarm.model.multibody.forward_dynamics`). ``solver`` (static,
    torque mode) picks that function's linear solver; both are exact.
    """
    return _dynamics_actuated(params, x, omega, delta, uj, env, joint_mode, joint_inertia_add,
                              solver)


def plant_details(params: Params, x: Array, u: Array, env: Env,
                  joint_mode: str = "torque") -> tuple[Array, Aero, Array]:
    """(ẋ, aerodynamic breakdown, joint torques [N m]) at a state and input."""
    return _dynamics(params, x, u, env, joint_mode)


def hover_state(params: Params, q: Array | None = None) -> Array:
    """State at rest at the origin, level, with the arm at ``q`` (default: initial posture)."""
    qq = jnp.asarray(params.arm.q0 if q is None else q, dtype=float)
    return jnp.concatenate([jnp.zeros(12), qq, jnp.zeros(3)])
