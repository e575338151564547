"""Closed-loop frequency-domain identification of the hover model, end to end (section 2.4).

`identify` does what the paper's section 2.4 describes, on the simulator:

1. **Flight tests** (`tandemarm.ident.flight`): the nonlinear plant, trimmed at hover
   (eqs. 16–17), stabilized by the identification PID, flies one frequency sweep per input
   channel, injected at the actuator input ``u_b``, and one validation flight with low-pass
   filtered bipolar square waves (3-2-1-1 multisteps, Figure 10), one channel after the other.
   Sensor noise of a low-cost IMU; all five flights run as one batch of one compiled scan.
2. **Excitation** (`design_excitation`): log sweeps (`tandemarm.ident.excitation.chirp`) from
   ``f_min`` = 0.05 Hz (one dwell period first) to ``f_max`` = 8 Hz, 180 s each (9 periods of
   the lowest frequency, above CIFER's 5), with 3 s of quiet before and after: the usual
   0.1–10 Hz of a rotorcraft hover sweep, moved down because the composite estimate is biased
   for about a factor 3 above a sweep's start (`IdentConfig.fit_low_factor`), so the fit band
   is 0.15–7.2 Hz (0.94–45 rad/s). Above 8 Hz a quasi-steady rigid-body model has nothing
   left to identify, and the velocity responses have sunk into the sensor noise well before
   (above 1–3 Hz); Nyquist is 50 Hz. Amplitudes are sized per channel on the noise-free
   linear closed loop (`simulate_linear_flight`) so that the predicted peaks stay within
   ``tilt_limit_deg`` (5°), ``speed_limit`` (0.5 m/s) and ``heading_limit_deg`` (10°), at
   most ``max_amplitude`` (0.2): small enough that the hover trim stays near-linear, large
   enough to dominate the noise-driven part of the input (≈ 0.01 rms in roll and pitch, from
   the attitude noise through the attitude gain).
3. **Frequency responses** (`tandemarm.ident.frf.estimate_frf`): composite multi-window MIMO
   estimates of ``[u v w p q r]`` over the *actual* inputs ``u_b − u_trim`` (what the
   actuators got: sweep plus feedback; conditioning on all four measured inputs removes the
   feedback's correlation, CIFER's handling of closed-loop data), on ``n_frequencies``
   log-spaced points inside the swept band.
4. **Fit** (`tandemarm.ident.fit.fit_state_space`, eq. 18): structure `model_structure`,
   gravity and the kinematic rows fixed, input delays fixed at ``T_s/2`` (the zero-order hold
   of the sampled loop: the sampled response of a held input is ``G(jω) e^{−jωT_s/2}`` to within
   ``(ωT_s)²/24`` in magnitude; not a parameter of the airframe). Stage 1 fits all free
   entries, started from the printed eq. (19) (zero where eq. 19 has none); stage 2 (CIFER
   practice, ``prune=True``) fixes at zero, one at a time, the parameter with the largest
   insensitivity (if any ``I% > 10``) or else the largest Cramér–Rao bound (if any
   ``CR% > 20``), and refits, until every remaining parameter is within Tischler's guidelines
   or a removal would raise ``J_ave`` by more than 2. The printed eq. (19) structure is also
   fitted (stage 1 only), for comparison with the paper.
5. **Verification**: the identified model, closed with the same PID in discrete time
   (`tandemarm.ident.flight.simulate_linear_flight`: the bare airframe is unstable, so an
   open-loop simulation from the recorded inputs would diverge from any initial error), is
   driven by the validation flight's square waves and compared with the measured outputs:
   Theil's inequality coefficient (eq. 20, standard and as printed) overall, per output and per
   channel segment. The same for the reference models.
6. **Ground truth**: the identified ``A, B`` against the exact hover Jacobian of the simulator
   (`tandemarm.linearize.linearize_hover`, automatic differentiation), against its central
   difference along each state axis (`secant_jacobian`; see below) and against eq. (19)
   (`tandemarm.published`): entry errors and eigenvalues, and the cost ``J`` of each
   reference model on the same frequency responses.

The two Jacobians
-----------------
The ducted-fan model is not differentiable at hover (audit finding 18): the in-plane velocity at
the disc is ``κ·(u_a, v_a)`` with ``κ = cos α_t / cos α`` depending on the *direction* of the
relative wind; at exactly zero airspeed the code takes the near-axial-climb limit
``κ = 1 − k_t = 0.5``, while for edgewise motion (what a roll, pitch or yaw sweep at constant
altitude produces) ``κ = cos(k_t π/2) = 0.707``. So ``linearize_hover`` gives the climb-limit
derivatives, while the simulator responds to small edgewise perturbations with derivatives
1.41 times larger in ``X_u, Y_v, L_v, M_u, N_r``. `secant_jacobian` (central differences of
the plant with step ``h`` along each state and input axis) gives those; the identification
recovers them, not the AD values. Both are reported.

Progress goes through the optional ``progress(str)`` callback; nothing here prints.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path

import control
import jax
import jax.numpy as jnp
import numpy as np

from tandemarm import published
from tandemarm.files import jsonable, write_json
from tandemarm.ident.excitation import chirp, filtered_square_wave
from tandemarm.ident.fit import FitResult, ModelStructure, fit_state_space, model_cost
from tandemarm.ident.flight import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    PLANTS,
    FlightRecord,
    PIDGains,
    design_pid,
    fly,
    save_record,
    simulate_linear_flight,
)
from tandemarm.ident.frf import FrequencyResponse, estimate_frf
from tandemarm.ident.validate import theil_inequality
from tandemarm.linearize import linearize_hover
from tandemarm.model.plant import Env, plant
from tandemarm.params import Params
from tandemarm.trim import hover_trim

__all__ = [
    "FIT_OUTPUTS",
    "STRUCTURES",
    "IdentConfig",
    "IdentificationResult",
    "analyze_records",
    "design_excitation",
    "identify",
    "model_structure",
    "pair_ranges",
    "prune_fit",
    "secant_jacobian",
    "write_summary",
]

#: Outputs fitted (the paper's Figures 8 and 9: linear velocities and angular rates).
FIT_OUTPUTS: tuple[str, ...] = ("u", "v", "w", "p", "q", "r")
#: Model structures `model_structure` knows.
STRUCTURES: tuple[str, ...] = ("hover", "eq19")
#: Derivatives of the quasi-steady 6-DOF hover model (Tischler & Remple, *Aircraft and
#: Rotorcraft System Identification*, 2nd ed., 2012, ch. on hover models) that eq. (19) lacks:
#: speed and rate damping and the direct force of each control (row, column) in x_b / u_b.
HOVER_EXTRA_A: tuple[tuple[str, str], ...] = (("u", "q"), ("v", "p"), ("p", "p"), ("r", "r"))
HOVER_EXTRA_B: tuple[tuple[str, str], ...] = (("u", "u_pit"), ("v", "u_rol"))
_XB_IN_PLANT = np.array([6, 7, 8, 9, 10, 11, 3, 4, 5])


@dataclass(frozen=True)
class IdentConfig:
    """Settings of `identify` (units in the names or the comments).

    Attributes
    ----------
    f_min, f_max : float
        Sweep band (Hz), ``0 < f_min < f_max < 1/(2 T_s)``.
    sweep_duration : float
        Dwell plus sweep per channel (s), longer than ``n_dwell / f_min``.
    n_dwell : float
        Dwell periods at ``f_min`` before the sweep.
    pad : float
        Quiet time before and after each sweep (s), ≥ 0.
    tilt_limit_deg, speed_limit, heading_limit_deg : float
        Predicted peak roll/pitch (deg), body speed (m/s) and heading (deg) the excitation
        amplitudes are sized to, all > 0.
    max_amplitude : float
        Upper bound of any excitation amplitude (normalized u_b), in (0, 1].
    validation_pulse : float
        Unit pulse width of the 3-2-1-1 validation multistep (s), > 0.
    validation_f_cut : float
        Low-pass cut-off of the validation square wave (Hz), below Nyquist.
    validation_segment : float
        Length of each channel's validation segment (s), > 7 pulses + 2 s.
    n_frequencies : int
        Frequencies of the FRF grid (log-spaced over the swept band), ≥ 10.
    min_coherence : float
        Minimum coherence of a fit point and of a pair's fit range, in (0, 1). 0.8, stricter
        than CIFER's usual 0.6: in closed loop the PID feeds the measurement noise back into
        ``u_b``, and the bias that correlation causes grows as the coherence falls. On the
        known linear plant (stage 1, six noise seeds) the largest parameter error was 6.8
        Cramér–Rao bounds with 0.6 (the lateral force derivatives ``Y_p, Y_rol``, fitted up
        to where the ``v`` response sinks into the velocity noise) and 4.1 with 0.8.
    fit_low_factor, fit_high_factor : float
        The fit band is ``[fit_low_factor · f_min, fit_high_factor · f_max]`` (≥ 1 and in
        (0, 1]). Near the low end of a sweep the composite estimate is biased at high coherence
        (noise-free, hover Jacobian in this loop, 180 s sweeps from 0.05 Hz: up to 0.45 dB and
        6° at ``1.9 f_min``, below 0.15 dB and 0.7° from ``3 f_min`` up; 90 s from 0.1 Hz: 8°
        at ``1.5 f_min``), hence 3.
    structure : {"hover", "eq19"}
        Fitted structure (`model_structure`).
    prune : bool
        Run the stage-2 parameter removal (`prune_fit`).
    noise : bool
        Sensor noise on (the paper's "noise of low-cost sensors").
    """

    f_min: float = 0.05
    f_max: float = 8.0
    sweep_duration: float = 180.0
    n_dwell: float = 1.0
    pad: float = 3.0
    tilt_limit_deg: float = 5.0
    speed_limit: float = 0.5
    heading_limit_deg: float = 10.0
    max_amplitude: float = 0.2
    validation_pulse: float = 1.0
    validation_f_cut: float = 2.0
    validation_segment: float = 14.0
    n_frequencies: int = 100
    min_coherence: float = 0.8
    fit_low_factor: float = 3.0
    fit_high_factor: float = 0.9
    structure: str = "hover"
    prune: bool = True
    noise: bool = True

    def check(self, sample_time: float) -> None:
        """Raise `ValueError` naming the first field outside its allowed range."""
        nyq = 0.5 / sample_time

        def pos(name):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"config.{name} must be a positive number, got {v!r}")

        for name in ("f_min", "f_max", "sweep_duration", "tilt_limit_deg", "speed_limit",
                     "heading_limit_deg", "max_amplitude", "validation_pulse",
                     "validation_f_cut", "validation_segment"):
            pos(name)
        if not self.f_min < self.f_max < nyq:
            raise ValueError(f"config.f_min ({self.f_min} Hz) < config.f_max ({self.f_max} Hz) "
                             f"< Nyquist ({nyq} Hz) is required")
        if self.sweep_duration <= self.n_dwell / self.f_min:
            raise ValueError(f"config.sweep_duration ({self.sweep_duration} s) must exceed the "
                             f"dwell n_dwell/f_min = {self.n_dwell / self.f_min} s")
        if self.n_dwell < 0 or self.pad < 0:
            raise ValueError("config.n_dwell and config.pad must be ≥ 0")
        if self.max_amplitude > 1.0:
            raise ValueError(f"config.max_amplitude must be in (0, 1], got {self.max_amplitude}")
        if self.validation_f_cut >= nyq:
            raise ValueError(f"config.validation_f_cut ({self.validation_f_cut} Hz) must be "
                             f"below Nyquist ({nyq} Hz)")
        if self.validation_segment < 7 * self.validation_pulse + 2.0:
            raise ValueError(f"config.validation_segment ({self.validation_segment} s) must be "
                             f"at least 7 validation_pulse + 2 s = "
                             f"{7 * self.validation_pulse + 2.0} s")
        if int(self.n_frequencies) != self.n_frequencies or self.n_frequencies < 10:
            raise ValueError(f"config.n_frequencies must be an integer ≥ 10, got "
                             f"{self.n_frequencies!r}")
        if not (math.isfinite(self.fit_low_factor) and self.fit_low_factor >= 1.0):
            raise ValueError(f"config.fit_low_factor must be ≥ 1, got {self.fit_low_factor!r}")
        if not 0.0 < self.fit_high_factor <= 1.0:
            raise ValueError(f"config.fit_high_factor must be in (0, 1], got "
                             f"{self.fit_high_factor!r}")
        if self.fit_low_factor * self.f_min >= self.fit_high_factor * self.f_max:
            raise ValueError("config: the fit band fit_low_factor·f_min .. fit_high_factor·f_max "
                             "is empty")
        if not 0.0 < self.min_coherence < 1.0:
            raise ValueError(f"config.min_coherence must be in (0, 1), got {self.min_coherence}")
        if self.structure not in STRUCTURES:
            raise ValueError(f"config.structure must be one of {STRUCTURES}, got "
                             f"{self.structure!r}")

    def as_dict(self) -> dict:
        """The settings as a plain dict."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def model_structure(name: str, g: float, sample_time: float,
                    A0=None, B0=None) -> ModelStructure:
    """The fitted structure: ``ẋ_b = A x_b + B u_b(t − T_s/2)``, ``y = [u v w p q r]``.

    * ``"eq19"``: the free entries of the printed eq. (19) — every non-zero entry of rows
      ``u … r`` of ``A`` except the gravity terms, and every non-zero entry of ``B``
      (13 + 11 = 24 parameters);
    * ``"hover"``: those plus the standard hover derivatives eq. (19) lacks
      (`HOVER_EXTRA_A`, `HOVER_EXTRA_B`: ``X_q, Y_p, L_p, N_r, X_pit, Y_rol``; 30 parameters).

    Fixed: gravity ``A[u,θ] = −g``, ``A[v,φ] = g`` (level hover), the kinematic rows
    ``φ̇ = p, θ̇ = q, ψ̇ = r``, zero elsewhere; input delays ``T_s/2`` (module docstring).

    Parameters
    ----------
    name : {"hover", "eq19"}
        Structure.
    g : float
        Gravity (m/s²).
    sample_time : float
        Sample time ``T_s`` (s).
    A0, B0 : array_like, optional
        Starting values of the free entries (default: eq. 19, zero where it has none).

    Returns
    -------
    ModelStructure
    """
    if name not in STRUCTURES:
        raise ValueError(f"structure must be one of {STRUCTURES}, got {name!r}")
    S, U = published.STATE_NAMES, published.INPUT_NAMES
    A_free = np.asarray(published.A) != 0
    A_free[6:] = False
    A_free[0, 7] = A_free[1, 6] = False
    B_free = np.asarray(published.B) != 0
    if name == "hover":
        for r, c in HOVER_EXTRA_A:
            A_free[S.index(r), S.index(c)] = True
        for r, c in HOVER_EXTRA_B:
            B_free[S.index(r), U.index(c)] = True
    A = np.where(A_free, published.A, 0.0) if A0 is None else np.where(A_free, A0, 0.0)
    B = np.where(B_free, published.B, 0.0) if B0 is None else np.where(B_free, B0, 0.0)
    A[0, 7], A[1, 6] = -g, g
    A[6, 3] = A[7, 4] = A[8, 5] = 1.0
    C = np.eye(9)[: len(FIT_OUTPUTS)]
    return ModelStructure(A, B, C, A_free=A_free, B_free=B_free,
                          delays=np.full(4, 0.5 * sample_time), state_names=S,
                          input_names=U, output_names=FIT_OUTPUTS)


