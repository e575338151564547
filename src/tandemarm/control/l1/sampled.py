"""Analysis of the sampled laws (package docstring, "Discretization"): the continuous-time
law they sample, their one-sample error maps, spectral radii and stability limits."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from tandemarm.control.l1.continuous import L1Design, check_gamma
from tandemarm.control.l1.runtime import LAWS, check_ts, projection, zoh

# ----------------------------------------------------------------------------------------
# the continuous-time law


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
    g = check_gamma(d.gamma if gamma is None else gamma)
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


_INTEGRATORS = ("implicit", "semi_implicit", "explicit")


def error_map(d: L1Design, Ts: float, *, law: str = "gradient", integrator: str = "implicit",
              gamma: float | None = None) -> np.ndarray:
    """One-sample map of the prediction/adaptation error for a constant f (package docstring).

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
    Ts = check_ts(Ts)
    g = check_gamma(d.gamma if gamma is None else gamma)
    E, Phi = zoh(d.A, Ts)
    n = d.A.shape[0]
    I = np.eye(n)
    if law == "piecewise_constant":
        return E - Phi @ np.linalg.solve(Phi, E)
    if law != "gradient":
        raise ValueError(f"law must be one of {LAWS}, got {law!r}")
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
