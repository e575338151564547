"""L1 adaptive auxiliary loop of section 3.2, eqs. (29)–(56): design, analysis and a sampled
JAX implementation.

Design and analysis (`inner_loop`, `design`, `l1_conditions`, `performance_bounds`,
`stability_limit`) are NumPy/SciPy/python-control, off the loop. The sampled controller
(`discretize` → `L1Params`, `init`, `step`) is pure JAX, usable inside ``jax.lax.scan`` and
``jax.vmap``, following the block convention of DESIGN.md: ``init(params) -> state``,
``step(params, state, measurement, reference) -> (state, command)``.

Architecture (Figure 15)
------------------------
The adaptive loop sits between the outer PD and the inner H∞ loop: its input is the PD output
``r_b = [u_ref v_ref w_ref r_ref]``, its output ``u_ad`` is the reference of the inner closed
loop (29)

    ẋ = A_ad x + B_ad u_ad + f,  y = C x,
    A_ad = A − B (K_b + K_f C),  B_ad = B K_f                                        (eq. 29)

with ``f`` the arm's wrench as accelerations on the state derivatives. It consists of the state
predictor (31), the gradient adaptive law with projection (36) and the filtered control law

    u_ad(s) = C(s) (K_g r_b(s) − F_1(s) f̂(s)),   K_g = −(C A_ad⁻¹ B_ad)⁻¹,
    F_1 = H_1⁻¹ C H_0,  H_0 = (sI − A_ad)⁻¹,  H = H_0 B_ad,  H_1 = C H               (eq. 38)

so that the output effect of ``f`` is cancelled through C(s) (C(0) = I: exactly at DC).

ψ and the slow mode
-------------------
ψ enters no equation of the hover model (the ψ column of A in eq. 19 is zero) and is not
measured by ``C``; the inner loop leaves it to the outer loop's ψ PD. `inner_loop` therefore
takes ``drop_states``: the columns of ``K_b`` of dropped states are set to zero (the inner loop
does not feed them back; `composite.design_inner` already returns a zero ψ column) and their
rows and columns are removed, which is exact because no kept state depends on them. Kept, ψ
would make ``A_ad`` singular (H∞ design) or give it the ≈ −7e-5 mode of the printed gains
(``K_b[:, ψ] ~ 1e-4``), where ``λ_max(P)`` of eq. (34) ≈ 7e3 and the gradient law is stiff;
it would also put an invariant zero of ``(A_ad, B_ad, C)`` at s = 0 (ψ's column of the Rosenbrock
matrix vanishes at s = 0, and state feedback keeps invariant zeros), so ``H_1⁻¹`` and ``F_1``
would have a pole at 0 and no stable realization exists: `design` refuses it with a ValueError.
(With ψ kept and the printed gains, the semi-implicit law below would need ``T_s < 0.76`` ms
at Γ = 1000.) With ψ dropped, the printed gains (K_f columns 1↔3 swapped) give eigenvalues
−0.9998 … −18.3 and ``λ(P) ∈ [0.027, 6.28]``; the removed ψ feedback has norm 1e-3 and moves
the other eigenvalues by < 1e-4.

Paper audit notes: (i) the text after eq. (56) says "C is an identity matrix", which would make
``H_1 = H`` 9×4 and not invertible; eq. (38) only makes sense with the 4×9 output matrix of
eq. (21), used here. (ii) Condition (39b) cannot hold for the printed C(s) (see below). (iii)
The 1/√Γ law of eq. (51) is an upper bound; the actual peak error follows it only once
``√(Γ λ_min(P)) ≫ ‖A_ad‖`` (Γ ≳ 1e5 here): at Γ = 1e2…1e4 it falls like Γ^-0.2…Γ^-0.4.
(iv) With realistic arm bounds (`arm_disturbance_bound`) the bound (51) at Γ = 1000 is
~350 (m/s, rad/s): true but vacuous. (v) For large Γ each error mode is damped by about
``½ vᵀ A_ad v`` (v an eigenvector of P), so the weak drag damping of u, v (−0.0876 s⁻¹) leaves
the gradient law with a slowest error mode near −0.08 s⁻¹ at Γ = 1000, which a larger Γ does not
speed up; the piecewise-constant law has none (deadbeat).

Properness of C(s) F_1(s) (relative degrees)
--------------------------------------------
``H_1`` is square (4×4). Its rows have relative degrees r = (3, 3, 1, 1): u and v are reached
through the attitude (``u̇ = −g θ``, ``θ̇ = q``, ``q̇ ∝ u``), w and r directly, structurally,
whatever the gains (``B`` has zero u, v, φ, θ rows). The decoupling matrix
``D* = [C_i A^{r_i−1} B_ad]`` is invertible and ``Σ r_i = 8 = n``: ``(A_ad, B_ad, C)`` has
**no finite transmission zeros**, ``H_1⁻¹(s)`` is a polynomial matrix of degree 3 and
``F_1(s)`` one of degree 2 (the input that cancels f's output effect is a combination of f, ḟ,
f̈). Hence, with the paper's C(s) (relative degree 2):

* ``C(s) F_1(s)`` is proper but not strictly proper (biproper, ``D = ω_n² F_1,2``): realized
  exactly with the filter's 2 states per channel (8 states), minimal;
* ``C(s) H_1⁻¹(s)`` is **improper** (it grows like s): ``‖C(s) H_1⁻¹(s)‖_L1 = ∞`` and
  condition (39b) fails, as does the input bound (55); the state bound (54) uses
  ``H C(s) H_1⁻¹ C``, which is proper. A filter of relative degree ≥ 3 (`lowpass_filter`
  with ``extra_order ≥ 1``) makes ``C(s) H_1⁻¹`` proper and (39b) finite.

In general (`design`), ``H_1⁻¹`` and ``F_1`` are built from the normal form of
``(A_ad, B_ad, C)`` (Isidori): with ``T`` the stacked rows ``C_i A^k`` (k < r_i) and ``W`` a
basis of the zero dynamics with ``W B_ad = 0``, the input that makes ``y`` follow ``y_d``
under the disturbance ``f`` is ``u = D*⁻¹(y_d^{(r)} − E x − Σ_j C_i A^{r_i−1−j} f^{(j)})``
(``E_i = C_i A^{r_i}``) with ``T x`` fixed by ``y_d``, ``f`` and their derivatives and the zero
dynamics ``η̇ = W A x + W f``; this gives ``H_1⁻¹`` (input ``y_d``) and ``−F_1`` (input ``f``)
as a polynomial matrix plus a strictly proper part whose poles are the transmission zeros
(``eig(W A S_W)``). ``C(s)·(polynomial + strictly proper)`` is realized without a descriptor
system: for ``G = C_g (sI − A_g)⁻¹ B_g``,
``G(s) s^k P_k = C_g (sI − A_g)⁻¹ A_g^k B_g P_k + Σ_{j<k} s^j C_g A_g^{k−1−j} B_g P_k``; the
product is proper iff the coefficients of ``s^j``, j ≥ 1, vanish (checked), and the s⁰
coefficient is the feedthrough. Transmission zeros in the closed right half-plane make
``H_1⁻¹`` unstable: `design` raises a ValueError that lists them.

Discretization at the controller sample time ``T_s`` (default 0.01 s)
--------------------------------------------------------------------
The predictor is discretized exactly for a zero-order-held ``u_ad`` and ``f̂``:
``x̂_{k+1} = E x̂_k + Φ (B_ad u_k + f̂)``, ``E = e^{A_ad T_s}``,
``Φ = A_ad⁻¹(E − I) = ∫_0^{T_s} e^{A_ad τ} dτ``. With the plant sampled the same way, the
prediction error ``x̃ = x̂ − x`` obeys ``x̃_{k+1} = E x̃_k + Φ f̃`` for a constant ``f``
whatever ``u`` is, so the closed loop is stable iff ``A_ad``, the filter and the error map are.
Adaptive laws (``law``/``integrator`` of `discretize`):

* ``"gradient"``, ``integrator="implicit"`` (default): backward Euler of eq. (36) on the error
  dynamics, ``f̂_{k+1} = f̂_k − M x̃⁻``, ``M = (I + T_s Γ P Φ)⁻¹ T_s Γ P``, x̃⁻ the a-priori
  error, then the predictor is corrected a posteriori with ``f̂_{k+1}``. Error map
  ``f̃⁺ = (I + KPΦ)⁻¹ (f̃ − KPE x̃)``, ``x̃⁺ = E x̃ + Φ f̃⁺`` (``K = T_s Γ``); on each
  eigen-direction p of P with ``E ≈ I``, ``Φ ≈ T_s``, its eigenvalues have
  ``|λ|² = det = 1/(1 + Γ T_s² p) < 1``: stable for every ``T_s`` (verified on the full
  matrices by `spectral_radius`). As ``Γ T_s → ∞`` it tends to the deadbeat estimate
  ``f̂ = Φ⁻¹(x_{k+1} − E x̂_k − Φ B_ad u_k)``, which is unbiased for constant ``f``.
* ``"gradient"``, ``integrator="semi_implicit"``: symplectic Euler, the latest a-priori error
  drives the update: ``x̃⁺ = E x̃ + Φ f̃``, ``f̃⁺ = f̃ − K P x̃⁺``. Per direction,
  ``trace = 2 − Γ T_s² p``, ``det = 1`` (plus the small damping of E): bounded iff
  ``T_s < 2/√(Γ λ_max(P))`` (≈ 0.025 s at Γ = 1000, λ_max(P) = 6.28; `stability_limit`
  gives the exact value from the full matrices). The explicit (forward) Euler update with the
  previous error is also analysed (``integrator="explicit"`` in `error_map`): ``det ≈ 1 +
  Γ T_s² p > 1``, so it needs a ``T_s`` small enough for ``A_ad``'s damping to win.
* ``"piecewise_constant"``: ``f̂_k = −Φ⁻¹ E x̃_k`` (the literature's flight-code law). Its error
  map is deadbeat (``x̃_{k+1} = −Φ f``, spectral radius 0) for every ``T_s``; for a constant
  ``f`` it converges to ``f̂ = E f = e^{A_ad T_s} f`` (a bias ``(E − I) f = O(T_s ‖A_ad f‖)``).

The projection (Pomet & Praly 1992; Hovakimyan & Cao 2010, App. B) is applied to each
increment: ``f̂_{k+1} = f̂_k + Proj(f̂_k, Δ)`` (Proj is positively homogeneous in its second
argument), followed by a radial clip to ``‖f̂‖ ≤ θ_max`` that the continuous-time operator
guarantees but one discrete step can overshoot. The control law (38) is one state-space system
with inputs ``[r_b; f̂]`` discretized by exact ZOH (default; exact for the held f̂ and r_b) or
Tustin; both keep a stable filter stable for every ``T_s``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import control
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.signal

from tandemarm import published as pub
from tandemarm.params import load_params

__all__ = [
    "DisturbanceBound",
    "InnerLoop",
    "L1Design",
    "L1Params",
    "L1State",
    "arm_disturbance_bound",
    "cf1_direct",
    "cf1_realization_error",
    "continuous_law",
    "design",
    "discretize",
    "error_map",
    "init",
    "inner_loop",
    "l1_conditions",
    "l1_norm",
    "lowpass_filter",
    "paper_inner_loop",
    "performance_bounds",
    "projection",
    "spectral_radius",
    "stability_limit",
    "step",
    "wrench_to_f",
]

_HURWITZ_TOL = 1e-9


# ----------------------------------------------------------------------------------------
# inner closed loop, eq. (29)


@dataclass(frozen=True)
class InnerLoop:
    """The inner closed loop (29) ``ẋ = A x + B u_ad + f``, ``y = C x`` on the kept states.

    Attributes
    ----------
    A, B, C : numpy.ndarray
        ``A_ad`` (n×n), ``B_ad`` (n×m), ``C`` (p×n) restricted to the kept states.
    keep : tuple of int
        Indices of the kept states in the full state vector (the measurement of `step`).
    n_full : int
        Size of the full state vector.
    state_names : tuple of str
        Names of the kept states.
    dropped : tuple of str
        Names of the dropped states.
    dropped_gain : float
        Frobenius norm of the ``K_b`` columns set to zero by dropping (0 if none was nonzero).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    keep: tuple[int, ...]
    n_full: int
    state_names: tuple[str, ...]
    dropped: tuple[str, ...] = ()
    dropped_gain: float = 0.0