def prune_fit(frf: FrequencyResponse, fit: FitResult, *, min_coherence: float = 0.6,
              omega_range=None, max_cost_increase: float = 2.0, max_steps: int | None = None,
              progress: Callable[[str], None] | None = None) -> tuple[FitResult, list[dict]]:
    """Stage 2 of the fit (CIFER practice): drop badly determined parameters one at a time.

    While some parameter is outside the guidelines (``I% > 10`` or ``CR% > 20``), the one with
    the largest insensitivity (if any ``I% > 10``), else the largest ``CR%``, is fixed at zero
    and the rest refitted from the current values. A removal that raises ``J_ave`` by more than
    ``max_cost_increase`` is undone and the pruning stops: the parameter is poorly determined
    *relative to the misfit* (the bounds scale with the converged cost) but the data need it.

    Parameters
    ----------
    frf : FrequencyResponse
        The data the fit was made on.
    fit : FitResult
        The stage-1 fit.
    min_coherence : float
        Frequency selection, as in the stage-1 fit.
    omega_range : (float, float) or dict, optional
        Fit band (rad/s), as in the stage-1 fit.
    max_cost_increase : float
        Largest accepted rise of ``J_ave`` per removal, ≥ 0.
    max_steps : int, optional
        Most removals (default: all but one parameter).
    progress : callable, optional
        Called with one line per removal.

    Returns
    -------
    fit : FitResult
        The final fit.
    removed : list of dict
        Per removal: name, estimate, I%, CR% and the J_ave after the refit.
    """
    if not (math.isfinite(max_cost_increase) and max_cost_increase >= 0):
        raise ValueError(f"max_cost_increase must be ≥ 0, got {max_cost_increase!r}")
    removed: list[dict] = []
    steps = fit.theta.size - 1 if max_steps is None else int(max_steps)
    S, U = fit.structure.state_names, fit.structure.input_names
    while fit.flagged() and len(removed) < steps:
        ip, cp = fit.insensitivity_percent, fit.cramer_rao_percent
        k = int(np.argmax(ip)) if np.max(ip) > 10.0 else int(np.argmax(cp))
        name = fit.param_names[k]
        estimate = float(fit.theta[k])
        st = fit.structure
        Af, Bf = st.A_free.copy(), st.B_free.copy()
        A2, B2 = fit.A.copy(), fit.B.copy()
        row, col = name[2:-1].split(",")
        if name[0] == "A":
            Af[S.index(row), S.index(col)] = False
            A2[S.index(row), S.index(col)] = 0.0
        else:
            Bf[S.index(row), U.index(col)] = False
            B2[S.index(row), U.index(col)] = 0.0
        st2 = ModelStructure(A2, B2, st.C, st.D, A_free=Af, B_free=Bf, delays=st.delays,
                             delay_free=st.delay_free, state_names=S, input_names=U,
                             output_names=st.output_names)
        new = fit_state_space(frf, st2, min_coherence=min_coherence, omega_range=omega_range)
        if new.J_ave > fit.J_ave + max_cost_increase:
            if progress is not None:
                progress(f"  kept {name} (I% {ip[k]:.0f}, CR% {cp[k]:.0f}): removing it raises "
                         f"J_ave from {fit.J_ave:.2f} to {new.J_ave:.2f}")
            break
        fit = new
        removed.append({"name": name, "estimate": estimate,
                        "insensitivity_percent": float(ip[k]), "cr_percent": float(cp[k]),
                        "J_ave_after": float(fit.J_ave)})
        if progress is not None:
            progress(f"  removed {name} (I% {ip[k]:.0f}, CR% {cp[k]:.0f}) -> J_ave "
                     f"{fit.J_ave:.2f}")
    return fit, removed


