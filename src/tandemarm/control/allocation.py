"""Wrench model of the actuators and the stall-aware allocation of the whole-body controller.

The vehicle's actuators produce a body wrench (force, moment about the CG) through the
mixer (:func:`tandemarm.model.plant.mixer`): the rotors' thrust and its front/rear and
upper/lower differences, and the vanes' side force below the CG. The controller needs that
map in both directions — forward, to know what wrench its last command produced (the
disturbance observer of :mod:`tandemarm.control.wbc`), and inverse, to find the command for
a required wrench. :class:`WrenchModel` is fitted once, at design time, to the plant's own
aerodynamics at the hover trim (:func:`wrench_model`), and evaluated in JAX in the loop.

Rotors (r = u_alt / u_alt,0, the collective relative to the trim)
    F_z = F_z0 (r² + k_p u_pit² + k_y u_yaw²),   M_y = G_p r u_pit,   M_z = G_y r u_yaw.

    In hover the thrust of a fixed-pitch rotor is ∝ Ω², so the collective term is exact
    (measured: F_z(u_alt) agrees with F_z0 r² to 1e-12 relative from r = 0.5 to 1.6); the
    pitch differential ±Ω_pit u_pit adds 2 (Ω_pit u_pit)² per duct to Σ Ω² and a moment
    linear in it (bilinear in r, u_pit: exact to 1e-5). The yaw differential acts on the
    coaxial pair, whose lower rotor works in the upper's wake: G_y and k_y are fitted at
    u_yaw = ±0.5 (the moment is 0.4 % below the bilinear law there, 38 % above it at
    u_yaw = 5, far beyond what the scenarios ask for).
Vanes (both ducts, deflection δ = −δ_rol u_rol)
    The plant's own vane model (:func:`tandemarm.model.vanes.vane_force`, eqs 13–15) with the
    exit flow W_e = W_e0 r of the trim scaled with the collective (momentum theory: the exit
    velocity is ∝ Ω in hover) and the exit's lateral air velocity −κ v_air,y: force F_v and
    roll moment M_x = −z_v F_y,v per duct.

Stall-aware allocation (:func:`allocate`)
    The vanes' roll moment is not monotone in δ: the polar stalls (C_l peaks at the angle of
    attack α_peak = 8.5° for the default vane, where the roll moment of both ducts is
    0.92 N m at hover; it falls to 0.50 N m at 14° and climbs back to 0.79 N m at the 25°
    stop on the flat-plate branch). A linear allocation that drives the vanes past α_peak
    loses moment as it asks for more. Here the vanes' angle of attack α_v = α_e + δ
    (α_e = atan2(v_exit, W_e) the exit flow's own angle, which a lateral wind shifts by
    ≈ 4° per m/s) is kept in [−α_lim, α_lim], α_lim = α_peak − ``stall_margin`` (1° by
    default): the moment curve, not the ±25° travel, bounds the command. Inside that window
    the moment is monotone in δ and the required moment is met by Newton's method on the
    smooth polar (4 steps; then, once the rotors are allocated, 3 more on the window of the
    exit flows of that rotor command, so the bound holds for the flow the vanes see); beyond
    it the command stays at the window's edge and the shortfall is flagged. Each duct's vanes
    see their own exit flow (∝ r ± the pitch differential): the window is that of the duct
    whose flow angle is the larger. The rotors are allocated in order of priority: thrust,
    pitch, then yaw, inside the speed range [Ω_min, Ω_max].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from tandemarm.model.ducted_fan import ducted_fan
from tandemarm.model.plant import Env, aero_wrench, mixer
from tandemarm.model.vanes import vane_force, vane_polar
from tandemarm.params import Params
from tandemarm.trim import hover_trim

__all__ = ["Allocation", "VaneWindow", "WrenchModel", "allocate", "model_wrench",
           "stall_angle", "vane_moment_curve", "vane_window", "vanes", "window_edge_moment",
           "wrench_model"]


@dataclass(frozen=True)
class WrenchModel:
    """The actuators' body wrench as a function of u_b (module docstring); SI units.

    Mixer scales and limits are copied from the design's ``params.mixer`` (the controller
    knows its own actuators); the vane polar is the design's ``params.vane``.
    """

    ub0: Array  # (4,) u_b at the trim
    Fz0: Array  # N, body-z force of the rotors at the trim (negative: up)
    kp: Array  # -, thrust per u_pit² (relative to F_z0)
    ky: Array  # -, thrust per u_yaw²
    Gp: Array  # N m, pitch moment per u_pit at the trim collective
    Gy: Array  # N m, yaw moment per u_yaw
    We0: Array  # m/s, exit-flow axial velocity at the trim
    kappa: Array  # -, edgewise deflection ratio for the exit's lateral flow
    alpha_lim: Array  # rad, vane angle-of-attack window (stall-aware allocation)
    omega_alt: Array
    omega_pit: Array
    omega_yaw: Array
    omega_min: Array
    omega_max: Array
    delta_rol: Array
    delta_max: Array


jax.tree_util.register_dataclass(
    WrenchModel, data_fields=["ub0", "Fz0", "kp", "ky", "Gp", "Gy", "We0", "kappa",
                              "alpha_lim", "omega_alt", "omega_pit", "omega_yaw", "omega_min",
                              "omega_max", "delta_rol", "delta_max"], meta_fields=[])


def stall_angle(params: Params, hi_deg: float = 30.0) -> float:
    """Angle of attack [rad] of the vane polar's lift peak (C_l maximum below ``hi_deg``)."""
    a = np.radians(np.linspace(0.0, hi_deg, 30001))
    cl = np.asarray(vane_polar(params, jnp.asarray(a))[0])
    k = int(np.argmax(cl))
    return float(a[k])


