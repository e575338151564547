"""MIMO frequency responses from recorded inputs and outputs (CIFER practice, paper section 2.4).

Pure NumPy/SciPy. The data are one or more records (typically one sweep per input channel), each
holding the *actual* inputs ``u`` (what reached the plant, e.g. ``u_b`` after the feedback of
the stabilizing controller, not the sweep reference) and the outputs ``y``, sampled every
``dt`` seconds.

Method
------
1. **Spectra** (`cross_spectra`). Each record is cut into segments of ``L = window/dt`` samples
   overlapping by ``overlap`` (80 % by default), the segment mean is removed, a periodic
   Hann window applied, and the discrete-time Fourier transform
   ``Z(ω) = Σ_n w[n] z[n] e^{−jωn·dt}`` evaluated *at the requested frequencies* by a matrix
   product with the kernel ``e^{−jωn·dt}``. This is what the chirp-z transform computes on a
   unit-circle arc, but at arbitrary (log-spaced) points instead of equally spaced ones; it costs
   ``n_ω·L`` per segment and channel, which for the ~100 frequencies of an identification is
   less than a CZT over the same band. The spectral matrix of ``z = [u; y]`` is averaged over
   all segments of all records, ``Σ(ω) = 2/(f_s Σw²) · mean_k Z_k Z_kᴴ`` (one-sided density,
   scipy's ``csd`` scaling: ``S_yu[i, j] = csd(u_j, y_i)``).
2. **Conditioned frequency response** (`frf_from_spectra`). With ``S_uu = E[U Uᴴ]`` and
   ``S_yu = E[Y Uᴴ]``, the MIMO estimate is ``H = S_yu S_uu⁻¹`` (Bendat & Piersol, *Random
   Data*; Tischler & Remple). It removes the contribution of the other, correlated
   inputs (in closed loop every input moves with every sweep), which the SISO ratio
   ``S_yu[i, j] / S_uu[j, j]`` does not. Coherences:

   * ordinary ``γ²_ij = |S_yu[i,j]|² / (S_uu[j,j] S_yy[i])``;
   * partial ``γ²_ij·(rest)``, the coherence of ``y_i`` with ``u_j`` once the linear effect of
     the other inputs is removed from both, from the inverse ``P`` of the spectral matrix of
     ``[u; y_i]``: ``|P_{y u_j}|² / (P_yy P_{u_j u_j})``. It equals the ordinary coherence for
     one input, and it is the coherence that goes with the conditioned ``H_ij``
     (``FrequencyResponse.coherence``);
   * multiple ``γ²_i = (S_yu S_uu⁻¹ S_uy)_ii / S_yy[i]``: the fraction of the output explained by
     all inputs together.

   Random error of each element (Bendat & Piersol, with the degrees of freedom of
   conditioned spectra): ``ε_r = sqrt(1 − γ²) / (|γ| sqrt(2 n_d))``, ``n_d = n_eff − (n_in −
   1)``, where ``n_eff`` is the equivalent number of independent averages of overlapped Hann
   segments (Welch 1967: ``K / (1 + 2 Σ_l (1 − l/K) ρ(l)²)``, ``ρ(l)`` the window's overlap
   correlation at lag ``l`` segments), summed over the records.
3. **Composite** (`estimate_frf`). The spectra are computed for several window lengths
   (default five, from half the shortest record down by factors of two). A window of length
   ``T_w`` is used only at ``ω ≥ 2π·min_periods/T_w`` (default 4 periods; the longest window
   down to ``longest_min_periods`` = 2, the usual lowest-frequency rule, since nothing else
   covers that band). Per frequency and input/output pair, the usable window estimates are
   combined:

   * ``composite="mse"`` (default): the inverse-MSE average ``H_c = Σ_k H_k/m_k / Σ_k 1/m_k``
     in the complex plane, with ``m_k = ε_k² + |H_k − H_ref|²/|H_ref|²`` and ``H_ref`` the
     estimate of the longest usable window. The second term is a (conservative) estimate of
     the window's resolution bias: a Hann window of length ``T_w`` smooths ``H`` over a few
     ``2π/T_w``, which near a mode biases the estimate (growing like ``1/T_w²``) while its
     coherence stays high and its random error small (many averages). Measured on a ζ = 0.5
     mode at 1.9 rad/s from 130 s sweeps, noise-free: 0.4 % for the 65 s window, 1.7 % at
     32 s, 6 % at 16 s; weighting by ``ε_r`` alone let the short windows pull the composite to
     about 1.9 % error there, this weighting to 1.2 %;
   * ``composite="weighted"``: ``m_k = ε_k²`` (random error only);
   * ``composite="min_error"``: the single window estimate with the lowest random error.

   The composite coherence is the same weighted average of the window coherences (for
   "min_error", the chosen window's); the reported random error is the smallest window error
   (the windows share the data, so their errors are not independent and the combination is
   not credited with more accuracy than its best member). The multiple coherence is combined
   with weights ``2 n_d γ²/(1 − γ²)`` (its own ``1/ε_r²``). This is a simpler stand-in for
   CIFER's composite windowing, which finds one magnitude and phase per frequency that best
   matches all windows weighted by their random errors; in both, long windows dominate at low
   frequency and short ones (more averages) at high frequency.

Limits: the coherence cannot tell a good estimate from leakage of strong nearby input power,
so within about ``2·2π/T_w`` of the band edges of the excitation (e.g. just below a sweep's
``f_min``) the estimate can be biased at high coherence: keep the fit band inside the swept
band. Records sampled from a first-order-hold (linearly interpolated) input give
``H(jω)·sinc²(ωΔt/2)``; a zero-order-held input (a sampled controller) adds a half-sample delay,
which a fitted input delay absorbs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.signal

__all__ = [
    "FrequencyResponse",
    "Spectra",
    "channel_names",
    "cross_spectra",
    "default_windows",
    "estimate_frf",
    "frf_from_spectra",
    "model_frf",
]

_COMPOSITES = ("mse", "weighted", "min_error")
_GAMMA_CLIP = 1e-12


def _as_records(x, name: str) -> list[np.ndarray]:
    """One array (N,) / (N, c) or a sequence of them → list of float (N_r, c) arrays."""
    if isinstance(x, list | tuple) and len(x) > 0 and np.ndim(x[0]) >= 1:
        recs = [np.asarray(r, dtype=float) for r in x]
    else:
        recs = [np.asarray(x, dtype=float)]
    out = []
    for k, r in enumerate(recs):
        if r.ndim == 1:
            r = r[:, None]
        if r.ndim != 2 or r.shape[0] < 2 or r.shape[1] < 1:
            raise ValueError(f"{name} record {k} must have shape (N,) or (N, channels), "
                             f"got {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError(f"{name} record {k} contains NaN or infinite samples")
        out.append(r)
    if len({r.shape[1] for r in out}) != 1:
        raise ValueError(f"all {name} records must have the same number of channels")
    return out


def _check_records(u, y) -> tuple[list[np.ndarray], list[np.ndarray]]:
    us, ys = _as_records(u, "u"), _as_records(y, "y")
    if len(us) != len(ys):
        raise ValueError(f"u has {len(us)} records but y has {len(ys)}")
    for k, (a, b) in enumerate(zip(us, ys, strict=True)):
        if a.shape[0] != b.shape[0]:
            raise ValueError(f"record {k}: u has {a.shape[0]} samples but y has {b.shape[0]}")
    return us, ys


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    return dt


def _check_omega(omega, dt: float) -> np.ndarray:
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    if omega.ndim != 1 or omega.size == 0:
        raise ValueError("omega must be a non-empty 1-D array of frequencies in rad/s")
    if np.any(~np.isfinite(omega)) or np.any(omega <= 0):
        raise ValueError("omega must hold positive finite frequencies (rad/s)")
    if np.any(omega >= np.pi / dt):
        raise ValueError(f"omega must stay below the Nyquist frequency π/dt = {np.pi / dt} rad/s")
    return omega


def channel_names(names: Sequence[str] | None, n: int, prefix: str, what: str
                  ) -> tuple[str, ...]:
    """``n`` channel names: ``names`` as strings, or ``prefix0 … prefix{n−1}`` when None;
    ``ValueError`` naming ``what`` when the count is not ``n``."""
    if names is None:
        return tuple(f"{prefix}{k}" for k in range(n))
    names = tuple(str(s) for s in names)
    if len(names) != n:
        raise ValueError(f"{what} has {len(names)} names for {n} channels")
    return names


def _welch_n_eff(window: np.ndarray, step: int, n_seg: int) -> float:
    """Equivalent number of independent averages of ``n_seg`` overlapped segments (Welch)."""
    L = window.size
    w2 = float(np.sum(window**2))
    s = 0.0
    for lag in range(1, n_seg):
        shift = lag * step
        if shift >= L:
            break
        rho = float(np.dot(window[: L - shift], window[shift:])) / w2
        s += (1.0 - lag / n_seg) * rho**2
    return n_seg / (1.0 + 2.0 * s)


@dataclass(frozen=True)
class Spectra:
    """Averaged spectral matrices of ``z = [u; y]`` for one window length (`cross_spectra`).

    Attributes
    ----------
    omega : numpy.ndarray
        Frequencies (rad/s), shape ``(n_f,)``.
    window : float
        Window length (s).
    S_uu : numpy.ndarray
        ``E[U Uᴴ]``, shape ``(n_f, n_in, n_in)``, one-sided density.
    S_yu : numpy.ndarray
        ``E[Y Uᴴ]``, shape ``(n_f, n_out, n_in)``; ``S_yu[:, i, j]`` is scipy's ``csd(u_j, y_i)``.
    S_yy : numpy.ndarray
        Output auto-spectra ``E[|Y_i|²]`` (real), shape ``(n_f, n_out)``.
    n_segments : int
        Number of segments averaged (all records).
    n_eff : float
        Equivalent number of independent averages (Welch), all records.
    """

    omega: np.ndarray
    window: float
    S_uu: np.ndarray
    S_yu: np.ndarray
    S_yy: np.ndarray
    n_segments: int
    n_eff: float


def cross_spectra(
    u,
    y,
    dt: float,
    omega,
    window: float,
    *,
    overlap: float = 0.8,
    detrend: str | None = "constant",
) -> Spectra:
    """Spectral matrices of ``[u; y]`` at the frequencies ``omega`` for one window length.

    Parameters
    ----------
    u, y : array_like or sequence of array_like
        Inputs ``(N,)``/``(N, n_in)`` and outputs ``(N,)``/``(N, n_out)``, or sequences of such
        records (possibly of different lengths). Records shorter than the window are skipped.
    dt : float
        Sample time (s).
    omega : array_like
        Frequencies (rad/s), ``0 < ω < π/dt``.
    window : float
        Window (segment) length in s.
    overlap : float
        Fraction of overlap of consecutive segments, ``0 ≤ overlap < 1``.
    detrend : {"constant", "linear", None}
        Trend removed from each segment before windowing.

    Returns
    -------
    Spectra
    """
    dt = _check_dt(dt)
    omega = _check_omega(omega, dt)
    us, ys = _check_records(u, y)
    overlap = float(overlap)
    if not 0.0 <= overlap < 1.0:
        raise ValueError(f"overlap must be in [0, 1), got {overlap}")
    if detrend not in ("constant", "linear", None):
        raise ValueError(f"detrend must be 'constant', 'linear' or None, got {detrend!r}")
    L = round(float(window) / dt)
    if L < 8:
        raise ValueError(f"window ({window} s) must hold at least 8 samples of dt ({dt} s)")
    step = max(1, round(L * (1.0 - overlap)))
    w = scipy.signal.get_window("hann", L)  # periodic (DFT-even) Hann, as scipy.signal.csd
    kernel = np.exp(-1j * np.outer(omega, np.arange(L) * dt))  # (n_f, L)
    n_in, n_out = us[0].shape[1], ys[0].shape[1]
    c = n_in + n_out
    acc = np.zeros((omega.size, c, c), dtype=complex)
    n_seg_total, n_eff = 0, 0.0
    for ur, yr in zip(us, ys, strict=True):
        N = ur.shape[0]
        if N < L:
            continue
        K = 1 + (N - L) // step
        z = np.concatenate([ur, yr], axis=1)
        idx = np.arange(K)[:, None] * step + np.arange(L)[None, :]
        seg = z[idx]  # (K, L, c)
        if detrend is not None:
            seg = scipy.signal.detrend(seg, axis=1, type=detrend)
        seg = seg * w[None, :, None]
        Z = kernel @ seg.transpose(1, 0, 2).reshape(L, K * c)  # (n_f, K*c)
        Z = Z.reshape(omega.size, K, c)
        acc += np.einsum("fka,fkb->fab", Z, Z.conj())
        n_seg_total += K
        n_eff += _welch_n_eff(w, step, K)
    if n_seg_total == 0:
        longest = max(r.shape[0] for r in us) * dt
        raise ValueError(f"window ({window} s) is longer than every record (longest {longest} s)")
    fs = 1.0 / dt
    scale = np.where(np.isclose(omega, np.pi * fs), 1.0, 2.0) / (fs * np.sum(w**2) * n_seg_total)
    S = acc * scale[:, None, None]
    return Spectra(
        omega=omega,
        window=L * dt,
        S_uu=S[:, :n_in, :n_in],
        S_yu=S[:, n_in:, :n_in],
        S_yy=np.real(np.einsum("fii->fi", S[:, n_in:, n_in:])),
        n_segments=n_seg_total,
        n_eff=n_eff,
    )


def frf_from_spectra(sp: Spectra, *, cond_tol: float = 1e-10) -> dict[str, np.ndarray]:
    """Conditioned frequency response, coherences and random error from one `Spectra`.

    Returns a dict of arrays indexed ``[output, input, frequency]`` (``multiple_coherence``:
    ``[output, frequency]``): ``H``, ``coherence`` (partial), ``ordinary_coherence``,
    ``multiple_coherence``, ``random_error``, ``valid`` (``[frequency]``: ``S_uu`` well
    conditioned, i.e. the smallest eigenvalue of the input correlation matrix exceeds
    ``cond_tol``) and ``n_d`` (the degrees of freedom used in the random error). Invalid
    frequencies hold NaN.
    """
    S_uu, S_yu, S_yy = sp.S_uu, sp.S_yu, sp.S_yy
    n_f, n_out, n_in = S_yu.shape
    d = np.sqrt(np.maximum(np.real(np.einsum("fii->fi", S_uu)), 0.0))  # (n_f, n_in)
    with np.errstate(divide="ignore", invalid="ignore"):
        R = S_uu / (d[:, :, None] * d[:, None, :])
        R = np.where(np.isfinite(R), R, 0.0)
    lam = np.linalg.eigvalsh(0.5 * (R + R.conj().transpose(0, 2, 1)))[:, 0]
    valid = (np.min(d, axis=1) > 0) & (lam > cond_tol) & np.all(S_yy > 0, axis=1)
    nan = np.full((n_out, n_in, n_f), np.nan)
    out = {k: nan.copy() for k in ("coherence", "ordinary_coherence", "random_error")}
    out["H"] = nan.astype(complex)
    out["multiple_coherence"] = np.full((n_out, n_f), np.nan)
    out["valid"] = valid
    n_d = max(sp.n_eff - (n_in - 1), 1.0)
    out["n_d"] = np.asarray(n_d)
    if not np.any(valid):
        return out
    Suu, Syu, Syy = S_uu[valid], S_yu[valid], S_yy[valid]
    m = Suu.shape[0]
    H = Syu @ np.linalg.inv(Suu)  # (m, n_out, n_in)
    duu = np.real(np.einsum("fii->fi", Suu))
    ordinary = np.abs(Syu) ** 2 / (duu[:, None, :] * Syy[:, :, None])
    multiple = np.real(np.sum(H * Syu.conj(), axis=2)) / Syy
    # partial coherence from the inverse of the spectral matrix of [u; y_i], per output i
    Sig = np.zeros((m, n_out, n_in + 1, n_in + 1), dtype=complex)
    Sig[:, :, :n_in, :n_in] = Suu[:, None]
    Sig[:, :, n_in, :n_in] = Syu
    Sig[:, :, :n_in, n_in] = Syu.conj()
    Sig[:, :, n_in, n_in] = Syy
    diag = np.real(np.einsum("foii->foi", Sig))
    Sig = Sig + np.einsum("foi,ij->foij", diag * 1e-12, np.eye(n_in + 1))  # guard γ² = 1
    P = np.linalg.inv(Sig)
    Pd = np.real(np.einsum("foii->foi", P))
    partial = np.abs(P[:, :, n_in, :n_in]) ** 2 / (Pd[:, :, n_in, None] * Pd[:, :, :n_in])
    partial = np.clip(partial, 0.0, 1.0)
    g2 = np.clip(partial, _GAMMA_CLIP, 1.0 - _GAMMA_CLIP)
    err = np.sqrt(1.0 - g2) / (np.sqrt(g2) * np.sqrt(2.0 * n_d))
    out["H"][:, :, valid] = H.transpose(1, 2, 0)
    out["coherence"][:, :, valid] = partial.transpose(1, 2, 0)
    out["ordinary_coherence"][:, :, valid] = np.clip(ordinary, 0.0, 1.0).transpose(1, 2, 0)
    out["multiple_coherence"][:, valid] = np.clip(multiple, 0.0, 1.0).T
    out["random_error"][:, :, valid] = err.transpose(1, 2, 0)
    return out


@dataclass(frozen=True)
class FrequencyResponse:
    """A (composite) MIMO frequency-response estimate, arrays indexed ``[output, input, freq]``.

    Attributes
    ----------
    omega : numpy.ndarray
        Frequencies (rad/s), ``(n_f,)``.
    H : numpy.ndarray
        Complex frequency response ``(n_out, n_in, n_f)``.
    coherence : numpy.ndarray
        Partial coherence γ² of each pair (ordinary coherence when there is one input).
    ordinary_coherence : numpy.ndarray
        Ordinary coherence of each pair, ``(n_out, n_in, n_f)``.
    multiple_coherence : numpy.ndarray
        Multiple coherence of each output with all inputs, ``(n_out, n_f)``.
    random_error : numpy.ndarray
        Normalized random error ε_r of each element, ``(n_out, n_in, n_f)``.
    input_names, output_names : tuple of str
        Channel names.
    windows : tuple of float
        Window lengths (s) of the composite.
    window_H, window_coherence, window_random_error : numpy.ndarray
        Per-window estimates, ``(n_windows, n_out, n_in, n_f)``.
    window_valid : numpy.ndarray
        ``(n_windows, n_f)``: window used at that frequency.
    composite : str
        How the windows were combined ("mse", "weighted", "min_error" or "single").
    """

    omega: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    ordinary_coherence: np.ndarray
    multiple_coherence: np.ndarray
    random_error: np.ndarray
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    windows: tuple[float, ...] = ()
    window_H: np.ndarray | None = None
    window_coherence: np.ndarray | None = None
    window_random_error: np.ndarray | None = None
    window_valid: np.ndarray | None = None
    composite: str = "single"

    @property
    def n_outputs(self) -> int:
        """Number of outputs."""
        return self.H.shape[0]

    @property
    def n_inputs(self) -> int:
        """Number of inputs."""
        return self.H.shape[1]

    @property
    def freq_hz(self) -> np.ndarray:
        """Frequencies in Hz."""
        return self.omega / (2.0 * np.pi)

    def magnitude_db(self) -> np.ndarray:
        """``20 log10 |H|`` (dB), shape ``(n_out, n_in, n_f)``."""
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(np.abs(self.H))

    def phase_deg(self, unwrap: bool = False) -> np.ndarray:
        """Phase of ``H`` in degrees, in (−180, 180] or unwrapped along frequency."""
        ph = np.angle(self.H, deg=True)
        if unwrap:
            ph = np.where(np.isfinite(ph), ph, 0.0)
            ph = np.unwrap(ph, period=360.0, axis=-1)
            ph[~np.isfinite(self.H)] = np.nan
        return ph

    def index(self, output, input) -> tuple[int, int]:
        """``(i, j)`` of an output and an input given by name or index."""
        def one(x, names, what):
            if isinstance(x, str):
                if x not in names:
                    raise ValueError(f"unknown {what} {x!r}; known: {names}")
                return names.index(x)
            k = int(x)
            if not 0 <= k < len(names):
                raise ValueError(f"{what} index {k} out of range 0..{len(names) - 1}")
            return k
        return one(output, self.output_names, "output"), one(input, self.input_names, "input")

    def pair(self, output, input) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(omega, H, coherence)`` of one input/output pair."""
        i, j = self.index(output, input)
        return self.omega, self.H[i, j], self.coherence[i, j]


