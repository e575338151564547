"""Ducted coaxial fan by blade-element momentum theory (paper eqs 4–12).

One duct holds an upper and a lower rotor turning in opposite senses. Given the air-relative
velocity of the duct centre and the two rotor speeds, :func:`ducted_fan` solves the coupled
momentum (eq. 8) and blade-element (eq. 10) equations for the induced velocities and returns
the duct's force and moment in body axes (eq. 12).

The reading implemented here differs from the printed equations where those are
inconsistent (docs/paper-audit.md, findings 1–7):

* axial inflow V_ax = −w_a is positive when air enters the duct inlet (climb), and the
  inflow angle is α = atan2(V_ax, V_h) (eq. 5) with V_h = |(u_a, v_a)|;
* deflection at the lip, eq. (7): α_t = α + ε(α), ε = k_t (π/2 − α) c(α), c = 1 for α ≥ 0
  (the paper's law) and c = cos²α for α < 0 (no deflection of a purely axial descent);
* mass flow through the duct ṁ = ρ S_D U with U the total speed at the upper disc
  (Glauert), not ρ S_D |V0| (which vanishes in hover);
* eq. (8) third line as a momentum balance (force), T = ṁ (W_e − V_ax); lines 1–2 as the
  printed energy balances, in the axial velocities W_1 (upper disc), W_e (exit);
* eq. (10) torque with the profile term C_d (1+μ²)/2 (not C_a C_d (1+μ²)/2);
* ram drag −k_ram ṁ (u_t, v_t) opposite the edgewise motion.

Zero airspeed is a point where the deflection law has no derivative (the deflected flow is a
cone in the free-stream velocity); there the flow direction is taken as axial (α = π/2),
the limit of a free stream small against the rotors' axial inflow, so that the hover
Jacobian exists and is that of near-axial perturbations.

The solve is closed-form except for one scalar Newton iteration for the disc flow in
edgewise flight (``NEWTON_STEPS`` = 4 fixed steps from the axial closed form).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from tandemarm import xla
from tandemarm.params import Params

__all__ = ["NEWTON_STEPS", "DuctState", "blade_element", "ducted_fan", "inflow"]

NEWTON_STEPS = 4
"""Newton steps on the disc-flow energy balance from the axial closed-form root. Measured over
20,000 random states (|V| ≤ 12 m/s in any direction, 0.3–1.0 ω_max): max normalised residual
3e-5 after 2 steps, 1e-9 after 3, 3.7e-15 (round-off) after 4; tests/test_ducted_fan.py
checks it over the envelope."""

_TINY = 1e-12  # [m²/s²] or [N] floors that only act at exactly zero flow (stopped rotors)
#: [m/s] airspeed components below this count as still air in the inflow angle: atan2's and
#: the norm's derivatives underflow to NaN or ±inf at |V| ≈ 1e-160 (issue 14); a nanometre
#: per second changes no force (the still-air branch is the one exact hover takes).
STILL_AIR = 1e-9

# spin sense of (upper, lower) rotor about +z_b: the upper turns about −z_b (counter-clockwise
# seen from above), so its drag torque reacts on the body about +z_b: M_z = Q_1 − Q_2 (eq. 12)
SPIN = (-1.0, 1.0)


class Inflow(NamedTuple):
    """Free stream at a duct after the lip deflection (eqs 4–7, 9)."""

    V_ax: Array  # undeflected axial inflow (climb positive) [m/s]
    V_ax_t: Array  # deflected axial inflow at the upper disc [m/s]
    u_t: Array  # deflected edgewise components at the rotor (body x, y) [m/s]
    v_t: Array
    Vh_t2: Array  # squared deflected edgewise speed [m²/s²]
    kappa: Array  # edgewise deflection ratio cos α_t / cos α [-]


class DuctState(NamedTuple):
    """Solution of one duct: flows [m/s], thrusts [N], torques [N m], residuals."""

    W1: Array  # axial velocity at the upper disc, V_ax,t + v_i1
    W2: Array  # axial velocity at the lower disc, W1 + v_i2
    We: Array  # axial velocity at the duct exit, V_ax,t + v_∞
    mdot: Array  # mass flow [kg/s]
    T1: Array
    T2: Array
    T: Array  # total duct thrust (1 + k_duct)(T1 + T2)
    Q1: Array
    Q2: Array
    force: Array  # (3,) eq. (12), body axes, at the duct centre
    moment: Array  # (3,) eq. (12)
    residual: Array  # (3,) of the momentum equations (8), normalised [-]
    kappa: Array  # edgewise deflection ratio at the lip [-]


def _sqrt0(u: Array) -> Array:
    """√u for u > 0, else 0, with a zero (not infinite) derivative at u ≤ 0: the same values
    as √max(u, 0), and a Jacobian finite with the rotors stopped in still air."""
    ok = u > 0.0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, u, 1.0)), 0.0)


def _safe_norm2(x: Array, y: Array) -> Array:
    """|(x, y)|, 0 below :data:`STILL_AIR` (finite derivatives everywhere)."""
    s = x * x + y * y
    ok = s > STILL_AIR**2
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, s, 1.0)), 0.0)


def _deflection_trig(k_t, V_ax, V_h, moving):
    """(κ = cos α_t / cos α, V_ax,t = |V0| sin α_t) of eqs (5)–(7) with libm's trig of α."""
    alpha = jnp.where(moving, jnp.arctan2(jnp.where(moving, V_ax, 1.0),
                                          jnp.where(moving, V_h, 0.0)), math.pi / 2)
    c = jnp.where(alpha >= 0.0, 1.0, jnp.cos(alpha) ** 2)
    delta = math.pi / 2 - alpha  # in [0, π]
    eps = k_t * delta * c  # α_t − α
    # sin ε / cos α, finite at α = ±π/2: k_t c sin(ε)/ε · δ/sin δ for α ≥ 0; for α < 0,
    # ε/cos α = k_t δ cos α
    sinc_eps = jnp.sinc(eps / math.pi)
    delta_sin = jnp.where(alpha >= 0.0, 1.0 / jnp.sinc(jnp.minimum(delta, math.pi / 2) / math.pi),
                          0.0)
    G = jnp.where(alpha >= 0.0, k_t * sinc_eps * delta_sin,
                  k_t * delta * jnp.cos(alpha) * sinc_eps)
    kappa = jnp.cos(eps) - jnp.sin(alpha) * G  # cos α_t / cos α
    return kappa, V_ax * jnp.cos(eps) + V_h * jnp.sin(eps)