def secant_jacobian(params: Params, trim=None, h: float = 1e-4) -> tuple[np.ndarray,
                                                                        np.ndarray]:
    """Central-difference hover Jacobians of the plant along each state and input axis.

    ``A[:, j] = (f(x + h e_j) − f(x − h e_j)) / 2h`` on the 9 states ``x_b`` and likewise ``B``
    on the 4 inputs, at the hover trim, arm held (joint mode "prescribed", eq. 17). Where the
    plant is differentiable this equals `tandemarm.linearize.linearize_hover` to O(h²); where
    it is not (the in-plane inflow, audit finding 18) it is the response to a small motion
    along that axis alone, as a single-axis sweep produces (module docstring).

    Parameters
    ----------
    params : Params
        Vehicle parameters.
    trim : Trim, optional
        Hover trim (default `tandemarm.trim.hover_trim(params)`).
    h : float
        Step (SI units of each state, normalized input), > 0.

    Returns
    -------
    A, B : numpy.ndarray
        9×9 and 9×4.
    """
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"h must be a positive step, got {h!r}")
    tr = trim if trim is not None else hover_trim(params)
    x0 = jnp.asarray(tr.x)
    u0 = jnp.concatenate([jnp.asarray(tr.ub), jnp.zeros(3)])
    E = np.zeros((26, 25))
    for j, k in enumerate(_XB_IN_PLANT):
        E[2 * j, k], E[2 * j + 1, k] = h, -h
    for j in range(4):
        E[18 + 2 * j, 18 + j], E[19 + 2 * j, 18 + j] = h, -h
    F = np.asarray(_eval_many(params, x0, u0, jnp.asarray(E)))[:, _XB_IN_PLANT]
    D = (F[0::2] - F[1::2]) / (2.0 * h)  # (13, 9)
    return D[:9].T.copy(), D[9:].T.copy()


