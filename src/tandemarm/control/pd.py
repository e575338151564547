"""Outer PD position loop on x, y, z, ψ around the inner H∞ loop (paper Fig. 12, eq. 28).

The outer loop turns position and heading errors into the inner loop's references
r_b = [u_ref v_ref w_ref r_ref] (eq. 21):

    r_b = k_p (p_ref − p) − k_d s/(τ_d s + 1) p,   p = [x y z ψ]

i.e. the PD of eq. (28), k_p + k_d s, on the loop, with the derivative acting on the measured
position rather than on the error (the same loop transfer, no derivative kick at reference
steps: with the error form a 1 m step would command u_alt ≈ 4, far beyond the actuators),

with the kinematics of eq. (1) linearised at hover (ṗ = R_b v_b ≈ v_b at ψ = 0; the CLI's
simulation applies the full rotation). The printed PD of eq. (28) is a pure derivative
(improper); ``tau_d`` is its filter time constant (not given in the paper; default 0.05 s,
a decade above the 2–3 rad/s outer-loop crossover).

:func:`tune_pd` tunes the gains by optimisation after the inner loop, as the paper says:
for each axis, minimise the ITAE of a unit step of that axis in the full linear closed loop
(all four axes closed), with penalties on overshoot above ``max_overshoot`` and on the
peak actuator command |Δu_b| beyond ``u_max`` (the same travel bounds as the H∞ effort
weight W_u: without them the ITAE drives the bandwidth up without limit).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg
import scipy.optimize

__all__ = ["AXES", "OuterLoop", "StepMetrics", "outer_closed_loop", "peak_command",
           "step_metrics", "tune_pd"]

AXES = ("x", "y", "z", "psi")
TAU_D = 0.05  # s, derivative filter of the PD (module docstring)


@dataclass(frozen=True)
class StepMetrics:
    """Unit-step figures of one axis."""

    rise_time_s: float  # 10 % → 90 %
    settling_time_s: float  # last entry into ±2 %
    overshoot_pct: float
    steady_state_error: float
    itae: float


@dataclass(frozen=True)
class OuterLoop:
    """Tuned outer PD gains and the figures of the closed loop."""

    kp: np.ndarray  # (4,) [1/s] (velocity reference per metre; yaw-rate per rad)
    kd: np.ndarray  # (4,) [-]
    tau_d: float
    metrics: dict[str, StepMetrics]
    system: control.StateSpace  # p_ref (4) → [p (4), Δu_b (4)]


def _outer_abcd(A, B, C, Kb, Kf, kp, kd, tau_d: float, prefilter=None):
    """Arrays (A, B, C, D) of :func:`outer_closed_loop`; ``prefilter`` (A_f, B_f, C_f), if
    given, is a strictly proper filter the outer loop's output r_b passes through before the
    inner loop (the AC's C(s) K_g, :func:`tandemarm.control.composite.retune_for_l1`)."""
    if prefilter is not None:
        return _outer_abcd_filtered(A, B, C, Kb, Kf, kp, kd, tau_d, prefilter)
    A, B, C = np.asarray(A, float), np.asarray(B, float), np.asarray(C, float)
    kp, kd = np.asarray(kp, float) * np.ones(4), np.asarray(kd, float) * np.ones(4)
    if tau_d <= 0:
        raise ValueError(f"tau_d = {tau_d} s: must be > 0")
    n = 9
    Kx = np.asarray(Kb, float) + np.asarray(Kf, float) @ C
    Kf = np.asarray(Kf, float)
    # X = [x_b, p]; ṗ = [u v w]
    A12 = np.zeros((12, 12))
    A12[:n, :n] = A
    A12[n:, 0:3] = np.eye(3)
    B12 = np.vstack([B, np.zeros((3, 4))])
    Mpos = np.zeros((4, 12))
    Mpos[0:3, n:] = np.eye(3)
    Mpos[3, 8] = 1.0  # ψ
    KP = np.diag(kp)
    KD = np.diag(kd / tau_d)
    # derivative on the measurement: D = k_d s/(τ s + 1) p = (k_d/τ)(p − z), ż = (p − z)/τ
    # r_b = K_P (p_ref − Mpos X) − K_D (Mpos X − z) ;  u_b = K_f r_b − Kx x_b
    KxX = np.hstack([Kx, np.zeros((4, 3))])
    Ku_X = -Kf @ (KP + KD) @ Mpos - KxX
    Ku_z = Kf @ KD
    Ku_r = Kf @ KP
    Acl = np.zeros((16, 16))
    Acl[:12, :12] = A12 + B12 @ Ku_X
    Acl[:12, 12:] = B12 @ Ku_z
    Acl[12:, :12] = Mpos / tau_d
    Acl[12:, 12:] = -np.eye(4) / tau_d
    Bcl = np.vstack([B12 @ Ku_r, np.zeros((4, 4))])
    Ccl = np.vstack([np.hstack([Mpos, np.zeros((4, 4))]), np.hstack([Ku_X, Ku_z])])
    Dcl = np.vstack([np.zeros((4, 4)), Ku_r])
    return Acl, Bcl, Ccl, Dcl


def _outer_abcd_filtered(A, B, C, Kb, Kf, kp, kd, tau_d, prefilter):
    """:func:`_outer_abcd` with the inner loop's reference through a filter: states
    [x_b (9), p (3), z (4), ξ (n_f)], u_ref = C_f ξ, ξ̇ = A_f ξ + B_f r_b."""
    A, B, C = np.asarray(A, float), np.asarray(B, float), np.asarray(C, float)
    Af, Bf, Cf = (np.asarray(M, float) for M in prefilter)
    kp, kd = np.asarray(kp, float) * np.ones(4), np.asarray(kd, float) * np.ones(4)
    if tau_d <= 0:
        raise ValueError(f"tau_d = {tau_d} s: must be > 0")
    n, nf = 9, Af.shape[0]
    Kx = np.asarray(Kb, float) + np.asarray(Kf, float) @ C
    Kf = np.asarray(Kf, float)
    N = 16 + nf
    Mpos = np.zeros((4, 12))
    Mpos[0:3, n:] = np.eye(3)
    Mpos[3, 8] = 1.0
    KP, KD = np.diag(kp), np.diag(kd / tau_d)
    # r_b = K_P (p_ref − M X) − K_D (M X − z);  u_b = K_f C_f ξ − K_x x_b
    Rx = -(KP + KD) @ Mpos  # r_b's dependence on X = [x_b, p]
    Acl = np.zeros((N, N))
    Acl[0:9, 0:9] = A - B @ Kx
    Acl[0:9, 16:] = B @ Kf @ Cf
    Acl[9:12, 0:3] = np.eye(3)
    Acl[12:16, 0:12] = Mpos / tau_d
    Acl[12:16, 12:16] = -np.eye(4) / tau_d
    Acl[16:, 0:12] = Bf @ Rx
    Acl[16:, 12:16] = Bf @ KD
    Acl[16:, 16:] = Af
    Bcl = np.zeros((N, 4))
    Bcl[16:] = Bf @ KP
    Cu = np.zeros((4, N))
    Cu[:, 0:9] = -Kx
    Cu[:, 16:] = Kf @ Cf
    Ccl = np.vstack([np.hstack([Mpos, np.zeros((4, 4 + nf))]), Cu])
    return Acl, Bcl, Ccl, np.zeros((8, 4))


def outer_closed_loop(A: np.ndarray, B: np.ndarray, C: np.ndarray, Kb: np.ndarray,
                      Kf: np.ndarray, kp, kd, tau_d: float = TAU_D) -> control.StateSpace:
    """Linear closed loop p_ref → [p = (x y z ψ), Δu_b] of inner loop (eq. 24) and outer PD.

    ``A, B`` are the 9-state hover model (x_b = [u v w p q r φ θ ψ]); ``C`` selects
    y_b = [u v w r]. States: x_b (9), earth position (3), PD filter states (4).
    """
    return control.ss(*_outer_abcd(A, B, C, Kb, Kf, kp, kd, tau_d),
                      inputs=[f"{a}_ref" for a in AXES],
                      outputs=[*AXES, "u_alt", "u_rol", "u_pit", "u_yaw"],
                      name="outer_loop")


_BLOCK = 32  # samples per block of the step recursion (:func:`_step_response`)


def _step_response(A, B, C, D, axis: int, t: np.ndarray) -> np.ndarray:
    """All outputs (ny, len(t)) of a unit step on input ``axis`` from rest, on the uniform
    grid ``t`` (t[0] = 0): exact for the held input (x_{k+1} = A_d x_k + g with
    [A_d g] from exp([[A, b], [0, 0]] dt), what ``control.step_response`` computes).

    With x_0 = 0 the recursion gives x_{k+m} = A_dᵐ x_k + x_m, so after the first ``_BLOCK``
    steps the samples are filled a block at a time (one matrix product per block instead
    of one Python-level step per sample, ~18× faster than ``control.step_response``; the
    two agree to rounding, tests/test_pd.py).
    """
    A, B, C, D = (np.asarray(M, float) for M in (A, B, C, D))
    n, N = A.shape[0], len(t)
    dt = float(t[1] - t[0])
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * dt
    M[:n, n] = B[:, axis] * dt
    E = scipy.linalg.expm(M)
    Ad, g = E[:n, :n], E[:n, n]
    X = np.zeros((N, n))
    m = min(_BLOCK, N - 1)
    for k in range(1, m + 1):
        X[k] = Ad @ X[k - 1] + g
    if m < N - 1:
        P = np.linalg.matrix_power(Ad, m).T
        for s in range(m + 1, N, m):
            e = min(s + m, N)
            X[s:e] = X[s - m:e - m] @ P + X[m]
    return (X @ C.T + D[:, axis]).T


def _abcd(sys) -> tuple[np.ndarray, ...]:
    return tuple(np.asarray(M, float) for M in (sys.A, sys.B, sys.C, sys.D))


def peak_command(sys: control.StateSpace, axis: int, t_final: float = 15.0,
                 n: int = 1501) -> np.ndarray:
    """Peak |Δu_b| (4,) over a unit step of ``axis`` (outputs 4..7 of the closed loop)."""
    y = _step_response(*_abcd(sys), axis, np.linspace(0.0, t_final, n))
    return _peaks(y)


def _peaks(y: np.ndarray) -> np.ndarray:
    return np.abs(y[4:8]).max(axis=1)


def step_metrics(sys: control.StateSpace, axis: int, t_final: float = 15.0,
                 n: int = 3001) -> StepMetrics:
    """Unit step of input ``axis`` → output ``axis`` of ``sys``."""
    t = np.linspace(0.0, t_final, n)
    return _metrics(t, _step_response(*_abcd(sys), axis, t)[axis])


def _metrics(t: np.ndarray, y: np.ndarray) -> StepMetrics:
    n = len(t)
    if not np.all(np.isfinite(y)) or np.abs(y).max() > 1e6:
        return StepMetrics(np.inf, np.inf, np.inf, np.inf, np.inf)
    e = 1.0 - y
    itae = float(np.trapezoid(t * np.abs(e), t))
    over = max(0.0, float(y.max() - 1.0)) * 100.0
    try:
        t10 = t[np.argmax(y >= 0.1)]
        t90 = t[np.argmax(y >= 0.9)]
        rise = float(t90 - t10) if y.max() >= 0.9 else np.inf
    except ValueError:
        rise = np.inf
    outside = np.nonzero(np.abs(e) > 0.02)[0]
    settle = float(t[outside[-1] + 1]) if outside.size and outside[-1] + 1 < n else (
        0.0 if not outside.size else np.inf)
    return StepMetrics(rise, settle, over, float(abs(e[-1])), itae)


def tune_pd(A, B, C, Kb, Kf, *, tau_d: float = TAU_D, max_overshoot: float = 2.0,
            u_max=(0.25, 1.5, 1.5, 1.5),
            kp0=(0.85, 0.85, 0.95, 0.95), kd0=(0.8, 0.8, 1.0, 1.0), t_final: float = 15.0,
            bounds=((0.05, 5.0), (0.0, 5.0)), prefilter=None) -> OuterLoop:
    """Tune k_p, k_d axis by axis (others held at their current values), two sweeps.

    Starts from the printed gains of eq. (28). Overshoot above ``max_overshoot`` [%] is
    penalised; an unstable loop is rejected. ``prefilter`` (A_f, B_f, C_f): a filter between
    the PD and the inner loop (:func:`_outer_abcd`).
    """
    kp, kd = np.array(kp0, float), np.array(kd0, float)
    t = np.linspace(0.0, t_final, 1501)

    def cost(z, i):
        kpi, kdi = kp.copy(), kd.copy()
        kpi[i], kdi[i] = np.clip(z, [bounds[0][0], bounds[1][0]], [bounds[0][1], bounds[1][1]])
        abcd = _outer_abcd(A, B, C, Kb, Kf, kpi, kdi, tau_d, prefilter)
        if np.linalg.eigvals(abcd[0]).real.max() >= 0:
            return 1e6
        y = _step_response(*abcd, i, t)  # one simulation gives the metrics and the peaks
        m = _metrics(t, y[i])
        excess = np.maximum(_peaks(y) / np.asarray(u_max) - 1.0, 0.0)
        return (m.itae + 10.0 * max(0.0, m.overshoot_pct - max_overshoot) ** 2
                + 100.0 * float(excess @ excess))

    for _ in range(2):
        for i in range(4):
            r = scipy.optimize.minimize(cost, [kp[i], kd[i]], args=(i,), method="Nelder-Mead",
                                        options={"xatol": 1e-3, "fatol": 1e-4, "maxiter": 200})
            kp[i], kd[i] = np.clip(r.x, [bounds[0][0], bounds[1][0]],
                                   [bounds[0][1], bounds[1][1]])
    sys = control.ss(*_outer_abcd(A, B, C, Kb, Kf, kp, kd, tau_d, prefilter),
                     inputs=[f"{a}_ref" for a in AXES],
                     outputs=[*AXES, "u_alt", "u_rol", "u_pit", "u_yaw"], name="outer_loop")
    return OuterLoop(kp=kp, kd=kd, tau_d=tau_d,
                     metrics={a: step_metrics(sys, i, t_final) for i, a in enumerate(AXES)},
                     system=sys)