def vanes(params: Params, wm: WrenchModel, delta: Array, r: Array, v_exit: Array,
          dp: Array | float = 0.0) -> tuple[Array, Array]:
    """Vane force of both ducts (3,) [N, body] and their moment (3,) [N m] about the CG for
    deflection ``delta`` [rad] (the same in both ducts), collective ratio ``r``, the pitch
    differential's share ``dp`` (the front duct's exit flow ∝ r + dp, the rear's ∝ r − dp)
    and the exit's lateral air velocity ``v_exit`` [m/s]. With unequal exit flows the two
    vane sets push unequally: a yaw moment x_d (F_y,front − F_y,rear)."""
    dp = jnp.asarray(dp, dtype=float)
    Ff = vane_force(params, delta, v_exit, wm.We0 * (r + dp))
    Fr = vane_force(params, delta, v_exit, wm.We0 * (r - dp))
    xf, xr, zv = params.duct.x[0], params.duct.x[1], params.vane.z
    M = jnp.stack([-zv * (Ff[1] + Fr[1]), -(xf * Ff[2] + xr * Fr[2]),
                   xf * Ff[1] + xr * Fr[1]])
    return Ff + Fr, M


def _dp(wm: WrenchModel, u_pit: Array) -> Array:
    """The pitch differential as a share of the trim collective's rotor speed."""
    return u_pit * wm.omega_pit / (wm.omega_alt * wm.ub0[0])


def model_wrench(params: Params, wm: WrenchModel, ub: Array, v_exit: Array | float = 0.0
                 ) -> Array:
    """Body wrench (6,) [N, N m] of the command ``ub`` by the model (module docstring),
    without the airspeed-dependent aerodynamics (those are the disturbance observer's)."""
    r = ub[0] / wm.ub0[0]
    Fz = wm.Fz0 * (r * r + wm.kp * ub[2] ** 2 + wm.ky * ub[3] ** 2)
    Fv, Mv = vanes(params, wm, -wm.delta_rol * ub[1], r, jnp.asarray(v_exit, dtype=float),
                   _dp(wm, ub[2]))
    return jnp.stack([Fv[0], Fv[1], Fz + Fv[2], Mv[0], wm.Gp * r * ub[2] + Mv[1],
                      wm.Gy * r * ub[3] + Mv[2]])


