"""Time-domain verification of an identified model: simulation and Theil's inequality (eq. 20).

Pure NumPy/SciPy.

* `simulate_linear`: the response of a continuous-time linear model to recorded inputs, by the
  exact discretization of `scipy.signal.lsim` (first-order hold: the input varies linearly
  between samples, right for smooth recorded signals; or zero-order hold: the input is held,
  right for a sampled controller's output), with optional input time delays.
* `theil_inequality`: Theil's inequality coefficient (TIC), eq. (20).
* `validate_time_domain`: both, for a model (``control.StateSpace``, ``(A, B, C, D)`` or a
  `tandemarm.ident.fit.FitResult`) against a validation record, e.g. the response to the
  filtered square waves of `tandemarm.ident.excitation.filtered_square_wave`.

Eq. (20) and the standard TIC
-----------------------------
With the residual ``e = y_test − y_sim`` and ``‖·‖`` the Euclidean norm of the output vector at
one sample, Tischler & Remple (*Aircraft and Rotorcraft System Identification*, 2nd ed.,
2012) define

    TIC = sqrt(mean ‖e‖²) / ( sqrt(mean ‖y_sim‖²) + sqrt(mean ‖y_test‖²) ),

which lies in [0, 1]: 0 for a perfect match, 1 for ``y_sim = −y_test`` (or one of them zero);
values below about 0.25–0.3 indicate good predictive accuracy. The paper's eq. (20) prints the
two mean squares under *one* root in the denominator,

    TIC_printed = sqrt(mean ‖e‖²) / sqrt( mean ‖y_sim‖² + mean ‖y_test‖² ),

which ranges over [0, √2] and is always larger than the standard value, by a factor between 1
(one signal much smaller than the other) and √2 (equal powers): for a good model (equal powers)
``TIC_printed ≈ √2·TIC``. So the paper's 0.1596, if computed as printed, is about 0.113 by the
standard definition. ``definition="standard"`` (default) or ``"printed"`` selects the formula.
Both are invariant to a common scale of ``y_test`` and ``y_sim``, but not to the relative
scaling of the output channels: a channel with large numbers dominates the vector norm, so
`validate_time_domain` also reports the TIC of each channel alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import scipy.signal

__all__ = [
    "ValidationResult",
    "simulate_linear",
    "theil_inequality",
    "validate_time_domain",
]

_DEFINITIONS = ("standard", "printed")


def theil_inequality(y_test, y_sim, *, definition: str = "standard") -> float:
    """Theil's inequality coefficient between a measured and a simulated response, eq. (20).

    Parameters
    ----------
    y_test, y_sim : array_like
        Measured and simulated outputs, shape ``(n,)`` or ``(n, n_out)`` (samples first).
    definition : {"standard", "printed"}
        ``"standard"``: ``sqrt(mean‖e‖²) / (sqrt(mean‖y_sim‖²) + sqrt(mean‖y_test‖²))``
        (Tischler & Remple; in [0, 1]); ``"printed"``: the paper's eq. (20) as printed,
        ``sqrt(mean‖e‖²) / sqrt(mean‖y_sim‖² + mean‖y_test‖²)`` (in [0, √2]). See the module
        docstring.

    Returns
    -------
    float
    """
    if definition not in _DEFINITIONS:
        raise ValueError(f"definition must be one of {_DEFINITIONS}, got {definition!r}")
    yt = np.asarray(y_test, dtype=float)
    ys = np.asarray(y_sim, dtype=float)
    if yt.shape != ys.shape:
        raise ValueError(f"y_test {yt.shape} and y_sim {ys.shape} must have the same shape")
    if yt.ndim == 1:
        yt, ys = yt[:, None], ys[:, None]
    if yt.ndim != 2 or yt.shape[0] == 0:
        raise ValueError(f"y must have shape (n,) or (n, n_out), got {yt.shape}")
    if not (np.all(np.isfinite(yt)) and np.all(np.isfinite(ys))):
        raise ValueError("y_test and y_sim must be finite")
    e2 = np.mean(np.sum((yt - ys) ** 2, axis=1))
    s2 = np.mean(np.sum(ys**2, axis=1))
    t2 = np.mean(np.sum(yt**2, axis=1))
    den = np.sqrt(s2) + np.sqrt(t2) if definition == "standard" else np.sqrt(s2 + t2)
    if den == 0.0:
        raise ValueError("TIC is undefined when both y_test and y_sim are identically zero")
    return float(np.sqrt(e2) / den)


def _abcd(model):
    """(A, B, C, D, delays, output_names) of a StateSpace, tuple or FitResult."""
    if hasattr(model, "structure") and hasattr(model, "delays"):  # FitResult
        return (model.A, model.B, model.C, model.D, np.asarray(model.delays, dtype=float),
                model.structure.output_names)
    if isinstance(model, control.TransferFunction):
        model = control.ss(model)
    if isinstance(model, control.StateSpace):
        if not model.isctime():
            raise ValueError("only continuous-time models are supported")
        return (np.asarray(model.A, float), np.asarray(model.B, float),
                np.asarray(model.C, float), np.asarray(model.D, float), None,
                tuple(model.output_labels))
    if isinstance(model, tuple | list) and len(model) == 4:
        A, B, C, D = (np.atleast_2d(np.asarray(x, dtype=float)) for x in model)
        return A, B, C, D, None, tuple(f"y{k}" for k in range(C.shape[0]))
    raise TypeError(f"expected a control.StateSpace, (A, B, C, D) or FitResult, got "
                    f"{type(model)}")


def simulate_linear(model, t, u, *, x0=None, hold: str = "foh", delays=None) -> np.ndarray:
    """Output of a continuous-time linear model driven by sampled inputs.

    Parameters
    ----------
    model : control.StateSpace, (A, B, C, D) or FitResult
        The model (a `FitResult`'s identified delays are used unless ``delays`` is given).
    t : array_like
        Uniformly spaced sample times (s), shape ``(n,)``.
    u : array_like
        Inputs ``(n,)`` or ``(n, n_in)``.
    x0 : array_like, optional
        Initial state (default zero: the records are perturbations from trim).
    hold : {"foh", "zoh"}
        Inter-sample behaviour of the input (linear interpolation or held).
    delays : array_like, optional
        Input delays ``τ_j ≥ 0`` (s): input ``j`` is ``u_j(t − τ_j)``, linearly interpolated,
        zero before the record starts.

    Returns
    -------
    numpy.ndarray
        Outputs ``(n, n_out)``.
    """
    A, B, C, D, tau_model, _ = _abcd(model)
    tau = tau_model if delays is None else np.asarray(delays, dtype=float)
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float)
    u = u[:, None] if u.ndim == 1 else u
    n_in = B.shape[1]
    if t.ndim != 1 or t.size < 2:
        raise ValueError("t must be a 1-D array of at least two sample times")
    if u.shape != (t.size, n_in):
        raise ValueError(f"u must have shape ({t.size}, {n_in}), got {u.shape}")
    dts = np.diff(t)
    if np.any(dts <= 0) or not np.allclose(dts, dts[0], rtol=1e-6, atol=0.0):
        raise ValueError("t must be uniformly spaced and increasing")
    if hold not in ("foh", "zoh"):
        raise ValueError(f"hold must be 'foh' or 'zoh', got {hold!r}")
    if tau is not None:
        tau = tau.reshape(n_in)
        if np.any(tau < 0):
            raise ValueError("delays must be non-negative")
        if np.any(tau > 0):
            u = np.column_stack([np.interp(t - tau[j], t, u[:, j], left=0.0)
                                 for j in range(n_in)])
    n = A.shape[0]
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(n)
    if n == 0:
        return u @ D.T
    _, y, _ = scipy.signal.lsim((A, B, C, D), u, t, X0=x0, interp=(hold == "foh"))
    return np.asarray(y).reshape(t.size, -1)


@dataclass(frozen=True)
class ValidationResult:
    """Result of `validate_time_domain`.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times (s).
    y_test, y_sim : numpy.ndarray
        Measured and simulated outputs ``(n, n_out)`` (``y_sim`` includes any fitted bias).
    tic : float
        TIC of the whole output vector (definition as requested).
    tic_per_output : dict
        TIC of each output channel alone.
    bias : numpy.ndarray
        Output biases added to the simulation (zeros unless ``fit_bias``).
    definition : str
        TIC definition used.
    """

    t: np.ndarray
    y_test: np.ndarray
    y_sim: np.ndarray
    tic: float
    tic_per_output: dict
    bias: np.ndarray
    definition: str


def validate_time_domain(
    model,
    t,
    u,
    y_test,
    *,
    x0=None,
    hold: str = "foh",
    delays=None,
    fit_bias: bool = False,
    definition: str = "standard",
    output_names=None,
) -> ValidationResult:
    """Simulate ``model`` with the recorded inputs and compare with the recorded outputs.

    ``fit_bias=True`` adds to each simulated output the constant that minimizes its squared
    error (the mean of ``y_test − y_sim``), as CIFER's verification allows for sensor biases.
    Other arguments as in `simulate_linear` and `theil_inequality`.
    """
    y_sim = simulate_linear(model, t, u, x0=x0, hold=hold, delays=delays)
    yt = np.asarray(y_test, dtype=float)
    yt = yt[:, None] if yt.ndim == 1 else yt
    if yt.shape != y_sim.shape:
        raise ValueError(f"y_test must have shape {y_sim.shape}, got {yt.shape}")
    bias = np.mean(yt - y_sim, axis=0) if fit_bias else np.zeros(y_sim.shape[1])
    y_sim = y_sim + bias
    names = _abcd(model)[5] if output_names is None else tuple(output_names)
    if len(names) != y_sim.shape[1]:
        raise ValueError(f"{len(names)} output names for {y_sim.shape[1]} outputs")
    per = {}
    for k, name in enumerate(names):
        if np.any(yt[:, k]) or np.any(y_sim[:, k]):
            per[name] = theil_inequality(yt[:, k], y_sim[:, k], definition=definition)
    return ValidationResult(
        t=np.asarray(t, dtype=float), y_test=yt, y_sim=y_sim,
        tic=theil_inequality(yt, y_sim, definition=definition), tic_per_output=per,
        bias=bias, definition=definition,
    )
