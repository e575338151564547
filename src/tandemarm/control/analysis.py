"""Analysis of linear loops off the simulation loop: H∞ norm, spectral abscissa, margins.

Pure NumPy/SciPy/python-control (no JAX).

* `hinf_norm`: the H∞ norm of a stable continuous-time LTI system by the level-set
  (Hamiltonian) method of Boyd, Balakrishnan & Kabamba (Math. Control Signals Systems 2, 1989)
  with the quadratically convergent midpoint rule of Boyd & Balakrishnan (Syst. Control Lett.
  15, 1990) and Bruinsma & Steinbuch (Syst. Control Lett. 14, 1990), followed by a local
  one-dimensional refinement of the peak. Unlike ``control.norm(sys, "inf")``, which returns the
  L∞ norm of an unstable system, it returns ``inf`` for any system with a pole in the closed
  right half-plane.
* `spectral_abscissa`: ``max Re λ(A)``.
* `loop_margins`: loop-at-a-time classical margins at the loop-breaking point (all gain- and
  phase-crossover frequencies, not only the first), loop-at-a-time balanced disk margins, and
  the multiloop disk margin (python-control's ``disk_margins``, a μ upper bound on a grid).

Disk margins follow Seiler, Packard & Gahinet, "An introduction to disk margins", IEEE Control
Systems Magazine 40(5), 2020. For a loop ``L`` in negative feedback, the balanced (skew σ = 0)
disk margin is the largest α such that the loop stays stable for every complex gain
``f ∈ D(α) = {(1 + δα/2)/(1 − δα/2) : |δ| < 1}`` inserted in the loop. It is

    α_max = 1 / ‖S − I/2‖∞ = 1 / ‖(S − T)/2‖∞ = 1 / ‖(I − L)(I + L)⁻¹ / 2‖∞,

using ``S = (I + L)⁻¹``, ``T = L(I + L)⁻¹`` and ``S + T = I``. For a SISO (loop-at-a-time)
loop it is exact and equals ``1 / max_ω |1 − L(jω)| / (2|1 + L(jω)|)``; we compute it with
`hinf_norm`. The disk ``D(α)`` meets the real axis at ``(1 − α/2)/(1 + α/2)`` and
``(1 + α/2)/(1 − α/2)``, so the disk-based gain margin is ``±20 log10((1 + α/2)/(1 − α/2))``
dB (infinite for α ≥ 2) and the disk-based phase margin is ``±2 arctan(α/2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg
import scipy.optimize

__all__ = [
    "ChannelMargins",
    "LoopMargins",
    "disk_gain_phase",
    "hinf_abcd",
    "hinf_norm",
    "loop_margins",
    "sigma_max",
    "spectral_abscissa",
]


def _abcd(sys) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return float arrays (A, B, C, D) of a continuous-time system or a 4-tuple."""
    if isinstance(sys, tuple | list) and len(sys) == 4:
        A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in sys)
        n = A.shape[0] if A.size else 0
        A = A.reshape(n, n)
        B = B.reshape(n, -1) if n else np.zeros((0, D.shape[1]))
        C = C.reshape(-1, n) if n else np.zeros((D.shape[0], 0))
        if A.shape != (n, n) or B.shape[0] != n or C.shape[1] != n or D.shape != (
            C.shape[0], B.shape[1]
        ):
            raise ValueError(
                f"inconsistent state-space shapes A{A.shape} B{B.shape} C{C.shape} D{D.shape}"
            )
        return A, B, C, D
    if isinstance(sys, control.TransferFunction):
        sys = control.ss(sys)
    if not isinstance(sys, control.StateSpace):
        raise TypeError(
            f"expected a control.StateSpace, TransferFunction or (A, B, C, D), got {type(sys)}"
        )
    if not sys.isctime():
        raise ValueError("only continuous-time systems are supported")
    return (np.asarray(sys.A, float), np.asarray(sys.B, float), np.asarray(sys.C, float),
            np.asarray(sys.D, float))


def spectral_abscissa(A) -> float:
    """The spectral abscissa ``max Re λ(A)`` (``-inf`` for an empty matrix).

    Parameters
    ----------
    A : array_like
        Square matrix.

    Returns
    -------
    float
        Largest real part of the eigenvalues; negative iff ``A`` is Hurwitz.
    """
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be square, got shape {A.shape}")
    if A.size == 0:
        return -np.inf
    return float(np.max(np.linalg.eigvals(A).real))