def inner_loop(A, B, C, Kb, Kf, *, drop_states: Sequence[str | int] = (),
               state_names: Sequence[str] | None = None) -> InnerLoop:
    """Close the basic controller ``u_b = K_f (r_b − C x) − K_b x`` (eq. 24) into eq. (29).

    ``A_ad = A − B (K_b + K_f C)``, ``B_ad = B K_f``, output ``C``.

    Parameters
    ----------
    A, B, C : array_like
        Plant (n×n, n×m, p×n), e.g. `tandemarm.published` ``A, B, C`` of eqs. (19), (21).
    Kb, Kf : array_like
        Static gains (m×n, m×p) of eq. (24), e.g. from
        ``tandemarm.control.composite.design_inner()``.
    drop_states : sequence of str or int
        States the inner loop leaves to the outer loop (e.g. ``("psi",)``). Their ``K_b``
        columns are set to zero and their rows and columns removed. Allowed only if no kept
        state depends on them (``A[keep, drop] = 0``) and ``C`` does not measure them, so
        that the reduction is exact. ``dropped_gain`` reports the gain removed.
    state_names : sequence of str, optional
        Names of the n states (default `tandemarm.published.STATE_NAMES` for n = 9, else
        ``x0, x1, …``), used to resolve names in ``drop_states``.

    Returns
    -------
    InnerLoop
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    Kb = np.array(Kb, dtype=float)
    Kf = np.asarray(Kf, dtype=float)
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n or C.shape[1] != n:
        raise ValueError(f"inconsistent plant shapes A{A.shape} B{B.shape} C{C.shape}")
    m, p = B.shape[1], C.shape[0]
    if Kb.shape != (m, n) or Kf.shape != (m, p):
        raise ValueError(f"Kb must be {m}×{n} and Kf {m}×{p}, got {Kb.shape} and {Kf.shape}")
    if state_names is None:
        if n == 9:
            state_names = pub.STATE_NAMES
        else:
            state_names = tuple(f"x{i}" for i in range(n))
    names = tuple(str(s) for s in state_names)
    if len(names) != n:
        raise ValueError(f"state_names must have {n} entries, got {len(names)}")
    drop = []
    for d in drop_states:
        if isinstance(d, int | np.integer):
            if not 0 <= int(d) < n:
                raise ValueError(f"drop_states index {d} out of range 0..{n - 1}")
            drop.append(int(d))
        elif d in names:
            drop.append(names.index(d))
        else:
            raise ValueError(f"unknown state {d!r} in drop_states; states are {names}")
    drop = sorted(set(drop))
    keep = [i for i in range(n) if i not in drop]
    scale = max(1.0, float(np.abs(A).max()))
    if drop:
        if np.abs(A[np.ix_(keep, drop)]).max() > 1e-12 * scale:
            raise ValueError(
                f"cannot drop {[names[i] for i in drop]}: kept states depend on them "
                "(A[keep, drop] ≠ 0), the reduction would not be exact")
        if np.abs(C[:, drop]).max() > 0.0:
            raise ValueError(f"cannot drop {[names[i] for i in drop]}: C measures them")
    dropped_gain = float(np.linalg.norm(Kb[:, drop])) if drop else 0.0
    Kb[:, drop] = 0.0
    Acl = A - B @ (Kb + Kf @ C)
    Bcl = B @ Kf
    ix = np.ix_(keep, keep)
    return InnerLoop(A=Acl[ix].copy(), B=Bcl[keep].copy(), C=C[:, keep].copy(),
                     keep=tuple(keep), n_full=n, state_names=tuple(names[i] for i in keep),
                     dropped=tuple(names[i] for i in drop), dropped_gain=dropped_gain)


def paper_inner_loop(kf_variant: str = "swap_columns_13",
                     drop_states: Sequence[str] = ("psi",)) -> InnerLoop:
    """`inner_loop` with the printed plant (eq. 19) and gains (eq. 28).

    Parameters
    ----------
    kf_variant : str
        Reading of ``K_f`` (`tandemarm.published.kf_variant`); the default column swap is the
        one that stabilizes the printed loop (audit M2).
    drop_states : sequence of str
        Default ``("psi",)`` (module docstring).

    Returns
    -------
    InnerLoop
    """
    return inner_loop(pub.A, pub.B, pub.C, pub.KB, pub.kf_variant(kf_variant),
                      drop_states=drop_states, state_names=pub.STATE_NAMES)


# ----------------------------------------------------------------------------------------
# the low-pass filter C(s)


def lowpass_filter(m: int = 4, omega_n: float = 5.0, zeta: float = 0.6, *,
                   extra_order: int = 0, extra_pole: float | None = None) -> control.StateSpace:
    """Diagonal filter ``C(s) = c(s) I_m``, ``c = ω_n²/(s² + 2ζω_n s + ω_n²) · (a/(s+a))^k``.

    The defaults give the paper's ``25/(s² + 6s + 25)`` (eq. 56). ``extra_order = k ≥ 1`` adds
    first-order lags at ``a = extra_pole`` (default ``2 ω_n``), raising the relative degree to
    ``2 + k``: with k ≥ 1, ``C(s) H_1⁻¹(s)`` is proper for the paper's loop (module docstring).

    Parameters
    ----------
    m : int
        Number of channels.
    omega_n, zeta : float
        Natural frequency (rad/s, > 0) and damping (> 0) of the second-order section.
    extra_order : int
        Number of extra first-order sections (≥ 0).
    extra_pole : float, optional
        Their pole ``a`` in rad/s (> 0).

    Returns
    -------
    control.StateSpace
        Minimal, block diagonal, ``(2 + k) m`` states, ``D = 0``, ``C(0) = I``.
    """
    if not (isinstance(m, int | np.integer) and m >= 1):
        raise ValueError(f"m must be a positive integer, got {m!r}")
    if not (np.isfinite(omega_n) and omega_n > 0 and np.isfinite(zeta) and zeta > 0):
        raise ValueError(f"omega_n and zeta must be positive, got {omega_n!r}, {zeta!r}")
    if not (isinstance(extra_order, int | np.integer) and extra_order >= 0):
        raise ValueError(f"extra_order must be a non-negative integer, got {extra_order!r}")
    a = 2.0 * omega_n if extra_pole is None else float(extra_pole)
    if not (np.isfinite(a) and a > 0):
        raise ValueError(f"extra_pole must be positive, got {extra_pole!r}")
    k = int(extra_order)
    ns = 2 + k
    # chain: second-order section (companion), then k lags driven by its output
    As = np.zeros((ns, ns))
    As[0, 1] = 1.0
    As[1, 0], As[1, 1] = -omega_n**2, -2.0 * zeta * omega_n
    bs = np.zeros(ns)
    bs[1] = omega_n**2
    prev = 0
    for j in range(k):
        i = 2 + j
        As[i, prev], As[i, i] = a, -a
        prev = i
    cs = np.zeros(ns)
    cs[prev] = 1.0
    Af = np.kron(np.eye(m), As)
    Bf = np.kron(np.eye(m), bs[:, None])
    Cf = np.kron(np.eye(m), cs[None, :])
    return control.ss(Af, Bf, Cf, np.zeros((m, m)))


def _check_filter(lowpass, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate C(s): m×m, strictly proper, stable, C(0) = I (eq. 39a)."""
    if isinstance(lowpass, control.TransferFunction):
        num, den = lowpass.num, lowpass.den
        for i in range(len(num)):
            for j in range(len(num[i])):
                nn = np.trim_zeros(np.atleast_1d(np.asarray(num[i][j], float)), "f")
                dd = np.trim_zeros(np.atleast_1d(np.asarray(den[i][j], float)), "f")
                if nn.size and nn.size >= dd.size:
                    raise ValueError(f"C(s) must be strictly proper (eq. 39): entry ({i},{j}) "
                                     f"has numerator degree {nn.size - 1} ≥ denominator "
                                     f"degree {dd.size - 1}")
        lowpass = control.minreal(control.ss(lowpass), verbose=False)
    if not isinstance(lowpass, control.StateSpace):
        raise TypeError(f"C(s) must be a control.StateSpace or TransferFunction, "
                        f"got {type(lowpass)}")
    if not lowpass.isctime():
        raise ValueError("C(s) must be a continuous-time system")
    Ag, Bg, Cg, Dg = (np.asarray(M, float) for M in (lowpass.A, lowpass.B, lowpass.C,
                                                        lowpass.D))
    if Dg.shape != (m, m):
        raise ValueError(f"C(s) must be {m}×{m} (one channel per input of B_ad), "
                         f"got {Dg.shape}")
    if np.abs(Dg).max() > 0.0:
        raise ValueError("C(s) must be strictly proper (eq. 39): its feedthrough D is "
                         f"nonzero (max |D| = {np.abs(Dg).max():.3g})")
    if Ag.size == 0:
        raise ValueError("C(s) has no states: a strictly proper filter with C(0) = I "
                         "needs dynamics")
    sa = float(np.max(np.linalg.eigvals(Ag).real))
    if sa >= -_HURWITZ_TOL:
        raise ValueError(f"C(s) must be stable: a pole has real part {sa:.3g} ≥ 0")
    dc = -Cg @ np.linalg.solve(Ag, Bg)
    err = float(np.abs(dc - np.eye(m)).max())
    if err > 1e-9:
        raise ValueError(f"C(s) must have C(0) = I (eq. 39): max |C(0) − I| = {err:.3g}")
    return Ag, Bg, Cg


