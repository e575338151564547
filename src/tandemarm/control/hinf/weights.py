"""The weights of eq. (27) (package docstring, "Weights chosen for this vehicle"):
first-order shapes, `Weights`, `default_weights`, and their validation."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg

from tandemarm.control.analysis import spectral_abscissa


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
    check_pos(bandwidth=bandwidth, peak=peak, dc_error=dc_error)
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
    check_pos(corner=corner, peak=peak, hf_bound=hf_bound)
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
    check_pos(dc_gain=dc_gain, corner=corner)
    return control.tf([dc_gain * corner], [1.0, corner])


def check_pos(**kw):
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
    """The weights documented in the package docstring (channels u, v, w, r).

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
    check_pos(**{f"u_max[{i}]": u for i, u in enumerate(u_max)})
    return Weights.diagonal(
        We=[tracking_weight(b, peak_s, dc_error) for b in bw],
        Wb=[rolloff_weight(rolloff_factor * b, peak_t, hf_t) for b in bw],
        Wf=[lowpass_weight(dist_gain, dist_corner) for _ in bw],
        Wu=[1.0 / u for u in u_max],
    )


def weight_abcd(W, name: str, size: int, signal: str):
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