@jax.jit
def _eval_many(params, x0, u0, E):
    env = Env(jnp.zeros(3), jnp.asarray(0.0))

    def one(e):
        return plant(params, x0 + e[:18], u0 + e[18:], env, "prescribed")

    return jax.vmap(one)(E)


def _size(A, B, gains, shape, channel, Ts, cfg: IdentConfig) -> float:
    """Amplitude of a unit-peak signal ``shape`` in ``channel`` meeting the excursion limits."""
    e = np.zeros((shape.size, 4))
    e[:, channel] = shape
    y, _ = simulate_linear_flight(A, B, gains, e, Ts)
    peak = np.max(np.abs(y), axis=0)
    lim = np.array([cfg.speed_limit] * 3 + [np.inf] * 3 + [np.radians(cfg.tilt_limit_deg)] * 2
                   + [np.radians(cfg.heading_limit_deg)])
    with np.errstate(divide="ignore"):
        scale = np.min(np.where(peak > 0, lim / peak, np.inf))
    return float(min(scale, cfg.max_amplitude))


def design_excitation(A, B, gains: PIDGains, sample_time: float, cfg: IdentConfig
                      ) -> tuple[list[np.ndarray], np.ndarray, dict]:
    """Sweep and validation signals, amplitude-sized on the linear closed loop ``(A, B)``.

    Each amplitude is the largest (up to ``cfg.max_amplitude``) for which the noise-free
    discrete closed loop (`simulate_linear_flight`) keeps the predicted peaks of ``u v w``,
    ``φ θ`` and ``ψ`` within the limits of ``cfg``.

    Parameters
    ----------
    A, B : array_like
        Hover model (9×9, 9×4) used for the sizing (eq. 17).
    gains : PIDGains
        The loop's gains.
    sample_time : float
        Sample time (s).
    cfg : IdentConfig
        Band, durations and limits.

    Returns
    -------
    sweeps : list of numpy.ndarray
        One ``(n, 4)`` excitation per channel (`INPUT_NAMES` order), that channel only.
    validation : numpy.ndarray
        ``(n_v, 4)``: a filtered 3-2-1-1 multistep in each channel in turn, one
        ``validation_segment`` each.
    info : dict
        Amplitudes and settings.
    """
    Ts = float(sample_time)
    _, unit = chirp(cfg.f_min, cfg.f_max, cfg.sweep_duration, Ts, amplitude=1.0, sweep="log",
                    n_dwell=cfg.n_dwell, pad=cfg.pad)
    sweeps, amps = [], {}
    for ch, name in enumerate(INPUT_NAMES):
        a = _size(A, B, gains, unit, ch, Ts, cfg)
        e = np.zeros((unit.size, 4))
        e[:, ch] = a * unit
        sweeps.append(e)
        amps[name] = a
    n_seg = round(cfg.validation_segment / Ts)
    dur = 7.0 * cfg.validation_pulse + 0.5 * cfg.validation_pulse
    _, step = filtered_square_wave(dur, Ts, cfg.validation_f_cut, amplitude=1.0,
                                   kind="multistep", steps=(3, 2, 1, 1),
                                   pulse_width=cfg.validation_pulse, pad=1.0)
    seg = np.zeros(n_seg)
    seg[:min(step.size, n_seg)] = step[:n_seg]
    val = np.zeros((4 * n_seg, 4))
    vamps = {}
    for ch, name in enumerate(INPUT_NAMES):
        a = _size(A, B, gains, seg, ch, Ts, cfg)
        val[ch * n_seg:(ch + 1) * n_seg, ch] = a * seg
        vamps[name] = a
    info = {"sweep": {"law": "log", "f_min_hz": cfg.f_min, "f_max_hz": cfg.f_max,
                      "duration_s": cfg.sweep_duration, "n_dwell": cfg.n_dwell,
                      "pad_s": cfg.pad, "amplitude": amps},
            "validation": {"kind": "3-2-1-1 multistep, Butterworth-filtered (zero phase)",
                           "pulse_width_s": cfg.validation_pulse,
                           "f_cut_hz": cfg.validation_f_cut,
                           "segment_s": cfg.validation_segment,
                           "order": list(INPUT_NAMES), "amplitude": vamps},
            "limits": {"tilt_deg": cfg.tilt_limit_deg, "speed_m_s": cfg.speed_limit,
                       "heading_deg": cfg.heading_limit_deg,
                       "max_amplitude": cfg.max_amplitude}}
    return sweeps, val, info


