"""Structure at infinity and the normal-form inverse of ``H_1`` (package docstring,
"Properness of C(s) F_1(s)"), and the realization of ``C(s)·(polynomial + strictly
proper)`` products."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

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


def inverse(A, B, C, tol: float = 1e-10) -> _Inverse:
    """Normal-form inverse of (A, B, C) (package docstring), for square systems."""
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


def trim(P: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """Drop trailing (highest-power) coefficients that are zero relative to the largest."""
    scale = max(1e-300, float(np.abs(P).max()))
    while P.shape[0] > 1 and np.abs(P[-1]).max() <= rtol * scale:
        P = P[:-1]
    return P


def poly_series(Ag, Bg, Cg, P, Q=None, tol: float = 1e-9):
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


def hsv_ratio(A, B, C) -> float:
    """Smallest / largest Hankel singular value of a stable realization (0: not minimal)."""
    if A.shape[0] == 0:
        return 1.0
    Wc = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    Wo = scipy.linalg.solve_continuous_lyapunov(A.T, -C.T @ C)
    hsv = np.sqrt(np.abs(np.linalg.eigvals(Wc @ Wo)))
    return float(hsv.min() / hsv.max()) if hsv.max() > 0 else 0.0
