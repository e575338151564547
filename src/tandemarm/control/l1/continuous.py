"""The continuous-time L1 design (eqs. 29–39) on an inner loop: `L1Design`, `design`, and
the direct check of its realization of ``C(s) F_1(s)`` (`cf1_direct`,
`cf1_realization_error`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg

from tandemarm.control.l1.inner import InnerLoop
from tandemarm.control.l1.inverse import hsv_ratio, inverse, poly_series, trim
from tandemarm.control.l1.lowpass import HURWITZ_TOL, check_filter, lowpass_filter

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


def check_gamma(gamma) -> float:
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
    g = check_gamma(gamma)
    n, m = B.shape
    ev = np.linalg.eigvals(A)
    if np.max(ev.real) >= -HURWITZ_TOL:
        bad = ev[ev.real >= -HURWITZ_TOL]
        raise ValueError(
            f"A_ad is not Hurwitz (eq. 34 needs it): eigenvalue(s) {np.round(bad, 6)}. "
            "A state the inner loop does not feed back (ψ) must be dropped: "
            "inner_loop(..., drop_states=('psi',))")
    if lowpass is None:
        lowpass = lowpass_filter(m)
    Ag, Bg, Cg = check_filter(lowpass, m)
    lowpass = control.ss(Ag, Bg, Cg, np.zeros((m, m)))
    P = scipy.linalg.solve_continuous_lyapunov(A.T, -np.eye(n))
    P = 0.5 * (P + P.T)
    inv = inverse(A, B, C)
    p = C.shape[0]
    if inv.zeros.size and np.max(inv.zeros.real) >= -HURWITZ_TOL:
        bad = inv.zeros[inv.zeros.real >= -HURWITZ_TOL]
        raise ValueError(
            f"(A_ad, B_ad, C) has transmission zero(s) {np.round(bad, 8)} in the closed right "
            "half-plane: H1⁻¹ and F1 = H1⁻¹ C H0 are unstable, C(s)F1(s) has no stable "
            "realization. (A zero at s = 0 comes from an unmeasured integrator such as ψ: "
            "drop it with inner_loop(..., drop_states=('psi',)))")
    H10 = -C @ np.linalg.solve(A, B)
    if np.linalg.cond(H10) > 1e12:
        raise ValueError("C A_ad⁻¹ B_ad is singular: K_g does not exist (zero at s = 0)")
    Kg = np.linalg.inv(H10)
    Pinv, Pf = trim(inv.P[:, :, :p]), trim(-inv.P[:, :, p:])
    Qinv = (inv.Aq, inv.Bq[:, :p], inv.Cq)
    Qf = (inv.Aq, -inv.Bq[:, p:], inv.Cq)
    Acf, Bcf, Ccf, Dcf, ex = poly_series(Ag, Bg, Cg, Pf, Qf)
    if ex:
        raise ValueError(f"C(s) F1(s) is improper (grows like s^{ex}): the relative degree of "
                         "C(s) is too low for the relative degrees "
                         f"{inv.rel_degree} of H1; use a higher-order filter")
    _, _, _, _, ex_inv = poly_series(Ag, Bg, Cg, Pinv, Qinv)
    # law (38): C(s) [K_g r − F1(s) f̂] on shared states
    Pl = np.zeros((Pf.shape[0], m, p + n))
    Pl[0, :, :p] = Kg
    Pl[:, :, p:] = -Pf
    Ql = (inv.Aq, np.hstack([np.zeros((inv.Aq.shape[0], p)), -Qf[1]]), inv.Cq)
    Al, Bl, Cl, Dl, _ = poly_series(Ag, Bg, Cg, Pl, Ql)
    return L1Design(
        loop=loop, A=A, B=B, C=C, gamma=g, lowpass=lowpass, P=P, Kg=Kg,
        rel_degree=inv.rel_degree, decoupling=inv.decoupling, zeros=inv.zeros,
        F1_poly=Pf, F1_q=Qf, H1inv_poly=Pinv, H1inv_q=Qinv,
        cf1=control.ss(Acf, Bcf, Ccf, Dcf), law=control.ss(Al, Bl, Cl, Dl),
        cf1_excess=ex, c_h1inv_excess=ex_inv,
        cf1_hsv_ratio=hsv_ratio(Acf, Bcf, Ccf), law_hsv_ratio=hsv_ratio(Al, Bl, Cl),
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