# ----------------------------------------------------------------------------------------
# structure at infinity and the inverse of H1


def _relative_degrees(A, B, C, tol: float = 1e-10) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Row relative degrees r_i, decoupling matrix D* (rows C_i A^{r_i−1} B), E (C_i A^{r_i})."""
    n = A.shape[0]
    nA = max(1.0, float(np.linalg.norm(A, 2)))
    nB = float(np.linalg.norm(B, 2))
    r, Dst, E = [], [], []
    for i in range(C.shape[0]):
        ci = C[i]
        scale = float(np.linalg.norm(ci)) * nB
        row = ci.copy()
        for k in range(1, n + 1):
            v = row @ B
            if np.linalg.norm(v) > tol * scale * nA ** (k - 1):
                r.append(k)
                Dst.append(v)
                E.append(row @ A)
                break
            row = row @ A
        else:
            raise ValueError(f"output {i} is not affected by any input (no relative degree): "
                             "H1 is singular")
    return r, np.array(Dst), np.array(E)


def _poly_shift(Aq: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split (sI − Aq)⁻¹ Σ_j s^j M_j into Σ_j s^j Π_j + (sI − Aq)⁻¹ Bq; return (Π, Bq)."""
    deg = M.shape[0] - 1
    nq = Aq.shape[0]
    Pi = np.zeros((max(deg, 1), nq, M.shape[2]))
    Bq = np.zeros((nq, M.shape[2]))
    Ap = [np.eye(nq)]
    for _ in range(deg):
        Ap.append(Ap[-1] @ Aq)
    for j in range(deg + 1):
        Bq += Ap[j] @ M[j]
        for jp in range(j):
            Pi[jp] += Ap[j - 1 - jp] @ M[j]
    return Pi, Bq


