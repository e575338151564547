"""Structured static H∞ synthesis of the inner (velocity) loop, section 3.1, eqs. (21)–(27).

Pure NumPy/SciPy/python-control (no JAX): a design-time tool, off the simulation loop.

Architecture (eqs. 21–24)
-------------------------
Plant ``ẋ_b = A x_b + B u_b + B_f f``, ``y_b = C x_b`` (eq. 21; the paper writes ``+ f`` on all
nine states, which is ``B_f = I``, the default of `synthesize`;
`tandemarm.control.composite.design_inner` uses
`paper_disturbance_matrix`, the six dynamic rows ``[u̇ v̇ ẇ ṗ q̇ ṙ]``, because the kinematic
rows ``φ̇ θ̇ ψ̇`` carry no force or moment). With ``e_b = r_b − y_b`` (eq. 22) the
controller is static,

    u_b = K_f e_b − K_b x_b = [K_f  −K_b] [e_b; x_b]                                   (eq. 24)

(eq. 24 prints ``K_st = blkdiag(K_f, −K_b)``, which has 8 outputs for the 4 inputs: the sum,
i.e. the row block ``[K_f  −K_b]``, is what is meant). The closed loop is
``ẋ = (A − B K_b − B K_f C) x + B K_f r_b + B_f f``.

Constraints (eq. 27) and the objective
--------------------------------------
``‖W_e T_{r→e}‖∞ < 1``, ``‖W_b T_{r→y}‖∞ < 1``, ``‖W_f T_{f→y}‖∞ < 1``, ``‖W_u T_{r→u}‖∞ < 1``.

Two objectives are offered:

* ``objective="stacked"`` (default), eq. (26) with a single ``‖W_Δ T_Δ‖∞``: the three
  constraints driven by ``r_b`` are stacked vertically into one channel
  ``r_b → [W_e e_b; W_b y_b; W_u u_b]`` and the disturbance constraint is a second channel
  ``f → W_f y_b`` on a separate copy of the plant. ``J = max(‖r-channel‖∞, ‖f-channel‖∞)``.
  Each eq.-27 norm is a sub-block of one channel, so ``J < 1`` implies all four constraints.
  The copies are needed because a single plant driven by ``[r_b; f]`` would also contain the
  cross terms ``W_e T_{f→e} = −W_e T_{f→y}``, ``W_u T_{f→u}`` …, which eq. (27) does not ask
  for (and ``W_e``'s large DC gain would make them dominate).
* ``objective="max"``: ``J = max_i ‖W_i T_i‖∞`` over the four constraints separately (each its
  own channel), the multi-objective reading of eq. (27); ``J_max ≤ J_stacked ≤ √3 J_max``.

Full-order lower bound
----------------------
For either objective, ``J`` is the H∞ norm of the block-diagonal operator of its channels, i.e.
of a generalized plant ``P = diag(P_1, …, P_k)`` (one plant copy per channel; exogenous inputs
``[r_b]`` or ``[f]``, performance outputs the weighted signals, measurements ``[e_b; x_b]``)
closed by the structured controller ``diag(K, …, K)``. A full-order controller on ``P`` may use
a different dynamic controller per copy, so its optimum is ``γ_full = max_i γ_full,i`` with
``γ_full,i`` the full-order optimum of channel i, and ``γ_full ≤ J(K)`` for every static ``K``.

The measurements are noise-free: the controller knows ``x_b`` and ``r_b = e_b + C x_b``, and the
weights' states are driven by known signals only, so a dynamic controller can reconstruct them.
Each channel is therefore a *full-information* problem, whose optimum follows from one Riccati
equation (Zhou, Doyle & Glover 1996, ch. 17), computed by bisection (`full_order_gamma`,
``method="fi"``, the default). Channels without a control weight (``D12 = 0``, e.g. ``f → W_f
y_b``) get the output ``ε u_b`` (``ε = reg = 1e-4``) so that ``D12`` has full column rank; the
structured controller is evaluated on that same problem too (``gamma_reg``), so
``γ_full ≤ gamma_reg`` holds exactly and ``gamma_reg − J = O(ε)``. As an independent check,
``method="hinfsyn"`` runs ``control.hinfsyn`` (SLICOT SB10AD), which also needs ``D21`` of full
row rank, on each channel with ``1e-4`` process and measurement noise added, and verifies the
closed loop it returns; where SB10AD's own γ iteration misbehaves (it does on the cheap-control
channel ``f → W_f y_b``) its suboptimal mode is bisected instead (``gamma_hinfsyn``). On the
paper's problem both agree with the Riccati value to about 1e-6.

Weights chosen for this vehicle (`default_weights`)
---------------------------------------------------
Signals: ``y_b = [u v w r]`` in m/s and rad/s, ``u_b`` the normalized inputs of eq. (16). The
outer PD of eq. (28) (kp ≈ 0.9 s⁻¹, kd ≈ 1) gives position responses of 2.5–4 s (section 4);
the inner loop is chosen 2–3× faster than that outer loop, and the heave and yaw channels,
which the inputs drive directly (``B(w, u_alt) = −20.9``, ``B(r, u_yaw) = 3.40``), faster than
the translational ones, which act through the attitude (a third-order chain ``u_pit → q → θ →
u``).

* ``W_e = diag((s/M + ω_b)/(s + ω_b A))`` (tracking, on ``e_b``): sensitivity below ``A = 0.02``
  (2 % steady-state error) at low frequency, crossing 1 near ``ω_b``, peak ``|S| < M = 2``
  (6 dB). ``ω_b = (1.0, 1.0, 2.0, 2.0)``
  rad/s for ``u, v, w, r``. (``|S| < 2`` means a classical gain margin ≥ 6 dB and phase margin
  ≥ 29° per loop.) A static gain has no integrator, so a small ``A`` is met only by
  making ``A − B K_b`` nearly singular in the tracked directions (the pure-gain analogue of
  integral action; the printed ``K_b`` does this for heave, audit M3). ``A = 0.02`` keeps
  that cancellation from being pushed to the limit.
* ``W_b = diag((s + ω_T/M_T)/(ε_T s + ω_T))`` (roll-off of ``T_{r→y}``): ``|T| < M_T = 1.25``
  at low frequency (little overshoot), ``|T| ≲ ω_T/ω`` beyond ``ω_T = 4 ω_b`` and
  ``|T| < ε_T = 0.2`` at high frequency: a bound on the closed-loop bandwidth.
* ``W_f = diag(k_f ω_f/(s + ω_f))`` (disturbance rejection, on ``y_b`` from ``f``): ``f`` are
  accelerations (m/s², rad/s²) entering ``u̇ … ṙ``; ``|T_{f→y}| < 1/k_f = 1`` s (a 1 m/s²
  constant disturbance moves the velocity by less than 1 m/s) up to ``ω_f = 2`` rad/s, then
  relaxed at 20 dB/decade (the arm's motion and gusts are low-frequency; the static loop has no
  integrator, so the DC rejection is what the gains buy).
* ``W_u = diag(1/u_max)`` (control effort, on ``u_b`` from ``r_b``, constant): the largest
  input per unit reference step at any frequency, ``u_max = (0.25, 1.5, 1.5, 1.5)``. For the
  direct channels this caps the gain ``K_f``: ``|B_33| u_max = 5.2`` rad/s (heave),
  ``|B_66| u_max = 5.1`` rad/s (yaw).

With these weights the paper's plant gives ``J ≈ 0.994`` (every constraint met) against a
full-order bound of ``0.9943``: the binding trade-off (tracking against effort and roll-off) is
one a static gain can already reach.

Optimizer (Apkarian & Noll, IEEE TAC 51(1), 2006; Lewis & Overton, Math. Prog. 141, 2013)
----------------------------------------------------------------------------------------
The free entries of ``K_f`` and ``K_b`` are the variables. Each channel is an LFT of the static
``K = [K_f  −K_b]``: ``T(s) = C_cl (sI − A_cl)⁻¹ B_cl + D_cl`` with ``A_cl = A + B2 K C2``,
``B_cl = B1 + B2 K D21``, ``C_cl = C1 + D12 K C2``, ``D_cl = D11 + D12 K D21``. At the peak
frequency ω₀ (exact, `tandemarm.control.analysis`) with top singular vectors ``u₀, v₀`` of
``T(jω₀)`` and ``Φ = (jω₀I − A_cl)⁻¹``,

    ∂σ_max/∂K_ij = Re( conj(a_i) b_j ),   a = (D12 + C_cl Φ B2)ᴴ u₀,   b = (C2 Φ B_cl + D21) v₀

(``dT = (D12 + C_cl Φ B2) dK (C2 Φ B_cl + D21)``), a Clarke subgradient of ``‖T‖∞`` (the
gradient where the peak is simple). ``J`` is minimized by BFGS with a weak-Wolfe bisection /
expansion line search (Lewis–Overton), which unlike a strong-Wolfe search copes with the kinks
of the max; points whose closed loop has spectral abscissa ``≥ −min_decay`` count as ``+inf`` in
the line search (internal stability is never lost). To stop the gains from growing toward
infinite bandwidth, ``pole_penalty · max(0, ρ/max_pole − 1)`` is added, ρ the largest
closed-loop pole modulus (derivative from the left and right eigenvectors); the default
``max_pole = 20`` rad/s is just above the fastest pole of the printed gains (18.3 rad/s), as the
identified model is not to be trusted far above its (unstated) fit band. Starts: the LQR gain
on ``(A, B)`` with ``Q = I, R = I``, then alternately LQR gains with random diagonal weights
(``Q_ii ∈ [10⁻², 10²]``, ``R_ii ∈ [10⁻¹, 10]``, log-uniform) and ±30 % random perturbations of
the first; the LQR ones get ``K_f`` from DC tracking (``K_f = [C(−A + B K_x)⁻¹B]⁻¹``,
``K_b = K_x − K_f C``, so ``T_{r→y}(0) = I``); an unstable perturbed start is skipped (its
objective is reported as inf). The variables are scaled by the magnitudes of
the start's entries (a diagonal preconditioner: the gains on angles are ~10³ times those on
velocities), which speeds BFGS up several-fold. Finally every constraint is re-evaluated by
`tandemarm.control.analysis.hinf_norm` on ``control.StateSpace`` products ``W_i T_i``.

States the inner loop does not feed back (``outer_states``)
-----------------------------------------------------------
In eq. (19) the column of ψ in ``A`` is zero: ψ influences nothing, it only integrates r.
Internal stability of the nine-state loop would need ψ feedback in ``K_b``, but then
``T_{r→e_r}(0) = 1`` (a constant yaw rate would make ψ grow), which contradicts any tracking
weight with ``A < 1`` on ``e_r`` (the printed ``K_b`` has ψ gains ≤ 8·10⁻⁴ and a pole at
−10⁻⁴, audit M4). `tandemarm.control.composite.design_inner` therefore passes
``outer_states=("psi",)``: ψ is
removed from the synthesis model (exact for every ``T_i``, which do not depend on it), its
``K_b`` column is zero, and its integrator is closed by the outer PD loop of eq. (28).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg
from slycot import sb10ad

from tandemarm.control.analysis import hinf_abcd, hinf_norm, spectral_abscissa

__all__ = [
    "CONSTRAINTS",
    "HinfResult",
    "Weights",
    "closed_loop_channels",
    "constraint_norms",
    "default_weights",
    "full_order_gamma",
    "generalized_plants",
    "loop_transfer",
    "lowpass_weight",
    "paper_disturbance_matrix",
    "rolloff_weight",
    "synthesize",
    "tracking_weight",
]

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


# ----------------------------------------------------------------------------- weights
def tracking_weight(bandwidth: float, peak: float = 2.0, dc_error: float = 0.02
                    ) -> control.TransferFunction:
    """First-order sensitivity weight ``(s/M + ω_b)/(s + ω_b A)``.

    Parameters
    ----------
    bandwidth : float
        ω_b (rad/s), where the bound ``1/|W|`` crosses 1.
    peak : float
        M, the high-frequency bound on ``|S|``.
    dc_error : float
        A, the low-frequency bound on ``|S|``.

    Returns
    -------
    control.TransferFunction
    """
    _check_pos(bandwidth=bandwidth, peak=peak, dc_error=dc_error)
    return control.tf([1.0 / peak, bandwidth], [1.0, bandwidth * dc_error])


def rolloff_weight(corner: float, peak: float = 1.25, hf_bound: float = 0.2
                   ) -> control.TransferFunction:
    """First-order complementary-sensitivity weight ``(s + ω_T/M_T)/(ε_T s + ω_T)``.

    Parameters
    ----------
    corner : float
        ω_T (rad/s), beyond which ``|T|`` must roll off.
    peak : float
        M_T, the low-frequency bound on ``|T|``.
    hf_bound : float
        ε_T, the high-frequency bound on ``|T|``.

    Returns
    -------
    control.TransferFunction
    """
    _check_pos(corner=corner, peak=peak, hf_bound=hf_bound)
    return control.tf([1.0, corner / peak], [hf_bound, corner])


def lowpass_weight(dc_gain: float, corner: float) -> control.TransferFunction:
    """First-order low-pass weight ``k ω_f/(s + ω_f)``.

    Parameters
    ----------
    dc_gain : float
        k, the weight at low frequency.
    corner : float
        ω_f (rad/s).

    Returns
    -------
    control.TransferFunction
    """
    _check_pos(dc_gain=dc_gain, corner=corner)
    return control.tf([dc_gain * corner], [1.0, corner])


def _check_pos(**kw):
    for k, v in kw.items():
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{k} must be a positive finite number, got {v!r}")


def _diag_ss(tfs: Sequence) -> control.StateSpace:
    """Block-diagonal StateSpace of SISO systems."""
    parts = [control.ss(t) for t in tfs]
    A = scipy.linalg.block_diag(*[np.asarray(p.A, float) for p in parts])
    B = scipy.linalg.block_diag(*[np.asarray(p.B, float) for p in parts])
    C = scipy.linalg.block_diag(*[np.asarray(p.C, float) for p in parts])
    D = np.diag([float(np.asarray(p.D)[0, 0]) for p in parts])
    n = A.shape[0]
    A = A.reshape(n, n)
    B = B.reshape(n, len(parts))
    C = C.reshape(len(parts), n)
    return control.ss(A, B, C, D)


@dataclass(frozen=True)
class Weights:
    """Weights of eq. (27), each a square ``control.StateSpace`` (stable, continuous-time).

    Attributes
    ----------
    We : control.StateSpace
        On ``e_b`` (ny×ny), tracking.
    Wb : control.StateSpace
        On ``y_b`` from ``r_b`` (ny×ny), roll-off.
    Wf : control.StateSpace
        On ``y_b`` from ``f`` (ny×ny), disturbance rejection.
    Wu : control.StateSpace
        On ``u_b`` from ``r_b`` (nu×nu), control effort.
    """

    We: control.StateSpace
    Wb: control.StateSpace
    Wf: control.StateSpace
    Wu: control.StateSpace

    @classmethod
    def diagonal(cls, We: Sequence, Wb: Sequence, Wf: Sequence, Wu: Sequence) -> Weights:
        """Build diagonal weights from per-channel SISO transfer functions or gains.

        Parameters
        ----------
        We, Wb, Wf, Wu : sequence
            One SISO ``TransferFunction``/``StateSpace`` or number per channel.

        Returns
        -------
        Weights
        """
        def conv(seq):
            return _diag_ss([control.tf([float(x)], [1.0]) if np.isscalar(x) else x
                             for x in seq])
        return cls(conv(We), conv(Wb), conv(Wf), conv(Wu))


def default_weights(
    bandwidths: Sequence[float] = (1.0, 1.0, 2.0, 2.0),
    *,
    peak_s: float = 2.0,
    dc_error: float = 0.02,
    peak_t: float = 1.25,
    rolloff_factor: float = 4.0,
    hf_t: float = 0.2,
    dist_gain: float = 1.0,
    dist_corner: float = 2.0,
    u_max: Sequence[float] = (0.25, 1.5, 1.5, 1.5),
) -> Weights:
    """The weights documented in the module docstring (channels u, v, w, r).

    Parameters
    ----------
    bandwidths : sequence of float
        Tracking bandwidths ω_b (rad/s) of u, v, w, r.
    peak_s, dc_error : float
        M and A of `tracking_weight`.
    peak_t, rolloff_factor, hf_t : float
        M_T, ω_T/ω_b and ε_T of `rolloff_weight`.
    dist_gain, dist_corner : float
        k_f and ω_f of `lowpass_weight` (W_f).
    u_max : sequence of float
        Per-input bound; ``W_u = diag(1/u_max)``.

    Returns
    -------
    Weights
    """
    bw = [float(b) for b in bandwidths]
    if len(u_max) != 4 or len(bw) != 4:
        raise ValueError("bandwidths and u_max need 4 entries (channels u, v, w, r)")
    _check_pos(**{f"u_max[{i}]": u for i, u in enumerate(u_max)})
    return Weights.diagonal(
        We=[tracking_weight(b, peak_s, dc_error) for b in bw],
        Wb=[rolloff_weight(rolloff_factor * b, peak_t, hf_t) for b in bw],
        Wf=[lowpass_weight(dist_gain, dist_corner) for _ in bw],
        Wu=[1.0 / u for u in u_max],
    )


def _weight_abcd(W, name: str, size: int, signal: str):
    """Validate a weight and return its (A, B, C, D); SISO weights are repeated on the
    diagonal."""
    if isinstance(W, control.TransferFunction) or np.isscalar(W):
        W = control.ss(control.tf([float(W)], [1.0]) if np.isscalar(W) else W)
    if not isinstance(W, control.StateSpace):
        raise ValueError(f"weight {name} must be a control.StateSpace or TransferFunction, "
                         f"got {type(W).__name__}")
    if not W.isctime():
        raise ValueError(f"weight {name} must be continuous-time")
    p, m = W.noutputs, W.ninputs
    if (p, m) == (1, 1) and size != 1:
        W = _diag_ss([W] * size)
        p, m = size, size
    if (p, m) != (size, size):
        raise ValueError(
            f"weight {name} must be {size}×{size} ({signal} has {size} channels) or SISO, "
            f"got {p}×{m}")
    A, B, C, D = (np.asarray(M, float) for M in (W.A, W.B, W.C, W.D))
    if A.size and spectral_abscissa(A) >= 0:
        raise ValueError(f"weight {name} must be stable, its poles are {np.linalg.eigvals(A)}")
    n = A.shape[0] if A.size else 0
    return A.reshape(n, n), B.reshape(n, m), C.reshape(p, n), D


# ----------------------------------------------------------------------------- plant data
@dataclass(frozen=True)
class _Plant:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Bf: np.ndarray


def _as2d(M, name):
    try:
        M = np.asarray(M, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric matrix") from None
    if M.ndim != 2:
        raise ValueError(f"{name} must be 2-D, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{name} has non-finite entries")
    return M


def _check_plant(A, B, C, Bf) -> _Plant:
    A, B, C = _as2d(A, "A"), _as2d(B, "B"), _as2d(C, "C")
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got {A.shape}")
    if B.shape[0] != n:
        raise ValueError(f"B must have {n} rows (A is {n}×{n}), got {B.shape}")
    if C.shape[1] != n:
        raise ValueError(f"C must have {n} columns (A is {n}×{n}), got {C.shape}")
    if Bf is None:
        Bf = np.eye(n)
    Bf = _as2d(Bf, "Bf")
    if Bf.shape[0] != n:
        raise ValueError(f"Bf must have {n} rows, got {Bf.shape}")
    return _Plant(A, B, C, Bf)


def paper_disturbance_matrix() -> np.ndarray:
    """``B_f`` for the 9-state model: ``f`` enters the six dynamic rows ``u̇ v̇ ẇ ṗ q̇ ṙ``.

    Returns
    -------
    numpy.ndarray
        9×6 selector.
    """
    return np.eye(9)[:, :6]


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


def _build_channel(plant: _Plant, weights: Weights, inp: str, parts, reg: float = 0.0,
                   noise: float = 0.0) -> _Channel:
    """Generalized plant of one channel (see module docstring)."""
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
        Aw, Bw, Cw, Dw_ = _weight_abcd(getattr(weights, wname), wname, size[sig],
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


def _channels(plant, weights, objective, reg=0.0, noise=0.0) -> list[_Channel]:
    if objective not in _SPECS:
        raise ValueError(f"objective must be one of {sorted(_SPECS)}, got {objective!r}")
    return [_build_channel(plant, weights, inp, parts, reg, noise)
            for inp, parts in _SPECS[objective]]


def _check_weights(weights: Weights, ny: int, nu: int) -> Weights:
    if not isinstance(weights, Weights):
        raise ValueError(f"weights must be a tandemarm.control.hinf.Weights, got "
                         f"{type(weights).__name__}")
    for name, size, sig in (("We", ny, "e_b"), ("Wb", ny, "y_b"), ("Wf", ny, "y_b"),
                            ("Wu", nu, "u_b")):
        _weight_abcd(getattr(weights, name), name, size, sig)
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
    p = _check_plant(A, B, C, Bf)
    A, B, C, Bf = p.A, p.B, p.C, p.Bf
    n, nu = B.shape
    ny = C.shape[0]
    Kb, Kf = _as2d(Kb, "Kb"), _as2d(Kf, "Kf")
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
    _check_weights(weights, ny, nu)
    T = closed_loop_channels(A, B, C, Kb, Kf, Bf=Bf)
    out = {}
    for name, _, sig, wname in CONSTRAINTS:
        W = getattr(weights, wname)
        size = nu if sig == "u" else ny
        Aw, Bw, Cw, Dw = _weight_abcd(W, wname, size, sig)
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
        Channel arrangement (module docstring).
    reg : float
        ε of the output ``ε u_b`` added to channels whose ``D12`` is rank deficient (0: none).
    noise : float
        Level of the process and measurement noise inputs added for ``hinfsyn`` (0: none).

    Returns
    -------
    list of control.StateSpace
    """
    p = _check_plant(A, B, C, Bf)
    _check_weights(weights, p.C.shape[0], p.B.shape[1])
    out = []
    for ch in _channels(p, weights, objective, reg, noise):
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
    plant, _ = _reduce(_check_plant(A, B, C, Bf), outer_states, state_names)
    _check_weights(weights, plant.C.shape[0], plant.B.shape[1])
    if method not in ("fi", "hinfsyn"):
        raise ValueError(f"method must be 'fi' or 'hinfsyn', got {method!r}")
    chans = _channels(plant, weights, objective, reg, noise if method == "hinfsyn" else 0.0)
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
    A, B, C = _as2d(A, "A"), _as2d(B, "B"), _as2d(C, "C")
    Kx = _as2d(Kb, "Kb") + _as2d(Kf, "Kf") @ C
    nu = B.shape[1]
    names = list(input_names) if input_names is not None else [f"u[{i}]" for i in range(nu)]
    return control.ss(A, B, Kx, np.zeros((nu, nu)), inputs=names,
                      outputs=[f"{s}_fb" for s in names], name="L_input")


