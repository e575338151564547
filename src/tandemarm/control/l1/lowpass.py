"""The low-pass filter C(s) of the control law (38): `lowpass_filter` and the check of
condition (39a) on a given filter."""

from __future__ import annotations

import control
import numpy as np

HURWITZ_TOL = 1e-9


# ----------------------------------------------------------------------------------------
# the low-pass filter C(s)


def lowpass_filter(m: int = 4, omega_n: float = 5.0, zeta: float = 0.6, *,
                   extra_order: int = 0, extra_pole: float | None = None) -> control.StateSpace:
    """Diagonal filter ``C(s) = c(s) I_m``, ``c = ω_n²/(s² + 2ζω_n s + ω_n²) · (a/(s+a))^k``.

    The defaults give the paper's ``25/(s² + 6s + 25)`` (eq. 56). ``extra_order = k ≥ 1`` adds
    first-order lags at ``a = extra_pole`` (default ``2 ω_n``), raising the relative degree to
    ``2 + k``: with k ≥ 1, ``C(s) H_1⁻¹(s)`` is proper for the paper's loop (package docstring).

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


def check_filter(lowpass, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    if sa >= -HURWITZ_TOL:
        raise ValueError(f"C(s) must be stable: a pole has real part {sa:.3g} ≥ 0")
    dc = -Cg @ np.linalg.solve(Ag, Bg)
    err = float(np.abs(dc - np.eye(m)).max())
    if err > 1e-9:
        raise ValueError(f"C(s) must have C(0) = I (eq. 39): max |C(0) − I| = {err:.3g}")
    return Ag, Bg, Cg
