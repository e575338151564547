"""Excitation signals for frequency-domain identification (paper section 2.4).

Pure NumPy/SciPy. Every generator returns ``(t, u)``: sample times ``t = k·dt`` (s) starting at
zero and the signal ``u`` (the unit of the input channel it is added to), with ``|u| ≤
amplitude`` everywhere.

* `chirp`: a frequency sweep of the CIFER kind (Tischler & Remple, *Aircraft and Rotorcraft
  System Identification*, 2nd ed., AIAA 2012): a few dwell cycles at ``f_min`` (the
  low-frequency content a sweep otherwise lacks), then a linear, logarithmic or Tischler
  exponential sweep up to ``f_max``, with raised-cosine (Tukey) fade-in and fade-out so that the
  input starts and ends at trim (zero) with zero slope.
* `piecewise_sweep` and `log_bands`: an automated sweep made of shorter sweeps that each cover
  one band (the lowest band carries the dwell), separated by quiet gaps.
* `filtered_square_wave`: a bipolar multistep (3-2-1-1 by default, any pattern of pulse widths)
  or a seeded random-switching bipolar square wave, low-pass filtered by a Butterworth filter:
  the validation input of the paper (Figure 10), deliberately unlike the identification sweep.

Chirps are deterministic (no seed is needed); the random square wave is drawn from
``numpy.random.default_rng(seed)``. Bad arguments raise `ValueError` naming the argument.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.signal

__all__ = [
    "SWEEP_KINDS",
    "chirp",
    "filtered_square_wave",
    "instantaneous_frequency",
    "log_bands",
    "piecewise_sweep",
]

#: Sweep laws accepted by `chirp` (see `instantaneous_frequency`).
SWEEP_KINDS: tuple[str, ...] = ("log", "linear", "tischler")

# Tischler's exponential sweep: ω = ω_min + K (ω_max − ω_min), K = C2 (exp(C1 τ/T) − 1), C1 = 4.
# C2 = 1/(e^4 − 1) = 0.018657 makes the sweep end exactly at ω_max (the book rounds it to 0.0187).
_C1 = 4.0
_C2 = 1.0 / np.expm1(_C1)


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return value


def _non_negative(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0.0:
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
    return value


def _check_band(f_min: float, f_max: float, dt: float, what: str = "") -> tuple[float, float]:
    f_min = _positive(f"f_min{what}", f_min)
    f_max = _positive(f"f_max{what}", f_max)
    if f_min >= f_max:
        raise ValueError(f"f_min{what} ({f_min} Hz) must be below f_max{what} ({f_max} Hz)")
    nyquist = 0.5 / dt
    if f_max >= nyquist:
        raise ValueError(
            f"f_max{what} ({f_max} Hz) must be below the Nyquist frequency 1/(2 dt) = {nyquist} Hz"
        )
    return f_min, f_max


def _check_kind(sweep: str) -> str:
    if sweep not in SWEEP_KINDS:
        raise ValueError(f"sweep must be one of {SWEEP_KINDS}, got {sweep!r}")
    return sweep


def _n_samples(duration: float, dt: float) -> int:
    n = round(duration / dt) + 1
    if n < 3:
        raise ValueError(f"duration ({duration} s) must span at least two samples of dt ({dt} s)")
    return n


def _tukey_envelope(n: int, n_taper: int) -> np.ndarray:
    """Raised-cosine ramps of ``n_taper`` samples at both ends, 1 in between."""
    env = np.ones(n)
    if n_taper > 0:
        ramp = 0.5 * (1.0 - np.cos(np.pi * np.arange(n_taper) / n_taper))
        env[:n_taper] = ramp
        env[n - n_taper:] = ramp[::-1]
    return env


def _sweep_law(tau, f_min, f_max, t_sweep, sweep):
    """Frequency (Hz) and phase (rad) of the sweep ``tau`` seconds after its start."""
    tau = np.asarray(tau, dtype=float)
    if sweep == "linear":
        rate = (f_max - f_min) / t_sweep
        f = f_min + rate * tau
        phase = 2.0 * np.pi * (f_min * tau + 0.5 * rate * tau**2)
    elif sweep == "log":
        k = np.log(f_max / f_min) / t_sweep
        f = f_min * np.exp(k * tau)
        phase = 2.0 * np.pi * f_min * np.expm1(k * tau) / k
    else:  # tischler
        x = _C1 * tau / t_sweep
        f = f_min + (f_max - f_min) * _C2 * np.expm1(x)
        phase = 2.0 * np.pi * (
            f_min * tau + (f_max - f_min) * _C2 * (t_sweep / _C1 * np.expm1(x) - tau)
        )
    return f, phase


def instantaneous_frequency(
    t, f_min: float, f_max: float, duration: float, *, sweep: str = "log", n_dwell: float = 2.0
) -> np.ndarray:
    """The instantaneous frequency (Hz) that `chirp` follows, at times ``t`` from its start.

    ``f(t) = f_min`` during the dwell ``0 ≤ t < T_d = n_dwell / f_min``; then, with
    ``τ = t − T_d`` and ``T_s = duration − T_d``:

    * ``"linear"``: ``f = f_min + (f_max − f_min) τ/T_s``;
    * ``"log"``: ``f = f_min (f_max/f_min)^(τ/T_s)`` (equal time per decade);
    * ``"tischler"``: ``f = f_min + (f_max − f_min) C2 (exp(C1 τ/T_s) − 1)``, ``C1 = 4``,
      ``C2 = 1/(e⁴ − 1)`` (Tischler & Remple's automated-sweep law, C2 ≈ 0.0187).

    Times outside ``[0, duration]`` are clipped to it (no padding is included).
    """
    _check_kind(sweep)
    f_min = _positive("f_min", f_min)
    f_max = _positive("f_max", f_max)
    t_dwell = _non_negative("n_dwell", n_dwell) / f_min
    t = np.clip(np.asarray(t, dtype=float), 0.0, duration)
    f, _ = _sweep_law(np.maximum(t - t_dwell, 0.0), f_min, f_max, duration - t_dwell, sweep)
    return np.where(t < t_dwell, f_min, f)


def chirp(
    f_min: float,
    f_max: float,
    duration: float,
    dt: float,
    *,
    amplitude: float = 1.0,
    sweep: str = "log",
    n_dwell: float = 2.0,
    taper: float = 0.05,
    pad: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A CIFER-style frequency sweep from ``f_min`` to ``f_max`` Hz.

    ``u(t) = amplitude · e(t) · sin φ(t)`` where ``φ`` integrates the frequency law of
    `instantaneous_frequency` (``n_dwell`` cycles at ``f_min``, then the sweep; the phase is
    continuous at the junction) and ``e`` is a Tukey envelope with raised-cosine ramps of
    ``taper · duration`` seconds at both ends. ``pad`` seconds of zeros are added before and
    after (quiet time for the response to settle), so the record lasts ``duration + 2 pad``.

    Parameters
    ----------
    f_min, f_max : float
        Start and end frequencies in Hz, ``0 < f_min < f_max < 1/(2 dt)``.
    duration : float
        Length of the dwell plus the sweep, in s; must exceed the dwell ``n_dwell / f_min``.
    dt : float
        Sample time in s.
    amplitude : float
        Peak amplitude ``A > 0``; ``max |u| ≤ A``.
    sweep : {"log", "linear", "tischler"}
        Frequency law of the sweep part.
    n_dwell : float
        Number of dwell cycles at ``f_min`` before the sweep (CIFER practice: about 2).
    taper : float
        Fraction of ``duration`` ramped at each end, ``0 ≤ taper < 0.5``.
    pad : float
        Seconds of zeros before and after the sweep.

    Returns
    -------
    t, u : numpy.ndarray
        Sample times ``k·dt`` (s) and the signal.
    """
    dt = _positive("dt", dt)
    f_min, f_max = _check_band(f_min, f_max, dt)
    duration = _positive("duration", duration)
    amplitude = _positive("amplitude", amplitude)
    _check_kind(sweep)
    n_dwell = _non_negative("n_dwell", n_dwell)
    taper = _non_negative("taper", taper)
    if taper >= 0.5:
        raise ValueError(f"taper must be below 0.5 (a fraction of the duration), got {taper}")
    pad = _non_negative("pad", pad)
    t_dwell = n_dwell / f_min
    if t_dwell >= duration:
        raise ValueError(
            f"duration ({duration} s) must exceed the dwell n_dwell/f_min = {t_dwell} s"
        )
    n = _n_samples(duration, dt)
    ts = np.arange(n) * dt
    tau = np.maximum(ts - t_dwell, 0.0)
    _, phase_sweep = _sweep_law(tau, f_min, f_max, duration - t_dwell, sweep)
    phase = np.where(ts < t_dwell, 2.0 * np.pi * f_min * ts, 2.0 * np.pi * n_dwell + phase_sweep)
    u = amplitude * _tukey_envelope(n, round(taper * duration / dt)) * np.sin(phase)
    n_pad = round(pad / dt)
    u = np.concatenate([np.zeros(n_pad), u, np.zeros(n_pad)])
    return np.arange(u.size) * dt, u


def log_bands(
    f_min: float, f_max: float, n_bands: int, *, overlap: float = 0.1
) -> list[tuple[float, float]]:
    """Split ``[f_min, f_max]`` into ``n_bands`` log-spaced bands for `piecewise_sweep`.

    Neighbouring bands overlap by ``overlap`` of a band's log-width (each inner edge moves
    outwards by half of it), so no frequency is left at a band's faded edge only.
    """
    f_min = _positive("f_min", f_min)
    f_max = _positive("f_max", f_max)
    if f_min >= f_max:
        raise ValueError(f"f_min ({f_min} Hz) must be below f_max ({f_max} Hz)")
    if int(n_bands) != n_bands or n_bands < 1:
        raise ValueError(f"n_bands must be a positive integer, got {n_bands!r}")
    overlap = _non_negative("overlap", overlap)
    if overlap >= 1.0:
        raise ValueError(f"overlap must be below 1, got {overlap}")
    edges = np.geomspace(f_min, f_max, int(n_bands) + 1)
    half = 0.5 * overlap * np.log(f_max / f_min) / n_bands
    bands = []
    for k in range(int(n_bands)):
        lo = edges[k] if k == 0 else edges[k] * np.exp(-half)
        hi = edges[k + 1] if k == n_bands - 1 else edges[k + 1] * np.exp(half)
        bands.append((float(lo), float(hi)))
    return bands


def piecewise_sweep(
    bands: Sequence[tuple[float, float]],
    durations: float | Sequence[float],
    dt: float,
    *,
    amplitudes: float | Sequence[float] = 1.0,
    sweep: str = "log",
    n_dwell: float = 2.0,
    taper: float = 0.1,
    gap: float = 1.0,
    pad: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """An automated sweep: one shorter `chirp` per band, separated by ``gap`` s of zeros.

    Parameters
    ----------
    bands : sequence of (f_lo, f_hi)
        Frequency bands in Hz, swept in the order given (see `log_bands`).
    durations : float or sequence of float
        Duration of each band's sweep in s (one value for all bands, or one per band).
    dt : float
        Sample time in s.
    amplitudes : float or sequence of float
        Peak amplitude of each band (one for all, or one per band): a band near a lightly
        damped mode is often swept with less.
    sweep : {"log", "linear", "tischler"}
        Frequency law inside each band.
    n_dwell : float
        Dwell cycles at the lowest frequency; applied to the first band only.
    taper : float
        Fade fraction of each segment (see `chirp`).
    gap, pad : float
        Seconds of zeros between segments and before/after the whole signal.

    Returns
    -------
    t, u : numpy.ndarray
        Sample times (s) and the signal, ``max |u| ≤ max(amplitudes)``.
    """
    dt = _positive("dt", dt)
    bands = [tuple(b) for b in bands]
    if not bands or any(len(b) != 2 for b in bands):
        raise ValueError("bands must be a non-empty sequence of (f_lo, f_hi) pairs")
    n = len(bands)
    durs = np.atleast_1d(np.asarray(durations, dtype=float))
    amps = np.atleast_1d(np.asarray(amplitudes, dtype=float))
    durs = np.full(n, durs[0]) if durs.size == 1 else durs
    amps = np.full(n, amps[0]) if amps.size == 1 else amps
    if durs.shape != (n,):
        raise ValueError(f"durations must be a scalar or one value per band ({n}), got {durs}")
    if amps.shape != (n,):
        raise ValueError(f"amplitudes must be a scalar or one value per band ({n}), got {amps}")
    gap = _non_negative("gap", gap)
    pad = _non_negative("pad", pad)
    n_gap = round(gap / dt)
    pieces = [np.zeros(round(pad / dt))]
    for k, ((lo, hi), d, a) in enumerate(zip(bands, durs, amps, strict=True)):
        _check_band(lo, hi, dt, what=f" of band {k}")
        _, u = chirp(lo, hi, d, dt, amplitude=a, sweep=sweep,
                     n_dwell=n_dwell if k == 0 else 0.0, taper=taper)
        pieces.append(u)
        if k < n - 1:
            pieces.append(np.zeros(n_gap))
    pieces.append(np.zeros(round(pad / dt)))
    u = np.concatenate(pieces)
    return np.arange(u.size) * dt, u


def filtered_square_wave(
    duration: float,
    dt: float,
    f_cut: float,
    *,
    amplitude: float = 1.0,
    kind: str = "multistep",
    steps: Sequence[float] = (3, 2, 1, 1),
    pulse_width: float | None = None,
    min_hold: float | None = None,
    max_hold: float | None = None,
    order: int = 4,
    zero_phase: bool = True,
    pad: float = 1.0,
    seed: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """A low-pass filtered bipolar square wave (the paper's validation input, Figure 10).

    The raw wave switches between ``+1`` and ``−1``:

    * ``kind="multistep"``: pulses of ``steps[k] · pulse_width`` seconds with alternating sign,
      starting positive (3-2-1-1 by default; ``steps=(2, 3, 1, 1)`` etc. also work), then zero
      until the end. ``pulse_width`` defaults to ``duration / (sum(steps) + 2)``.
    * ``kind="random"``: the sign flips after hold times drawn uniformly from ``[min_hold,
      max_hold]`` s (defaults ``1/(4 f_cut)`` and ``2/f_cut``), first sign random, seeded by
      ``seed``; it fills the whole ``duration``.

    It is then filtered by an ``order``-th order Butterworth low-pass at ``f_cut`` Hz, forwards
    and backwards (`scipy.signal.sosfiltfilt`, zero phase, magnitude response squared) or causally
    (`scipy.signal.sosfilt`), and rescaled so that ``max |u| = amplitude`` (this removes the
    filter's overshoot; the signal stays amplitude-limited). ``pad`` seconds of zeros before and
    after let the filtered signal start and end at zero.

    Returns
    -------
    t, u : numpy.ndarray
        Sample times (s) and the signal, ``duration + 2 pad`` long.
    """
    dt = _positive("dt", dt)
    duration = _positive("duration", duration)
    f_cut = _positive("f_cut", f_cut)
    if f_cut >= 0.5 / dt:
        raise ValueError(
            f"f_cut ({f_cut} Hz) must be below the Nyquist frequency 1/(2 dt) = {0.5 / dt} Hz"
        )
    amplitude = _positive("amplitude", amplitude)
    pad = _non_negative("pad", pad)
    if int(order) != order or order < 1:
        raise ValueError(f"order must be a positive integer, got {order!r}")
    n = _n_samples(duration, dt)
    ts = np.arange(n) * dt
    if kind == "multistep":
        steps = np.asarray(steps, dtype=float)
        if steps.ndim != 1 or steps.size == 0 or np.any(steps <= 0) or not np.all(
                np.isfinite(steps)):
            raise ValueError(f"steps must be a non-empty sequence of positive widths, got {steps}")
        width = duration / (steps.sum() + 2.0) if pulse_width is None else _positive(
            "pulse_width", pulse_width)
        if width * steps.sum() > duration:
            raise ValueError(
                f"the multistep lasts {width * steps.sum()} s, longer than duration ({duration} s)"
            )
        if width < 2 * dt:
            raise ValueError(f"pulse_width ({width} s) must be at least two samples ({2 * dt} s)")
        edges = np.concatenate([[0.0], np.cumsum(steps) * width])
        raw = np.zeros(n)
        for k in range(steps.size):
            raw[(ts >= edges[k]) & (ts < edges[k + 1])] = 1.0 if k % 2 == 0 else -1.0
    elif kind == "random":
        lo = 0.25 / f_cut if min_hold is None else _positive("min_hold", min_hold)
        hi = 2.0 / f_cut if max_hold is None else _positive("max_hold", max_hold)
        if lo > hi:
            raise ValueError(f"min_hold ({lo} s) must not exceed max_hold ({hi} s)")
        if lo < dt:
            raise ValueError(f"min_hold ({lo} s) must be at least one sample ({dt} s)")
        rng = np.random.default_rng(seed)
        sign = rng.choice([-1.0, 1.0])
        raw = np.empty(n)
        t_switch = 0.0
        while t_switch < ts[-1] + dt:
            t_next = t_switch + rng.uniform(lo, hi)
            raw[(ts >= t_switch) & (ts < t_next)] = sign
            sign = -sign
            t_switch = t_next
    else:
        raise ValueError(f"kind must be 'multistep' or 'random', got {kind!r}")
    n_pad = round(pad / dt)
    raw = np.concatenate([np.zeros(n_pad), raw, np.zeros(n_pad)])
    sos = scipy.signal.butter(int(order), f_cut, btype="low", fs=1.0 / dt, output="sos")
    u = scipy.signal.sosfiltfilt(sos, raw) if zero_phase else scipy.signal.sosfilt(sos, raw)
    u *= amplitude / np.max(np.abs(u))
    return np.arange(u.size) * dt, u