def default_windows(record_durations: Sequence[float], dt: float, n: int = 5) -> tuple[float, ...]:
    """``n`` window lengths from half the shortest record down by factors of 2 (≥ 32 samples)."""
    t_max = 0.5 * min(record_durations)
    wins = [t_max / 2.0**k for k in range(n)]
    wins = [w for w in wins if w >= 32 * dt]
    if not wins:
        raise ValueError(f"records are too short for spectral windows (shortest {2 * t_max} s)")
    return tuple(wins)


def estimate_frf(
    u,
    y,
    dt: float,
    omega=None,
    *,
    windows: Sequence[float] | None = None,
    overlap: float = 0.8,
    min_periods: float = 4.0,
    longest_min_periods: float = 2.0,
    composite: str = "mse",
    detrend: str | None = "constant",
    input_names: Sequence[str] | None = None,
    output_names: Sequence[str] | None = None,
) -> FrequencyResponse:
    """Composite multi-window MIMO frequency response from input/output records.

    Parameters
    ----------
    u, y : array_like or sequence of array_like
        Actual inputs ``(N, n_in)`` and outputs ``(N, n_out)`` (1-D for one channel), or a list
        of records (e.g. one sweep per input channel), all sampled every ``dt``.
    dt : float
        Sample time (s).
    omega : array_like, optional
        Frequencies (rad/s) to evaluate; default 100 log-spaced points from the lowest frequency
        the longest window resolves to half the Nyquist frequency.
    windows : sequence of float, optional
        Window lengths (s); default `default_windows` (five, from half the shortest record).
    overlap : float
        Segment overlap fraction (default 0.8).
    min_periods : float
        A window of length ``T_w`` (other than the longest) is used only at
        ``ω ≥ 2π·min_periods/T_w``.
    longest_min_periods : float
        The same for the longest window.
    composite : {"mse", "weighted", "min_error"}
        How window estimates are combined (see the module docstring).
    detrend : {"constant", "linear", None}
        Per-segment trend removal.
    input_names, output_names : sequence of str, optional
        Channel names (default ``u0, u1, ...`` and ``y0, y1, ...``).

    Returns
    -------
    FrequencyResponse
    """
    dt = _check_dt(dt)
    us, ys = _check_records(u, y)
    if composite not in _COMPOSITES:
        raise ValueError(f"composite must be one of {_COMPOSITES}, got {composite!r}")
    min_periods, longest_min_periods = float(min_periods), float(longest_min_periods)
    for nm, v in (("min_periods", min_periods), ("longest_min_periods", longest_min_periods)):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{nm} must be positive, got {v}")
    durations = [r.shape[0] * dt for r in us]
    if windows is None:
        windows = default_windows(durations, dt)
    windows = tuple(sorted((float(w) for w in windows), reverse=True))
    if not windows or any(not np.isfinite(w) or w <= 0 for w in windows):
        raise ValueError(f"windows must be positive lengths in s, got {windows}")
    if omega is None:
        lo = 2.0 * np.pi * min(min_periods, longest_min_periods) / windows[0]
        hi = 0.5 * np.pi / dt
        if lo >= hi:
            raise ValueError("the longest window does not resolve any frequency below π/(2 dt)")
        omega = np.geomspace(lo, hi, 100)
    omega = _check_omega(omega, dt)
    n_in, n_out = us[0].shape[1], ys[0].shape[1]
    in_names = channel_names(input_names, n_in, "u", "input_names")
    out_names = channel_names(output_names, n_out, "y", "output_names")

    per = []
    for k, w in enumerate(windows):
        sp = cross_spectra(us, ys, dt, omega, w, overlap=overlap, detrend=detrend)
        r = frf_from_spectra(sp)
        periods = longest_min_periods if k == 0 else min_periods
        usable = r["valid"] & (omega >= 2.0 * np.pi * periods / sp.window)
        for key in ("H", "coherence", "ordinary_coherence", "random_error"):
            r[key][..., ~usable] = np.nan
        r["multiple_coherence"][:, ~usable] = np.nan
        r["usable"] = usable
        per.append(r)
    WH = np.stack([r["H"] for r in per])
    WC = np.stack([r["coherence"] for r in per])
    WO = np.stack([r["ordinary_coherence"] for r in per])
    WM = np.stack([r["multiple_coherence"] for r in per])
    WE = np.stack([r["random_error"] for r in per])
    WV = np.stack([r["usable"] for r in per])
    ok = np.isfinite(WE) & np.isfinite(WH)
    any_ok = np.any(ok, axis=0)
    # multiple coherence: combined by the random error it implies (same n_d as the pairs)
    okm = np.isfinite(WM)
    gm = np.clip(np.where(okm, WM, 0.5), _GAMMA_CLIP, 1.0 - _GAMMA_CLIP)
    n_d = np.array([float(r["n_d"]) for r in per])[:, None, None]
    wm = np.where(okm, 2.0 * n_d * gm / (1.0 - gm), 0.0)  # 1/ε_r² of the multiple coherence
    with np.errstate(invalid="ignore", divide="ignore"):
        if composite in ("weighted", "mse"):
            var = np.where(ok, WE, 1.0) ** 2
            if composite == "mse":
                # reference: the longest window usable at each frequency (least resolution bias)
                first = np.argmax(ok, axis=0)[None]
                Href = np.take_along_axis(np.where(ok, WH, np.nan), first, 0)
                d2 = np.abs(np.where(ok, WH, Href) - Href) ** 2 / np.abs(Href) ** 2
                var = var + np.where(np.isfinite(d2), d2, 0.0)  # + estimated bias²
            wts = np.where(ok, 1.0 / var, 0.0)
            tot = np.sum(wts, axis=0)
            H = np.sum(wts * np.where(ok, WH, 0.0), axis=0) / tot
            coh = np.sum(wts * np.where(ok, WC, 0.0), axis=0) / tot
            ordc = np.sum(wts * np.where(ok, WO, 0.0), axis=0) / tot
            mult = np.sum(wm * np.where(okm, WM, 0.0), axis=0) / np.sum(wm, axis=0)
        else:
            best = np.argmin(np.where(ok, WE, np.inf), axis=0)[None]
            H = np.take_along_axis(WH, best, 0)[0]
            coh = np.take_along_axis(WC, best, 0)[0]
            ordc = np.take_along_axis(WO, best, 0)[0]
            mult = np.take_along_axis(WM, np.argmax(wm, axis=0)[None], 0)[0]
        err = np.min(np.where(ok, WE, np.inf), axis=0)
    for arr in (H, coh, ordc, err):
        arr[~any_ok] = np.nan
    mult = np.where(np.any(okm, axis=0), mult, np.nan)
    return FrequencyResponse(
        omega=omega, H=H, coherence=coh, ordinary_coherence=ordc, multiple_coherence=mult,
        random_error=err, input_names=in_names, output_names=out_names, windows=windows,
        window_H=WH, window_coherence=WC, window_random_error=WE, window_valid=WV,
        composite=composite,
    )