@dataclass(frozen=True)
class _Inverse:
    """u = P(s) w + Cq (sI − Aq)⁻¹ Bq w for w = [y_d; f]: the input making y = y_d under f."""

    rel_degree: tuple[int, ...]
    decoupling: np.ndarray
    zeros: np.ndarray
    P: np.ndarray  # (deg+1, m, p+n) polynomial coefficients
    Aq: np.ndarray
    Bq: np.ndarray
    Cq: np.ndarray


def _inverse(A, B, C, tol: float = 1e-10) -> _Inverse:
    """Normal-form inverse of (A, B, C) (module docstring), for square systems."""
    n, m = B.shape
    p = C.shape[0]
    if p != m:
        raise ValueError(f"H1 = C(sI − A_ad)⁻¹B_ad must be square, got {p}×{m}")
    r, Dst, E = _relative_degrees(A, B, C, tol)
    cond = np.linalg.cond(Dst)
    if not np.isfinite(cond) or cond > 1e12:
        raise ValueError(f"the decoupling matrix [C_i A^(r_i−1) B_ad] is singular (cond "
                         f"{cond:.3g}, relative degrees {r}): H1 has no vector relative "
                         "degree and this construction of H1⁻¹ does not apply")
    sr = sum(r)
    if sr > n:
        raise ValueError(f"relative degrees {r} sum to {sr} > n = {n}")
    rmax = max(r)
    q = p + n
    Apow = [np.eye(n)]
    for _ in range(rmax):
        Apow.append(Apow[-1] @ A)
    # T x = Zt(s) w, rows (i, k), k < r_i
    T = np.zeros((sr, n))
    Zt = np.zeros((rmax, sr, q))
    row = 0
    for i in range(p):
        for k in range(r[i]):
            T[row] = C[i] @ Apow[k]
            Zt[k, row, i] = 1.0
            for j in range(k):
                Zt[j, row, p:] -= C[i] @ Apow[k - 1 - j]
            row += 1
    # D* u = Gu(s) w − E x
    Gu = np.zeros((rmax + 1, m, q))
    for i in range(p):
        Gu[r[i], i, i] = 1.0
        for j in range(r[i]):
            Gu[j, i, p:] -= C[i] @ Apow[r[i] - 1 - j]
    # zero dynamics coordinates: W B = 0, [T; W] invertible
    nq = n - sr
    if nq:
        NB = scipy.linalg.null_space(B.T).T  # (n − m) × n, orthonormal rows
        Tlow = np.array([T[k] for k in range(sr) if abs(T[k] @ B).max() <= tol * max(
            1.0, np.abs(T[k]).max()) * max(1.0, np.abs(B).max())]).reshape(-1, n)
        coords = Tlow @ NB.T if Tlow.size else np.zeros((0, NB.shape[0]))
        comp = scipy.linalg.null_space(coords) if coords.size else np.eye(NB.shape[0])
        W = comp.T @ NB
        if W.shape[0] != nq:
            raise ValueError("could not build the zero-dynamics coordinates (rank defect)")
    else:
        W = np.zeros((0, n))
    S = np.linalg.inv(np.vstack([T, W]))
    ST, SW = S[:, :sr], S[:, sr:]
    Dinv = np.linalg.inv(Dst)
    Aq = W @ A @ SW
    zeros = np.linalg.eigvals(Aq) if nq else np.zeros(0, complex)
    # η̇ = Aq η + (W A S_T Zt(s) + [0 W]) w
    deg = rmax
    Mq = np.zeros((deg, nq, q))
    for j in range(Zt.shape[0]):
        Mq[j] += W @ A @ ST @ Zt[j]
    Mq[0, :, p:] += W
    Pi, Bq = _poly_shift(Aq, Mq)
    P = np.zeros((deg + 1, m, q))
    P[: Gu.shape[0]] += np.einsum("ab,jbc->jac", Dinv, Gu)
    P[: Zt.shape[0]] -= np.einsum("ab,jbc->jac", Dinv @ E @ ST, Zt)
    P[: Pi.shape[0]] -= np.einsum("ab,jbc->jac", Dinv @ E @ SW, Pi)
    Cq = -Dinv @ E @ SW
    return _Inverse(rel_degree=tuple(r), decoupling=Dst, zeros=zeros, P=P, Aq=Aq, Bq=Bq, Cq=Cq)