class VaneWindow(NamedTuple):
    """The unstalled deflection window and its roll moments (:func:`vane_window`)."""

    lo: Array  # rad, smallest allowed δ
    hi: Array  # rad, largest allowed δ
    m_lo: Array  # N m, roll moment at δ = hi (the most negative the vanes give)
    m_hi: Array  # N m, roll moment at δ = lo (the most positive)
    r: Array  # -, collective ratio the window was evaluated at


class Allocation(NamedTuple):
    """Result of :func:`allocate`."""

    ub: Array  # (4,) command
    wrench: Array  # (6,) the model's wrench of that command
    short: Array  # (4,) required − achieved on [F_z, M_x, M_y, M_z] (0 where met)
    window: VaneWindow  # the unstalled window of the vanes' final solve


def _collective(wm: WrenchModel, fz_rot: Array, M_req: Array) -> Array:
    """Collective ratio r for the rotors' share ``fz_rot`` [N] of the thrust with the pitch
    and yaw differentials of ``M_req`` (3,) taking theirs: r² + A/r² = fz/F_z0 (closed
    form; module docstring's thrust law with u_pit = M_y/(G_p r), u_yaw = M_z/(G_y r))."""
    A = wm.kp * (M_req[1] / wm.Gp) ** 2 + wm.ky * (M_req[2] / wm.Gy) ** 2
    c = jnp.maximum(fz_rot / wm.Fz0, 1e-3)
    return jnp.sqrt(0.5 * (c + jnp.sqrt(jnp.maximum(c * c - 4.0 * A, 0.0))))


def _window_at(params: Params, wm: WrenchModel, r: Array, dp: Array, v_exit: Array
               ) -> VaneWindow:
    """The unstalled window at collective ratio ``r`` and pitch differential share ``dp``:
    both ducts' vanes inside ±α_lim (the duct with the weaker exit flow, r − |dp|, sees the
    larger flow angle α_e and bounds the window). Where the two flow angles differ by more
    than 2 α_lim (a pitch differential far beyond the envelope) no deflection keeps both
    unstalled: the window closes on the one that stalls them least, −(α_e,f + α_e,r)/2."""
    a_f, a_r = (jnp.arctan2(v_exit, wm.We0 * jnp.maximum(rr, 0.05)) for rr in (r + dp, r - dp))
    lo = jnp.maximum(-wm.alpha_lim - jnp.minimum(a_f, a_r), -wm.delta_max)
    hi = jnp.minimum(wm.alpha_lim - jnp.maximum(a_f, a_r), wm.delta_max)
    mid = jnp.clip(-0.5 * (a_f + a_r), -wm.delta_max, wm.delta_max)
    lo, hi = jnp.where(lo > hi, mid, lo), jnp.where(lo > hi, mid, hi)
    return VaneWindow(lo, hi, vanes(params, wm, hi, r, v_exit, dp)[1][0],
                      vanes(params, wm, lo, r, v_exit, dp)[1][0], r)


def window_edge_moment(params: Params, wm: WrenchModel) -> float:
    """|roll moment| [N m] of both ducts' vanes at the unstalled window's edge (deflection
    α_lim), at the wrench model's hover collective, no wind, no pitch differential."""
    return float(abs(vanes(params, wm, -wm.alpha_lim, jnp.asarray(1.0),
                           jnp.asarray(0.0))[1][0]))


def vane_window(params: Params, wm: WrenchModel, Fz_req: Array, v_exit: Array | float = 0.0,
                M_req: Array | None = None) -> VaneWindow:
    """Deflections that keep the vanes' angle of attack inside ±α_lim (module docstring)
    for the exit flow of the collective that gives ``Fz_req`` [N] (with the differentials of
    ``M_req`` (3,) [N m]), and the roll moment range they span."""
    v_exit = jnp.asarray(v_exit, dtype=float)
    M_req = jnp.zeros(3) if M_req is None else jnp.asarray(M_req, dtype=float)
    fv0 = vanes(params, wm, jnp.asarray(0.0), jnp.sqrt(jnp.maximum(Fz_req / wm.Fz0, 0.05)),
                v_exit)[0][2]
    r = _collective(wm, Fz_req - fv0, M_req)
    return _window_at(params, wm, r, _dp(wm, M_req[1] / (wm.Gp * r)), v_exit)


