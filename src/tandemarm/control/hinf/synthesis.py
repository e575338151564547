"""The structured synthesis (package docstring, "Optimizer"): the objective over the free
gain entries, the LQR starts, `synthesize` and its `HinfResult`."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg

from tandemarm.control.analysis import hinf_norm
from tandemarm.control.hinf.channels import (
    check_weights,
    constraint_norms,
    full_order_gamma,
    objective_channels,
)
from tandemarm.control.hinf.optimize import bfgs
from tandemarm.control.hinf.plant import check_plant, check_stabilizable, reduce
from tandemarm.control.hinf.weights import Weights, check_pos, default_weights


# ----------------------------------------------------------------------------- synthesis
class _Problem:
    """Objective and gradient over the free entries of K_f and K_b (reduced states)."""

    def __init__(self, plant, channels, kf_mask, kb_mask, max_pole, min_decay, pole_penalty):
        self.p = plant
        self.ch = channels
        self.kf_mask, self.kb_mask = kf_mask, kb_mask
        self.max_pole, self.min_decay, self.mu = max_pole, min_decay, pole_penalty
        self.nu, self.ny = plant.B.shape[1], plant.C.shape[0]
        self.n = plant.A.shape[0]
        self.nevals = 0

    def unpack(self, th):
        Kf = np.zeros((self.nu, self.ny))
        Kb = np.zeros((self.nu, self.n))
        nf = int(self.kf_mask.sum())
        Kf[self.kf_mask] = th[:nf]
        Kb[self.kb_mask] = th[nf:]
        return Kf, Kb

    def pack(self, Kf, Kb):
        return np.concatenate([Kf[self.kf_mask], Kb[self.kb_mask]])

    def poles(self, Kf, Kb):
        return np.linalg.eigvals(self.p.A - self.p.B @ (Kb + Kf @ self.p.C))

    def fg(self, th, want_grad=True):
        self.nevals += 1
        Kf, Kb = self.unpack(th)
        A, B, C = self.p.A, self.p.B, self.p.C
        Acl = A - B @ (Kb + Kf @ C)
        if not np.all(np.isfinite(Acl)):
            return np.inf, None
        ev, wl, vr = scipy.linalg.eig(Acl, left=True, right=True)
        if np.max(ev.real) >= -self.min_decay:
            return np.inf, None
        K = np.hstack([Kf, -Kb])
        best = (-np.inf, None)
        vals = []
        for ch in self.ch:
            g, _, G = ch.value_grad(K, want_grad)
            vals.append(g)
            if g > best[0]:
                best = (g, G)
        f, G = best
        if not np.isfinite(f):
            return np.inf, None
        gKf = G[:, : self.ny] if G is not None else None
        gKb = -G[:, self.ny:] if G is not None else None
        k = int(np.argmax(np.abs(ev)))
        rho = abs(ev[k])
        if rho > self.max_pole:
            f += self.mu * (rho / self.max_pole - 1.0)
            if want_grad:
                lam, w, v = ev[k], wl[:, k], vr[:, k]
                c = 1.0 / (w.conj() @ v)
                gx = np.real(np.conj(lam) / rho * (-c) * np.outer(w.conj() @ B, v))
                gx *= self.mu / self.max_pole
                gKb = gKb + gx
                gKf = gKf + gx @ C.T
        self.last_vals = vals
        if not want_grad:
            return f, None
        return f, np.concatenate([gKf[self.kf_mask], gKb[self.kb_mask]])


def _dc_kf(plant, Kx):
    """K_f giving T_{r→y}(0) = I for the total state feedback K_x."""
    A, B, C = plant.A, plant.B, plant.C
    G0 = C @ np.linalg.solve(-(A - B @ Kx), B)
    return np.linalg.solve(G0, np.eye(G0.shape[0])) if G0.shape[0] == G0.shape[1] else \
        np.linalg.pinv(G0)


def _lqr_start(plant, q, r, max_pole):
    A, B, C = plant.A, plant.B, plant.C
    for _ in range(12):
        try:
            Kx, _, ev = control.lqr(A, B, np.diag(q), np.diag(r))
        except Exception:
            return None
        Kx = np.asarray(Kx)
        if np.max(np.abs(ev)) <= 0.9 * max_pole:
            break
        r = r * 4.0
    try:
        Kf = _dc_kf(plant, Kx)
    except np.linalg.LinAlgError:
        return None
    return Kf, Kx - Kf @ C


@dataclass(frozen=True)
class HinfResult:
    """Result of `synthesize`.

    Attributes
    ----------
    Kb : numpy.ndarray
        State-feedback gain (nu × n of the full model; zero columns for ``outer_states``).
    Kf : numpy.ndarray
        Error gain (nu × ny).
    gamma : float
        Achieved objective J (exact, without the pole penalty).
    norms : dict
        Each eq.-27 constraint's exact H∞ norm (`hinf_norm`, re-verified after synthesis).
    channel_norms : dict
        The norm of each channel of the objective.
    constraints_met : dict
        ``norm < 1`` per constraint.
    poles : numpy.ndarray
        Closed-loop poles of the synthesis model (outer states excluded).
    spectral_abscissa : float
        Largest real part of ``poles``.
    max_pole_modulus : float
        Largest ``|pole|``.
    gamma_full : float
        Full-order optimum (full-information Riccati, `full_order_gamma`) of the problem
        with ``reg`` (nan if not computed).
    gamma_reg : float
        The structured controller's objective on that same problem
        (``gamma_full ≤ gamma_reg`` up to the bisection tolerance).
    gamma_hinfsyn : float
        ``control.hinfsyn`` value with noise regularization (`full_order_gamma`,
        ``method="hinfsyn"``), if requested: an achieved full-order norm; nan if not requested
        or SB10AD failed.
    ratio : float
        ``gamma / gamma_full``.
    time_s : float
        Wall time of the synthesis (all starts, without the full-order bound).
    time_full_s : float
        Wall time of the full-order bound.
    n_starts : int
        Number of starts.
    start_gammas : tuple of float
        Final objective (with penalty) of each start.
    n_evals : int
        Objective evaluations over all starts.
    objective : str
        ``"stacked"`` or ``"max"``.
    outer_states : tuple of int
        Indices of the states left to the outer loop.
    """

    Kb: np.ndarray
    Kf: np.ndarray
    gamma: float
    norms: dict
    channel_norms: dict
    constraints_met: dict
    poles: np.ndarray
    spectral_abscissa: float
    max_pole_modulus: float
    gamma_full: float
    gamma_reg: float
    gamma_hinfsyn: float
    ratio: float
    time_s: float
    time_full_s: float
    n_starts: int
    start_gammas: tuple
    n_evals: int
    objective: str
    outer_states: tuple


def synthesize(
    A, B, C, weights: Weights | None = None, *,
    Bf=None,
    outer_states: Sequence = (),
    state_names: Sequence[str] | None = None,
    objective: str = "stacked",
    n_starts: int = 10,
    seed: int = 0,
    max_pole: float = 20.0,
    min_decay: float = 1e-2,
    pole_penalty: float = 10.0,
    max_iter: int = 300,
    kf_mask=None,
    kb_mask=None,
    initial: Sequence[tuple[np.ndarray, np.ndarray]] = (),
    full_order: bool = True,
    reg: float = 1e-4,
    hinfsyn_check: bool = False,
    scale_vars: bool = True,
) -> HinfResult:
    """Structured static H∞ design of ``u = K_f(r − Cx) − K_b x`` (eqs. 24–27).

    Parameters
    ----------
    A, B, C : array_like
        Plant of eq. (21): n states, nu inputs, ny outputs.
    weights : Weights, optional
        Weights of eq. (27); default `default_weights` (which needs ny = nu = 4).
    Bf : array_like, optional
        Disturbance input matrix (n × nf); default the identity (eq. 21 as printed).
    outer_states : sequence of str or int
        States left to an outer loop (zero column in A and C, e.g. ψ); their K_b column is 0.
    state_names : sequence of str, optional
        Names for ``outer_states`` given as strings.
    objective : {"stacked", "max"}
        See the package docstring.
    n_starts : int
        Number of starts (≥ 1): LQR, random-weight LQR, perturbed LQR, plus ``initial``.
    seed : int
        Seed of the random starts.
    max_pole : float
        ω_max (rad/s): closed-loop poles beyond it are penalized.
    min_decay : float
        Required stability degree: spectral abscissa ≤ −min_decay.
    pole_penalty : float
        Weight μ of the pole penalty.
    max_iter : int
        BFGS iterations per start.
    kf_mask, kb_mask : array_like of bool, optional
        Free entries (True) of K_f and of K_b (reduced states); the others are fixed to 0.
    initial : sequence of (K_f, K_b)
        Extra starting points (K_b on the full state), used first.
    full_order : bool
        Whether to compute the full-order lower bound (`full_order_gamma`, ``method="fi"``).
    reg : float
        ε of ``ε u_b`` added, for the lower bound, to channels without a control weight.
    hinfsyn_check : bool
        Also compute the ``control.hinfsyn`` value, reported as ``gamma_hinfsyn``.

    Returns
    -------
    HinfResult

    Raises
    ------
    ValueError
        Inconsistent dimensions, a weight of the wrong size or unstable, a state that cannot be
        left to the outer loop, or a plant that no static gain can stabilize.
    """
    t0 = time.perf_counter()
    full = check_plant(A, B, C, Bf)
    n_full = full.A.shape[0]
    nu, ny = full.B.shape[1], full.C.shape[0]
    if weights is None:
        if (nu, ny) != (4, 4):
            raise ValueError("default weights need a 4-input, 4-output plant; pass weights")
        weights = default_weights()
    check_weights(weights, ny, nu)
    if int(n_starts) < 1:
        raise ValueError(f"n_starts must be ≥ 1, got {n_starts}")
    check_pos(max_pole=max_pole, min_decay=min_decay, pole_penalty=pole_penalty)
    plant, keep = reduce(full, outer_states, state_names)
    check_stabilizable(plant, min_decay)
    n = plant.A.shape[0]
    kf_mask = np.ones((nu, ny), bool) if kf_mask is None else np.asarray(kf_mask, bool)
    kb_mask = np.ones((nu, n), bool) if kb_mask is None else np.asarray(kb_mask, bool)
    if kf_mask.shape != (nu, ny) or kb_mask.shape != (nu, n):
        raise ValueError(f"kf_mask must be {nu}×{ny} and kb_mask {nu}×{n} (reduced states)")

    channels = objective_channels(plant, weights, objective)
    prob = _Problem(plant, channels, kf_mask, kb_mask, max_pole, min_decay, pole_penalty)

    # ---- starting points
    rng = np.random.default_rng(seed)
    starts = []
    for Kf0, Kb0 in initial:
        Kb0 = np.asarray(Kb0, float)
        starts.append((np.asarray(Kf0, float), Kb0[:, keep] if Kb0.shape[1] == n_full else Kb0))
    q0 = np.ones(n)
    r0 = np.ones(nu)
    base = _lqr_start(plant, q0, r0, max_pole)
    if base is not None:
        starts.append(base)
    tries = 0
    while len(starts) < n_starts and tries < 20 * n_starts:
        tries += 1
        if base is not None and len(starts) % 2 == 0:
            Kf0, Kb0 = base
            cand = (Kf0 * (1 + 0.3 * rng.standard_normal(Kf0.shape)),
                    Kb0 * (1 + 0.3 * rng.standard_normal(Kb0.shape)))
        else:
            cand = _lqr_start(plant, 10.0 ** rng.uniform(-2, 2, n),
                              10.0 ** rng.uniform(-1, 1, nu), max_pole)
            if cand is None:
                continue
        starts.append(cand)
    starts = starts[: max(n_starts, len(initial))]

    best = None
    start_gammas = []
    for Kf0, Kb0 in starts:
        Kf0 = np.where(kf_mask, Kf0, 0.0)
        Kb0 = np.where(kb_mask, Kb0, 0.0)
        th0 = prob.pack(Kf0, Kb0)
        f0, _ = prob.fg(th0, want_grad=False)
        if not np.isfinite(f0):
            start_gammas.append(np.inf)
            continue
        if scale_vars:
            # diagonal preconditioning: optimize θ/σ with σ the start's entry magnitudes
            sig = np.abs(th0) + 0.1 * (np.max(np.abs(th0)) if th0.size else 1.0) + 1e-3
        else:
            sig = np.ones_like(th0)

        def fs(z, want_grad=True, sig=sig):
            f, g = prob.fg(z * sig, want_grad)
            return f, (g * sig if g is not None else None)

        z, f, _ = bfgs(fs, th0 / sig, max_iter=max_iter)
        th = z * sig
        start_gammas.append(float(f))
        if best is None or f < best[1]:
            best = (th, f)
    if best is None:
        raise ValueError(
            f"no starting point stabilizes the plant with spectral abscissa ≤ −{min_decay}; "
            "relax min_decay or max_pole, or pass a stabilizing initial gain")
    Kf, Kb_red = prob.unpack(best[0])
    t_syn = time.perf_counter() - t0

    # ---- independent re-verification
    Kb = np.zeros((nu, n_full))
    Kb[:, keep] = Kb_red
    norms = constraint_norms(plant.A, plant.B, plant.C, Kb_red, Kf, weights, Bf=plant.Bf)
    K = np.hstack([Kf, -Kb_red])
    chn = {}
    for ch in channels:
        chn[ch.name] = hinf_norm(ch.closed(K))[0]
    gamma = max(chn.values())
    poles = prob.poles(Kf, Kb_red)
    t1 = time.perf_counter()
    if full_order:
        gregs = [hinf_norm(ch.closed(K))[0]
                 for ch in objective_channels(plant, weights, objective, reg)]
        gfull = full_order_gamma(plant.A, plant.B, plant.C, weights, Bf=plant.Bf,
                                 objective=objective, reg=reg, gamma_hint=gregs)
        greg = max(gregs)
        ghs = (full_order_gamma(plant.A, plant.B, plant.C, weights, Bf=plant.Bf,
                                objective=objective, reg=reg, gamma_hint=gregs,
                                method="hinfsyn") if hinfsyn_check else np.nan)
    else:
        gfull = greg = ghs = np.nan
    t_full = time.perf_counter() - t1
    return HinfResult(
        Kb=Kb, Kf=Kf, gamma=float(gamma), norms=norms, channel_norms=chn,
        constraints_met={k: bool(v < 1.0) for k, v in norms.items()},
        poles=poles[np.argsort(poles.real)], spectral_abscissa=float(np.max(poles.real)),
        max_pole_modulus=float(np.max(np.abs(poles))), gamma_full=float(gfull),
        gamma_reg=float(greg), gamma_hinfsyn=float(ghs),
        ratio=float(gamma / gfull) if full_order else np.nan,
        time_s=float(t_syn), time_full_s=float(t_full), n_starts=len(starts),
        start_gammas=tuple(start_gammas), n_evals=prob.nevals, objective=objective,
        outer_states=tuple(i for i in range(n_full) if i not in keep),
    )