def _trim(P: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """Drop trailing (highest-power) coefficients that are zero relative to the largest."""
    scale = max(1e-300, float(np.abs(P).max()))
    while P.shape[0] > 1 and np.abs(P[-1]).max() <= rtol * scale:
        P = P[:-1]
    return P


def _poly_series(Ag, Bg, Cg, P, Q=None, tol: float = 1e-9):
    """Realize G(s)(P(s) + Q(s)) for strictly proper G = (Ag, Bg, Cg), polynomial P and strictly
    proper Q = (Aq, Bq, Cq). Returns (A, B, C, D, excess): ``excess`` is the highest power of s
    with a nonzero coefficient (0: proper)."""
    deg = P.shape[0] - 1
    ng = Ag.shape[0]
    Ap = [np.eye(ng)]
    for _ in range(deg):
        Ap.append(Ap[-1] @ Ag)
    Bp = sum(Ap[k] @ Bg @ P[k] for k in range(deg + 1))
    coefs = []
    for j in range(deg):
        coefs.append(sum(Cg @ Ap[k - 1 - j] @ Bg @ P[k] for k in range(j + 1, deg + 1)))
    D = coefs[0] if coefs else np.zeros((Cg.shape[0], P.shape[2]))
    scale = max(float(np.abs(D).max()) if D.size else 0.0, float(np.abs(Cg).max())
                * float(np.abs(Bp).max()), 1e-300)
    excess = 0
    for j in range(1, deg):
        if np.abs(coefs[j]).max() > tol * scale:
            excess = j
    if Q is not None and Q[0].shape[0]:
        Aq, Bq, Cq = Q
        nq = Aq.shape[0]
        A = np.block([[Ag, Bg @ Cq], [np.zeros((nq, ng)), Aq]])
        B = np.vstack([Bp, Bq])
        C = np.hstack([Cg, np.zeros((Cg.shape[0], nq))])
    else:
        A, B, C = Ag, Bp, Cg
    return A, B, C, D, excess


def _hsv_ratio(A, B, C) -> float:
    """Smallest / largest Hankel singular value of a stable realization (0: not minimal)."""
    if A.shape[0] == 0:
        return 1.0
    Wc = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    Wo = scipy.linalg.solve_continuous_lyapunov(A.T, -C.T @ C)
    hsv = np.sqrt(np.abs(np.linalg.eigvals(Wc @ Wo)))
    return float(hsv.min() / hsv.max()) if hsv.max() > 0 else 0.0


# ----------------------------------------------------------------------------------------
# design


@dataclass(frozen=True)
class L1Design:
    """A continuous-time L1 design (eqs. 29–39) on an inner loop. Build with `design`.

    Attributes
    ----------
    loop : InnerLoop
        The inner closed loop.
    A, B, C : numpy.ndarray
        ``A_ad``, ``B_ad``, ``C``.
    gamma : float
        Adaptive gain Γ.
    lowpass : control.StateSpace
        The filter C(s).
    P : numpy.ndarray
        Solution of ``A_adᵀ P + P A_ad = −I`` (eq. 34).
    Kg : numpy.ndarray
        ``−(C A_ad⁻¹ B_ad)⁻¹``.
    rel_degree : tuple of int
        Relative degree of each row of ``H_1``.
    decoupling : numpy.ndarray
        ``D* = [C_i A_ad^{r_i−1} B_ad]``.
    zeros : numpy.ndarray
        Transmission zeros of ``(A_ad, B_ad, C)`` (empty when ``Σ r_i = n``).
    F1_poly : numpy.ndarray
        Coefficients ``F_1,j`` (j = 0…deg) of the polynomial part of ``F_1(s)``, shape
        (deg+1, m, n); ``F1_q`` = (Aq, Bq, Cq) its strictly proper part.
    H1inv_poly : numpy.ndarray
        Same for ``H_1⁻¹(s)``, shape (deg+1, m, p); ``H1inv_q`` its strictly proper part.
    cf1 : control.StateSpace
        One realization of ``C(s) F_1(s)`` (input f, output u), proper, minimal, stable.
    law : control.StateSpace
        The control law (38): inputs ``[r_b; f̂]``, output ``u_ad``, i.e. ``[C(s) K_g,
        −C(s) F_1(s)]`` on shared filter states.
    cf1_excess, c_h1inv_excess : int
        Degree of improperness of ``C(s) F_1`` and ``C(s) H_1⁻¹`` (0: proper).
    cf1_hsv_ratio, law_hsv_ratio : float
        Smallest/largest Hankel singular value of ``cf1`` and ``law`` (minimality: > 0).
    """

    loop: InnerLoop
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    gamma: float
    lowpass: control.StateSpace
    P: np.ndarray
    Kg: np.ndarray
    rel_degree: tuple[int, ...]
    decoupling: np.ndarray
    zeros: np.ndarray
    F1_poly: np.ndarray
    F1_q: tuple[np.ndarray, np.ndarray, np.ndarray]
    H1inv_poly: np.ndarray
    H1inv_q: tuple[np.ndarray, np.ndarray, np.ndarray]
    cf1: control.StateSpace
    law: control.StateSpace
    cf1_excess: int
    c_h1inv_excess: int
    cf1_hsv_ratio: float
    law_hsv_ratio: float
    filter_abc: tuple[np.ndarray, np.ndarray, np.ndarray] = field(repr=False)


def _check_gamma(gamma) -> float:
    try:
        g = float(gamma)
    except (TypeError, ValueError):
        raise ValueError(f"Γ must be a positive number, got {gamma!r}") from None
    if not (np.isfinite(g) and g > 0):
        raise ValueError(f"Γ must be a positive finite number (eq. 33 uses Γ⁻¹), got {gamma!r}")
    return g


def design(loop: InnerLoop | tuple, *, lowpass: control.StateSpace | control.TransferFunction
           | None = None, gamma: float = 1000.0) -> L1Design:
    """Build the L1 adaptive loop of eqs. (31)–(39) on an inner closed loop.

    Parameters
    ----------
    loop : InnerLoop or (A_ad, B_ad, C)
        The inner closed loop (29), e.g. `paper_inner_loop()`.
    lowpass : control.StateSpace or control.TransferFunction, optional
        ``C(s)`` (m×m, strictly proper, stable, ``C(0) = I``); default the paper's
        ``25/(s² + 6s + 25) I`` (eq. 56), `lowpass_filter()`.
    gamma : float
        Adaptive gain Γ > 0 (eq. 56: 1000).

    Returns
    -------
    L1Design

    Raises
    ------
    ValueError
        Non-Hurwitz ``A_ad``; Γ ≤ 0; a filter that is not strictly proper, not stable or has
        ``C(0) ≠ I``; a non-square or singular ``H_1``; transmission zeros of
        ``(A_ad, B_ad, C)`` with ``Re ≥ 0`` (``H_1⁻¹`` unstable); ``C(s) F_1(s)`` improper.
    """
    if not isinstance(loop, InnerLoop):
        A, B, C = (np.asarray(M, dtype=float) for M in loop)
        n = A.shape[0]
        loop = InnerLoop(A=A, B=B, C=C, keep=tuple(range(n)), n_full=n,
                         state_names=tuple(f"x{i}" for i in range(n)))
    A, B, C = loop.A, loop.B, loop.C
    g = _check_gamma(gamma)
    n, m = B.shape
    ev = np.linalg.eigvals(A)
    if np.max(ev.real) >= -_HURWITZ_TOL:
        bad = ev[ev.real >= -_HURWITZ_TOL]
        raise ValueError(
            f"A_ad is not Hurwitz (eq. 34 needs it): eigenvalue(s) {np.round(bad, 6)}. "
            "A state the inner loop does not feed back (ψ) must be dropped: "
            "inner_loop(..., drop_states=('psi',))")
    if lowpass is None:
        lowpass = lowpass_filter(m)
    Ag, Bg, Cg = _check_filter(lowpass, m)
    lowpass = control.ss(Ag, Bg, Cg, np.zeros((m, m)))
    P = scipy.linalg.solve_continuous_lyapunov(A.T, -np.eye(n))
    P = 0.5 * (P + P.T)
    inv = _inverse(A, B, C)
    p = C.shape[0]
    if inv.zeros.size and np.max(inv.zeros.real) >= -_HURWITZ_TOL:
        bad = inv.zeros[inv.zeros.real >= -_HURWITZ_TOL]
        raise ValueError(
            f"(A_ad, B_ad, C) has transmission zero(s) {np.round(bad, 8)} in the closed right "
            "half-plane: H1⁻¹ and F1 = H1⁻¹ C H0 are unstable, C(s)F1(s) has no stable "
            "realization. (A zero at s = 0 comes from an unmeasured integrator such as ψ: "
            "drop it with inner_loop(..., drop_states=('psi',)))")
    H10 = -C @ np.linalg.solve(A, B)
    if np.linalg.cond(H10) > 1e12:
        raise ValueError("C A_ad⁻¹ B_ad is singular: K_g does not exist (zero at s = 0)")
    Kg = np.linalg.inv(H10)
    Pinv, Pf = _trim(inv.P[:, :, :p]), _trim(-inv.P[:, :, p:])
    Qinv = (inv.Aq, inv.Bq[:, :p], inv.Cq)
    Qf = (inv.Aq, -inv.Bq[:, p:], inv.Cq)
    Acf, Bcf, Ccf, Dcf, ex = _poly_series(Ag, Bg, Cg, Pf, Qf)
    if ex:
        raise ValueError(f"C(s) F1(s) is improper (grows like s^{ex}): the relative degree of "
                         "C(s) is too low for the relative degrees "
                         f"{inv.rel_degree} of H1; use a higher-order filter")
    _, _, _, _, ex_inv = _poly_series(Ag, Bg, Cg, Pinv, Qinv)
    # law (38): C(s) [K_g r − F1(s) f̂] on shared states
    Pl = np.zeros((Pf.shape[0], m, p + n))
    Pl[0, :, :p] = Kg
    Pl[:, :, p:] = -Pf
    Ql = (inv.Aq, np.hstack([np.zeros((inv.Aq.shape[0], p)), -Qf[1]]), inv.Cq)
    Al, Bl, Cl, Dl, _ = _poly_series(Ag, Bg, Cg, Pl, Ql)
    return L1Design(
        loop=loop, A=A, B=B, C=C, gamma=g, lowpass=lowpass, P=P, Kg=Kg,
        rel_degree=inv.rel_degree, decoupling=inv.decoupling, zeros=inv.zeros,
        F1_poly=Pf, F1_q=Qf, H1inv_poly=Pinv, H1inv_q=Qinv,
        cf1=control.ss(Acf, Bcf, Ccf, Dcf), law=control.ss(Al, Bl, Cl, Dl),
        cf1_excess=ex, c_h1inv_excess=ex_inv,
        cf1_hsv_ratio=_hsv_ratio(Acf, Bcf, Ccf), law_hsv_ratio=_hsv_ratio(Al, Bl, Cl),
        filter_abc=(Ag, Bg, Cg),
    )


def _resp(A, B, C, D, omega) -> np.ndarray:
    """G(jω) for an array of ω: shape (len(ω), p, m)."""
    omega = np.atleast_1d(np.asarray(omega, float))
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D.astype(complex), (omega.size, *D.shape)).copy()
    M = 1j * omega[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (omega.size, *B.shape)))
    return C[None] @ X + D[None]