def model_frf(A, B, C, D=None, omega=None, *, delays=None) -> np.ndarray:
    """``H(jω) = (C (jωI − A)⁻¹ B + D) · diag(e^{−jωτ_j})`` of a continuous-time model.

    Parameters
    ----------
    A, B, C : array_like
        State-space matrices ``(n, n)``, ``(n, m)``, ``(p, n)``.
    D : array_like, optional
        Feedthrough ``(p, m)`` (default zero).
    omega : array_like
        Frequencies (rad/s).
    delays : array_like, optional
        Input time delays ``τ_j`` (s), shape ``(m,)``.

    Returns
    -------
    numpy.ndarray
        ``(p, m, n_f)`` complex.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.atleast_2d(np.asarray(B, dtype=float))
    C = np.atleast_2d(np.asarray(C, dtype=float))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    D = np.zeros((p, m)) if D is None else np.asarray(D, dtype=float).reshape(p, m)
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    jw = 1j * omega[:, None, None] * np.eye(n)[None]
    X = np.linalg.solve(jw - A[None], np.broadcast_to(B, (omega.size, n, m)))
    H = (C[None] @ X + D[None]).transpose(1, 2, 0)
    if delays is not None:
        tau = np.asarray(delays, dtype=float).reshape(m)
        H = H * np.exp(-1j * np.outer(tau, omega))[None]
    return H