def _freq_resp(A, B, C, D, omega: float) -> np.ndarray:
    """G(jω) = C (jωI − A)⁻¹ B + D for one frequency (ω = inf gives D)."""
    if not np.isfinite(omega) or A.shape[0] == 0:
        return D.astype(complex)
    n = A.shape[0]
    return C @ np.linalg.solve(1j * omega * np.eye(n) - A, B) + D


def sigma_max(sys, omega: float) -> float:
    """Largest singular value of ``G(jω)``.

    Parameters
    ----------
    sys : control.StateSpace or (A, B, C, D)
        Continuous-time system.
    omega : float
        Frequency in rad/s (``inf`` gives ``σ_max(D)``).

    Returns
    -------
    float
    """
    A, B, C, D = _abcd(sys)
    return _smax(A, B, C, D, omega)


def _smax(A, B, C, D, omega: float) -> float:
    G = _freq_resp(A, B, C, D, omega)
    if G.size == 0:
        return 0.0
    return float(np.linalg.norm(G, 2))


def _smax_many(A, B, C, D, omegas: np.ndarray) -> np.ndarray:
    """σ_max(G(jω)) for an array of finite frequencies (batched solve and SVD)."""
    omegas = np.asarray(omegas, dtype=float)
    n = A.shape[0]
    if n == 0:
        return np.full(omegas.shape, np.linalg.norm(D, 2) if D.size else 0.0)
    M = 1j * omegas[:, None, None] * np.eye(n)[None] - A[None]
    G = C[None] @ np.linalg.solve(M, np.broadcast_to(B.astype(complex), (omegas.size, *B.shape)))
    G = G + D[None]
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def _hamiltonian(A, B, C, D, gamma: float) -> np.ndarray:
    """Hamiltonian whose imaginary eigenvalues jω are the frequencies where γ is a singular
    value of G(jω) (γ must not be a singular value of D)."""
    m = B.shape[1]
    R = gamma**2 * np.eye(m) - D.T @ D
    Rinv_DtC = np.linalg.solve(R, D.T @ C)
    Rinv_Bt = np.linalg.solve(R, B.T)
    Ah = A + B @ Rinv_DtC
    top = np.hstack([Ah, B @ Rinv_Bt])
    Q = C.T @ C + C.T @ D @ Rinv_DtC  # C^T (I + D R^-1 D^T) C
    bot = np.hstack([-Q, -Ah.T])
    return np.vstack([top, bot])


def _sigma_and_slope(A, B, C, D, w: float) -> tuple[float, float]:
    """σ_max(G(jω)) and dσ_max/dω = Re(u₀ᴴ G'(jω) v₀), G' = −j C (jωI − A)⁻² B."""
    M = 1j * w * np.eye(A.shape[0]) - A
    X = np.linalg.solve(M, B)
    Y = np.linalg.solve(M, X)
    U, S, Vh = np.linalg.svd(C @ X + D)
    return float(S[0]), float(np.real(U[:, 0].conj() @ (-1j * (C @ Y)) @ Vh[0].conj()))


def _refine_peak(A, B, C, D, w0: float, lo: float, hi: float, fallback: bool = True
                 ) -> tuple[float, float]:
    """Maximise σ_max(G(jω)) over ω in [lo, hi] near w0, never returning less than σ(w0).

    Between two consecutive level-set frequencies σ' goes from ≥ 0 to ≤ 0, so the local peak
    is a root of σ', found by Brent's method; otherwise a bounded scalar maximisation is used.
    """
    best_f, best_w = _smax(A, B, C, D, w0), w0
    if not hi > lo:
        return best_f, best_w
    slope = lambda w: _sigma_and_slope(A, B, C, D, w)[1]  # noqa: E731
    try:
        s_lo, s_hi = slope(lo), slope(hi)
        if s_lo > 0 > s_hi:
            w1 = scipy.optimize.brentq(slope, lo, hi, xtol=1e-14 * hi, rtol=1e-13)
        elif not fallback:
            return best_f, best_w
        else:
            res = scipy.optimize.minimize_scalar(
                lambda w: -_smax(A, B, C, D, w), bounds=(lo, hi), method="bounded",
                options={"xatol": 1e-10 * hi},
            )
            w1 = float(res.x)
    except (ValueError, np.linalg.LinAlgError):
        return best_f, best_w
    f1 = _smax(A, B, C, D, w1)
    if f1 > best_f:
        return f1, float(w1)
    return best_f, best_w


