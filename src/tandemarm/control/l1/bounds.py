"""L1 norms, conditions (39) and the bounds (44), (51), (54), (55), and the disturbance
bound (30) from the arm."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
import scipy.linalg

from tandemarm.control.l1.continuous import L1Design
from tandemarm.control.l1.inverse import poly_series
from tandemarm.params import load_params

# ----------------------------------------------------------------------------------------
# L1 norms, conditions (39) and bounds (44), (51), (54), (55)


def l1_norm(sys, *, rtol: float = 1e-6, points_per_unit: float = 50.0,
            return_error: bool = False):
    """L1 norm of a stable LTI system from its impulse response.

    ``‖G‖_L1 = max_i Σ_j (|D_ij| + ∫_0^∞ |g_ij(t)| dt)``, ``g(t) = C e^{At} B`` (the induced
    L∞ → L∞ gain, Lemma 1). ``g`` is propagated exactly by ``e^{Ah}`` on a piecewise-uniform
    grid: the step at time t resolves every mode still alive (``|Re λ| t < 40``) with
    ``|λ| h ≤ 1/points_per_unit``; integration stops when all modes have decayed by e^{-40}
    (and ``‖g‖`` is below ``rtol`` of its peak). Trapezoid on h and h/2 with Richardson
    extrapolation; the difference is the error estimate.

    Parameters
    ----------
    sys : control.StateSpace or (A, B, C, D)
        Continuous-time system.
    rtol : float
        Tail tolerance.
    points_per_unit : float
        Resolution (points per unit of ``|λ| t``).
    return_error : bool
        Also return the error estimate.

    Returns
    -------
    float or (float, float)
        ``inf`` for an unstable system.
    """
    if isinstance(sys, control.StateSpace):
        A, B, C, D = (np.asarray(M, float) for M in (sys.A, sys.B, sys.C, sys.D))
    else:
        A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in sys)
    dsum = np.abs(D).sum(axis=1) if D.size else np.zeros(C.shape[0])
    if A.shape[0] == 0:
        val = float(dsum.max())
        return (val, 0.0) if return_error else val
    lam = np.linalg.eigvals(A)
    if np.max(lam.real) >= 0:
        return (np.inf, np.nan) if return_error else np.inf
    t_end = 40.0 / float(np.min(-lam.real))
    # piecewise grid
    edges = [0.0]
    steps = []
    t = 0.0
    while t < t_end:
        alive = lam[-lam.real * t < 40.0]
        h = 1.0 / (points_per_unit * float(np.max(np.abs(alive))))
        nseg = 2000
        steps.append((h, nseg))
        t += h * nseg
        edges.append(t)

    def integrate(refine: int) -> np.ndarray:
        X = B.copy()
        acc = np.zeros((C.shape[0], B.shape[1]))
        gprev = np.abs(C @ X)
        gmax = float(gprev.max())
        for h, nseg in steps:
            hh = h / refine
            Eh = scipy.linalg.expm(A * hh)
            nn = nseg * refine
            # block powers to vectorise
            blk = 64
            powers = [np.eye(A.shape[0])]
            for _ in range(blk):
                powers.append(Eh @ powers[-1])
            Pw = np.array(powers[1:])  # Eh^1..Eh^blk
            done = 0
            while done < nn:
                k = min(blk, nn - done)
                Xs = Pw[:k] @ X  # (k, n, m)
                G = np.abs(C[None] @ Xs)
                acc += 0.5 * hh * (gprev + G[0]) + hh * (G[:-1] + G[1:]).sum(axis=0) * 0.5
                gprev = G[-1]
                X = Xs[-1]
                done += k
            gmax = max(gmax, float(gprev.max()))
        return acc, float(np.abs(C @ X).max()), gmax

    I1, _, gmax = integrate(1)
    I2, tail2, _ = integrate(2)
    Ir = (4.0 * I2 - I1) / 3.0
    err = float(np.max(np.abs(I2 - I1).sum(axis=1)) / 3.0)
    if tail2 > rtol * max(gmax, 1e-300):
        raise RuntimeError(f"impulse response has not decayed at t = {edges[-1]:.3g} s "
                           f"(|g| = {tail2:.3g})")
    val = float(np.max(dsum + Ir.sum(axis=1)))
    return (val, err) if return_error else val


def _series_H_filter(d: L1Design):
    """Realization of H(s) C(s) = (sI − A_ad)⁻¹ B_ad C(s): states [x; ξ], output x."""
    Ag, Bg, Cg = d.filter_abc
    n, ng = d.A.shape[0], Ag.shape[0]
    A = np.block([[d.A, d.B @ Cg], [np.zeros((ng, n)), Ag]])
    B = np.vstack([np.zeros((n, Bg.shape[1])), Bg])
    C = np.hstack([np.eye(n), np.zeros((n, ng))])
    return A, B, C


def l1_conditions(d: L1Design) -> dict[str, Any]:
    """The L1 norms of conditions (39) and of the bounds (44), (54), (55).

    Parameters
    ----------
    d : L1Design

    Returns
    -------
    dict
        ``"C_H1inv"``: ``‖C(s) H_1⁻¹(s)‖_L1`` (39b; ``inf`` if improper, then
        ``"C_H1inv_improper_degree"`` > 0); ``"H0_I_BCF1"``: ``‖H_0 (I − B_ad C(s) F_1)‖_L1``
        (39c); ``"H_C_Kg"``: ``‖H C(s) K_g‖_L1`` (44); ``"H_C_H1inv_C"``:
        ``‖H C(s) H_1⁻¹ C‖_L1`` (54); ``"C_H1inv_C"``: ``‖C(s) H_1⁻¹ C‖_L1`` (55); and
        ``"*_err"`` integration error estimates.
    """
    Ag, Bg, Cg = d.filter_abc
    out: dict[str, Any] = {}

    def put(name, A, B, C, D, excess):
        if excess:
            out[name], out[name + "_err"] = np.inf, 0.0
        else:
            out[name], out[name + "_err"] = l1_norm((A, B, C, D), return_error=True)

    A1, B1, C1, D1, ex = poly_series(Ag, Bg, Cg, d.H1inv_poly, d.H1inv_q)
    put("C_H1inv", A1, B1, C1, D1, ex)
    out["C_H1inv_improper_degree"] = ex
    Pc = np.einsum("jab,bc->jac", d.H1inv_poly, d.C)
    Qc = (d.H1inv_q[0], d.H1inv_q[1] @ d.C, d.H1inv_q[2])
    A1, B1, C1, D1, ex = poly_series(Ag, Bg, Cg, Pc, Qc)
    put("C_H1inv_C", A1, B1, C1, D1, ex)
    Ah, Bh, Ch = _series_H_filter(d)
    A1, B1, C1, D1, ex = poly_series(Ah, Bh, Ch, Pc, Qc)
    put("H_C_H1inv_C", A1, B1, C1, D1, ex)
    out["H_C_H1inv_C_improper_degree"] = ex
    put("H_C_Kg", Ah, Bh @ d.Kg, Ch, np.zeros((Ch.shape[0], d.Kg.shape[1])), 0)
    # reference system f → x (eq. 42): ẋ = A x − B_ad (C_f z + D_f f) + f, ż = A_f z + B_f f
    s = d.cf1
    Af, Bf, Cf, Df = (np.asarray(M, float) for M in (s.A, s.B, s.C, s.D))
    n, nf = d.A.shape[0], Af.shape[0]
    Ar = np.block([[d.A, -d.B @ Cf], [np.zeros((nf, n)), Af]])
    Br = np.vstack([np.eye(n) - d.B @ Df, Bf])
    Cr = np.hstack([np.eye(n), np.zeros((n, nf))])
    put("H0_I_BCF1", Ar, Br, Cr, np.zeros((n, n)), 0)
    return out


def performance_bounds(d: L1Design, F: float, d_F: float, *, gamma=None,
                       theta_max: float | None = None, r_max: float = 0.0,
                       norms: dict | None = None) -> dict[str, Any]:
    """The bounds (44), (51), (54), (55) for disturbance bounds ``‖f‖₂ ≤ F``, ``‖ḟ‖₂ ≤ d_F``.

    ``Ω_m = 2 λ_max(P) d_F (θ_max + F) + (θ_max + F)²`` (the paper's ``4 λ_max(P) d_F F + 4F²``
    for θ_max = F: ``‖f̃‖ ≤ ‖f̂‖ + ‖f‖ ≤ θ_max + F`` under projection), then

    * (51) ``‖x̃‖ ≤ √(Ω_m / (λ_min(P) Γ))``,
    * (54) ``‖x_ref − x‖ ≤ ‖H C(s) H_1⁻¹ C‖_L1 · (51)``,
    * (55) ``‖u_ref − u_ad‖ ≤ ‖C(s) H_1⁻¹ C‖_L1 · (51)`` (∞ when improper),
    * (44) ``‖x_ref‖ ≤ ‖H C(s) K_g‖_L1 r_max + ‖H_0(I − B_ad C F_1)‖_L1 F``.

    Parameters
    ----------
    d : L1Design
    F, d_F : float
        Bounds of (30) (units of f: m/s², rad/s²; d_F per second).
    gamma : float or array_like, optional
        Γ values (default ``d.gamma``).
    theta_max : float, optional
        Projection bound (default F).
    r_max : float
        ``‖r_b‖_L∞`` for (44).
    norms : dict, optional
        Output of `l1_conditions` (computed if not given).

    Returns
    -------
    dict
        ``"gamma"``, ``"omega_m"``, ``"x_tilde"`` (51), ``"x_ref_minus_x"`` (54),
        ``"u_ref_minus_u"`` (55), ``"x_ref"`` (44), ``"lambda_P"``.
    """
    g = np.atleast_1d(np.asarray(d.gamma if gamma is None else gamma, float))
    if np.any(~np.isfinite(g)) or np.any(g <= 0):
        raise ValueError(f"Γ must be positive, got {gamma!r}")
    if not (F >= 0 and d_F >= 0):
        raise ValueError("F and d_F must be non-negative")
    th = F if theta_max is None else float(theta_max)
    norms = l1_conditions(d) if norms is None else norms
    lam = np.linalg.eigvalsh(d.P)
    om = 2.0 * lam[-1] * d_F * (th + F) + (th + F) ** 2
    xt = np.sqrt(om / (lam[0] * g))
    res = {
        "gamma": g, "omega_m": float(om), "x_tilde": xt,
        "x_ref_minus_x": norms["H_C_H1inv_C"] * xt,
        "u_ref_minus_u": norms["C_H1inv_C"] * xt if np.isfinite(norms["C_H1inv_C"])
        else np.full_like(xt, np.inf),
        "x_ref": float(norms["H_C_Kg"] * r_max + norms["H0_I_BCF1"] * F),
        "lambda_P": (float(lam[0]), float(lam[-1])),
    }
    return res


# ----------------------------------------------------------------------------------------
# disturbance bound from the arm


@dataclass(frozen=True)
class DisturbanceBound:
    """Worst-case arm wrench and the disturbance bounds it gives (eq. 30).

    Attributes
    ----------
    force, moment : float
        Bounds on the arm's force (N) and moment (N m) on the vehicle.
    accel_lin : float
        Bound on ``‖[f_u̇ f_v̇ f_ẇ]‖₂`` (m/s²).
    accel_ang : numpy.ndarray
        Bound on each of ``f_ṗ, f_q̇, f_ṙ`` (rad/s²): moment / principal inertia.
    f_max : numpy.ndarray
        Per-row bounds on ``[u̇ v̇ ẇ ṗ q̇ ṙ]`` (m/s², rad/s²).
    theta_max : float
        ``‖f‖₂`` bound, the projection bound (m/s², rad/s² mixed as in eq. 30).
    d_F : float
        Bound on ``‖ḟ‖₂`` of the smooth part (per second).
    """

    force: float
    moment: float
    accel_lin: float
    accel_ang: np.ndarray
    f_max: np.ndarray
    theta_max: float
    d_F: float


def arm_disturbance_bound(params=None, *, joint_accel: float = 10.0,
                          joint_speed: float | None = None, margin: float = 1.2
                          ) -> DisturbanceBound:
    """Bound the arm's disturbance f from the vehicle and arm parameters (eq. 30).

    With ``m = Σ link masses + payload_max`` (0.9 + 0.5 kg), reach
    ``L = Σ|a_i| + Σ|d_i| + ‖base offset‖`` (0.39 m) and point accelerations of the arm bounded
    by ``a = (ω² + α) L`` (one joint at a time at ``ω = joint.speed_max`` (4.8 rad/s, the
    servo's no-load speed) and ``α = joint_accel``, an assumed rate limit of the arm
    controller, not given in the paper):

    * force ``F = m_p g + m a`` (the payload's weight taken on by a grasp, which the hover trim
      does not carry, plus d'Alembert forces);
    * moment ``M = m g L + m a L`` (all arm mass and payload moved from the vertical initial
      posture to full reach, plus the d'Alembert moment);
    * accelerations: ``F / (m_b + m_arm)`` on ``[u̇ v̇ ẇ]`` and ``M / I_ii`` on ``ṗ, q̇, ṙ``
      (vehicle inertia only, conservative);
    * ``θ_max = margin · √((F/(m_b + m_arm))² + (M/λ_min(I_b))²)`` (the paper's "some
      redundancy"), ``d_F = ω θ_max`` (a wrench of that size turning with the arm at ω; a
      grasp itself is a jump, which (30) excludes).

    Parameters
    ----------
    params : tandemarm.Params, optional
        Default ``tandemarm.load_params()``.
    joint_accel : float
        Joint acceleration bound α in rad/s² (assumption).
    joint_speed : float, optional
        Joint speed bound ω in rad/s (default ``params.joint.speed_max``).
    margin : float
        Redundancy factor ≥ 1.

    Returns
    -------
    DisturbanceBound
    """
    if params is None:
        params = load_params()
    if not (joint_accel >= 0 and margin >= 1.0):
        raise ValueError("joint_accel must be ≥ 0 and margin ≥ 1")
    arm, veh = params.arm, params.vehicle
    g = float(params.env.g)
    m_arm = float(np.sum(arm.link_mass))
    m_p = float(arm.payload_max)
    m = m_arm + m_p
    L = float(np.sum(np.abs(arm.a)) + np.sum(np.abs(arm.d)) + np.linalg.norm(arm.base_offset))
    w = float(params.joint.speed_max if joint_speed is None else joint_speed)
    a = (w**2 + float(joint_accel)) * L
    force = m_p * g + m * a
    moment = m * g * L + m * a * L
    m_v = float(veh.mass) + m_arm
    lin = force / m_v
    I = np.asarray(veh.inertia, float)
    ang = moment / np.diag(I)
    lam_min = float(np.linalg.eigvalsh(0.5 * (I + I.T))[0])
    theta = margin * math.hypot(lin, moment / lam_min)
    return DisturbanceBound(force=force, moment=moment, accel_lin=lin, accel_ang=ang,
                            f_max=margin * np.concatenate([[lin] * 3, ang]), theta_max=theta,
                            d_F=w * theta)


def wrench_to_f(params, force, moment, state_names: Sequence[str]) -> np.ndarray:
    """Disturbance vector f of eq. (29) for a body wrench: ``F/(m_b + m_arm)`` on ``u̇ v̇ ẇ``,
    ``I_b⁻¹ M`` on ``ṗ q̇ ṙ``, zero on the kinematic rows.

    Parameters
    ----------
    params : tandemarm.Params
    force, moment : array_like
        Body-frame force (N) and moment (N m) of the arm on the vehicle.
    state_names : sequence of str
        The state order (e.g. `InnerLoop.state_names`).

    Returns
    -------
    numpy.ndarray
    """
    m_v = float(params.vehicle.mass) + float(np.sum(params.arm.link_mass))
    acc = np.asarray(force, float) / m_v
    alpha = np.linalg.solve(np.asarray(params.vehicle.inertia, float), np.asarray(moment, float))
    vals = dict(zip(("u", "v", "w"), acc, strict=True)) | dict(
        zip(("p", "q", "r"), alpha, strict=True))
    return np.array([vals.get(s, 0.0) for s in state_names])