# ----------------------------------------------------------------------------- optimizer
def _weak_wolfe(fg: Callable, x, f0, g0, d, c1=1e-4, c2=0.9, max_evals=40):
    """Weak-Wolfe bisection/expansion line search (Lewis & Overton 2013, sec. 4).

    Returns (t, x, f, g, ok). An infinite or NaN value counts as an Armijo failure.
    """
    gd = float(g0 @ d)
    lo, hi, t = 0.0, np.inf, 1.0
    best = (0.0, x, f0, g0)
    for _ in range(max_evals):
        xt = x + t * d
        ft, gt = fg(xt)
        if np.isfinite(ft) and ft < best[2]:
            best = (t, xt, ft, gt)
        if not np.isfinite(ft) or ft > f0 + c1 * t * gd:
            hi = t
        elif float(gt @ d) < c2 * gd:
            lo = t
        else:
            return t, xt, ft, gt, True
        t = 0.5 * (lo + hi) if np.isfinite(hi) else 2.0 * lo
    return (*best, False)


def _bfgs(fg: Callable, x0, *, max_iter=300, ftol=1e-7, patience=20):
    """BFGS (inverse-Hessian form) with the weak-Wolfe search, for nonsmooth objectives."""
    x = np.array(x0, dtype=float)
    f, g = fg(x)
    if not np.isfinite(f):
        return x, f, 0
    nx = x.size
    gn = np.linalg.norm(g)
    H = np.eye(nx) * (0.1 * max(np.linalg.norm(x), 1.0) / max(gn, 1e-12))
    hist = [f]
    it = 0
    for it in range(1, max_iter + 1):
        d = -H @ g
        if not float(g @ d) < 0:
            H = np.eye(nx) * (0.1 * max(np.linalg.norm(x), 1.0) / max(np.linalg.norm(g), 1e-12))
            d = -H @ g
        t, x1, f1, g1, ok = _weak_wolfe(fg, x, f, g, d)
        if t == 0.0:
            break
        s, y = x1 - x, g1 - g
        sy = float(s @ y)
        if sy > 1e-16 * np.linalg.norm(s) * np.linalg.norm(y):
            if it == 1:
                H = np.eye(nx) * (sy / float(y @ y))
            rho = 1.0 / sy
            Hy = H @ y
            H = H - rho * (np.outer(s, Hy) + np.outer(Hy, s)) + (
                rho * rho * float(y @ Hy) + rho) * np.outer(s, s)
        x, f, g = x1, f1, g1
        hist.append(f)
        if len(hist) > patience and hist[-patience - 1] - f <= ftol * max(abs(f), 1e-12):
            break
        if np.linalg.norm(g) < 1e-10:
            break
        if not ok and len(hist) > 2 and hist[-2] - f <= ftol * max(abs(f), 1e-12):
            break
    return x, f, it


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