def _deflection_trig_free(k_t, V_ax, V_h, moving):
    """:func:`_deflection_trig` with one atan2 and one sin/cos pair: δ = π/2 − α as
    atan2(V_h, V_ax) (V_h ≥ 0), cos α = V_h/|V|, sin α = V_ax/|V|, sin δ = cos α and sin ε/ε
    from sin ε. The same values to rounding (tests/test_ducted_fan.py); the denominators and
    the radicand made safe where a branch is not taken, so that forward and reverse
    derivatives stay finite at still air and along the axis, as the form above's."""
    delta = jnp.where(moving, jnp.arctan2(jnp.where(moving, V_h, 0.0),
                                          jnp.where(moving, V_ax, 1.0)), 0.0)
    V_n = jnp.sqrt(jnp.where(moving, V_h * V_h + V_ax * V_ax, 1.0))
    cos_a = jnp.where(moving, V_h / V_n, 0.0)
    sin_a = jnp.where(moving, V_ax / V_n, 1.0)
    axial = math.pi / 2 - delta >= 0.0  # α ≥ 0
    eps = k_t * delta * jnp.where(axial, 1.0, cos_a**2)
    sin_e, cos_e = jnp.sin(eps), jnp.cos(eps)
    e_zero = eps == 0.0
    sinc_eps = jnp.where(e_zero, 1.0, sin_e / jnp.where(e_zero, 1.0, eps))
    d_zero = ~axial | (delta == 0.0)
    delta_sin = jnp.where(d_zero, jnp.where(axial, 1.0, 0.0),
                          delta / jnp.where(d_zero, 1.0, cos_a))
    G = jnp.where(axial, k_t * sinc_eps * delta_sin, k_t * delta * cos_a * sinc_eps)
    return cos_e - sin_a * G, V_ax * cos_e + V_h * sin_e


def inflow(params: Params, V_a: Array, trig_free: bool = False) -> Inflow:
    """Free stream and lip deflection, eqs (4)–(7) and (9).

    Parameters
    ----------
    V_a : (3,) velocity of the duct centre relative to the air, body axes [m/s] (eq. 4).
    trig_free : static. The deflection law with one atan2 and one sin/cos pair instead of
        five trig calls (:func:`_deflection_trig_free`; the same values to rounding). Used
        by the loops compiled as one function (the plant with a fenced solver,
        :func:`tandemarm.model.plant.plant`), where libm's trig is a third of the plant's
        time; elsewhere the form as written, so that the hover Jacobian, and with it the
        controller designs, stay bit for bit what they were (docs/simulation.md, "Speed").
    """
    u_a, v_a, w_a = V_a[0], V_a[1], V_a[2]
    V_ax = -w_a
    V_h = _safe_norm2(u_a, v_a)
    moving = (V_h > 0.0) | (jnp.abs(V_ax) > STILL_AIR)
    law = _deflection_trig_free if trig_free else _deflection_trig
    kappa, V_ax_t = law(params.duct.k_t, V_ax, V_h, moving)
    # materialised (the same values): XLA:CPU otherwise copies the deflection law's trig
    # into each of the solve's consumers; 7–8 % off the plant step, single and batched
    # (docs/simulation.md, "Speed")
    return xla.fence_tree(Inflow(V_ax, V_ax_t, kappa * u_a, kappa * v_a, (kappa * V_h) ** 2,
                                 kappa))