def hinf_abcd(A, B, C, D, *, tol: float = 1e-10, omega_hint: float | None = None,
               max_iter: int = 60) -> tuple[float, float]:
    """Core of `hinf_norm` on arrays; returns (γ, ω_peak), ω_peak = inf if the sup is at ∞."""
    n = A.shape[0]
    sD = float(np.linalg.norm(D, 2)) if D.size else 0.0
    if n == 0 or B.shape[1] == 0 or C.shape[0] == 0:
        return sD, 0.0
    poles = np.linalg.eigvals(A)
    if np.max(poles.real) >= 0.0:
        return np.inf, np.nan
    # Initial lower bound (Bruinsma & Steinbuch): ω = 0, ∞, and pole moduli.
    cands = [0.0]
    if omega_hint is not None and np.isfinite(omega_hint) and omega_hint >= 0:
        cands.append(float(omega_hint))
    else:
        cands.extend(np.unique(np.round(np.abs(poles), 12)).tolist())
    best, w_best = sD, np.inf
    cands = np.asarray(cands)
    vals = _smax_many(A, B, C, D, cands)
    k = int(np.argmax(vals))
    if vals[k] > best:
        best, w_best = float(vals[k]), float(cands[k])
    if best == 0.0:
        return 0.0, 0.0
    gamma_lb = best
    if omega_hint is not None and w_best == omega_hint and w_best > 0:
        # warm start: refine the hinted peak before the first level-set test
        gamma_lb, w_best = _refine_peak(A, B, C, D, w_best, 0.9 * w_best, w_best / 0.9,
                                       fallback=False)
    for _ in range(max_iter):
        gamma = (1.0 + 2.0 * tol) * gamma_lb
        H = _hamiltonian(A, B, C, D, gamma)
        ev = scipy.linalg.eigvals(H, overwrite_a=True, check_finite=False)
        scale = max(1.0, float(np.max(np.abs(ev))))
        imag = ev[np.abs(ev.real) <= 1e-7 * scale]
        ws = np.sort(np.abs(imag.imag))
        if ws.size == 0:
            break
        # midpoints of consecutive level-set frequencies (the lone one if only one)
        if ws.size == 1:
            mids = ws
        else:
            mids = 0.5 * (ws[:-1] + ws[1:])
            mids = np.concatenate([mids, ws])
        vals = _smax_many(A, B, C, D, mids)
        k = int(np.argmax(vals))
        if vals[k] <= gamma_lb * (1.0 + tol):
            break
        w_new = float(mids[k])
        # bracket between the neighbouring level-set frequencies for a local refinement
        left = ws[ws < w_new]
        right = ws[ws > w_new]
        lo = float(left[-1]) if left.size else (w_new / 2 if w_new > 0 else 0.0)
        hi = float(right[0]) if right.size else max(2 * w_new, 1e-6)
        val, w_new = _refine_peak(A, B, C, D, w_new, lo, hi)
        gamma_lb, w_best = max(val, vals[k]), w_new
    return float(gamma_lb), float(w_best)


def hinf_norm(sys, *, tol: float = 1e-10) -> tuple[float, float]:
    """H∞ norm of a stable continuous-time LTI system and the frequency of its peak.

    Level-set (Hamiltonian bisection) method of Boyd–Balakrishnan and Bruinsma–Steinbuch:
    γ is a singular value of ``G(jω)`` iff ``jω`` is an eigenvalue of the Hamiltonian
    ``H(γ)``; starting from a lower bound, each iteration evaluates ``σ_max`` at the midpoints
    between the level-set frequencies of ``H((1 + 2 tol) γ_lb)``, and the loop stops when that
    Hamiltonian has no imaginary eigenvalue. Each new peak is refined by a bounded scalar
    maximisation between its neighbouring level-set frequencies, so the result is a
    certified lower bound within a relative ``2 tol`` of the norm (up to rounding).

    Parameters
    ----------
    sys : control.StateSpace, control.TransferFunction or (A, B, C, D)
        Continuous-time system.
    tol : float
        Relative tolerance of the level-set test.

    Returns
    -------
    gamma : float
        ``sup_ω σ_max(G(jω))``; ``inf`` if the system has a pole with ``Re ≥ 0`` (note that
        ``control.norm(sys, "inf")`` returns the L∞ norm in that case).
    omega_peak : float
        Frequency (rad/s) of the peak; ``inf`` if the supremum is ``σ_max(D)`` at infinite
        frequency, ``nan`` for an unstable system.
    """
    A, B, C, D = _abcd(sys)
    return hinf_abcd(A, B, C, D, tol=tol)


