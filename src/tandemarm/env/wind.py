"""Wind: steady wind plus Dryden turbulence (MIL-F-8785C, low altitude), exact in discrete time.

Spectra and forming filters
---------------------------
MIL-F-8785C gives the Dryden gust spectra; as forming filters driven by white noise (s the
Laplace variable, V the convection speed, L the scale lengths, σ the intensities)::

    H_u(s) = σ_u √(2 L_u / (π V)) / (1 + (L_u/V) s)
    H_v(s) = σ_v √(L_v / (π V)) (1 + √3 (L_v/V) s) / (1 + (L_v/V) s)²
    H_w(s) = σ_w √(L_w / (π V)) (1 + √3 (L_w/V) s) / (1 + (L_w/V) s)²

MIL-HDBK-1797 (and MATLAB's "(MIL-HDBK-1797)" Dryden blocks) write the lateral and vertical
filters with 2L and 2√3 instead, i.e. with the lateral scale length defined as twice the
8785C one; this module implements the 8785C form above.

PSD convention (the one of the specification). Φ(ω) = |H(jω)|² is the *one-sided* PSD in
(m/s)² per rad/s, ω ∈ [0, ∞) in rad/s, with ∫₀^∞ Φ(ω) dω = σ² (check: for H_u,
σ_u² (2L/(πV)) ∫₀^∞ dω / (1 + (Lω/V)²) = σ_u²). The white noise η that drives the filters
therefore has unit one-sided PSD per rad/s: its two-sided PSD is 1/2 per rad/s, i.e. π per
Hz, so E[η(t) η(t')] = π δ(t − t') (:data:`NOISE_INTENSITY`). Feeding the 8785C filters with
unit-*intensity* noise (E[ηη'] = δ) would give gusts of variance σ²/π, 44 % too weak in rms.
To convert: a one-sided PSD per Hz (``scipy.signal.welch``) is P(f) = 2π Φ(2π f).

Low altitude (h < 1000 ft; computed in feet and knots, returned in SI)::

    L_w = h,   L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    σ_w = 0.1 W20,   σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4
    W20 = 15 / 30 / 45 kt  (wind at 20 ft) for light / moderate / severe

Hover and the convection speed V
--------------------------------
The Dryden spectra are spatial spectra turned into temporal ones by Taylor's frozen-turbulence
hypothesis: the gust field is carried past the vehicle at the speed V of the air relative to
it. Variances do not depend on V; the gust bandwidth does, the break frequencies being V/L
[rad/s] (time constants L/V). In hover V is the mean-wind speed, and V → 0 is singular
(√(1/V) gain, zero bandwidth). The convection speed is therefore a stated parameter, and
:func:`convection_speed` gives max(airspeed, V_ref) with :data:`V_REF` = 5 m/s: low-altitude
mechanical turbulence only exists in a mean wind (the severities are *defined* by the wind at
20 ft, W20 = 7.7 / 15.4 / 23.2 m/s), and by the 8785C logarithmic mean-wind profile
W(h) = W20 ln(h/z0) / ln(20 ft/z0) (z0 = 0.15 ft) the mean wind of *light* turbulence is
≈ 5 m/s at 1–1.5 m above ground, the lowest value consistent with the lightest specified
turbulence at the heights where the vehicle hovers and manipulates. A lower V would make the
gusts quasi-steady, a higher one would move their energy above the vehicle's bandwidth; with
a steady wind in the simulation, pass its speed relative to the vehicle as the airspeed.

Frame
-----
Gust components are along the mean-wind axes: u along the mean wind (the direction the air
moves toward, heading ψ_w from north toward east), v to its right (horizontal), w down. For
heading 0 (the default in calm air) u is north, v east, w down. :func:`wind_axes_to_ned`
rotates them to earth NED; :func:`wind_ned` adds the steady wind and returns the earth-frame
wind that the plant's ``Env.wind`` takes.

Discrete time, exact for the sample time
----------------------------------------
Each filter is realised as ẋ = A x + B η, y = C x (2 states per axis; A a Jordan block of
−V/L). The sampled process obeys exactly x_{k+1} = Φ x_k + w_k, w_k ~ N(0, Q_d), with
Φ = e^{AT} and Q_d = π ∫₀^T e^{Aτ} B Bᵀ e^{Aᵀτ} dτ (Van Loan's block exponential; for
(V/L) T > 1, where that exponential grows like e^{(V/L)T}, the equivalent identity
Q_d = P − Φ P Φᵀ with the stationary covariance P), and the initial state is drawn from P.
The series is then the continuous Dryden process sampled at T, for any T: its variance is σ²
whatever the step, and its PSD is |H|² folded (aliased) about the sampling frequency. A
zero-order hold on white noise is not exact, and implementations that feed unit-variance
noise without the 1/√T_s scaling (RotorPy's port) give an intensity that depends on the step.

Two generators, same numbers from the same seed: :func:`gust_step` (pure JAX, for
``lax.scan``, seeded by ``jax.random`` keys or by pre-drawn standard normals) and
:func:`dryden_series` (NumPy/SciPy, draws the normals of :func:`gust_noise` from
``numpy.random.default_rng(seed)`` and runs the same recursion with ``scipy.signal.lfilter``).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

__all__ = [
    "ALTITUDE_MAX",
    "GUST_SETTINGS",
    "NOISE_INTENSITY",
    "SEVERITIES",
    "V_REF",
    "W20_KT",
    "DrydenParams",
    "convection_speed",
    "dryden_params",
    "dryden_psd",
    "dryden_scales",
    "dryden_series",
    "forming_filter",
    "gust_init",
    "gust_noise",
    "gust_step",
    "wind_axes_to_ned",
    "wind_ned",
]

FT = 0.3048  # [m] per foot
KT = 1852.0 / 3600.0  # [m/s] per knot
ALTITUDE_MAX = 1000.0 * FT  # [m] upper limit (exclusive) of the MIL-F-8785C low-altitude model
W20_KT = {"light": 15.0, "moderate": 30.0, "severe": 45.0}  # [kt] wind at 20 ft, MIL-F-8785C
SEVERITIES = tuple(W20_KT)
#: The gust settings a mission or a campaign takes: no turbulence, or a severity.
GUST_SETTINGS = ("none", *SEVERITIES)
V_REF = 5.0  # [m/s] reference convection speed for hover (module docstring, "Hover")
NOISE_INTENSITY = math.pi  # E[η(t)η(t')] = π δ(t − t'): unit one-sided PSD per rad/s
_AXES = ("u", "v", "w")
_VANLOAN_MAX = 1.0  # largest (V/L) T for Van Loan; above it Q_d = P − Φ P Φᵀ


# --------------------------------------------------------------------------- validation

def _finite(name: str, value: object) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number; got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite; got {x!r}")
    return x


def _positive(name: str, value: object, unit: str) -> float:
    x = _finite(name, value)
    if x <= 0.0:
        raise ValueError(f"{name} must be > 0 {unit} (allowed range (0, inf)); got {x!r}")
    return x


def _altitude(value: object) -> float:
    h = _finite("altitude", value)
    if not 0.0 < h < ALTITUDE_MAX:
        raise ValueError(
            f"altitude must be in (0, {ALTITUDE_MAX:.1f}) m, i.e. 0 < h < 1000 ft, the range of "
            f"the MIL-F-8785C low-altitude Dryden model; got {h!r} m")
    return h


def _severity(value: object) -> str:
    s = value.strip().lower() if isinstance(value, str) else value
    if s not in W20_KT:
        raise ValueError(f"severity must be one of {', '.join(SEVERITIES)}; got {value!r}")
    return s  # type: ignore[return-value]


def _integer(name: str, value: object, low: int, allowed: str) -> int:
    """``value`` as an int >= ``low``; ``ValueError`` naming ``name`` and ``allowed``."""
    try:
        n = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"{name} must be {allowed}; got {value!r}") from None
    if n < low:
        raise ValueError(f"{name} must be {allowed}; got {n!r}")
    return n


def _count(name: str, value: object) -> int:
    return _integer(name, value, 1, "an integer >= 1")


def _seed(value: object) -> int:
    return _integer("seed", value, 0, "a non-negative integer")


# --------------------------------------------------------------------------- spectra

def dryden_scales(severity: str, altitude: float) -> tuple[np.ndarray, np.ndarray]:
    """Intensities and scale lengths of MIL-F-8785C low-altitude turbulence.

    Parameters
    ----------
    severity : {"light", "moderate", "severe"}
        W20 = 15, 30, 45 kt.
    altitude : float
        Height above ground [m], 0 < h < 304.8 m (1000 ft).

    Returns
    -------
    sigma : ndarray, shape (3,)
        σ_u, σ_v, σ_w [m/s].
    length : ndarray, shape (3,)
        L_u, L_v, L_w [m].
    """
    w20 = W20_KT[_severity(severity)]
    h = _altitude(altitude) / FT  # [ft]
    k = 0.177 + 0.000823 * h
    sigma_w = 0.1 * w20  # [kt]
    sigma_uv = sigma_w / k**0.4
    l_uv = h / k**1.2  # [ft]
    sigma = np.array([sigma_uv, sigma_uv, sigma_w]) * KT
    length = np.array([l_uv, l_uv, h]) * FT
    return sigma, length


def convection_speed(airspeed: float = 0.0, v_ref: float = V_REF) -> float:
    """Convection speed V = max(airspeed, v_ref) [m/s] of the frozen-turbulence hypothesis.

    Parameters
    ----------
    airspeed : float
        Speed of the mean air relative to the vehicle [m/s], >= 0 (in hover: the steady wind
        speed).
    v_ref : float
        Reference speed [m/s], > 0, used when the airspeed is lower (default :data:`V_REF`).
    """
    a = _finite("airspeed", airspeed)
    if a < 0.0:
        raise ValueError(f"airspeed must be >= 0 m/s (allowed range [0, inf)); got {a!r}")
    return max(a, _positive("v_ref", v_ref, "m/s"))


def forming_filter(sigma: float, length: float, V: float, axis: str
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State-space realisation (A, B, C) of one Dryden forming filter, H(s) = C (sI − A)⁻¹ B.

    A = [[−a, 1], [0, −a]] (a = V/L) for v and w, A = −a I for u (whose first state stays
    zero); B = [0, 1]ᵀ. The input is the white noise of unit one-sided PSD per rad/s, i.e. of
    intensity :data:`NOISE_INTENSITY` = π.

    Parameters
    ----------
    sigma : float
        Intensity [m/s].
    length : float
        Scale length [m].
    V : float
        Convection speed [m/s].
    axis : {"u", "v", "w"}
        Longitudinal (first-order filter) or lateral/vertical (second-order).
    """
    if axis not in _AXES:
        raise ValueError(f"axis must be one of u, v, w; got {axis!r}")
    sigma = _positive("sigma", sigma, "m/s")
    length = _positive("length", length, "m")
    V = _positive("V", V, "m/s")
    a = V / length
    B = np.array([[0.0], [1.0]])
    if axis == "u":  # σ √(2L/(πV)) a / (s + a)
        A = -a * np.eye(2)
        C = np.array([[0.0, sigma * math.sqrt(2.0 * length / (math.pi * V)) * a]])
    else:  # K a (a + √3 s) / (s + a)², K = σ √(L/(πV))
        K = sigma * math.sqrt(length / (math.pi * V))
        A = np.array([[-a, 1.0], [0.0, -a]])
        C = np.array([[K * a * a * (1.0 - math.sqrt(3.0)), math.sqrt(3.0) * K * a]])
    return A, B, C