def blade_element(params: Params, omega: Array, W: Array, u_t: Array, v_t: Array,
                  spin: float) -> tuple[Array, Array, Array, Array]:
    """Blade-element thrust, torque and hub moments of one rotor, eqs (10)–(11).

    Written in dimensional form (Ω² μ = Ω V/R, Ω² λ = Ω W/R) so that it stays finite as Ω → 0.

    Parameters
    ----------
    omega : rotor speed Ω ≥ 0 [rad/s].
    W : axial inflow through the disc, V + v_i (λ = W/(ΩR)) [m/s].
    u_t, v_t : edgewise flow components at the disc [m/s] (μ_u = u_t/(ΩR), μ_v = v_t/(ΩR)).
    spin : +1 or −1, sense of rotation about +z_b.

    Returns
    -------
    (T, Q, L, M): thrust along −z_b [N]; drag torque [N m] (positive opposes the rotation);
    rolling and pitching hub moments about x_b, y_b [N m].
    """
    rp = params.rotor
    R = params.duct.radius
    rho = params.env.rho
    th0, trw = rp.theta0, rp.theta_rw
    K = rp.n_blades * rho * rp.chord * rp.lift_slope * R**3 / 4
    Kd = rp.n_blades * rho * rp.chord * R**4 / 4
    mu2W = (u_t * u_t + v_t * v_t) / R**2  # Ω² μ²
    c0 = 2 * th0 / 3 - trw / 2
    T = K * (omega**2 * c0 + mu2W * (th0 - trw / 2) - omega * W / R)
    Q = (K * R * (c0 * omega * W / R - W**2 / R**2)
         + Kd * (omega**2 + mu2W) * rp.drag_coefficient / 2)
    # hub moments: K R μ Ω² (2θ0/3 − λ/2 − θ_rw/2). For a rotor turning about +z_b
    # (spin = +1), forward motion (air from the front) makes the −y side advancing: more lift
    # there rolls the rotor about +x; sideways motion (+v) makes the +x side advancing and
    # pitches it nose up ("rigid"). "paper" keeps the printed axes of eq. (10) (L from μ_v,
    # M from μ_u) with the paper's difference L_r1 − L_r2.
    bracket_u = omega * u_t / R * c0 - u_t * W / (2 * R**2)
    bracket_v = omega * v_t / R * c0 - v_t * W / (2 * R**2)
    if params.duct.hub_moment_axes == "paper":
        L = -spin * K * R * bracket_v
        M = -spin * K * R * bracket_u
    else:
        L = spin * K * R * bracket_u
        M = spin * K * R * bracket_v
    return T, Q, L, M