def cf1_direct(d: L1Design, omega) -> np.ndarray:
    """``C(jω) H_1(jω)⁻¹ C (jωI − A_ad)⁻¹`` evaluated directly (no realization), (len(ω), m, n).

    Parameters
    ----------
    d : L1Design
    omega : array_like
        Frequencies in rad/s.

    Returns
    -------
    numpy.ndarray
    """
    omega = np.atleast_1d(np.asarray(omega, float))
    n = d.A.shape[0]
    M = 1j * omega[:, None, None] * np.eye(n)[None] - d.A[None]
    H0 = np.linalg.inv(M)
    H1 = d.C[None] @ H0 @ d.B[None]
    Ag, Bg, Cg = d.filter_abc
    Cs = _resp(Ag, Bg, Cg, np.zeros((Cg.shape[0], Bg.shape[1])), omega)
    return Cs @ np.linalg.solve(H1, d.C[None] @ H0)


def cf1_realization_error(d: L1Design, omega=None) -> float:
    """Largest relative error ``‖G_ss(jω) − G_direct(jω)‖₂ / ‖G_direct(jω)‖₂`` of `L1Design.cf1`.

    Parameters
    ----------
    d : L1Design
    omega : array_like, optional
        Default 400 log-spaced points in [1e-3, 1e3] rad/s.

    Returns
    -------
    float
    """
    omega = np.logspace(-3, 3, 400) if omega is None else np.asarray(omega, float)
    s = d.cf1
    Gs = _resp(np.asarray(s.A), np.asarray(s.B), np.asarray(s.C), np.asarray(s.D), omega)
    Gd = cf1_direct(d, omega)
    num = np.linalg.norm(Gs - Gd, ord=2, axis=(1, 2))
    den = np.linalg.norm(Gd, ord=2, axis=(1, 2))
    return float(np.max(num / den))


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

    A1, B1, C1, D1, ex = _poly_series(Ag, Bg, Cg, d.H1inv_poly, d.H1inv_q)
    put("C_H1inv", A1, B1, C1, D1, ex)
    out["C_H1inv_improper_degree"] = ex
    Pc = np.einsum("jab,bc->jac", d.H1inv_poly, d.C)
    Qc = (d.H1inv_q[0], d.H1inv_q[1] @ d.C, d.H1inv_q[2])
    A1, B1, C1, D1, ex = _poly_series(Ag, Bg, Cg, Pc, Qc)
    put("C_H1inv_C", A1, B1, C1, D1, ex)
    Ah, Bh, Ch = _series_H_filter(d)
    A1, B1, C1, D1, ex = _poly_series(Ah, Bh, Ch, Pc, Qc)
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


# ----------------------------------------------------------------------------------------
# projection operator and the continuous-time law


def projection(theta, y, theta_max, eps):
    """Projection operator (Pomet & Praly; Hovakimyan & Cao, App. B) in JAX.

    ``f(θ) = ((ε + 1) θᵀθ − θ_max²) / (ε θ_max²)``, ``∇f = 2(ε + 1) θ / (ε θ_max²)``;
    ``Proj(θ, y) = y − ∇f ∇fᵀ y f(θ) / ‖∇f‖²`` if ``f(θ) > 0`` and ``yᵀ∇f > 0``, else ``y``.
    ``f = 0`` on ``‖θ‖ = θ_max/√(1 + ε)`` and ``f = 1`` on ``‖θ‖ = θ_max``, so ``‖θ‖ ≤ θ_max``
    is invariant under ``θ̇ = Proj(θ, y)``.

    Parameters
    ----------
    theta, y : jax.Array
        Vectors of the same length.
    theta_max, eps : float or jax.Array
        Bound (> 0) and tolerance (> 0).

    Returns
    -------
    jax.Array
    """
    tt = jnp.dot(theta, theta)
    fval = ((eps + 1.0) * tt - theta_max**2) / (eps * theta_max**2)
    # ∇f ∝ θ: the correction is θ θᵀ y f / ‖θ‖²
    ty = jnp.dot(theta, y)
    active = (fval > 0.0) & (ty > 0.0)
    safe_tt = jnp.where(tt > 0.0, tt, 1.0)
    return jnp.where(active, y - theta * (ty * fval / safe_tt), y)


