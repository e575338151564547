"""The sampled L1 controller in JAX (`discretize` → `L1Params`, `init`, `step`), usable
inside ``jax.lax.scan`` and ``jax.vmap``, with its projection operator and zero-order-hold
discretization. Imports no python-control: the closed loop runs it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

if TYPE_CHECKING:
    from tandemarm.control.l1.continuous import L1Design


# ----------------------------------------------------------------------------------------
# projection operator and zero-order hold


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


def zoh(A: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """E = e^{A Ts} and Φ = ∫_0^{Ts} e^{Aτ} dτ (= A⁻¹(E − I)) from one augmented expm."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = A
    M[:n, n:] = np.eye(n)
    X = scipy.linalg.expm(M * Ts)
    return X[:n, :n], X[:n, n:]


LAWS = ("gradient", "piecewise_constant")


def check_ts(Ts) -> float:
    try:
        t = float(Ts)
    except (TypeError, ValueError):
        raise ValueError(f"Ts must be a positive number of seconds, got {Ts!r}") from None
    if not (np.isfinite(t) and t > 0):
        raise ValueError(f"Ts must be a positive number of seconds, got {Ts!r}")
    return t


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
    """Sample the L1 loop at ``Ts`` (package docstring) for `init` / `step`.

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
    Ts = check_ts(Ts)
    if law not in LAWS:
        raise ValueError(f"law must be one of {LAWS}, got {law!r}")
    if integrator not in ("implicit", "semi_implicit"):
        raise ValueError(f"integrator must be 'implicit' or 'semi_implicit', got {integrator!r}")
    if not (theta_max > 0 and eps > 0):
        raise ValueError(f"theta_max and eps must be positive, got {theta_max!r}, {eps!r}")
    E, Phi = zoh(d.A, Ts)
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
    import scipy.signal  # lazy: the design step only, not the closed loop (0.5-1 s of imports)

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