@dataclass(frozen=True, eq=False)
class IdentificationResult:
    """Everything `identify` computed (see the module docstring for the steps).

    Attributes
    ----------
    config : IdentConfig
        Settings used.
    seed : int
        Noise seed.
    plant_kind : str
        ``"nonlinear"`` or ``"linear"``.
    sample_time : float
        Sample time (s).
    gains : PIDGains
        The identification PID.
    excitation : dict
        Amplitudes and settings of the sweeps and the validation input.
    records : list of FlightRecord
        The four sweep flights then the validation flight.
    frf : FrequencyResponse
        Composite frequency responses of ``[u v w p q r]`` over ``u_b``.
    fit_stage1, fit : FitResult
        The stage-1 fit and the final (stage-2) fit.
    removed : list of dict
        Parameters removed in stage 2, in order.
    fit_eq19 : FitResult or None
        The printed eq. (19) structure fitted to the same data (``None`` if it is the main
        structure).
    references : dict
        ``name -> (A, B)``: ``"jacobian"`` (AD, `linearize_hover`), ``"secant"``
        (`secant_jacobian`), ``"eq19"`` (printed), and ``"truth"`` for a linear plant.
    reference_costs : dict
        ``name -> {"J_pairs", "J_total", "J_ave"}`` of each reference on the final fit's points.
    validation : dict
        Time-domain verification: ``t``, ``y_test`` (measured, from trim), ``y_sim`` per model,
        TIC (standard and as printed) overall, per output and per segment, per model.
    comparison : dict
        Entry errors and eigenvalues of the identified model against the references.
    fit_ranges : dict
        Fit range (rad/s) of each pair (`pair_ranges`; ``(0, 0)``: not fitted).
    timings : dict
        Wall time of each stage (s).
    """

    config: IdentConfig
    seed: int
    plant_kind: str
    sample_time: float
    gains: PIDGains
    excitation: dict
    records: list
    frf: FrequencyResponse
    fit_stage1: FitResult
    fit: FitResult
    removed: list
    fit_eq19: FitResult | None
    references: dict
    reference_costs: dict
    validation: dict
    comparison: dict
    fit_ranges: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    @property
    def tic(self) -> float:
        """TIC (standard definition, eq. 20) of the identified model, all outputs.

        NaN if the identified model is unstable in the PID loop (see ``validation``).
        """
        tic = self.validation["tic"].get("identified")
        return float("nan") if tic is None else float(tic["standard"])

    def summary(self) -> dict:
        """The JSON summary (see `write_summary`)."""
        return _summary(self)


def _fit_omega(cfg: IdentConfig) -> tuple[np.ndarray, tuple[float, float]]:
    lo, hi = 2 * np.pi * cfg.f_min, 2 * np.pi * cfg.f_max
    omega = np.geomspace(lo, hi, int(cfg.n_frequencies))
    # keep the fit inside the swept band, away from the bias near its edges (IdentConfig)
    return omega, (cfg.fit_low_factor * lo, cfg.fit_high_factor * hi)