def _solve_vanes(params: Params, wm: WrenchModel, win: VaneWindow, dp: Array, v_exit: Array,
                 M_x: Array, d0: Array | None, newton: int) -> Array:
    """Deflection [rad] inside ``win`` whose roll moment is ``M_x`` [N m] clipped to the
    window's range (Newton's method on the monotone branch, from ``d0`` or a secant guess)."""
    def mx(d):
        return vanes(params, wm, d, win.r, v_exit, dp)[1][0]

    target = jnp.clip(M_x, win.m_lo, win.m_hi)  # the moment decreases with δ
    # secant slope of the window (< 0; a window closed to one point has no secant: any
    # negative slope will do, the clip holds δ there)
    slope0 = jnp.minimum((win.m_lo - win.m_hi) / jnp.maximum(win.hi - win.lo, 1e-9), -1e-6)
    d = jnp.clip((target - mx(0.0)) / slope0 if d0 is None else d0, win.lo, win.hi)
    def newton_step(_, d):
        m, dm = jax.jvp(mx, (d,), (jnp.ones_like(d),))
        dm = jnp.minimum(dm, 0.2 * slope0)  # keep the step's sign (monotone branch)
        return jnp.clip(d - (m - target) / dm, win.lo, win.hi)

    # (one traced copy of the vanes' moment and its derivative, looped)
    return jax.lax.fori_loop(0, newton, newton_step, d)


def allocate(params: Params, wm: WrenchModel, Fz_req: Array, M_req: Array,
             v_exit: Array | float = 0.0, newton: int = 4) -> Allocation:
    """Command u_b for a required rotor+vane body force ``Fz_req`` [N] (z, down positive) and
    moment ``M_req`` (3,) [N m] (module docstring: stall-aware, priorities thrust > roll,
    pitch > yaw)."""
    v_exit = jnp.asarray(v_exit, dtype=float)
    u0 = wm.ub0[0]
    # --- vanes, first pass: roll moment inside the unstalled window at the collective of
    # the request (their drag and moments enter the rotors' share)
    win = vane_window(params, wm, Fz_req, v_exit, M_req)
    dp = _dp(wm, M_req[1] / (wm.Gp * win.r))
    d = _solve_vanes(params, wm, win, dp, v_exit, M_req[0], None, newton)
    Fv, Mv = vanes(params, wm, d, win.r, v_exit, dp)
    # --- rotors: collective from the thrust (the vanes' drag and the differentials' share
    # taken off), then pitch, then yaw, inside the speed range
    om_a_max = wm.omega_max / wm.omega_alt
    om_a_min = wm.omega_min / wm.omega_alt
    u_alt = jnp.clip(_collective(wm, Fz_req - Fv[2], M_req - Mv) * u0, om_a_min, om_a_max)
    r = u_alt / u0
    head = jnp.maximum(jnp.minimum(wm.omega_max - wm.omega_alt * u_alt,
                                   wm.omega_alt * u_alt - wm.omega_min), 0.0)
    p_max = head / wm.omega_pit
    u_pit = jnp.clip((M_req[1] - Mv[1]) / (wm.Gp * r), -p_max, p_max)
    y_max = jnp.maximum(head - wm.omega_pit * jnp.abs(u_pit), 0.0) / wm.omega_yaw
    u_yaw = jnp.clip((M_req[2] - Mv[2]) / (wm.Gy * r), -y_max, y_max)
    # --- vanes, final pass: the window and the roll moment at the exit flows of the rotor
    # command itself (so the stall bound holds for the flow the vanes will see; the small
    # change of their drag from the first pass is left to the shortfall and the observer)
    dp = _dp(wm, u_pit)
    win = _window_at(params, wm, r, dp, v_exit)
    d = _solve_vanes(params, wm, win, dp, v_exit, M_req[0], d, 3)
    u_rol = -d / wm.delta_rol
    ub = jnp.stack([u_alt, u_rol, u_pit, u_yaw])
    W = model_wrench(params, wm, ub, v_exit)
    short = jnp.stack([Fz_req - W[2], M_req[0] - W[3], M_req[1] - W[4], M_req[2] - W[5]])
    return Allocation(ub, W, short, win)