def dryden_psd(omega: np.ndarray, sigma: np.ndarray, length: np.ndarray, V: float) -> np.ndarray:
    """One-sided Dryden PSD Φ(ω) = |H(jω)|² [(m/s)² per rad/s] of u, v, w (MIL-F-8785C).

    Parameters
    ----------
    omega : array_like
        Angular frequencies [rad/s], >= 0.
    sigma, length : array_like, shape (3,)
        Intensities [m/s] and scale lengths [m] (:func:`dryden_scales`).
    V : float
        Convection speed [m/s].

    Returns
    -------
    ndarray, shape omega.shape + (3,)
        ∫₀^∞ Φ dω = σ²; the one-sided PSD per Hz is 2π Φ(2π f).
    """
    V = _positive("V", V, "m/s")
    w = np.asarray(omega, dtype=float)[..., None]
    s = np.asarray(sigma, dtype=float)
    L = np.asarray(length, dtype=float)
    x2 = (L * w / V) ** 2
    long_ = s**2 * 2.0 * L / (math.pi * V) / (1.0 + x2)
    lat = s**2 * L / (math.pi * V) * (1.0 + 3.0 * x2) / (1.0 + x2) ** 2
    return np.where(np.arange(3) == 0, long_, lat)


# --------------------------------------------------------------------------- discretization