def disk_gain_phase(alpha: float) -> tuple[float, float]:
    """Disk-based gain margin (dB) and phase margin (deg) of a balanced disk margin α.

    Parameters
    ----------
    alpha : float
        Balanced (skew 0) disk margin.

    Returns
    -------
    gm_db, pm_deg : float
        ``20 log10((1 + α/2)/(1 − α/2))`` (inf for α ≥ 2) and ``2 arctan(α/2)`` in degrees.
    """
    if alpha >= 2.0:
        gm = np.inf
    else:
        gm = 20.0 * np.log10((1.0 + alpha / 2.0) / (1.0 - alpha / 2.0))
    return float(gm), float(np.degrees(2.0 * np.arctan(alpha / 2.0)))


@dataclass(frozen=True)
class ChannelMargins:
    """Loop-at-a-time margins of one channel (loop broken there, the others closed).

    Attributes
    ----------
    name : str
        Channel (input) name.
    gain_crossover_freqs : numpy.ndarray
        Every ω (rad/s) with ``|L_i(jω)| = 1``.
    phase_margins_deg : numpy.ndarray
        ``180° + ∠L_i`` at each gain crossover, wrapped to (−180°, 180°].
    phase_crossover_freqs : numpy.ndarray
        Every ω with ``L_i(jω)`` real and negative (including ω = 0 and ∞ when it is).
    gain_margins_db : numpy.ndarray
        ``−20 log10 |L_i(jω)|`` at each phase crossover: a positive value is the gain increase,
        a negative one the gain decrease, that puts ``−1`` on the Nyquist curve.
    gm_upper_db : float
        Smallest positive entry of ``gain_margins_db`` (inf if none).
    gm_lower_db : float
        Negative entry closest to zero (−inf if none).
    pm_deg : float
        Smallest phase margin over all gain crossovers (inf if none).
    disk_alpha : float
        Balanced disk margin α of the channel (0 if the loop is unstable).
    disk_gm_db, disk_pm_deg : float
        Disk-based gain (±dB) and phase (±deg) margins of α.
    disk_omega : float
        Frequency of the worst disk.
    """

    name: str
    gain_crossover_freqs: np.ndarray
    phase_margins_deg: np.ndarray
    phase_crossover_freqs: np.ndarray
    gain_margins_db: np.ndarray
    gm_upper_db: float
    gm_lower_db: float
    pm_deg: float
    disk_alpha: float
    disk_gm_db: float
    disk_pm_deg: float
    disk_omega: float


@dataclass(frozen=True)
class LoopMargins:
    """Margins of a square loop ``L`` in negative feedback.

    Attributes
    ----------
    channels : tuple of ChannelMargins
        Loop-at-a-time results, one per input of ``L``.
    closed_loop_stable : bool
        Whether ``(I + L)⁻¹`` is internally stable (all modes of the realization).
    multiloop_disk_alpha, multiloop_disk_gm_db, multiloop_disk_pm_deg : float
        Simultaneous (all-channel) balanced disk margin from ``control.disk_margins`` (μ upper
        bound by SLICOT AB13MD, hence conservative) on a log grid refined near its minimum;
        a grid can miss a sharp minimum, unlike the exact loop-at-a-time values.
    omega : numpy.ndarray
        The grid used to bracket crossings.
    """

    channels: tuple[ChannelMargins, ...]
    closed_loop_stable: bool
    multiloop_disk_alpha: float
    multiloop_disk_gm_db: float
    multiloop_disk_pm_deg: float
    omega: np.ndarray


def _siso_response(A, b, c, d, omegas: np.ndarray, schur=None) -> np.ndarray:
    """Vectorised SISO response c (jωI − A)⁻¹ b + d.

    By the complex Schur form A = Z T Zᴴ (``schur = (T, Z)`` if already computed, Z unitary,
    T upper triangular): c Z (jωI − T)⁻¹ Zᴴ b, one back substitution over all frequencies
    at once, O(n²) per frequency against the O(n³) of a dense solve at each (Laub 1981);
    backward stable like it, as Z is unitary."""
    n = A.shape[0]
    omegas = np.asarray(omegas, dtype=float)
    if n == 0:
        return np.full(omegas.shape, d, dtype=complex)
    T, Z = scipy.linalg.schur(A, output="complex") if schur is None else schur
    y = Z.conj().T @ np.asarray(b, dtype=complex)
    s = 1j * omegas
    x = np.empty((omegas.size, n), dtype=complex)
    for k in range(n - 1, -1, -1):
        x[:, k] = (y[k] + x[:, k + 1:] @ T[k, k + 1:]) / (s - T[k, k])
    return x @ (np.asarray(c, dtype=complex) @ Z) + d