def vane_moment_curve(params: Params, delta_deg: np.ndarray, v_exit: float = 0.0,
                      We: float | None = None) -> np.ndarray:
    """Roll moment of both ducts' vanes [N m] against deflection [deg] (for docs and tests);
    ``We`` the exit flow [m/s] (default: at the hover trim of the default posture)."""
    if We is None:
        We = float(_trim_exit_flow(params)[0])
    d = jnp.radians(jnp.asarray(delta_deg, dtype=float))
    F = jax.vmap(lambda dd: 2.0 * vane_force(params, dd, jnp.asarray(v_exit), jnp.asarray(We))
                 )(d)  # equal exit flows: both ducts alike
    return -float(params.vane.z) * np.asarray(F[:, 1])


def _trim_exit_flow(params: Params, trim=None) -> tuple[float, float]:
    """(W_e [m/s], κ edgewise [-]) of a duct at the hover trim."""
    tr = hover_trim(params) if trim is None else trim
    om = jnp.asarray(tr.omega)
    st = ducted_fan(params, om[0], om[1], jnp.zeros(3))
    # the exit's lateral flow in edgewise flight: κ of a small lateral airspeed (κ is not
    # continuous at zero airspeed, docs/paper-audit.md finding 18)
    st_e = ducted_fan(params, om[0], om[1], jnp.array([0.0, 0.3, 0.0]))
    return float(st.We), float(st_e.kappa)


def wrench_model(params: Params, trim=None, *, stall_margin_deg: float = 1.0) -> WrenchModel:
    """Fit :class:`WrenchModel` to the plant's aerodynamics at the hover ``trim`` (default
    :func:`tandemarm.trim.hover_trim` of ``params``): finite differences of the aero wrench
    in u_b (module docstring)."""
    if not 0.0 <= stall_margin_deg < 8.0:
        raise ValueError(f"stall_margin_deg = {stall_margin_deg}: allowed [0, 8)")
    tr = hover_trim(params) if trim is None else trim
    x = jnp.asarray(tr.x)
    ub0 = np.asarray(tr.ub, float)

    @jax.jit
    def W(ub):
        om, de = mixer(params, ub)
        return aero_wrench(params, x, om, de, Env(jnp.zeros(3), jnp.asarray(tr.payload))).wrench

    W0 = np.asarray(W(jnp.asarray(ub0)))
    e = np.eye(4)
    h = 0.5

    def at(k, s):
        return np.asarray(W(jnp.asarray(ub0 + s * h * e[k])))

    We0, kappa = _trim_exit_flow(params, tr)
    # the rotors' share: the trim's body-z force less the vanes' drag at zero deflection
    Fz0 = float(W0[2]) - 2.0 * float(vane_force(params, jnp.asarray(0.0), jnp.asarray(0.0),
                                                jnp.asarray(We0))[2])
    Gp = float((at(2, 1)[4] - at(2, -1)[4]) / (2 * h))
    Gy = float((at(3, 1)[5] - at(3, -1)[5]) / (2 * h))
    kp = float(((at(2, 1)[2] + at(2, -1)[2]) / 2 - W0[2]) / (Fz0 * h * h))
    ky = float(((at(3, 1)[2] + at(3, -1)[2]) / 2 - W0[2]) / (Fz0 * h * h))
    mx = params.mixer
    alpha_lim = stall_angle(params) - math.radians(stall_margin_deg)
    f = jnp.asarray
    return WrenchModel(ub0=f(ub0), Fz0=f(Fz0), kp=f(kp), ky=f(ky), Gp=f(Gp), Gy=f(Gy),
                       We0=f(We0), kappa=f(kappa), alpha_lim=f(alpha_lim),
                       omega_alt=f(float(mx.omega_alt)), omega_pit=f(float(mx.omega_pit)),
                       omega_yaw=f(float(mx.omega_yaw)), omega_min=f(float(mx.omega_min)),
                       omega_max=f(float(mx.omega_max)), delta_rol=f(float(mx.delta_rol)),
                       delta_max=f(float(mx.delta_max)))