@jax.tree_util.register_dataclass
@dataclass(frozen=True, eq=False)
class DrydenParams:
    """Exact discrete-time Dryden generator for one sample time; every field shape (3,) = u, v, w.

    Per axis the state is x = [x1, x2] and, with ξ1, ξ2 ~ N(0, 1) independent,

        gust = c1 x1 + c2 x2
        x2' = lam x2 + q22 ξ2
        x1' = lam x1 + phi12 x2 + q11 ξ1 + q12 ξ2

    Φ = lam [[1, phi12/lam], [0, 1]] = e^{AT}; [[q11, q12], [0, q22]] is the upper-triangular
    factor U of Q_d = U Uᵀ; [[p11, p12], [0, p22]] that of the stationary covariance P.
    All fields are arrays (pytree leaves), so one compiled loop serves any severity, altitude,
    speed and step; stack instances with ``jax.tree.map`` to ``vmap`` over them.
    """

    lam: Array  # e^{-(V/L) T} [-]
    phi12: Array  # T e^{-(V/L) T} [s] (0 for u)
    q11: Array  # Cholesky-type factors of Q_d [state units]
    q12: Array
    q22: Array
    p11: Array  # Cholesky-type factors of P [state units]
    p12: Array
    p22: Array
    c1: Array  # output map [m/s per state unit]
    c2: Array
    sigma: Array  # [m/s] σ_u, σ_v, σ_w (for reference; not used by the step)
    length: Array  # [m] L_u, L_v, L_w (for reference)
    V: Array  # [m/s] convection speed, shape () (for reference)
    dt: Array  # [s] sample time, shape () (for reference)


