"""The channels of the objective (package docstring): the generalized plants of eq. (27)
closed by the static gain, the unweighted and weighted closed-loop maps, the full-order
lower bound (full-information Riccati, ``control.hinfsyn``) and the loop transfer."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg
from slycot import sb10ad

from tandemarm.control.analysis import hinf_abcd, hinf_norm, spectral_abscissa
from tandemarm.control.hinf.plant import Plant, as2d, check_plant, reduce
from tandemarm.control.hinf.weights import Weights, weight_abcd

#: The four constraints of eq. (27): (name, input, signal, weight attribute).
CONSTRAINTS: tuple[tuple[str, str, str, str], ...] = (
    ("We*T_re", "r", "e", "We"),
    ("Wb*T_ry", "r", "y", "Wb"),
    ("Wf*T_fy", "f", "y", "Wf"),
    ("Wu*T_ru", "r", "u", "Wu"),
)
_SPECS = {
    "stacked": ((("r", (("e", "We"), ("y", "Wb"), ("u", "Wu"))), ("f", (("y", "Wf"),)))),
    "max": tuple((inp, ((sig, w),)) for _, inp, sig, w in CONSTRAINTS),
}


# ----------------------------------------------------------------------------- channels
@dataclass
class _Channel:
    """One LFT channel ``w → z`` of a plant copy, closed by ``u = K y2``, ``K = [K_f −K_b]``."""

    name: str
    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    C2: np.ndarray
    D21: np.ndarray
    inputs: list[str] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    hint: float | None = None

    def closed(self, K):
        A = self.A + self.B2 @ K @ self.C2
        B = self.B1 + self.B2 @ K @ self.D21
        C = self.C1 + self.D12 @ K @ self.C2
        D = self.D11 + self.D12 @ K @ self.D21
        return A, B, C, D

    def value_grad(self, K, want_grad=True):
        A, B, C, D = self.closed(K)
        g, w = hinf_abcd(A, B, C, D, tol=1e-9, omega_hint=self.hint)
        if not np.isfinite(g):
            return g, w, None
        self.hint = w if np.isfinite(w) else None
        if not want_grad:
            return g, w, None
        if np.isfinite(w):
            n = A.shape[0]
            lu = scipy.linalg.lu_factor(1j * w * np.eye(n) - A, check_finite=False)
            PhiB = scipy.linalg.lu_solve(lu, B.astype(complex), check_finite=False)
            PhiB2 = scipy.linalg.lu_solve(lu, self.B2.astype(complex), check_finite=False)
            T = C @ PhiB + D
            left = self.D12 + C @ PhiB2
            right = self.C2 @ PhiB + self.D21
        else:
            T = D.astype(complex)
            left, right = self.D12, self.D21
        U, _, Vh = np.linalg.svd(T)
        a = left.conj().T @ U[:, 0]
        b = right @ Vh[0].conj()
        return g, w, np.real(np.outer(a.conj(), b))


def _build_channel(plant: Plant, weights: Weights, inp: str, parts, reg: float = 0.0,
                   noise: float = 0.0) -> _Channel:
    """Generalized plant of one channel (see package docstring)."""
    A, B, C, Bf = plant.A, plant.B, plant.C, plant.Bf
    n, nu = B.shape
    ny = C.shape[0]
    if inp == "r":
        nw, B1x = ny, np.zeros((n, ny))
        Dw = {"e": np.eye(ny), "y": np.zeros((ny, ny)), "u": np.zeros((nu, ny))}
        win = [f"r[{i}]" for i in range(ny)]
    else:
        nw, B1x = Bf.shape[1], Bf
        Dw = {"e": np.zeros((ny, nw)), "y": np.zeros((ny, nw)), "u": np.zeros((nu, nw))}
        win = [f"f[{i}]" for i in range(nw)]
    Cs = {"e": -C, "y": C, "u": np.zeros((nu, n))}
    Du = {"e": np.zeros((ny, nu)), "y": np.zeros((ny, nu)), "u": np.eye(nu)}
    size = {"e": ny, "y": ny, "u": nu}
    blocksA, rowsB1, rowsB2, couple = [A], [B1x], [B], []
    C1x, C1w, D11, D12, zout = [], [], [], [], []
    for sig, wname in parts:
        Aw, Bw, Cw, Dw_ = weight_abcd(getattr(weights, wname), wname, size[sig],
                                        {"e": "e_b", "y": "y_b", "u": "u_b"}[sig])
        blocksA.append(Aw)
        couple.append(Bw @ Cs[sig])
        rowsB1.append(Bw @ Dw[sig])
        rowsB2.append(Bw @ Du[sig])
        C1x.append(Dw_ @ Cs[sig])
        C1w.append(Cw)
        D11.append(Dw_ @ Dw[sig])
        D12.append(Dw_ @ Du[sig])
        zout += [f"{wname}*{sig}[{i}]" for i in range(size[sig])]
    Abig = scipy.linalg.block_diag(*blocksA)
    off = n
    for blk, Aw in zip(couple, blocksA[1:], strict=True):
        Abig[off:off + Aw.shape[0], :n] = blk
        off += Aw.shape[0]
    nt = Abig.shape[0]
    B1 = np.vstack(rowsB1)
    B2 = np.vstack(rowsB2)
    C1 = np.hstack([np.vstack(C1x), _block_rows(C1w)])
    D11m = np.vstack(D11)
    D12m = np.vstack(D12)
    C2 = np.hstack([np.vstack([-C, np.eye(n)]), np.zeros((ny + n, nt - n))])
    D21 = np.vstack([Dw["e"], np.zeros((n, nw))])
    yout = [f"e[{i}]" for i in range(ny)] + [f"x[{i}]" for i in range(n)]
    if reg > 0 and np.linalg.matrix_rank(D12m) < nu:
        C1 = np.vstack([C1, np.zeros((nu, nt))])
        D11m = np.vstack([D11m, np.zeros((nu, D11m.shape[1]))])
        D12m = np.vstack([D12m, reg * np.eye(nu)])
        zout = zout + [f"reg*u[{i}]" for i in range(nu)]
    if noise > 0:
        p2 = ny + n
        B1 = np.hstack([B1, noise * np.eye(nt), np.zeros((nt, p2))])
        D11m = np.hstack([D11m, np.zeros((D11m.shape[0], nt + p2))])
        D21 = np.hstack([D21, np.zeros((p2, nt)), noise * np.eye(p2)])
        win = win + [f"wx[{i}]" for i in range(nt)] + [f"wy[{i}]" for i in range(p2)]
    name = "+".join(f"{w}*T_{inp}{s}" for s, w in parts)
    return _Channel(name, Abig, B1, B2, C1, D11m, D12m, C2, D21,
                    inputs=win + [f"u[{i}]" for i in range(nu)], outputs=zout + yout)


def _block_rows(blocks):
    """Block-diagonal arrangement of possibly empty (p_i × n_i) blocks."""
    p = sum(b.shape[0] for b in blocks)
    q = sum(b.shape[1] for b in blocks)
    M = np.zeros((p, q))
    i = j = 0
    for b in blocks:
        M[i:i + b.shape[0], j:j + b.shape[1]] = b
        i += b.shape[0]
        j += b.shape[1]
    return M


def objective_channels(plant, weights, objective, reg=0.0, noise=0.0) -> list[_Channel]:
    if objective not in _SPECS:
        raise ValueError(f"objective must be one of {sorted(_SPECS)}, got {objective!r}")
    return [_build_channel(plant, weights, inp, parts, reg, noise)
            for inp, parts in _SPECS[objective]]


def check_weights(weights: Weights, ny: int, nu: int) -> Weights:
    if not isinstance(weights, Weights):
        raise ValueError(f"weights must be a tandemarm.control.hinf.Weights, got "
                         f"{type(weights).__name__}")
    for name, size, sig in (("We", ny, "e_b"), ("Wb", ny, "y_b"), ("Wf", ny, "y_b"),
                            ("Wu", nu, "u_b")):
        weight_abcd(getattr(weights, name), name, size, sig)
    return weights


# ----------------------------------------------------------------------------- public tools
def closed_loop_channels(A, B, C, Kb, Kf, *, Bf=None) -> dict[str, control.StateSpace]:
    """Unweighted closed-loop maps of eq. (27) for ``u = K_f(r − Cx) − K_b x``.

    Parameters
    ----------
    A, B, C : array_like
        Plant of eq. (21).
    Kb, Kf : array_like
        Gains (nu×n and nu×ny).
    Bf : array_like, optional
        Disturbance input matrix (n × nf); default the identity (``+ f`` on every state, as
        printed in eq. 21).

    Returns
    -------
    dict
        ``"T_re"``, ``"T_ry"``, ``"T_fy"``, ``"T_ru"`` as ``control.StateSpace``.
    """
    p = check_plant(A, B, C, Bf)
    A, B, C, Bf = p.A, p.B, p.C, p.Bf
    n, nu = B.shape
    ny = C.shape[0]
    Kb, Kf = as2d(Kb, "Kb"), as2d(Kf, "Kf")
    if Kb.shape != (nu, n) or Kf.shape != (nu, ny):
        raise ValueError(f"Kb must be {nu}×{n} and Kf {nu}×{ny}, got {Kb.shape}, {Kf.shape}")
    Kx = Kb + Kf @ C
    Acl = A - B @ Kx
    return {
        "T_re": control.ss(Acl, B @ Kf, -C, np.eye(ny)),
        "T_ry": control.ss(Acl, B @ Kf, C, np.zeros((ny, ny))),
        "T_fy": control.ss(Acl, Bf, C, np.zeros((ny, Bf.shape[1]))),
        "T_ru": control.ss(Acl, B @ Kf, -Kx, Kf),
    }


def constraint_norms(A, B, C, Kb, Kf, weights: Weights, *, Bf=None) -> dict[str, float]:
    """Exact H∞ norms of the four weighted maps of eq. (27) (``inf`` if unstable).

    Parameters
    ----------
    A, B, C, Kb, Kf, Bf
        As in `closed_loop_channels`.
    weights : Weights
        Weights of eq. (27).

    Returns
    -------
    dict
        ``{"We*T_re": …, "Wb*T_ry": …, "Wf*T_fy": …, "Wu*T_ru": …}``.
    """
    ny, nu = np.asarray(C).shape[0], np.asarray(B).shape[1]
    check_weights(weights, ny, nu)
    T = closed_loop_channels(A, B, C, Kb, Kf, Bf=Bf)
    out = {}
    for name, _, sig, wname in CONSTRAINTS:
        W = getattr(weights, wname)
        size = nu if sig == "u" else ny
        Aw, Bw, Cw, Dw = weight_abcd(W, wname, size, sig)
        Ti = T["T_" + name.split("_")[1]]
        out[name] = hinf_norm(control.ss(Aw, Bw, Cw, Dw) * Ti)[0]
    return out


def generalized_plants(A, B, C, weights: Weights, *, Bf=None, objective: str = "stacked",
                       reg: float = 0.0, noise: float = 0.0) -> list[control.StateSpace]:
    """The generalized plants (one per channel) whose block diagonal defines the objective.

    Inputs are ``[w; u_b]``, outputs ``[z; e_b; x_b]``; the last ``nu`` inputs are the controls
    and the last ``ny + n`` outputs the measurements (for ``control.hinfsyn``).

    Parameters
    ----------
    A, B, C, Bf
        Plant (see `closed_loop_channels`).
    weights : Weights
        Weights of eq. (27).
    objective : {"stacked", "max"}
        Channel arrangement (package docstring).
    reg : float
        ε of the output ``ε u_b`` added to channels whose ``D12`` is rank deficient (0: none).
    noise : float
        Level of the process and measurement noise inputs added for ``hinfsyn`` (0: none).

    Returns
    -------
    list of control.StateSpace
    """
    p = check_plant(A, B, C, Bf)
    check_weights(weights, p.C.shape[0], p.B.shape[1])
    out = []
    for ch in objective_channels(p, weights, objective, reg, noise):
        Bm = np.hstack([ch.B1, ch.B2])
        Cm = np.vstack([ch.C1, ch.C2])
        Dm = np.block([[ch.D11, ch.D12], [ch.D21, np.zeros((ch.C2.shape[0], ch.B2.shape[1]))]])
        out.append(control.ss(ch.A, Bm, Cm, Dm, inputs=ch.inputs, outputs=ch.outputs,
                              name=ch.name))
    return out


def _fi_feasible(ch: _Channel, gamma: float) -> bool:
    """Is ``γ`` achievable for the full-information problem of a channel?

    Zhou, Doyle & Glover (1996), Robust and Optimal Control, ch. 17 (general case): with
    ``D1• = [D11 D12]`` (``D12`` full column rank), ``R = D1•ᵀD1• − diag(γ²I, 0)``, γ is
    achievable iff ``γ > σ̄(D⊥ᵀ D11)`` and the Riccati equation
    ``AᵀX + XA + C1ᵀC1 − (XB + C1ᵀD1•) R⁻¹ (BᵀX + D1•ᵀC1) = 0``, ``B = [B1 B2]``, has a
    stabilizing solution ``X ≥ 0``. Solved by SciPy's extended-pencil CARE (no R⁻¹ formed).
    """
    A, B1, B2, C1, D11, D12 = ch.A, ch.B1, ch.B2, ch.C1, ch.D11, ch.D12
    m1, m2 = B1.shape[1], B2.shape[1]
    U, sv, _ = np.linalg.svd(D12)
    r = int(np.sum(sv > 1e-12 * max(sv[0], 1.0))) if sv.size else 0
    if r < m2:
        raise ValueError(f"channel {ch.name}: D12 is rank deficient; use reg > 0")
    Dperp = U[:, r:]
    if Dperp.shape[1] and np.linalg.norm(Dperp.T @ D11, 2) >= gamma:
        return False
    D1 = np.hstack([D11, D12])
    B = np.hstack([B1, B2])
    R = D1.T @ D1 - scipy.linalg.block_diag(gamma**2 * np.eye(m1), np.zeros((m2, m2)))
    S = C1.T @ D1
    try:
        X = scipy.linalg.solve_continuous_are(A, B, C1.T @ C1, R, s=S)
    except (np.linalg.LinAlgError, ValueError):
        return False
    if not np.all(np.isfinite(X)):
        return False
    X = 0.5 * (X + X.T)
    F = -np.linalg.solve(R, B.T @ X + S.T)
    if spectral_abscissa(A + B @ F) >= 0:
        return False
    return bool(np.min(np.linalg.eigvalsh(X)) >= -1e-8 * max(1.0, float(np.max(np.abs(X)))))


def _fi_gamma(ch: _Channel, hi: float | None = None, rtol: float = 1e-7) -> float:
    """Full-information optimum of one channel by bisection on `_fi_feasible`."""
    U, sv, _ = np.linalg.svd(ch.D12)
    r = int(np.sum(sv > 1e-12 * max(sv[0], 1.0))) if sv.size else 0
    lo = float(np.linalg.norm(U[:, r:].T @ ch.D11, 2)) if r < ch.D12.shape[0] else 0.0
    hi = 1.0 if hi is None or not np.isfinite(hi) else float(hi) * (1 + 1e-6)
    while not _fi_feasible(ch, hi):
        lo, hi = max(lo, hi), 2.0 * hi
        if hi > 1e12:
            return np.inf
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if _fi_feasible(ch, mid):
            hi = mid
        else:
            lo = mid
    return hi


def _hinfsyn_gamma(ch: _Channel, hi: float, rtol: float = 1e-6) -> float:
    """Full-order optimum of one noise-regularized channel with ``control.hinfsyn``.

    The closed loop ``hinfsyn`` returns is verified with `hinf_norm`, and that achieved norm is
    returned. Where ``hinfsyn`` raises, or its γ disagrees with its own closed loop (SB10AD's γ
    iteration, started at 1e100, misbehaves on near cheap-control channels such as
    ``f → W_f y_b``), SB10AD's suboptimal mode (JOB = 4) is bisected on γ from ``2·hi``
    instead, accepting a γ only if the returned closed loop is verified below it. Returns
    ``nan`` if that fails up to ``200·hi``.
    """
    nu, nmeas = ch.B2.shape[1], ch.C2.shape[0]
    Bm = np.hstack([ch.B1, ch.B2])
    Cm = np.vstack([ch.C1, ch.C2])
    Dm = np.block([[ch.D11, ch.D12], [ch.D21, np.zeros((nmeas, nu))]])
    n, m, p = ch.A.shape[0], Bm.shape[1], Cm.shape[0]
    try:
        _, CL, gam, _ = control.hinfsyn(control.ss(ch.A, Bm, Cm, Dm), nmeas, nu)
        g_cl = hinf_norm(CL)[0]
        if np.isfinite(g_cl) and g_cl <= gam * (1 + 1e-4):
            return float(g_cl)
    except Exception:
        pass

    def ok(g):
        try:
            out = sb10ad(n, m, p, nu, nmeas, g, ch.A, Bm, Cm, Dm, job=4)
        except Exception:
            return False
        return hinf_norm(tuple(out[5:9]))[0] <= g * (1 + 1e-9)

    top = 2.0 * hi  # start well above the hint so the bisection is SB10AD's own answer
    while not ok(top):
        top *= 2.0
        if top > 200 * hi:
            return np.nan
    lo = 0.0
    while top - lo > rtol * top:
        mid = 0.5 * (lo + top)
        if ok(mid):
            top = mid
        else:
            lo = mid
    return top


def full_order_gamma(A, B, C, weights: Weights, *, Bf=None, objective: str = "stacked",
                     reg: float = 1e-4, outer_states: Sequence = (),
                     state_names: Sequence[str] | None = None,
                     gamma_hint: Sequence[float] | None = None, method: str = "fi",
                     noise: float = 1e-4) -> float:
    """Full-order H∞ optimum of the objective's generalized plants: a lower bound.

    The controller measures ``x_b`` and ``e_b`` exactly, hence also ``r_b = e_b + C x_b``, and
    the weights' states are driven by measured signals only, so a full-order controller can
    reconstruct them: the problem of each channel is a full-information problem, and its
    optimum is computed exactly from the full-information Riccati condition (``method="fi"``,
    `_fi_feasible`). ``method="hinfsyn"`` instead runs ``control.hinfsyn`` on each channel with
    ``noise``-level process and measurement noise added (SB10AD needs D21 of full row rank),
    verified, with a bisection of SB10AD's suboptimal mode as fallback (`_hinfsyn_gamma`); that
    value is an achieved norm of a slightly harder problem, so it is at or above the
    noise-free optimum.

    Parameters
    ----------
    A, B, C, Bf, weights, objective
        As in `generalized_plants`.
    reg : float
        ε of ``ε u_b`` for channels without a control weight (D12 rank deficient).
    outer_states, state_names : sequence
        States removed as in `synthesize`.
    gamma_hint : sequence of float, optional
        An achievable γ per channel (e.g. a structured design's), to start the bisection.
    method : {"fi", "hinfsyn"}
        See above.
    noise : float
        Noise level for ``method="hinfsyn"``.

    Returns
    -------
    float
        ``max_i γ_full,i`` over the channels.
    """
    plant, _ = reduce(check_plant(A, B, C, Bf), outer_states, state_names)
    check_weights(weights, plant.C.shape[0], plant.B.shape[1])
    if method not in ("fi", "hinfsyn"):
        raise ValueError(f"method must be 'fi' or 'hinfsyn', got {method!r}")
    chans = objective_channels(plant, weights, objective, reg,
                               noise if method == "hinfsyn" else 0.0)
    hints = list(gamma_hint) if gamma_hint is not None else [None] * len(chans)
    if len(hints) != len(chans):
        raise ValueError(f"gamma_hint needs {len(chans)} entries, got {len(hints)}")
    if method == "fi":
        return max(_fi_gamma(ch, h) for ch, h in zip(chans, hints, strict=True))
    return max(_hinfsyn_gamma(ch, h if h is not None else 1.0)
               for ch, h in zip(chans, hints, strict=True))


def loop_transfer(A, B, C, Kb, Kf, *, input_names=None) -> control.StateSpace:
    """Loop broken at the plant input: ``L(s) = (K_b + K_f C)(sI − A)⁻¹B`` (negative feedback).

    Parameters
    ----------
    A, B, C, Kb, Kf : array_like
        Plant and gains.
    input_names : sequence of str, optional
        Names of the plant inputs.

    Returns
    -------
    control.StateSpace
    """
    A, B, C = as2d(A, "A"), as2d(B, "B"), as2d(C, "C")
    Kx = as2d(Kb, "Kb") + as2d(Kf, "Kf") @ C
    nu = B.shape[1]
    names = list(input_names) if input_names is not None else [f"u[{i}]" for i in range(nu)]
    return control.ss(A, B, Kx, np.zeros((nu, nu)), inputs=names,
                      outputs=[f"{s}_fb" for s in names], name="L_input")