def _loop_at_a_time(A, B, C, D, i: int):
    """SISO loop seen at channel i with the other loops closed (negative feedback)."""
    m = B.shape[1]
    o = [j for j in range(m) if j != i]
    if not o:
        return A, B[:, 0], C[0], float(D[0, 0])
    Doo, Doi = D[np.ix_(o, o)], D[np.ix_(o, [i])]
    Co = C[o]
    M = np.linalg.inv(np.eye(len(o)) + Doo)
    # u_o = -M (C_o x + D_oi u_i)
    Ai = A - B[:, o] @ M @ Co
    bi = B[:, [i]] - B[:, o] @ M @ Doi
    ci = C[[i]] - D[np.ix_([i], o)] @ M @ Co
    di = D[i, i] - (D[np.ix_([i], o)] @ M @ Doi)[0, 0]
    return Ai, bi[:, 0], ci[0], float(di)


def _default_grid(A: np.ndarray, n_grid: int) -> np.ndarray:
    mags = np.abs(np.linalg.eigvals(A)) if A.size else np.array([1.0])
    mags = mags[mags > 1e-9]
    lo = max(1e-4, (mags.min() if mags.size else 1.0) / 100.0)
    hi = max(1e2, (mags.max() if mags.size else 1.0) * 100.0)
    return np.logspace(np.log10(lo), np.log10(hi), n_grid)