def pair_ranges(frf: FrequencyResponse, band: tuple[float, float], min_coherence: float,
                min_run: int = 10) -> dict:
    """Fit range of each pair: its longest run of grid points with ``γ² ≥ min_coherence``.

    CIFER's rule is a *contiguous* range of good coherence. `tandemarm.ident.fit.fit_points`
    alone spans from the first to the last coherent point, so one spurious coherent estimate
    far out in the noise (coherence estimates scatter) would stretch the range over the
    incoherent stretch between. Runs shorter than ``min_run`` grid points (a tenth of the band
    for the default 100 points) are ignored: the pair gets an empty range and is not fitted.

    Returns
    -------
    dict
        ``{(output, input): (ω_lo, ω_hi)}`` in rad/s for every pair of ``frf``.
    """
    om = frf.omega
    inside = (om >= band[0]) & (om <= band[1])
    out = {}
    for i, on in enumerate(frf.output_names):
        for j, inn in enumerate(frf.input_names):
            g2 = np.nan_to_num(frf.coherence[i, j], nan=0.0)
            good = inside & (g2 >= min_coherence) & np.isfinite(frf.H[i, j])
            best, start, run = (0, 0), None, 0
            for k in range(om.size + 1):
                if k < om.size and good[k]:
                    start = k if start is None else start
                elif start is not None:
                    if k - start > best[1] - best[0]:
                        best = (start, k)
                    start = None
            run = best[1] - best[0]
            out[(on, inn)] = ((float(om[best[0]]), float(om[best[1] - 1])) if run >= min_run
                              else (0.0, 0.0))
    return out


def _validate(models: dict, gains: PIDGains, rec: FlightRecord, seg_len: int) -> dict:
    y_test = rec.dy
    t = rec.t
    out = {"t": t, "y_test": y_test, "y_sim": {}, "tic": {}, "unstable": []}
    for name, (A, B) in models.items():
        y_sim, _ = simulate_linear_flight(A, B, gains, rec.excitation, rec.sample_time)
        if not np.all(np.isfinite(y_sim)) or np.max(np.abs(y_sim)) > 1e3:
            out["unstable"].append(name)
            continue
        out["y_sim"][name] = y_sim
        per_out = {n: theil_inequality(y_test[:, k], y_sim[:, k])
                   for k, n in enumerate(OUTPUT_NAMES)}
        per_seg = {}
        for ch, cn in enumerate(INPUT_NAMES):
            sl = slice(ch * seg_len, (ch + 1) * seg_len)
            per_seg[cn] = theil_inequality(y_test[sl], y_sim[sl])
        out["tic"][name] = {
            "standard": theil_inequality(y_test, y_sim),
            "printed_eq20": theil_inequality(y_test, y_sim, definition="printed"),
            "fit_outputs": theil_inequality(y_test[:, :6], y_sim[:, :6]),
            "per_output": per_out, "per_segment": per_seg,
        }
    return out


def _compare(fit: FitResult, refs: dict) -> dict:
    S, U = published.STATE_NAMES, published.INPUT_NAMES
    A_id, B_id = fit.A, fit.B
    entries = []
    st = fit.structure
    for k, name in enumerate(fit.param_names):
        row, col = name[2:-1].split(",")
        r = S.index(row)
        c = S.index(col) if name[0] == "A" else U.index(col)
        rec = {"name": name, "identified": float(fit.theta[k]),
               "cr": float(fit.cramer_rao[k]), "cr_percent": float(fit.cramer_rao_percent[k]),
               "insensitivity_percent": float(fit.insensitivity_percent[k])}
        for rn, (A, B) in refs.items():
            v = float(A[r, c] if name[0] == "A" else B[r, c])
            rec[rn] = v
            rec[f"error_vs_{rn}"] = float(fit.theta[k] - v)
            rec[f"error_over_cr_vs_{rn}"] = float((fit.theta[k] - v) / fit.cramer_rao[k])
        entries.append(rec)
    # entries the references have but the final structure leaves at zero
    missing = []
    for rn, (A, B) in refs.items():
        for (M, free, names_c, tag) in ((A, st.A_free, S, "A"), (B, st.B_free, U, "B")):
            for r, c in np.argwhere(np.abs(M[:6]) > 1e-6):
                if not free[r, c] and (tag == "B" or (r, c) not in ((0, 7), (1, 6))):
                    missing.append({"reference": rn, "entry": f"{tag}[{S[r]},{names_c[c]}]",
                                    "value": float(M[r, c])})

    def eig(A):
        ev = np.linalg.eigvals(A)
        return ev[np.lexsort((ev.imag, ev.real))]

    eigs = {"identified": eig(A_id), **{rn: eig(A) for rn, (A, _) in refs.items()}}
    norms = {}
    dyn = np.ones((6, 9), bool)  # rows u … r without the (fixed, known) gravity terms
    dyn[0, 7] = dyn[1, 6] = False
    for rn, (A, B) in refs.items():
        dA, dB = (A_id[:6] - A[:6])[dyn], B_id[:6] - B[:6]
        rel = [abs(e[f"error_vs_{rn}"]) / abs(e[rn]) for e in entries if e[rn] != 0]
        norms[rn] = {"max_abs_error_A": float(np.max(np.abs(dA))),
                     "max_abs_error_B": float(np.max(np.abs(dB))),
                     "rel_frobenius_A": float(np.linalg.norm(dA) / np.linalg.norm(A[:6][dyn])),
                     "rel_frobenius_B": float(np.linalg.norm(dB) / np.linalg.norm(B[:6])),
                     "max_rel_error_identified_entries": float(max(rel)) if rel else None}
    return {"entries": entries, "not_in_structure": missing, "eigenvalues": eigs,
            "norms": norms}


