"""Parametric state-space fit to frequency responses: the CIFER cost of eq. (18).

Pure NumPy/SciPy (python-control only to hand the result out as a ``StateSpace``).

Cost (paper eq. 18; Tischler & Remple, *Aircraft and Rotorcraft System Identification*, 2nd
ed., AIAA 2012). For each input/output pair, over ``n_ω`` frequencies ``ω_1 … ω_nω``:

    J = (20/n_ω) Σ_ω W_γ [ W_g (|Ĝ|_dB − |G|_dB)² + W_p (∠Ĝ − ∠G)² ]

with ``Ĝ`` the model, ``G`` the measured (composite) frequency response, magnitudes in dB,
phases in degrees (the difference wrapped to ±180°), ``W_g = 1``, ``W_p = 0.01745`` (so 1 dB
weighs as 7.57°) and the coherence weight

    W_γ = [1.58 (1 − exp(−γ²))]²

(`coherence_weight`; at γ² = 1 it is 0.9975, at γ² = 0.6 0.508). It is ``exp(−γ²)``, not
``exp(−γ⁴)`` as a public Python port has it. Eq. (18) sums the pair costs; CIFER's figure of
merit is their average ``J_ave`` (guidelines: ``J_ave ≤ 100`` good, ``≤ 50`` nearly
indistinguishable from the data, single pairs up to 150–200 acceptable).

Frequencies (`fit_points`): per pair, the grid points whose coherence is at least
``min_coherence`` (0.6) span the pair's fit range ``[ω_1, ω_nω]``; ``n_points`` (20)
log-spaced targets in that range are snapped to the nearest coherent grid points (duplicates
dropped, so ``n_ω ≤ 20``). A pair with fewer than ``min_points`` coherent points is left out.

Fit (`fit_state_space`): the free entries of ``A`` and ``B`` (boolean masks; the other entries
keep the values given, e.g. kinematic 1's or a known gravity term) and optional input time
delays are found by `scipy.optimize.least_squares` on the residual vector
``r = sqrt(20 W_γ / n_ω) [sqrt(W_g) Δ|G|_dB, sqrt(W_p) Δ∠G]`` of all pairs, so that
``Σ r² = Σ_pairs J``. The Jacobian is analytic: with ``R = (jωI − A)⁻¹``,
``∂H/∂A_kl = C R e_k e_lᵀ R B``, ``∂H/∂B_kl = C R e_k e_lᵀ``, ``∂H_·j/∂τ_j = −jω H_·j``, and
``∂|H|_dB = (20/ln 10) Re(∂H/H)``, ``∂∠H = (180/π) Im(∂H/H)``.

Accuracy (after Tischler & Remple): the Fisher information is approximated from the residual
Jacobian ``M = (1/s²) Σ ∂rᵀ/∂θ ∂r/∂θ`` with the *cost-based scaling* ``s² = J_total / (n_r −
n_θ)``: the cost is read as the sum of squares of residuals of common variance ``s²``, which
the converged cost estimates (so the bounds do not depend on the arbitrary scale of the
weights, e.g. the factor 20/n_ω). Then

* Cramér–Rao bound ``CR_i = sqrt((M⁻¹)_ii)`` and ``CR_i% = 100 CR_i / |θ_i|`` (≤ 20 % is
  Tischler's guideline for a well-determined parameter);
* insensitivity ``I_i = 1/sqrt(M_ii)`` (the bound if all other parameters were known) and
  ``I_i% = 100 I_i / |θ_i|`` (≤ 10 %: a larger value means the cost hardly depends on θ_i, so
  drop or fix it); ``CR_i ≫ I_i`` signals correlation with other parameters.

The bounds assume independent residuals at the fit frequencies; neighbouring points of an
overlapped-window estimate are correlated, so the bounds are approximate lower bounds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.optimize

from tandemarm.ident.frf import FrequencyResponse, channel_names, model_frf

__all__ = [
    "W_G",
    "W_P",
    "FitResult",
    "ModelStructure",
    "cifer_cost",
    "coherence_weight",
    "fit_points",
    "fit_state_space",
    "model_cost",
    "wrap_deg",
]

#: CIFER magnitude weight (per dB²).
W_G = 1.0
#: CIFER phase weight (per deg²): 1 dB ≙ 7.57°.
W_P = 0.01745
_DB = 20.0 / np.log(10.0)
_DEG = 180.0 / np.pi


def coherence_weight(gamma2) -> np.ndarray:
    """CIFER coherence weight ``W_γ = [1.58 (1 − exp(−γ²))]²`` of eq. (18).

    ``gamma2`` is the coherence γ² itself (0…1), so the exponent is ``−γ²`` (not ``−γ⁴``).
    """
    g2 = np.asarray(gamma2, dtype=float)
    return (1.58 * (1.0 - np.exp(-g2))) ** 2


def wrap_deg(x) -> np.ndarray:
    """Wrap angles in degrees to [−180, 180)."""
    return np.mod(np.asarray(x, dtype=float) + 180.0, 360.0) - 180.0


def cifer_cost(H_data, H_model, coherence, *, W_g: float = W_G, W_p: float = W_P) -> float:
    """The CIFER cost of one pair, eq. (18), over the frequencies given.

    Parameters
    ----------
    H_data, H_model : array_like of complex
        Measured and model frequency responses at the same ``n_ω`` frequencies.
    coherence : array_like
        Coherence γ² of the measurement at those frequencies.
    W_g, W_p : float
        Magnitude (per dB²) and phase (per deg²) weights.

    Returns
    -------
    float
        ``(20/n_ω) Σ W_γ [W_g (Δ|H|_dB)² + W_p (Δ∠H_deg)²]``, phase differences wrapped to ±180°.
    """
    Hd = np.atleast_1d(np.asarray(H_data, dtype=complex))
    Hm = np.atleast_1d(np.asarray(H_model, dtype=complex))
    g2 = np.atleast_1d(np.asarray(coherence, dtype=float))
    if not (Hd.shape == Hm.shape == g2.shape) or Hd.ndim != 1 or Hd.size == 0:
        raise ValueError(
            f"H_data, H_model and coherence must be 1-D of equal non-zero length, got "
            f"{Hd.shape}, {Hm.shape}, {g2.shape}")
    dmag = 20.0 * np.log10(np.abs(Hm)) - 20.0 * np.log10(np.abs(Hd))
    dph = wrap_deg(np.angle(Hm, deg=True) - np.angle(Hd, deg=True))
    return float(20.0 / Hd.size * np.sum(coherence_weight(g2) * (W_g * dmag**2 + W_p * dph**2)))


def fit_points(
    omega,
    coherence,
    *,
    min_coherence: float = 0.6,
    n_points: int = 20,
    omega_range: tuple[float, float] | None = None,
    finite=None,
) -> np.ndarray:
    """Indices of the fit frequencies of one pair (see the module docstring).

    Parameters
    ----------
    omega : array_like
        Frequency grid (rad/s), increasing.
    coherence : array_like
        Coherence γ² on that grid (NaN where unknown).
    min_coherence : float
        Minimum coherence of a fit point.
    n_points : int
        Number of log-spaced targets.
    omega_range : (float, float), optional
        Restrict the points to this band (rad/s).
    finite : array_like of bool, optional
        Extra mask (e.g. where the measured response is finite).

    Returns
    -------
    numpy.ndarray
        Sorted unique indices into ``omega`` (possibly empty).
    """
    omega = np.asarray(omega, dtype=float)
    g2 = np.asarray(coherence, dtype=float)
    ok = np.isfinite(g2) & (np.nan_to_num(g2, nan=-1.0) >= min_coherence)
    if finite is not None:
        ok &= np.asarray(finite, dtype=bool)
    if omega_range is not None:
        lo, hi = omega_range
        ok &= (omega >= lo) & (omega <= hi)
    cand = np.flatnonzero(ok)
    if cand.size <= n_points:
        return cand
    targets = np.geomspace(omega[cand[0]], omega[cand[-1]], int(n_points))
    logc = np.log(omega[cand])
    nearest = np.abs(np.log(targets)[:, None] - logc[None, :]).argmin(axis=1)
    return np.unique(cand[nearest])


@dataclass(frozen=True)
class ModelStructure:
    """A state-space model structure ``ẋ = A x + B u(t − τ)``, ``y = C x + D u(t − τ)``.

    ``A`` and ``B`` hold the fixed values and the starting values of the free entries, which
    ``A_free`` and ``B_free`` mark (boolean masks, default: none free). ``C`` and ``D`` are
    fixed. ``delays`` are per-input time delays in s (default 0), free where ``delay_free``.
    Parameters are ordered: free ``A`` entries row by row, free ``B`` entries row by row,
    free delays.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray | None = None
    A_free: np.ndarray | None = None
    B_free: np.ndarray | None = None
    delays: np.ndarray | None = None
    delay_free: np.ndarray | None = None
    state_names: tuple[str, ...] | None = None
    input_names: tuple[str, ...] | None = None
    output_names: tuple[str, ...] | None = None
    _idx: dict = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        def arr(x, shape, name, dtype=float, default=0.0):
            a = np.full(shape, default, dtype=dtype) if x is None else np.asarray(x, dtype=dtype)
            if a.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
            if dtype is float and not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite")
            a = a.copy()
            a.setflags(write=False)
            object.__setattr__(self, name, a)
            return a

        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be square, got shape {A.shape}")
        n = A.shape[0]
        B = np.asarray(self.B, dtype=float)
        B = B.reshape(n, -1) if B.ndim == 1 and B.size == n else B
        if B.ndim != 2 or B.shape[0] != n:
            raise ValueError(f"B must have shape ({n}, m), got {B.shape}")
        m = B.shape[1]
        C = np.atleast_2d(np.asarray(self.C, dtype=float))
        if C.ndim != 2 or C.shape[1] != n:
            raise ValueError(f"C must have shape (p, {n}), got {C.shape}")
        p = C.shape[0]
        arr(A, (n, n), "A")
        arr(B, (n, m), "B")
        arr(C, (p, n), "C")
        arr(self.D, (p, m), "D")
        arr(self.A_free, (n, n), "A_free", bool, False)
        arr(self.B_free, (n, m), "B_free", bool, False)
        arr(self.delays, (m,), "delays")
        arr(self.delay_free, (m,), "delay_free", bool, False)
        object.__setattr__(self, "state_names",
                           channel_names(self.state_names, n, "x", "state_names"))
        object.__setattr__(self, "input_names",
                           channel_names(self.input_names, m, "u", "input_names"))
        object.__setattr__(self, "output_names",
                           channel_names(self.output_names, p, "y", "output_names"))
        ia = np.argwhere(self.A_free)
        ib = np.argwhere(self.B_free)
        it = np.flatnonzero(self.delay_free)
        if ia.shape[0] + ib.shape[0] + it.size == 0:
            raise ValueError("the structure has no free parameter (set A_free, B_free or "
                             "delay_free)")
        object.__setattr__(self, "_idx", {"A": ia, "B": ib, "tau": it})

    @property
    def n_params(self) -> int:
        """Number of free parameters."""
        return sum(len(v) for v in self._idx.values())

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names ``A[row,col]``, ``B[row,input]``, ``tau[input]`` of the free parameters."""
        s, u = self.state_names, self.input_names
        return (tuple(f"A[{s[k]},{s[l]}]" for k, l in self._idx["A"])
                + tuple(f"B[{s[k]},{u[l]}]" for k, l in self._idx["B"])
                + tuple(f"tau[{u[j]}]" for j in self._idx["tau"]))

    def theta0(self) -> np.ndarray:
        """Starting parameter vector (the free entries of ``A``, ``B`` and the delays)."""
        ia, ib, it = self._idx["A"], self._idx["B"], self._idx["tau"]
        return np.concatenate([self.A[ia[:, 0], ia[:, 1]], self.B[ib[:, 0], ib[:, 1]],
                               self.delays[it]])

    def matrices(self, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                       np.ndarray]:
        """``(A, B, C, D, delays)`` for the parameter vector ``theta``."""
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.n_params,):
            raise ValueError(f"theta must have shape ({self.n_params},), got {theta.shape}")
        ia, ib, it = self._idx["A"], self._idx["B"], self._idx["tau"]
        na, nb = ia.shape[0], ib.shape[0]
        A, B, tau = self.A.copy(), self.B.copy(), self.delays.copy()
        A[ia[:, 0], ia[:, 1]] = theta[:na]
        B[ib[:, 0], ib[:, 1]] = theta[na:na + nb]
        tau[it] = theta[na + nb:]
        return A, B, self.C.copy(), self.D.copy(), tau


@dataclass(frozen=True)
class FitResult:
    """Result of `fit_state_space`.

    Attributes
    ----------
    structure : ModelStructure
        The structure fitted.
    theta, theta0 : numpy.ndarray
        Identified and starting parameters, in ``param_names`` order.
    param_names : tuple of str
        Names of the free parameters.
    A, B, C, D : numpy.ndarray
        Identified model.
    delays : numpy.ndarray
        Identified (or fixed) input delays (s).
    pairs : tuple of (str, str)
        The ``(output, input)`` pairs fitted.
    pair_omega : dict
        Fit frequencies (rad/s) of each pair.
    J_pairs : dict
        Cost of each pair, eq. (18).
    J_total : float
        Sum of the pair costs (the objective of eq. 18).
    J_ave : float
        Average pair cost (CIFER's figure of merit).
    fisher, covariance, correlation : numpy.ndarray
        Fisher information ``M`` (cost-scaled), ``M⁻¹`` and the parameter correlation matrix.
    cramer_rao, cramer_rao_percent : numpy.ndarray
        ``CR_i = sqrt((M⁻¹)_ii)`` and ``100 CR_i/|θ_i|``.
    insensitivity, insensitivity_percent : numpy.ndarray
        ``I_i = 1/sqrt(M_ii)`` and ``100 I_i/|θ_i|``.
    residual_variance : float
        ``s² = J_total / (n_r − n_θ)``.
    fisher_well_conditioned : bool
        False if some parameter is not informed by the fitted pairs at all (its CR and I are
        inf) or the correlation-scaled ``M`` has a condition number above 1e12 (nearly
        unidentifiable combinations: huge CR).
    success : bool
        Optimizer convergence flag.
    message : str
        Optimizer message.
    nfev : int
        Cost evaluations.
    """

    structure: ModelStructure
    theta: np.ndarray
    theta0: np.ndarray
    param_names: tuple[str, ...]
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    delays: np.ndarray
    pairs: tuple[tuple[str, str], ...]
    pair_omega: dict
    J_pairs: dict
    J_total: float
    J_ave: float
    fisher: np.ndarray
    covariance: np.ndarray
    correlation: np.ndarray
    cramer_rao: np.ndarray
    cramer_rao_percent: np.ndarray
    insensitivity: np.ndarray
    insensitivity_percent: np.ndarray
    residual_variance: float
    fisher_well_conditioned: bool
    success: bool
    message: str
    nfev: int

    def system(self) -> control.StateSpace:
        """The identified model as a ``control.StateSpace`` (delays not included)."""
        s = self.structure
        return control.ss(self.A, self.B, self.C, self.D, states=list(s.state_names),
                          inputs=list(s.input_names), outputs=list(s.output_names))

    def frequency_response(self, omega) -> np.ndarray:
        """Model response ``(n_out, n_in, n_f)`` at ``omega`` (rad/s), delays included."""
        return model_frf(self.A, self.B, self.C, self.D, omega, delays=self.delays)

    def flagged(self, cr_percent_max: float = 20.0, insensitivity_percent_max: float = 10.0
                ) -> tuple[str, ...]:
        """Parameters outside Tischler's guidelines (CR% > 20 or I% > 10 by default)."""
        bad = (self.cramer_rao_percent > cr_percent_max) | (
            self.insensitivity_percent > insensitivity_percent_max)
        return tuple(n for n, b in zip(self.param_names, bad, strict=True) if b)

    def table(self) -> str:
        """A text table of parameters, CR bounds and insensitivities, then the pair costs."""
        lines = [f"{'parameter':<22}{'value':>12}{'CR':>12}{'CR%':>9}{'I%':>9}"]
        for k, name in enumerate(self.param_names):
            lines.append(f"{name:<22}{self.theta[k]:>12.5g}{self.cramer_rao[k]:>12.3g}"
                         f"{self.cramer_rao_percent[k]:>9.1f}"
                         f"{self.insensitivity_percent[k]:>9.2f}")
        lines.append(f"{'pair':<22}{'J':>12}{'n_w':>6}")
        for pr in self.pairs:
            lines.append(f"{pr[0] + '/' + pr[1]:<22}{self.J_pairs[pr]:>12.2f}"
                         f"{self.pair_omega[pr].size:>6}")
        lines.append(f"J_total = {self.J_total:.2f}, J_ave = {self.J_ave:.2f}")
        return "\n".join(lines)


def _channel_map(names_model, names_frf, what) -> list[int]:
    if all(n in names_frf for n in names_model):
        return [names_frf.index(n) for n in names_model]
    if len(names_model) == len(names_frf):
        return list(range(len(names_model)))
    raise ValueError(f"cannot match the model {what} {names_model} to the FRF {what} "
                     f"{names_frf}: give equal names or equal counts")


def _select_pairs(frf: FrequencyResponse, out_names, in_names, pairs, *, min_coherence,
                  n_points, min_points, omega_range):
    """[(i, j, fi, fj, idx)] of the pairs to fit; i, j model indices, fi, fj FRF indices."""
    omap = _channel_map(out_names, frf.output_names, "outputs")
    imap = _channel_map(in_names, frf.input_names, "inputs")

    def resolve(x, names, what):
        if isinstance(x, str):
            if x not in names:
                raise ValueError(f"unknown {what} {x!r} in pairs; known: {names}")
            return names.index(x)
        return int(x)

    if pairs is None:
        cand = [(i, j) for i in range(len(out_names)) for j in range(len(in_names))]
        explicit = False
    else:
        cand = [(resolve(o, out_names, "output"), resolve(i, in_names, "input"))
                for o, i in pairs]
        explicit = True
    sel = []
    for i, j in cand:
        fi, fj = omap[i], imap[j]
        rng = omega_range.get((out_names[i], in_names[j])) if isinstance(
            omega_range, dict) else omega_range
        idx = fit_points(frf.omega, frf.coherence[fi, fj], min_coherence=min_coherence,
                         n_points=n_points, omega_range=rng,
                         finite=np.isfinite(frf.H[fi, fj]) & (np.abs(frf.H[fi, fj]) > 0))
        if idx.size < min_points:
            if explicit:
                raise ValueError(
                    f"pair {out_names[i]}/{in_names[j]} has only {idx.size} coherent points "
                    f"(γ² ≥ {min_coherence}); need {min_points}")
            continue
        sel.append((i, j, fi, fj, idx))
    if not sel:
        raise ValueError(f"no input/output pair has {min_points} points with coherence ≥ "
                         f"{min_coherence}")
    return sel


class _Problem:
    """Residuals and analytic Jacobian of the eq. (18) fit."""

    def __init__(self, frf, structure: ModelStructure, sel, W_g, W_p):
        self.s = structure
        self.sel = sel
        self.W_g, self.W_p = W_g, W_p
        all_idx = np.unique(np.concatenate([p[4] for p in sel]))
        self.omega = frf.omega[all_idx]
        pos = {k: n for n, k in enumerate(all_idx)}
        self.pairs = []
        for i, j, fi, fj, idx in sel:
            Hd = frf.H[fi, fj, idx]
            g2 = frf.coherence[fi, fj, idx]
            w = np.sqrt(20.0 / idx.size * coherence_weight(g2))
            self.pairs.append(dict(i=i, j=j, f=np.array([pos[k] for k in idx]),
                                   mag=20.0 * np.log10(np.abs(Hd)),
                                   ph=np.angle(Hd, deg=True), w=w))
        ix = structure._idx
        self.ia, self.ib, self.it = ix["A"], ix["B"], ix["tau"]
        self._theta = None

    def _eval(self, theta):
        if self._theta is not None and np.array_equal(theta, self._theta):
            return
        A, B, C, D, tau = self.s.matrices(theta)
        n = A.shape[0]
        M = 1j * self.omega[:, None, None] * np.eye(n)[None] - A[None]
        X = np.linalg.solve(M, np.broadcast_to(B, (self.omega.size, *B.shape)))  # R B
        Yt = np.linalg.solve(M.transpose(0, 2, 1), np.broadcast_to(
            C.T, (self.omega.size, *C.T.shape))).transpose(0, 2, 1)  # C R
        H0 = C[None] @ X + D[None]  # (n_f, p, m) without delay
        self._theta = np.array(theta, copy=True)
        self._cache = (X, Yt, H0, tau)

    def residuals(self, theta):
        self._eval(theta)
        _, _, H0, tau = self._cache
        out = []
        for pr in self.pairs:
            h = H0[pr["f"], pr["i"], pr["j"]]
            w_f = self.omega[pr["f"]]
            mag = 20.0 * np.log10(np.maximum(np.abs(h), 1e-300))
            ph = np.angle(h, deg=True) - tau[pr["j"]] * w_f * _DEG
            out.append(pr["w"] * np.sqrt(self.W_g) * (mag - pr["mag"]))
            out.append(pr["w"] * np.sqrt(self.W_p) * wrap_deg(ph - pr["ph"]))
        return np.concatenate(out)

    def jacobian(self, theta):
        self._eval(theta)
        X, Yt, H0, _ = self._cache
        rows = []
        for pr in self.pairs:
            f, i, j = pr["f"], pr["i"], pr["j"]
            h = H0[f, i, j]
            h = np.where(np.abs(h) > 1e-300, h, 1e-300)
            ya = Yt[f, i, :]  # (n_pts, n)
            xa = X[f, :, j]
            gA = ya[:, self.ia[:, 0]] * xa[:, self.ia[:, 1]]
            gB = ya[:, self.ib[:, 0]] * (self.ib[:, 1] == j)[None, :]
            g = np.concatenate([gA, gB], axis=1) / h[:, None]
            dmag = _DB * g.real
            dph = _DEG * g.imag
            dtau_ph = -_DEG * self.omega[f][:, None] * (self.it == j)[None, :].astype(float)
            dmag = np.concatenate([dmag, np.zeros_like(dtau_ph)], axis=1)
            dph = np.concatenate([dph, dtau_ph], axis=1)
            rows.append(pr["w"][:, None] * np.sqrt(self.W_g) * dmag)
            rows.append(pr["w"][:, None] * np.sqrt(self.W_p) * dph)
        return np.concatenate(rows, axis=0)

    def pair_costs(self, r):
        out, k = [], 0
        for pr in self.pairs:
            nn = pr["f"].size
            out.append(float(np.sum(r[k:k + 2 * nn] ** 2)))
            k += 2 * nn
        return out


def _covariance(M: np.ndarray) -> tuple[np.ndarray, bool]:
    """``M⁻¹`` robust to unidentifiable parameters, and whether ``M`` was well conditioned.

    A parameter the selected data do not inform at all (``M_ii = 0``: e.g. a ``B`` entry of an
    input whose pairs were all left out) gets an infinite variance and no covariance; the rest
    is inverted through its eigen-decomposition with eigenvalues floored at ``1e-16 λ_max``, so
    a nearly unidentifiable combination shows as a huge (finite) bound instead of an error.
    """
    n = M.shape[0]
    d = np.diag(M)
    live = d > 1e-300 + 1e-20 * (np.max(d) if n else 0.0)
    cov = np.full((n, n), np.nan)
    cov[np.diag_indices(n)] = np.inf
    well = bool(np.all(live))
    if np.any(live):
        Ml = M[np.ix_(live, live)]
        s = np.sqrt(np.diag(Ml))
        lam, V = np.linalg.eigh(Ml / np.outer(s, s))  # correlation-scaled: conditioning only
        floor = 1e-16 * lam[-1]
        well = well and bool(lam[0] > 1e-12 * lam[-1])
        lam = np.maximum(lam, floor)
        cov[np.ix_(live, live)] = (V / lam) @ V.T / np.outer(s, s)
    return cov, well


def fit_state_space(
    frf: FrequencyResponse,
    structure: ModelStructure,
    *,
    pairs: Sequence[tuple] | None = None,
    min_coherence: float = 0.6,
    n_points: int = 20,
    min_points: int = 5,
    omega_range=None,
    theta0=None,
    bounds=(-np.inf, np.inf),
    W_g: float = W_G,
    W_p: float = W_P,
    max_nfev: int | None = None,
) -> FitResult:
    """Fit the free parameters of ``structure`` to ``frf`` by minimizing eq. (18).

    Parameters
    ----------
    frf : FrequencyResponse
        Measured frequency responses (e.g. from `tandemarm.ident.frf.estimate_frf`). Its
        channels are matched to the structure's by name, or else by position.
    structure : ModelStructure
        Model structure and starting values.
    pairs : sequence of (output, input), optional
        Pairs to fit, by name or index; default every pair with at least ``min_points``
        coherent points (an explicitly named pair with fewer raises `ValueError`).
    min_coherence, n_points, min_points : float, int, int
        Frequency selection (see `fit_points`).
    omega_range : (float, float) or dict, optional
        Fit band in rad/s for all pairs, or ``{(output, input): (lo, hi)}`` per pair.
    theta0 : array_like, optional
        Starting parameters (default ``structure.theta0()``).
    bounds : (lower, upper)
        Parameter bounds passed to `scipy.optimize.least_squares`.
    W_g, W_p : float
        Magnitude and phase weights of eq. (18).
    max_nfev : int, optional
        Evaluation limit of the optimizer.

    Returns
    -------
    FitResult
    """
    sel = _select_pairs(frf, structure.output_names, structure.input_names, pairs,
                        min_coherence=min_coherence, n_points=n_points,
                        min_points=min_points, omega_range=omega_range)
    prob = _Problem(frf, structure, sel, W_g, W_p)
    x0 = structure.theta0() if theta0 is None else np.asarray(theta0, dtype=float)
    if x0.shape != (structure.n_params,):
        raise ValueError(f"theta0 must have shape ({structure.n_params},), got {x0.shape}")
    res = scipy.optimize.least_squares(prob.residuals, x0, jac=prob.jacobian, method="trf",
                                       x_scale="jac", bounds=bounds, max_nfev=max_nfev,
                                       xtol=1e-12, ftol=1e-12, gtol=1e-10)
    theta = res.x
    r = prob.residuals(theta)
    Jac = prob.jacobian(theta)
    costs = prob.pair_costs(r)
    n_r, n_t = r.size, theta.size
    if n_r <= n_t:
        raise ValueError(f"{n_r} residuals for {n_t} parameters: select more pairs or points")
    J_total = float(np.sum(costs))
    s2 = J_total / (n_r - n_t)
    M = Jac.T @ Jac / s2
    cov, well = _covariance(M)
    with np.errstate(divide="ignore", invalid="ignore"):
        cr = np.sqrt(np.diag(cov))
        corr = cov / np.outer(cr, cr)
        ins = 1.0 / np.sqrt(np.diag(M))
        absth = np.abs(theta)
        cr_pct = np.where(absth > 0, 100.0 * cr / absth, np.inf)
        ins_pct = np.where(absth > 0, 100.0 * ins / absth, np.inf)
    A, B, C, D, tau = structure.matrices(theta)
    on, inn = structure.output_names, structure.input_names
    names = tuple((on[p[0]], inn[p[1]]) for p in sel)
    return FitResult(
        structure=structure, theta=theta, theta0=x0, param_names=structure.param_names,
        A=A, B=B, C=C, D=D, delays=tau, pairs=names,
        pair_omega={nm: frf.omega[p[4]] for nm, p in zip(names, sel, strict=True)},
        J_pairs=dict(zip(names, costs, strict=True)), J_total=J_total,
        J_ave=J_total / len(names), fisher=M, covariance=cov, correlation=corr,
        cramer_rao=cr, cramer_rao_percent=cr_pct, insensitivity=ins,
        insensitivity_percent=ins_pct, residual_variance=float(s2),
        fisher_well_conditioned=well, success=bool(res.success), message=str(res.message),
        nfev=int(res.nfev),
    )


def model_cost(
    frf: FrequencyResponse,
    model,
    *,
    pairs: Sequence[tuple] | None = None,
    min_coherence: float = 0.6,
    n_points: int = 20,
    min_points: int = 5,
    omega_range=None,
    delays=None,
    W_g: float = W_G,
    W_p: float = W_P,
) -> tuple[dict, float, float]:
    """Eq. (18) of a given model against ``frf``: ``(J_pairs, J_total, J_ave)``.

    ``model`` is a ``control.StateSpace``, an ``(A, B, C, D)`` tuple or a `FitResult`; the
    frequency selection is that of `fit_state_space` with the same arguments.
    """
    if isinstance(model, FitResult):
        delays = model.delays if delays is None else delays
        s = model.structure
        A, B, C, D = model.A, model.B, model.C, model.D
        on, inn = s.output_names, s.input_names
    else:
        if isinstance(model, control.StateSpace):
            A, B, C, D = (np.asarray(x, dtype=float) for x in (model.A, model.B, model.C,
                                                                model.D))
            on, inn = tuple(model.output_labels), tuple(model.input_labels)
        else:
            A, B, C, D = (np.atleast_2d(np.asarray(x, dtype=float)) for x in model)
            on = tuple(f"y{k}" for k in range(C.shape[0]))
            inn = tuple(f"u{k}" for k in range(B.shape[1]))
    sel = _select_pairs(frf, on, inn, pairs, min_coherence=min_coherence, n_points=n_points,
                        min_points=min_points, omega_range=omega_range)
    Hm = model_frf(A, B, C, D, frf.omega, delays=delays)
    J = {}
    for i, j, fi, fj, idx in sel:
        J[(on[i], inn[j])] = cifer_cost(frf.H[fi, fj, idx], Hm[i, j, idx],
                                        frf.coherence[fi, fj, idx], W_g=W_g, W_p=W_p)
    tot = float(sum(J.values()))
    return J, tot, tot / len(J)