def loop_margins(L, *, names=None, omega=None, n_grid: int = 4000,
                 n_disk_grid: int = 300, multiloop: bool = True) -> LoopMargins:
    """Gain, phase and disk margins of a square loop ``L`` in negative feedback.

    For the inner loop of eq. (24) broken at the plant input, ``L = (K_b + K_f C)(sI − A)⁻¹B``.
    For each channel i the loop is broken at input i with the others closed, and the SISO loop
    ``L_i`` is examined: every gain crossover ``|L_i| = 1`` and every phase crossover
    (``L_i`` real negative) is bracketed on a dense log grid and refined by Brent's method.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        Square (m×m) continuous-time loop.
    names : sequence of str, optional
        Channel names (default: ``L``'s input names).
    omega : array_like, optional
        Increasing positive frequencies (rad/s) for bracketing; default a log grid from
        1/100 of the slowest to 100× the fastest nonzero pole.
    n_grid : int
        Number of points of the default grid.
    n_disk_grid : int
        Number of log-spaced points for the multiloop disk margin (then refined locally).
    multiloop : bool
        Compute the simultaneous disk margin (NaN when False: SLICOT's μ bound can take
        minutes on a large loop at some frequencies).

    Returns
    -------
    LoopMargins
    """
    if isinstance(L, control.TransferFunction):
        L = control.ss(L)
    A, B, C, D = _abcd(L)
    m = B.shape[1]
    if C.shape[0] != m:
        raise ValueError(f"L must be square, got {C.shape[0]} outputs and {m} inputs")
    if names is None:
        names = list(L.input_labels) if isinstance(L, control.StateSpace) else [
            f"u[{i}]" for i in range(m)]
    if len(names) != m:
        raise ValueError(f"names must have {m} entries, got {len(names)}")
    omegas = _default_grid(A, n_grid) if omega is None else np.asarray(omega, dtype=float)
    if omegas.ndim != 1 or omegas.size < 2 or np.any(omegas <= 0) or np.any(
            np.diff(omegas) <= 0):
        raise ValueError("omega must be an increasing 1-D array of positive frequencies")

    Acl = A - B @ np.linalg.solve(np.eye(m) + D, C)
    stable = bool(spectral_abscissa(Acl) < 0) if Acl.size else True

    chans = []
    for i in range(m):
        Ai, bi, ci, di = _loop_at_a_time(A, B, C, D, i)
        sch = scipy.linalg.schur(Ai, output="complex") if Ai.size else None
        resp = _siso_response(Ai, bi, ci, di, omegas, sch)

        def Li(w, Ai=Ai, bi=bi, ci=ci, di=di, sch=sch):
            return _siso_response(Ai, bi, ci, di, np.array([w]), sch)[0]

        # gain crossovers: log|L| = 0
        with np.errstate(divide="ignore"):
            g = np.log(np.abs(resp))
        wgc = []
        for k in np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0)[0]:
            f = lambda t, Li=Li: np.log(abs(Li(np.exp(t))))  # noqa: E731
            t = scipy.optimize.brentq(f, np.log(omegas[k]), np.log(omegas[k + 1]), xtol=1e-13)
            wgc.append(float(np.exp(t)))
        wgc = np.array(wgc)
        pms = np.array([np.degrees(np.angle(-Li(w))) for w in wgc])

        # phase crossovers: Im L / |L| = 0 with Re L < 0
        h = resp.imag / np.maximum(np.abs(resp), 1e-300)
        wpc = []
        for k in np.nonzero(np.sign(h[:-1]) * np.sign(h[1:]) < 0)[0]:
            if resp[k].real >= 0 and resp[k + 1].real >= 0:
                continue

            def f(t, Li=Li):
                z = Li(np.exp(t))
                return z.imag / abs(z)

            t = scipy.optimize.brentq(f, np.log(omegas[k]), np.log(omegas[k + 1]), xtol=1e-13)
            w = float(np.exp(t))
            z = Li(w)
            if z.real < 0 and abs(z.imag) <= 1e-6 * abs(z):
                wpc.append(w)
        # ω = 0 and ω = ∞ (real responses)
        if np.all(np.abs(np.linalg.eigvals(Ai)) > 1e-12) if Ai.size else True:
            z0 = Li(0.0)
            if z0.real < 0:
                wpc.insert(0, 0.0)
        if di < 0:
            wpc.append(np.inf)
        wpc = np.array(wpc)
        with np.errstate(divide="ignore"):
            gms = np.array([-20.0 * np.log10(abs(Li(w) if np.isfinite(w) else di))
                            for w in wpc])
        pos = gms[gms > 0]
        neg = gms[gms < 0]
        # loop-at-a-time balanced disk margin: α = 1/‖S_i − 1/2‖∞, S_i = 1/(1 + L_i)
        if stable:
            s = 1.0 / (1.0 + di)
            As = Ai - np.outer(bi, ci) * s
            Bs = (bi * s)[:, None]
            Cs = (-ci * s)[None, :]
            Ds = np.array([[s - 0.5]])
            peak, wpk = hinf_abcd(As, Bs, Cs, Ds)
            alpha = 1.0 / peak if peak > 0 else np.inf
        else:
            alpha, wpk = 0.0, np.nan
        dgm, dpm = disk_gain_phase(alpha)
        chans.append(ChannelMargins(
            name=str(names[i]), gain_crossover_freqs=wgc, phase_margins_deg=pms,
            phase_crossover_freqs=wpc, gain_margins_db=gms,
            gm_upper_db=float(pos.min()) if pos.size else np.inf,
            gm_lower_db=float(neg.max()) if neg.size else -np.inf,
            pm_deg=float(pms.min()) if pms.size else np.inf,
            disk_alpha=float(alpha), disk_gm_db=dgm, disk_pm_deg=dpm, disk_omega=float(wpk),
        ))

    if stable and not multiloop:
        dm = dgm = dpm = math.nan
    elif stable:
        # μ upper bound (ab13md, ~2 ms per frequency) on a coarse log grid, then on a fine
        # grid around the worst coarse frequency
        Ls = control.ss(A, B, C, D)
        coarse = np.logspace(np.log10(omegas[0]), np.log10(omegas[-1]), n_disk_grid)
        DM, _, _ = control.disk_margins(Ls, coarse, skew=0.0, returnall=True)
        k = int(np.argmin(DM))
        fine = np.linspace(coarse[max(k - 1, 0)], coarse[min(k + 1, coarse.size - 1)], 101)
        DMf, _, _ = control.disk_margins(Ls, fine, skew=0.0, returnall=True)
        dm = float(min(np.min(DM), np.min(DMf)))
        dgm, dpm = disk_gain_phase(dm)
    else:
        dm, dgm, dpm = 0.0, 0.0, 0.0
    return LoopMargins(channels=tuple(chans), closed_loop_stable=stable,
                       multiloop_disk_alpha=dm, multiloop_disk_gm_db=dgm,
                       multiloop_disk_pm_deg=dpm, omega=omegas)