def _upper_factor(M: np.ndarray) -> tuple[float, float, float]:
    """U = [[u11, u12], [0, u22]] with U Uᵀ = M for a 2×2 PSD M (u11 = u12 = 0 if M11 = 0)."""
    u22 = math.sqrt(max(M[1, 1], 0.0))
    u12 = M[0, 1] / u22 if u22 > 0.0 else 0.0
    u11 = math.sqrt(max(M[0, 0] - u12 * u12, 0.0))
    return u11, u12, u22


def _discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    """Φ = e^{AT}, Q_d = π ∫₀^T e^{Aτ}BBᵀe^{Aᵀτ} dτ and the stationary P of ẋ = Ax + Bη."""
    import scipy.linalg  # lazy: the gust models only (0.3 s of a CLI start)

    G = NOISE_INTENSITY * (B @ B.T)
    P = scipy.linalg.solve_continuous_lyapunov(A, -G)
    a = -A[1, 1]
    Phi = scipy.linalg.expm(A * dt)
    if a * dt <= _VANLOAN_MAX:  # Van Loan (1978): expm([[-A, G], [0, Aᵀ]] T)
        n = A.shape[0]
        M = np.zeros((2 * n, 2 * n))
        M[:n, :n] = -A
        M[:n, n:] = G
        M[n:, n:] = A.T
        E = scipy.linalg.expm(M * dt)
        Phi = E[n:, n:].T
        Q = Phi @ E[:n, n:]
    else:  # exact too; no e^{aT} growth
        Q = P - Phi @ P @ Phi.T
    Q = 0.5 * (Q + Q.T)
    return Phi, Q, P