def identify(
    params: Params,
    config: IdentConfig | None = None,
    *,
    seed: int = 0,
    plant_kind: str = "nonlinear",
    linear_model: tuple | None = None,
    out: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> IdentificationResult:
    """Run the closed-loop identification of the hover model (module docstring).

    Parameters
    ----------
    params : Params
        Vehicle parameters.
    config : IdentConfig, optional
        Settings (default `IdentConfig()`).
    seed : int
        Seed of the sensor noise.
    plant_kind : {"nonlinear", "linear"}
        Fly the nonlinear plant, or the known linear ``linear_model`` (tests).
    linear_model : (A, B), optional
        Truth for ``plant_kind="linear"`` (default: the hover Jacobian).
    out : str or Path, optional
        Directory for the flight records (``records/NAME.npz`` + ``.json``); none written if
        omitted.
    progress : callable, optional
        Called with one line of text per step.

    Returns
    -------
    IdentificationResult
    """
    cfg = IdentConfig() if config is None else config
    if plant_kind not in PLANTS:
        raise ValueError(f"plant_kind must be one of {PLANTS}, got {plant_kind!r}")
    Ts = float(params.sensor.sample_time)
    cfg.check(Ts)

    def say(msg):
        if progress is not None:
            progress(msg)

    timings = {}
    t0 = time.perf_counter()
    say("trim, hover Jacobian and PID design")
    tr = hover_trim(params)
    hm = linearize_hover(params, trim=tr)
    refs = {"jacobian": (hm.A, hm.B), "secant": secant_jacobian(params, tr),
            "eq19": (np.asarray(published.A), np.asarray(published.B))}
    if plant_kind == "linear":
        truth = hm.A, hm.B
        if linear_model is not None:
            truth = tuple(np.asarray(x, dtype=float) for x in linear_model)
        refs = {"truth": truth, **refs}
    design = refs["truth"] if plant_kind == "linear" else (hm.A, hm.B)
    gains = design_pid(design)
    sweeps, val, exc_info = design_excitation(*design, gains, Ts, cfg)
    timings["setup_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say(f"flying {len(sweeps)} sweeps ({sweeps[0].shape[0] * Ts:.0f} s each) and one "
        f"validation flight ({val.shape[0] * Ts:.0f} s), {plant_kind} plant, seed {seed}")
    names = [f"sweep_{c}" for c in INPUT_NAMES] + ["validation"]
    metas = [{"excitation": {**exc_info["sweep"], "amplitude": exc_info["sweep"]["amplitude"][c]}}
             for c in INPUT_NAMES] + [{"excitation": exc_info["validation"]}]
    records = fly(params, [*sweeps, val], gains=gains, seed=seed, noise=cfg.noise,
                  plant_kind=plant_kind,
                  linear_model=refs["truth"] if plant_kind == "linear" else None, trim=tr,
                  names=names, kinds=["sweep"] * 4 + ["validation"],
                  channels=[*INPUT_NAMES, "all"], metas=metas)
    timings["flights_s"] = time.perf_counter() - t0
    if out is not None:
        for r in records:
            save_record(r, Path(out) / "records")
    res = analyze_records(records, gains, refs, cfg, g=float(params.env.g), progress=progress)
    return IdentificationResult(
        config=cfg, seed=int(seed), plant_kind=plant_kind, sample_time=Ts, gains=gains,
        excitation=exc_info, records=records, references=refs,
        timings={**timings, **res.pop("timings")}, **res)


def analyze_records(records: list, gains: PIDGains, references: dict, config: IdentConfig,
                    *, g: float, progress: Callable[[str], None] | None = None) -> dict:
    """Steps 3–6 of `identify` on flight records (flight logs: simulated or loaded).

    Parameters
    ----------
    records : list of FlightRecord
        Four sweeps (one per channel, `INPUT_NAMES` order) then one validation flight.
    gains : PIDGains
        The PID the flights were flown with (for the closed-loop verification).
    references : dict
        ``name -> (A, B)`` models to compare with (9×9, 9×4).
    config : IdentConfig
        Settings (frequency band, coherence threshold, structure, pruning).
    g : float
        Gravity (m/s²), fixed in the structure.
    progress : callable, optional
        Called with one line of text per step.

    Returns
    -------
    dict
        The fields ``frf, fit_stage1, fit, removed, fit_eq19, reference_costs, validation,
        comparison, timings`` of `IdentificationResult`.
    """
    cfg = config

    def say(msg):
        if progress is not None:
            progress(msg)

    if len(records) != 5 or [r.kind for r in records] != ["sweep"] * 4 + ["validation"]:
        raise ValueError("records must be the four sweeps (u_alt, u_rol, u_pit, u_yaw) then "
                         "the validation flight")
    Ts = records[0].sample_time
    timings = {}
    t0 = time.perf_counter()
    say("composite MIMO frequency responses from the actual inputs")
    omega, band = _fit_omega(cfg)
    sw = records[:4]
    frf = estimate_frf([r.du for r in sw], [r.dy[:, :6] for r in sw], Ts, omega,
                       input_names=INPUT_NAMES, output_names=FIT_OUTPUTS)
    band = pair_ranges(frf, band, cfg.min_coherence)
    timings["frf_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    st = model_structure(cfg.structure, g, Ts)
    say(f"fit of the {cfg.structure!r} structure ({st.n_params} parameters, eq. 18)")
    fit1 = fit_state_space(frf, st, min_coherence=cfg.min_coherence, omega_range=band)
    say(f"  stage 1: J_ave {fit1.J_ave:.2f} over {len(fit1.pairs)} pairs")
    fit, removed = fit1, []
    if cfg.prune:
        fit, removed = prune_fit(frf, fit1, min_coherence=cfg.min_coherence, omega_range=band,
                                 progress=progress)
        say(f"  stage 2: {fit.theta.size} parameters, J_ave {fit.J_ave:.2f}")
    fit19 = None
    if cfg.structure != "eq19":
        fit19 = fit_state_space(frf, model_structure("eq19", g, Ts),
                                min_coherence=cfg.min_coherence, omega_range=band)
        say(f"  eq. (19) structure: J_ave {fit19.J_ave:.2f}")
    timings["fit_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say("time-domain verification with the filtered square waves (eq. 20)")
    ref_costs = {}
    C6 = np.eye(9)[:6]
    for rn, (A, B) in references.items():
        sys_ = control.ss(A, B, C6, np.zeros((6, 4)), inputs=list(INPUT_NAMES),
                          outputs=list(FIT_OUTPUTS))
        J, tot, ave = model_cost(frf, sys_, pairs=fit.pairs, min_coherence=cfg.min_coherence,
                                 omega_range=band, min_points=1,
                                 delays=np.full(4, 0.5 * Ts))
        ref_costs[rn] = {"J_pairs": J, "J_total": tot, "J_ave": ave}
    seg_len = round(cfg.validation_segment / Ts)
    validation = _validate({"identified": (fit.A, fit.B), **references}, gains, records[4],
                           seg_len)
    comparison = _compare(fit, references)
    timings["validation_s"] = time.perf_counter() - t0
    if "identified" in validation["tic"]:
        tic = validation["tic"]["identified"]
        say(f"  TIC {tic['standard']:.4f} (standard), {tic['printed_eq20']:.4f} (as printed "
            f"in eq. 20)")
    else:
        say("  the identified model is unstable in the PID loop: no TIC")
    return {"frf": frf, "fit_stage1": fit1, "fit": fit, "removed": removed, "fit_eq19": fit19,
            "reference_costs": ref_costs, "validation": validation, "comparison": comparison,
            "timings": timings, "fit_ranges": band}


def _fit_json(fit: FitResult) -> dict:
    return {
        "n_params": int(fit.theta.size), "param_names": list(fit.param_names),
        "theta": fit.theta, "cramer_rao": fit.cramer_rao,
        "cramer_rao_percent": fit.cramer_rao_percent,
        "insensitivity_percent": fit.insensitivity_percent,
        "J_pairs": dict(fit.J_pairs),
        "J_total": fit.J_total, "J_ave": fit.J_ave,
        "pair_omega_range_rad_s": {pair: [float(w.min()), float(w.max())]
                                   for pair, w in fit.pair_omega.items()},
        "delays_s": fit.delays, "success": fit.success, "nfev": fit.nfev,
        "fisher_well_conditioned": fit.fisher_well_conditioned,
        "flagged": list(fit.flagged()), "A": fit.A, "B": fit.B,
    }


def _summary(res: IdentificationResult) -> dict:
    fit = res.fit
    cr = fit.cramer_rao_percent[np.isfinite(fit.cramer_rao_percent)]
    val = res.validation
    return jsonable({
        "paper": "Zhang et al. 2020, section 2.4, eqs. 18-20 (J_TIC = 0.1596 claimed)",
        "seed": res.seed, "plant": res.plant_kind, "sample_time_s": res.sample_time,
        "config": res.config.as_dict(), "pid": res.gains.as_dict(),
        "excitation": res.excitation,
        "records": [{"name": r.name, "channel": r.channel, "n_samples": int(r.t.size),
                     "max_abs_dy": dict(zip(OUTPUT_NAMES, np.max(np.abs(r.dy), axis=0),
                                            strict=True)),
                     "max_abs_du": dict(zip(INPUT_NAMES, np.max(np.abs(r.du), axis=0),
                                            strict=True))}
                    for r in res.records],
        "frf": {"windows_s": list(res.frf.windows), "omega_rad_s": [float(res.frf.omega[0]),
                                                                    float(res.frf.omega[-1])],
                "n_frequencies": int(res.frf.omega.size)},
        "J_pairs": dict(fit.J_pairs),
        "J_ave": fit.J_ave, "J_total": fit.J_total,
        "J_max_pair": max(fit.J_pairs.values()),
        "cr_percent_range": [float(cr.min()), float(cr.max())] if cr.size else None,
        "tic": val["tic"].get("identified", {}).get("standard"),
        "tic_printed_eq20": val["tic"].get("identified", {}).get("printed_eq20"),
        "stage1": _fit_json(res.fit_stage1), "stage2": _fit_json(fit),
        "removed_in_stage2": res.removed,
        "eq19_structure": None if res.fit_eq19 is None else _fit_json(res.fit_eq19),
        "reference_costs": res.reference_costs,
        "validation": {"tic": val["tic"], "unstable": val["unstable"]},
        "comparison": res.comparison, "timings_s": res.timings,
        "references": {k: {"A": A, "B": B} for k, (A, B) in res.references.items()},
    })


def write_summary(result: IdentificationResult, path: str | Path) -> Path:
    """Write ``result.summary()`` as JSON to ``path`` (parents created).

    The summary holds the settings, PID gains, excitation, J per pair and J_ave, CR% range,
    TIC, both fit stages, the eq. (19)-structure fit, the reference models and their costs,
    the verification and the ground-truth comparison (:mod:`tandemarm.files`' conventions:
    NaN as ``null``, ±∞ as ``"inf"``, complex numbers as ``{"real", "imag"}``).

    Parameters
    ----------
    result : IdentificationResult
        Output of `identify`.
    path : str or Path
        JSON file to write.

    Returns
    -------
    Path
        The file written.
    """
    return write_json(Path(path), result.summary())