def ducted_fan(params: Params, omega_upper: Array, omega_lower: Array, V_a: Array,
               trig_free: bool = False) -> DuctState:
    """Force and moment of one ducted coaxial fan, eqs (4)–(12).

    Parameters
    ----------
    omega_upper, omega_lower : rotor speeds [rad/s].
    V_a : (3,) velocity of the duct centre relative to the air in body axes [m/s]
        (v_b + ω_b × p_cd − R_bᵀ v_w, eq. 4).
    trig_free : static, the form of the lip deflection (:func:`inflow`).
    """
    rho = params.env.rho
    S = params.duct.disc_area
    R = params.duct.radius
    kd = params.duct.k_duct
    fl = inflow(params, V_a, trig_free)
    a0 = fl.V_ax

    def bem_thrust_coeffs(omega: Array) -> tuple[Array, Array]:
        # T = P − k W, linear in the axial disc flow W (eq. 10)
        T0, _, _, _ = blade_element(params, omega, jnp.zeros_like(omega), fl.u_t, fl.v_t, 1.0)
        return T0, params.rotor.n_blades * rho * params.rotor.chord * params.rotor.lift_slope * (
            R**2) * omega / 4

    P1, k1 = bem_thrust_coeffs(omega_upper)
    P2, k2 = bem_thrust_coeffs(omega_lower)
    h = 0.5 * rho * S

    def disc_flow(P: Array, k: Array, c2: Array) -> Array:
        # (P − k W) W = h U (c2 W² − a0²), U = √(V_h,t² + W²); Newton from the axial root
        C = P + h * a0**2
        W = 2 * C / (k + _sqrt0(k**2 + 4 * h * c2 * jnp.maximum(C, 0.0)) + 1e-12)
        for _ in range(NEWTON_STEPS):
            U = jnp.sqrt(fl.Vh_t2 + W**2 + _TINY)
            Tr = P - k * W
            r = Tr * W - h * U * (c2 * W**2 - a0**2)
            dr = Tr - k * W - h * (W / U * (c2 * W**2 - a0**2) + 2 * c2 * W * U)
            # guard 0/0 only (stopped rotors in still air, where W = 0 solves it)
            W = W - r / jnp.where(jnp.abs(dr) > _TINY, dr, _TINY)
        return W

    if params.duct.momentum_model == "consistent":
        # continuity in the duct: both discs pass the same axial flow W; exit W_e = W/σ_e with
        # σ_e = (1 + k_duct)/2 the exit-to-disc area ratio that gives the duct its hover share
        # k_duct. Energy (8, lines 1+2): (T1 + T2) W = ½ ṁ (W_e² − a0²);
        # momentum (8, line 3): T = ṁ (W_e − a0).
        sig = (1 + kd) / 2
        W1 = disc_flow(P1 + P2, k1 + k2, 1 / sig**2)
        W2 = W1
        We = W1 / sig
        U = jnp.sqrt(fl.Vh_t2 + W1**2 + _TINY)
        mdot = rho * S * U
        T1 = P1 - k1 * W1
        T2 = P2 - k2 * W1
        T = mdot * (We - a0)
        residual = jnp.stack([
            ((T1 + T2) * W1 - 0.5 * mdot * (We**2 - a0**2)) / (jnp.abs(T) * (U + 1e-9) + 1e-9),
            jnp.zeros_like(T1), jnp.zeros_like(T1)])
    else:
        # the printed structure: the lower rotor works in the upper's accelerated flow
        # (eq. 6), thrust T = (1 + k_duct)(T1 + T2) (eq. 8, line 3 as a momentum balance)
        W1 = disc_flow(P1, k1, 1.0)
        U = jnp.sqrt(fl.Vh_t2 + W1**2 + _TINY)
        mdot = rho * S * U
        T1 = P1 - k1 * W1
        # (P2 − k2 W2) W2 = ½ ṁ (We² − W1²),  (1 + k_duct)(T1 + T2) = ṁ (We − a0)
        beta = (1 + kd) / mdot
        E0 = a0 + beta * (T1 + P2)
        qa = 0.5 * mdot * beta**2 * k2**2 + k2
        qb = -(mdot * E0 * beta * k2 + P2)
        qc = 0.5 * mdot * (E0**2 - W1**2)
        disc = qb**2 - 4 * qa * qc
        # physical branch: the smaller root (the lower rotor adds thrust in hover); where the
        # printed system has no real solution (strong climb) the discriminant is floored at 0
        # and the residual says by how much the equations then fail
        W2 = 2 * qc / (-qb + _sqrt0(disc) + _TINY)
        T2 = P2 - k2 * W2
        T = (1 + kd) * (T1 + T2)
        We = a0 + T / mdot
        scale = jnp.maximum(jnp.abs(T), 1e-9) * (jnp.abs(We) + U + 1e-9)
        residual = jnp.stack([
            (T1 * W1 - h * U * (W1**2 - a0**2)) / scale,
            (T2 * W2 - 0.5 * mdot * (We**2 - W1**2)) / scale,
            (T - mdot * (We - a0)) * (U + 1e-9) / scale,
        ])

    _, Q1, L1, M1 = blade_element(params, omega_upper, W1, fl.u_t, fl.v_t, SPIN[0])
    _, Q2, L2, M2 = blade_element(params, omega_lower, W2, fl.u_t, fl.v_t, SPIN[1])

    k_ram = params.duct.k_ram
    force = jnp.stack([-k_ram * mdot * fl.u_t, -k_ram * mdot * fl.v_t, -T])
    # eq. (12): hub moments of the pair; reaction of the drag torques, −spin_i Q_i about z_b
    moment = jnp.stack([L1 + L2, M1 + M2, -SPIN[0] * Q1 - SPIN[1] * Q2])
    return DuctState(W1, W2, We, mdot, T1, T2, T, Q1, Q2, force, moment, residual, fl.kappa)