def dryden_params(severity: str, altitude: float, dt: float, V: float = V_REF) -> DrydenParams:
    """Discrete-time Dryden generator for a severity, height, convection speed and step.

    Parameters
    ----------
    severity : {"light", "moderate", "severe"}
        MIL-F-8785C low-altitude severity (W20 = 15, 30, 45 kt).
    altitude : float
        Height above ground [m], 0 < h < 304.8 m (1000 ft).
    dt : float
        Sample time [s], > 0. The generator is exact for any dt.
    V : float
        Convection speed [m/s], > 0 (hover: :func:`convection_speed`; default :data:`V_REF`).

    Returns
    -------
    DrydenParams
    """
    sigma, length = dryden_scales(severity, altitude)
    dt = _positive("dt", dt, "s")
    V = _positive("V", V, "m/s")
    rows = []
    for i, axis in enumerate(_AXES):
        A, B, C = forming_filter(sigma[i], length[i], V, axis)
        Phi, Q, P = _discretize(A, B, dt)
        rows.append((Phi[1, 1], Phi[0, 1], *_upper_factor(Q), *_upper_factor(P), C[0, 0],
                     C[0, 1]))
    cols = np.array(rows).T
    return DrydenParams(*(jnp.asarray(c) for c in cols), sigma=jnp.asarray(sigma),
                        length=jnp.asarray(length), V=jnp.asarray(V), dt=jnp.asarray(dt))


# --------------------------------------------------------------------------- JAX generator

def _normals(key_or_noise: Array) -> Array:
    """(3, 2) standard normals: drawn from a jax.random key, or the given array itself."""
    k = jnp.asarray(key_or_noise) if not isinstance(key_or_noise, jax.Array) else key_or_noise
    if jnp.issubdtype(k.dtype, jax.dtypes.prng_key) or k.dtype == jnp.uint32:
        return jax.random.normal(k, (3, 2), dtype=jnp.float64)
    return jnp.reshape(k, (3, 2))


def gust_init(params: DrydenParams, key_or_noise: Array) -> Array:
    """Initial generator state, drawn from the stationary distribution N(0, P).

    Parameters
    ----------
    params : DrydenParams
    key_or_noise : jax.random key or array, shape (3, 2)
        A key, or standard normals (row = axis u, v, w), e.g. ``gust_noise(n, seed)[0]``.

    Returns
    -------
    Array, shape (3, 2)
        The state; with it the gust series is stationary from the first sample.
    """
    z = _normals(key_or_noise)
    x1 = params.p11 * z[:, 0] + params.p12 * z[:, 1]
    x2 = params.p22 * z[:, 1]
    return jnp.stack([x1, x2], axis=-1)


def gust_step(state: Array, key_or_noise: Array, params: DrydenParams) -> tuple[Array, Array]:
    """One exact step of the Dryden generator: the gust at this sample, then advance by dt.

    Parameters
    ----------
    state : Array, shape (3, 2)
        Generator state (:func:`gust_init`).
    key_or_noise : jax.random key or array, shape (3, 2)
        A key (a fresh one each step, e.g. from ``jax.random.split``), or standard normals,
        e.g. ``gust_noise(n, seed)[1][k]``.
    params : DrydenParams

    Returns
    -------
    state : Array, shape (3, 2)
        The state at the next sample.
    gust : Array, shape (3,)
        Gust velocity [m/s] at the current sample along the mean-wind axes (u, v, w).

    Examples
    --------
    >>> p = dryden_params("moderate", 2.0, 0.01)
    >>> z0, xi = gust_noise(100, seed=1)
    >>> _, g = jax.lax.scan(lambda x, e: gust_step(x, e, p), gust_init(p, z0), xi)
    >>> bool(np.allclose(g, dryden_series(100, 0.01, 1, "moderate", 2.0)))
    True
    """
    xi = _normals(key_or_noise)
    x1, x2 = state[:, 0], state[:, 1]
    gust = params.c1 * x1 + params.c2 * x2
    x2n = params.lam * x2 + params.q22 * xi[:, 1]
    x1n = params.lam * x1 + params.phi12 * x2 + (params.q11 * xi[:, 0] + params.q12 * xi[:, 1])
    return jnp.stack([x1n, x2n], axis=-1), gust


# --------------------------------------------------------------------------- NumPy generator