def continuous_law(d: L1Design, *, gamma: float | None = None, theta_max: float = np.inf,
                   eps: float = 0.1):
    """Right-hand side of the continuous-time predictor (31) and adaptive law (36).

    Parameters
    ----------
    d : L1Design
    gamma : float, optional
        Γ (default ``d.gamma``).
    theta_max : float
        Projection bound (``inf``: no projection).
    eps : float
        Projection tolerance.

    Returns
    -------
    callable
        ``rhs(x_hat, f_hat, x, u) -> (dx_hat, df_hat)`` (JAX), with
        ``dx_hat = A_ad x̂ + B_ad u + f̂`` and ``df_hat = Γ Proj(f̂, −P (x̂ − x))``.
    """
    g = _check_gamma(d.gamma if gamma is None else gamma)
    A, B, P = jnp.asarray(d.A), jnp.asarray(d.B), jnp.asarray(d.P)
    th = float(theta_max)

    def rhs(x_hat, f_hat, x, u):
        dx = A @ x_hat + B @ u + f_hat
        y = -(P @ (x_hat - x))
        df = g * (y if not np.isfinite(th) else projection(f_hat, y, th, eps))
        return dx, df

    return rhs


# ----------------------------------------------------------------------------------------
# discrete error maps and stability limits


def _zoh(A: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """E = e^{A Ts} and Φ = ∫_0^{Ts} e^{Aτ} dτ (= A⁻¹(E − I)) from one augmented expm."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = A
    M[:n, n:] = np.eye(n)
    X = scipy.linalg.expm(M * Ts)
    return X[:n, :n], X[:n, n:]


_LAWS = ("gradient", "piecewise_constant")
_INTEGRATORS = ("implicit", "semi_implicit", "explicit")


def _check_ts(Ts) -> float:
    try:
        t = float(Ts)
    except (TypeError, ValueError):
        raise ValueError(f"Ts must be a positive number of seconds, got {Ts!r}") from None
    if not (np.isfinite(t) and t > 0):
        raise ValueError(f"Ts must be a positive number of seconds, got {Ts!r}")
    return t


def error_map(d: L1Design, Ts: float, *, law: str = "gradient", integrator: str = "implicit",
              gamma: float | None = None) -> np.ndarray:
    """One-sample map of the prediction/adaptation error for a constant f (module docstring).

    Parameters
    ----------
    d : L1Design
    Ts : float
        Sample time in s.
    law : {"gradient", "piecewise_constant"}
    integrator : {"implicit", "semi_implicit", "explicit"}
        For the gradient law.
    gamma : float, optional
        Γ (default ``d.gamma``).

    Returns
    -------
    numpy.ndarray
        ``[x̃; f̃]`` map (2n×2n) for the gradient law, ``x̃`` map (n×n) for the
        piecewise-constant one.
    """
    Ts = _check_ts(Ts)
    g = _check_gamma(d.gamma if gamma is None else gamma)
    E, Phi = _zoh(d.A, Ts)
    n = d.A.shape[0]
    I = np.eye(n)
    if law == "piecewise_constant":
        return E - Phi @ np.linalg.solve(Phi, E)
    if law != "gradient":
        raise ValueError(f"law must be one of {_LAWS}, got {law!r}")
    KP = Ts * g * d.P
    if integrator == "explicit":
        return np.block([[E, Phi], [-KP, I]])
    if integrator == "semi_implicit":
        return np.block([[E, Phi], [-KP @ E, I - KP @ Phi]])
    if integrator == "implicit":
        Minv = np.linalg.inv(I + KP @ Phi)
        F21 = -Minv @ KP @ E
        F22 = Minv
        return np.block([[E + Phi @ F21, Phi @ F22], [F21, F22]])
    raise ValueError(f"integrator must be one of {_INTEGRATORS}, got {integrator!r}")


def spectral_radius(d: L1Design, Ts, **kwargs) -> np.ndarray | float:
    """Spectral radius of `error_map` for one or several sample times.

    Parameters
    ----------
    d : L1Design
    Ts : float or array_like
        Sample time(s) in s.
    **kwargs
        ``law``, ``integrator``, ``gamma`` of `error_map`.

    Returns
    -------
    float or numpy.ndarray
    """
    ts = np.atleast_1d(np.asarray(Ts, float))
    rho = np.array([np.max(np.abs(np.linalg.eigvals(error_map(d, t, **kwargs)))) for t in ts])
    return float(rho[0]) if np.ndim(Ts) == 0 else rho


def stability_limit(d: L1Design, *, integrator: str = "semi_implicit",
                    gamma: float | None = None, ts_min: float = 1e-6, ts_max: float = 1.0,
                    law: str = "gradient") -> float:
    """Largest sample time below which the error map is stable (spectral radius < 1).

    The first crossing of ρ = 1 on a log grid from ``ts_min`` is refined by bisection.

    Parameters
    ----------
    d : L1Design
    integrator : str
        See `error_map`.
    gamma : float, optional
        Γ (default ``d.gamma``).
    ts_min, ts_max : float
        Search range in s.
    law : str
        See `error_map`.

    Returns
    -------
    float
        The limit in s; ``inf`` if stable on the whole range; 0 if unstable at ``ts_min``.
    """
    kw = dict(law=law, integrator=integrator, gamma=gamma)
    grid = np.logspace(np.log10(ts_min), np.log10(ts_max), 121)
    rho = spectral_radius(d, grid, **kw)
    bad = np.nonzero(rho >= 1.0)[0]
    if bad.size == 0:
        return np.inf
    k = int(bad[0])
    if k == 0:
        return 0.0
    lo, hi = grid[k - 1], grid[k]
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        if spectral_radius(d, mid, **kw) < 1.0:
            lo = mid
        else:
            hi = mid
        if hi / lo < 1 + 1e-10:
            break
    return float(lo)


# ----------------------------------------------------------------------------------------
# the sampled controller (JAX)


def _as_tuple(x) -> tuple:
    return tuple(int(i) for i in x)


@dataclass(frozen=True, eq=False)
class L1Params:
    """Matrices of the sampled L1 loop (build with `discretize`; fields are consistent only as
    built — to batch over designs, stack several `L1Params` with ``jax.tree.map``).

    Attributes
    ----------
    E, Phi, PhiB : jax.Array
        ``e^{A_ad T_s}``, ``Φ``, ``Φ B_ad``.
    G : jax.Array
        Adaptation gain on the a-priori error: ``T_s Γ P`` (semi-implicit),
        ``(I + T_s Γ P Φ)⁻¹ T_s Γ P`` (implicit), ``Φ⁻¹ E`` (piecewise constant).
    theta_max, eps : jax.Array
        Projection bound and tolerance.
    Az, Bz, Cz, Dz : jax.Array
        Discretized control law (38), inputs ``[r_b; f̂]``.
    Ts, gamma : jax.Array
        Sample time (s) and Γ (for reference).
    keep : tuple of int (static)
        Indices of the kept states in the measurement.
    law : str (static)
        ``"gradient"`` or ``"piecewise_constant"``.
    posterior : bool (static)
        Correct the predictor with the new estimate (implicit integrator).
    project : bool (static)
        Apply the projection and the clip (False when ``theta_max`` is infinite).
    """

    E: jax.Array
    Phi: jax.Array
    PhiB: jax.Array
    G: jax.Array
    theta_max: jax.Array
    eps: jax.Array
    Az: jax.Array
    Bz: jax.Array
    Cz: jax.Array
    Dz: jax.Array
    Ts: jax.Array
    gamma: jax.Array
    keep: tuple[int, ...] = field(metadata=dict(static=True))
    law: str = field(metadata=dict(static=True))
    posterior: bool = field(metadata=dict(static=True))
    project: bool = field(metadata=dict(static=True))


L1Params = jax.tree_util.register_dataclass(
    L1Params,
    data_fields=["E", "Phi", "PhiB", "G", "theta_max", "eps", "Az", "Bz", "Cz", "Dz", "Ts",
                 "gamma"],
    meta_fields=["keep", "law", "posterior", "project"],
)


class L1State(NamedTuple):
    """State of the sampled L1 loop.

    Attributes
    ----------
    x_bar : jax.Array
        ``E x̂_k + Φ B_ad u_k``: the prediction of the next state without the estimate's term.
    f_hat : jax.Array
        Current estimate f̂.
    z : jax.Array
        State of the discretized control law.
    u : jax.Array
        Last command ``u_ad``.
    """

    x_bar: jax.Array
    f_hat: jax.Array
    z: jax.Array
    u: jax.Array


def discretize(d: L1Design, Ts: float = 0.01, *, law: str = "gradient",
               integrator: str = "implicit", filter_method: str = "zoh",
               theta_max: float = np.inf, eps: float = 0.1) -> L1Params:
    """Sample the L1 loop at ``Ts`` (module docstring) for `init` / `step`.

    Parameters
    ----------
    d : L1Design
    Ts : float
        Controller sample time in s (> 0).
    law : {"gradient", "piecewise_constant"}
        (a) gradient law (36) with projection, or (b) ``f̂ = −Φ⁻¹(T_s) e^{A_ad T_s} x̃``.
    integrator : {"implicit", "semi_implicit"}
        Update of the gradient law (stability limits: `stability_limit`).
    filter_method : {"zoh", "tustin"}
        Discretization of the control law (38).
    theta_max : float
        Projection bound on ``‖f̂‖`` (e.g. `arm_disturbance_bound`; ``inf``: no projection
        and no clip).
    eps : float
        Projection tolerance ε > 0.

    Returns
    -------
    L1Params
    """
    Ts = _check_ts(Ts)
    if law not in _LAWS:
        raise ValueError(f"law must be one of {_LAWS}, got {law!r}")
    if integrator not in ("implicit", "semi_implicit"):
        raise ValueError(f"integrator must be 'implicit' or 'semi_implicit', got {integrator!r}")
    if not (theta_max > 0 and eps > 0):
        raise ValueError(f"theta_max and eps must be positive, got {theta_max!r}, {eps!r}")
    E, Phi = _zoh(d.A, Ts)
    n = d.A.shape[0]
    KP = Ts * d.gamma * d.P
    if law == "piecewise_constant":
        G = np.linalg.solve(Phi, E)
        posterior = False
    elif integrator == "semi_implicit":
        G, posterior = KP, False
    else:
        G, posterior = np.linalg.solve(np.eye(n) + KP @ Phi, KP), True
    s = d.law
    Al, Bl, Cl, Dl = (np.asarray(M, float) for M in (s.A, s.B, s.C, s.D))
    if filter_method == "zoh":
        method = "zoh"
    elif filter_method == "tustin":
        method = "bilinear"
    else:
        raise ValueError(f"filter_method must be 'zoh' or 'tustin', got {filter_method!r}")
    Az, Bz, Cz, Dz, _ = scipy.signal.cont2discrete((Al, Bl, Cl, Dl), Ts, method=method)
    project = bool(np.isfinite(theta_max))
    th = float(theta_max) if project else 0.0
    f = jnp.asarray
    return L1Params(E=f(E), Phi=f(Phi), PhiB=f(Phi @ d.B), G=f(G), theta_max=f(th),
                    eps=f(float(eps)), Az=f(Az), Bz=f(Bz), Cz=f(Cz), Dz=f(Dz), Ts=f(Ts),
                    gamma=f(d.gamma), keep=_as_tuple(d.loop.keep), law=law,
                    posterior=posterior, project=project)


def init(params: L1Params, x0=None) -> L1State:
    """Initial state: ``x̂ = x0`` (default 0, as the paper's ``x_b(0) = 0``), ``f̂ = 0``.

    Parameters
    ----------
    params : L1Params
    x0 : array_like, optional
        Initial full measurement (the kept states are taken from it).

    Returns
    -------
    L1State
    """
    n = params.E.shape[0]
    xb = jnp.zeros(n) if x0 is None else jnp.asarray(x0)[jnp.array(params.keep)]
    return L1State(x_bar=xb, f_hat=jnp.zeros(n), z=jnp.zeros(params.Az.shape[0]),
                   u=jnp.zeros(params.Cz.shape[0]))


def _clip(theta, theta_max):
    """Radial clip to ‖θ‖ ≤ θ_max (differentiable at θ = 0)."""
    tt = jnp.dot(theta, theta)
    out = tt > theta_max**2
    nrm = jnp.sqrt(jnp.where(out, tt, 1.0))
    return jnp.where(out, theta * (theta_max / nrm), theta)


def step(params: L1Params, state: L1State, measurement, reference) -> tuple[L1State, jax.Array]:
    """One sample of the L1 loop: estimate f̂ from the measured state, then ``u_ad`` (eq. 38).

    Parameters
    ----------
    params : L1Params
    state : L1State
    measurement : jax.Array
        Full measured state ``x_b`` at this sample (its kept entries are used).
    reference : jax.Array
        Outer-loop command ``r_b = [u_ref v_ref w_ref r_ref]``.

    Returns
    -------
    (L1State, jax.Array)
        New state and ``u_ad``, the inner loop's reference, held until the next sample.
    """
    x = measurement[jnp.array(params.keep)] if len(params.keep) != measurement.shape[0] else (
        measurement)
    e = state.x_bar + params.Phi @ state.f_hat - x  # a-priori prediction error
    if params.law == "piecewise_constant":
        f_new = -(params.G @ e)
        if params.project:
            f_new = _clip(f_new, params.theta_max)
        x_hat = state.x_bar + params.Phi @ state.f_hat
    else:
        inc = -(params.G @ e)
        if params.project:
            f_new = _clip(state.f_hat + projection(state.f_hat, inc, params.theta_max,
                                                   params.eps), params.theta_max)
        else:
            f_new = state.f_hat + inc
        x_hat = state.x_bar + params.Phi @ (f_new if params.posterior else state.f_hat)
    w = jnp.concatenate([reference, f_new])
    u = params.Cz @ state.z + params.Dz @ w
    z = params.Az @ state.z + params.Bz @ w
    x_bar = params.E @ x_hat + params.PhiB @ u
    return L1State(x_bar=x_bar, f_hat=f_new, z=z, u=u), u