def _reduce(plant: _Plant, outer_states, state_names):
    """Remove states that influence nothing (zero column in A and C)."""
    n = plant.A.shape[0]
    idx = []
    for s in outer_states:
        if isinstance(s, str):
            if state_names is None or s not in state_names:
                raise ValueError(f"outer state {s!r} is not a state name "
                                 f"(names: {state_names})")
            idx.append(list(state_names).index(s))
        else:
            if not 0 <= int(s) < n:
                raise ValueError(f"outer state index {s} out of range 0..{n - 1}")
            idx.append(int(s))
    for j in idx:
        if np.any(plant.A[:, j] != 0) or np.any(plant.C[:, j] != 0):
            raise ValueError(
                f"state {j} cannot be left to the outer loop: its column in A or C is "
                "nonzero, so it affects the inner-loop dynamics")
    keep = [i for i in range(n) if i not in idx]
    red = _Plant(plant.A[np.ix_(keep, keep)], plant.B[keep], plant.C[:, keep],
                 plant.Bf[keep])
    return red, keep


def _check_stabilizable(plant: _Plant, min_decay: float):
    A, B = plant.A, plant.B
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if lam.real >= -min_decay:
            M = np.hstack([A - lam * np.eye(n), B])
            s = np.linalg.svd(M, compute_uv=False)
            if s[-1] <= 1e-9 * max(s[0], 1.0):
                raise ValueError(
                    f"the plant mode at λ = {lam:.6g} is not stabilizable by u (PBH rank test "
                    f"on [A − λI, B]); no static gain can place it below Re = −{min_decay}")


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
        See the module docstring.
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
    full = _check_plant(A, B, C, Bf)
    n_full = full.A.shape[0]
    nu, ny = full.B.shape[1], full.C.shape[0]
    if weights is None:
        if (nu, ny) != (4, 4):
            raise ValueError("default weights need a 4-input, 4-output plant; pass weights")
        weights = default_weights()
    _check_weights(weights, ny, nu)
    if int(n_starts) < 1:
        raise ValueError(f"n_starts must be ≥ 1, got {n_starts}")
    _check_pos(max_pole=max_pole, min_decay=min_decay, pole_penalty=pole_penalty)
    plant, keep = _reduce(full, outer_states, state_names)
    _check_stabilizable(plant, min_decay)
    n = plant.A.shape[0]
    kf_mask = np.ones((nu, ny), bool) if kf_mask is None else np.asarray(kf_mask, bool)
    kb_mask = np.ones((nu, n), bool) if kb_mask is None else np.asarray(kb_mask, bool)
    if kf_mask.shape != (nu, ny) or kb_mask.shape != (nu, n):
        raise ValueError(f"kf_mask must be {nu}×{ny} and kb_mask {nu}×{n} (reduced states)")

    channels = _channels(plant, weights, objective)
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

        z, f, _ = _bfgs(fs, th0 / sig, max_iter=max_iter)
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
        gregs = [hinf_norm(ch.closed(K))[0] for ch in _channels(plant, weights, objective, reg)]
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