def gust_noise(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The standard normals behind :func:`dryden_series` (seeded NumPy PCG64).

    Parameters
    ----------
    n : int
        Number of samples, >= 1.
    seed : int
        Non-negative seed of ``numpy.random.default_rng``.

    Returns
    -------
    z0 : ndarray, shape (3, 2)
        For :func:`gust_init`.
    xi : ndarray, shape (n, 3, 2)
        One row per :func:`gust_step` (the last is drawn but not needed for n gusts).
    """
    n = _count("n", n)
    rng = np.random.default_rng(_seed(seed))
    z0 = rng.standard_normal((3, 2))
    xi = rng.standard_normal((n, 3, 2))
    return z0, xi


def _ar1(lam: float, x0: float, drive: np.ndarray) -> np.ndarray:
    """x_0 = x0, x_{k+1} = lam x_k + drive_k, for k < len(drive)."""
    import scipy.signal  # lazy: 0.5-1 s of imports a closed-loop run does not need

    return scipy.signal.lfilter([1.0], [1.0, -lam], np.concatenate([[x0], drive]))


def dryden_series(n: int, dt: float, seed: int, severity: str, altitude: float,
                  V: float = V_REF, *, heading: float = 0.0) -> np.ndarray:
    """A Dryden gust series, exactly the continuous process sampled every dt (NumPy).

    Parameters
    ----------
    n : int
        Number of samples, >= 1 (times 0, dt, ..., (n−1) dt; stationary from the first).
    dt : float
        Sample time [s], > 0.
    seed : int
        Non-negative seed; the same seed gives the same series, bit for bit.
    severity : {"light", "moderate", "severe"}
    altitude : float
        Height above ground [m], 0 < h < 304.8 m (1000 ft).
    V : float
        Convection speed [m/s], > 0 (default :data:`V_REF`).
    heading : float
        Direction of the mean wind [rad], from north toward east.

    Returns
    -------
    ndarray, shape (n, 3)
        Gust velocity [m/s] in the earth frame (north, east, down). With heading 0 the columns
        are the mean-wind-axes components u, v, w, the output of :func:`gust_step` fed with
        :func:`gust_noise` (n, seed).
    """
    n = _count("n", n)
    heading = _finite("heading", heading)
    p = dryden_params(severity, altitude, dt, V)
    z0, xi = gust_noise(n, seed)
    f = {k: np.asarray(v) for k, v in vars(p).items()}
    out = np.empty((n, 3))
    for i in range(3):
        z1, z2 = z0[i]
        e1, e2 = xi[: n - 1, i, 0], xi[: n - 1, i, 1]
        x2 = _ar1(f["lam"][i], f["p22"][i] * z2, f["q22"][i] * e2)
        x1 = _ar1(f["lam"][i], f["p11"][i] * z1 + f["p12"][i] * z2,
                  f["phi12"][i] * x2[:-1] + (f["q11"][i] * e1 + f["q12"][i] * e2))
        out[:, i] = f["c1"][i] * x1 + f["c2"][i] * x2
    if heading != 0.0:
        out = np.asarray(wind_axes_to_ned(out, heading))
    return out


# --------------------------------------------------------------------------- composition

def wind_axes_to_ned(gust: Array, heading: Array) -> Array:
    """Rotate gust components (u, v, w) along the mean-wind axes to earth NED.

    Parameters
    ----------
    gust : Array, shape (..., 3)
        u along the mean wind, v to its right, w down [m/s].
    heading : Array
        Mean-wind direction ψ_w [rad] from north toward east (broadcasts against gust[..., 0]).

    Returns
    -------
    Array, shape (..., 3)
        (north, east, down) = (u cos ψ_w − v sin ψ_w, u sin ψ_w + v cos ψ_w, w).
    """
    g = jnp.asarray(gust)
    c, s = jnp.cos(heading), jnp.sin(heading)
    u, v, w = g[..., 0], g[..., 1], g[..., 2]
    return jnp.stack([c * u - s * v, s * u + c * v, w], axis=-1)


def wind_ned(steady: Array, gust: Array, heading: Array | None = None) -> Array:
    """Earth-frame wind (NED) [m/s] = steady wind + Dryden gust, for the plant's ``Env.wind``.

    Parameters
    ----------
    steady : Array, shape (..., 3)
        Steady (mean) wind in NED [m/s].
    gust : Array, shape (..., 3)
        Gust along the mean-wind axes (u, v, w) [m/s], e.g. from :func:`gust_step`.
    heading : Array, optional
        Mean-wind direction [rad] from north toward east; by default that of the steady wind,
        atan2(east, north) (0, i.e. u north, in calm air).

    Returns
    -------
    Array, shape (..., 3)
    """
    steady = jnp.asarray(steady)
    if heading is None:
        heading = jnp.arctan2(steady[..., 1], steady[..., 0])
    return steady + wind_axes_to_ned(gust, heading)
