"""Simulated closed-loop flight tests for frequency-domain identification (paper section 2.4).

The paper identifies its hover model "in closed loop, following the procedure in [34]: a simple
PID controller is used to ensure the stability during identification", with "a set of Chirp
sweep signals performed in each of the input channels" and "low-pass filtered bipolar square
wave" inputs for the time-domain verification (Figure 10). This module flies those tests on the
simulator instead of the vehicle:

* **Plant**: the nonlinear model (18 states, eqs. 1–15) with the arm held still by its servos
  (zero joint accelerations, ``joint_mode="prescribed"``), calm air, started at the hover trim
  of `tandemarm.trim.hover_trim` (eqs. 16–17); or, for tests of the identification itself, a
  *known linear* plant ``ẋ_b = A x_b + B (u_b − u_trim)`` in the same loop
  (``plant="linear"``, :data:`LINEAR_PLANT`).
* **Flight computer**: every ``params.sensor.sample_time`` ``T_s`` (0.01 s) it reads the noisy
  sensors, runs the PID and holds the command until the next sample (zero-order hold). The
  flights fly through the closed-loop engine of the scenarios, `tandemarm.sim.closed_loop.Loop`
  (`flight_loop`: its ``sensor`` block, the `pid_block` below, its ``actuators`` block with the
  rotor and vane limits), all flights of a call as one batch of one ``jax.lax.scan`` (one
  compilation per plant kind, batch size and record length). The plant takes the scenarios'
  step, `tandemarm.sim.closed_loop.N_SUB` RK4 steps a sample (one: 10 ms).
* **Excitation**: the injected signal enters at the actuator input,
  ``u_b = u_trim + u_pid + u_exc`` (one channel at a time for a sweep, as in flight tests).
* **Sensors** (values from ``params.sensor``, sources in ``paper.toml``): the scenarios' sensor
  model (`tandemarm.sim.closed_loop.sensor_sigma` and ``sensor`` block), white Gaussian noise
  per sample, drawn from ``jax.random`` keys made from an integer seed (deterministic per seed
  and flight index). The scenarios draw theirs with NumPy
  (`tandemarm.sim.closed_loop.sensor_noise`); one generator for both would give the flights
  another draw and change every noise-dependent number of docs/identification.md, several of
  which (sections 4 and 5) no command regenerates yet: left for when one does.

  - gyros: ``σ = gyro_noise_density · sqrt(bandwidth)`` (MPU-9250: 0.01 °/s/√Hz · √41 Hz =
    0.064 °/s = 1.12e-3 rad/s);
  - attitude (filter estimate): ``attitude_noise`` (0.2° = 3.5e-3 rad);
  - body velocity (fused estimate): ``velocity_noise`` (0.02 m/s);
  - position (motion capture / RTK class): ``position_noise`` (0.01 m).

  The PID sees only these noisy measurements (so the closed-loop input is correlated with the
  measurement noise, the bias that CIFER's use of the actual inputs has to live with).

The PID (`design_pid`)
----------------------
One loop per axis, as on a small VTOL autopilot, written as a cascade
*position PI → velocity → attitude P → rate D*:

* longitudinal (``u_pit``): ``u_pit = −(k_x x_h + k_ξ ∫x_h + k_u u + k_θ θ + k_q q)``;
  equivalently an attitude loop ``u_pit = −k_θ (θ − θ_ref) − k_q q`` around
  ``θ_ref = −(k_x x_h + k_ξ ∫x_h + k_u u)/k_θ``;
* lateral (``u_rol``): the same on ``[y_h, ∫y_h, v, φ, p]``;
* vertical (``u_alt``): ``u_alt = −(k_z z + k_ξ ∫z + k_w w)``;
* directional (``u_yaw``): ``u_yaw = −(k_ψ ψ + k_r r)``;

with ``x_h, y_h`` the position error (from the hover point, the origin) in the heading frame
(rotated by ψ). The "D" terms are the measured rates and velocities, so nothing noisy is
differentiated. The gains are computed, not hand-set: each axis's gains place the poles of that
axis's sub-model of the hover linearization `tandemarm.linearize.linearize_hover` (eq. 17)
augmented with the position and its integral (`scipy.signal.place_poles`), and the loop is
checked stable on the full coupled model (``ValueError`` otherwise). Default poles
(`DEFAULT_POLES`, rad/s):

* roll and pitch: attitude pair ``ω_n = 4 rad/s, ζ = 0.7``, velocity ``−1``, position
  ``−0.5``, integral ``−0.1``;
* heave: ``−2, −0.8`` and integral ``−0.15``;
* yaw: ``−2.5, −1.5``.

Why these: the bare airframe is unstable (the pitch mode of our hover Jacobian at
``0.46 ± 1.45j`` rad/s, roll at ``0.014 ± 0.35j``), so the attitude loop has to be faster than
about 3 rad/s; beyond that the loop is kept as *slow* as it can be, so that at the
identification frequencies the sweep, not the feedback, makes up the actuator signal: on the
hover Jacobian the input sensitivity ``|(I + K G)⁻¹|`` (actuator signal per unit of sweep) of
each channel is ≥ 0.92 from 1 Hz up, 0.5–0.83 at 0.5 Hz, and at 0.2 Hz the feedback dominates
in roll and pitch (0.08 and 0.13; 0.4–0.5 in heave and yaw): the low end of the fit band
(0.15 Hz), where the conditioned MIMO frequency response of `tandemarm.ident.frf`, on the
actual inputs, has to separate the feedback from the sweep. The attitude poles are a decade
and a half below the 100 Hz sample rate: the zero-order hold's half-sample delay costs 1–2° of
phase there.

Records
-------
`FlightRecord` holds what a flight log holds (time; the actual ``u_b`` the actuators got; the
measured ``[u v w p q r φ θ ψ]`` and position; the injected signal; the channel name) plus, since
this is a simulation, the true state. `save_record` writes ``NAME.npz`` (arrays) and
``NAME.json`` (metadata: seed, channel, sample time, noise levels, trim, gains, excitation
settings); `load_record` reads them back.

A flight whose state turns non-finite raises `tandemarm.sim.integrate.SimulationDiverged`
(time and last finite state); one that stays finite but leaves the hover envelope (roll or
pitch beyond `MAX_TILT`, or farther than `MAX_DISTANCE` from the hover point) raises its
subclass `FlightDeparted`.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.signal

from tandemarm import published
from tandemarm.files import write_json
from tandemarm.linearize import HoverModel, linearize_hover
from tandemarm.model.plant import STATE_NAMES as PLANT_STATE_NAMES
from tandemarm.model.rotations import euler_to_rotation
from tandemarm.params import Params
from tandemarm.sim.closed_loop import (
    N_SUB,
    Block,
    Loop,
    Plant,
    actuator_block,
    sensor_block,
    sensor_sigma,
)
from tandemarm.sim.envelope import HOVER_DEPARTURE
from tandemarm.sim.integrate import SimulationDiverged
from tandemarm.trim import Trim, hover_trim

__all__ = [
    "DEFAULT_POLES",
    "FLIGHT_EXOGENOUS",
    "INPUT_NAMES",
    "LINEAR_PLANT",
    "MAX_DISTANCE",
    "MAX_TILT",
    "MEASURED_NAMES",
    "OUTPUT_NAMES",
    "PLANTS",
    "FlightDeparted",
    "FlightRecord",
    "PIDGains",
    "closed_loop_matrices",
    "design_pid",
    "flight_loop",
    "fly",
    "load_record",
    "noise_sigmas",
    "pid_block",
    "save_record",
    "simulate_linear_flight",
]

#: Input channels of u_b (eq. 16).
INPUT_NAMES: tuple[str, ...] = published.INPUT_NAMES
#: Recorded outputs, in the paper's state order x_b (eq. 16).
OUTPUT_NAMES: tuple[str, ...] = published.STATE_NAMES
#: What the flight computer measures each sample: position, attitude, body velocity, rates.
MEASURED_NAMES: tuple[str, ...] = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w",
                                   "p", "q", "r")
#: Plant kinds `fly` accepts.
PLANTS: tuple[str, ...] = ("nonlinear", "linear")
#: Default closed-loop poles of `design_pid` (rad/s, continuous time), per axis.
DEFAULT_POLES: dict[str, tuple[complex, ...]] = {
    "longitudinal": (complex(-2.8, 2.8566), complex(-2.8, -2.8566), -1.0, -0.5, -0.1),
    "lateral": (complex(-2.8, 2.8566), complex(-2.8, -2.8566), -1.0, -0.5, -0.1),
    "vertical": (-2.0, -0.8, -0.15),
    "directional": (-2.5, -1.5),
}
#: Roll or pitch beyond which a flight counts as departed (rad): 45°, far outside hover
#: (:data:`tandemarm.sim.envelope.HOVER_DEPARTURE`, where the reasons for the numbers are).
MAX_TILT = HOVER_DEPARTURE.tilt_rad
#: Distance from the hover point beyond which a flight counts as departed (m): 20 m.
MAX_DISTANCE = HOVER_DEPARTURE.distance_m

# x_b = [u v w p q r φ θ ψ] in the plant's 18-state vector
_XB = np.array([6, 7, 8, 9, 10, 11, 3, 4, 5])
# measured vector [x y z φ θ ψ u v w p q r] = plant state 0..11
_AXES = {  # (input index, x_b indices of the axis, position index in [x_h, y_h, z] or None)
    "longitudinal": (2, (0, 7, 4), 0),
    "lateral": (1, (1, 6, 3), 1),
    "vertical": (0, (2,), 2),
    "directional": (3, (8, 5), None),
}


class FlightDeparted(SimulationDiverged):
    """The flight left the hover envelope (still finite): ``time`` [s] and ``state`` then."""

    def __init__(self, time: float, state: np.ndarray, reason: str,
                 names: tuple[str, ...] | None = None):
        super().__init__(time, state, names)
        names = names or tuple(f"x{i}" for i in range(len(state)))
        listing = ", ".join(f"{n}={v:.4g}" for n, v in zip(names, state, strict=True))
        RuntimeError.__init__(self, f"flight departed from hover at t = {time:.6g} s ({reason});"
                                    f" state: {listing}")


@dataclass(frozen=True, eq=False)
class PIDGains:
    """Gains of the identification PID (see the module docstring), from `design_pid`.

    Attributes
    ----------
    K : numpy.ndarray
        ``(4, 15)`` feedback matrix: ``u_pid = −K s`` with ``s = [u v w p q r φ θ ψ, x_h y_h z,
        ∫x_h ∫y_h ∫z]`` (SI units, radians, seconds); rows in `INPUT_NAMES` order.
    axis_gains : dict
        Per axis the gains in its loop order: longitudinal ``[k_x, k_ξ, k_u, k_θ, k_q]``,
        lateral ``[k_y, k_ξ, k_v, k_φ, k_p]``, vertical ``[k_z, k_ξ, k_w]``, directional
        ``[k_ψ, k_r]``.
    poles : dict
        The poles placed per axis (rad/s).
    closed_loop_eigenvalues : numpy.ndarray
        Eigenvalues of the coupled continuous-time loop on the design model (rad/s).
    """

    K: np.ndarray
    axis_gains: dict
    poles: dict
    closed_loop_eigenvalues: np.ndarray

    def as_dict(self) -> dict:
        """JSON-friendly form (lists, strings for complex poles)."""
        return {
            "K": self.K.tolist(),
            "state_order": [*OUTPUT_NAMES, "x_h", "y_h", "z", "int_x_h", "int_y_h", "int_z"],
            "axis_gains": {k: list(map(float, v)) for k, v in self.axis_gains.items()},
            "poles": {k: [str(complex(p)) for p in v] for k, v in self.poles.items()},
            "closed_loop_eigenvalues": [str(complex(e)) for e in self.closed_loop_eigenvalues],
        }


def closed_loop_matrices(A, B) -> tuple[np.ndarray, np.ndarray]:
    """Hover model ``(A, B)`` (9×9, 9×4) augmented with position and its integral.

    Returns ``(A_s, B_s)`` (15×15, 15×4) for ``s = [x_b, x_h, y_h, z, ∫x_h, ∫y_h, ∫z]`` with the
    hover kinematics ``ẋ_h = u``, ``ẏ_h = v``, ``ż = w`` (level, heading frame; exact to first
    order at hover, eq. 17).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.shape != (9, 9) or B.shape != (9, 4):
        raise ValueError(f"A must be 9×9 and B 9×4 (x_b, u_b of eq. 16), got {A.shape} and "
                         f"{B.shape}")
    As = np.zeros((15, 15))
    As[:9, :9] = A
    As[9, 0] = As[10, 1] = As[11, 2] = 1.0
    As[12, 9] = As[13, 10] = As[14, 11] = 1.0
    Bs = np.zeros((15, 4))
    Bs[:9] = B
    return As, Bs


def design_pid(model: HoverModel | tuple, poles: dict | None = None) -> PIDGains:
    """Gains of the identification PID by pole placement on the hover linearization.

    Parameters
    ----------
    model : HoverModel or (A, B)
        The hover model of eq. (17) (``A`` 9×9, ``B`` 9×4, states ``[u v w p q r φ θ ψ]``).
    poles : dict, optional
        Poles per axis (rad/s), keys as in `DEFAULT_POLES` (missing keys take the default):
        5 for ``longitudinal`` and ``lateral``, 3 for ``vertical``, 2 for ``directional``.

    Returns
    -------
    PIDGains

    Raises
    ------
    ValueError
        If an axis is not controllable from its channel, a pole set has the wrong size or
        lies in the right half-plane, or the gains do not stabilize the coupled model.
    """
    A, B = (model.A, model.B) if isinstance(model, HoverModel) else model
    As, Bs = closed_loop_matrices(A, B)
    want = dict(DEFAULT_POLES)
    if poles is not None:
        unknown = set(poles) - set(want)
        if unknown:
            raise ValueError(f"poles: unknown axes {sorted(unknown)}; allowed {sorted(want)}")
        want.update(poles)
    K = np.zeros((4, 15))
    gains = {}
    for axis, (inp, idx, pos) in _AXES.items():
        cols = list(idx) if pos is None else [9 + pos, 12 + pos, *idx]
        Aa = As[np.ix_(cols, cols)]
        Ba = Bs[cols, inp][:, None]
        pl = np.asarray(want[axis], dtype=complex)
        if pl.size != len(cols):
            raise ValueError(f"poles[{axis!r}] needs {len(cols)} poles, got {pl.size}")
        if np.any(pl.real >= 0):
            raise ValueError(f"poles[{axis!r}] must lie in the open left half-plane, got {pl}")
        ctrb = np.linalg.matrix_rank(np.column_stack(
            [np.linalg.matrix_power(Aa, k) @ Ba for k in range(len(cols))]))
        if ctrb < len(cols):
            raise ValueError(f"the {axis} axis is not controllable from {INPUT_NAMES[inp]} "
                             f"in this model (rank {ctrb} < {len(cols)})")
        k = scipy.signal.place_poles(Aa, Ba, pl).gain_matrix[0]
        K[inp, cols] = k
        gains[axis] = k
    ev = np.linalg.eigvals(As - Bs @ K)
    if np.max(ev.real) >= 0:
        raise ValueError(f"the axis-by-axis PID does not stabilize the coupled hover model "
                         f"(eigenvalue {ev[np.argmax(ev.real)]:.4g}); choose other poles")
    return PIDGains(K=K, axis_gains=gains, poles={k: tuple(v) for k, v in want.items()},
                    closed_loop_eigenvalues=ev[np.argsort(ev.real)])


def noise_sigmas(params: Params) -> np.ndarray:
    """Per-sample standard deviations of the measured ``[x y z φ θ ψ u v w p q r]``.

    Position ``position_noise`` (m), attitude ``attitude_noise`` (rad), body velocity
    ``velocity_noise`` (m/s), rates ``gyro_noise_density · sqrt(bandwidth)`` (rad/s).
    """
    return sensor_sigma(params)[:12]


@dataclass(frozen=True, eq=False)
class FlightRecord:
    """One simulated flight log (arrays sampled every ``sample_time``, samples first).

    Attributes
    ----------
    name : str
        Record name (e.g. ``"sweep_u_pit"``).
    kind : str
        ``"sweep"``, ``"validation"`` or another label given to `fly`.
    channel : str
        The excited input channel (`INPUT_NAMES`), or ``"all"``.
    t : numpy.ndarray
        Sample times (s), ``(n,)``.
    u_b : numpy.ndarray
        The flight computer's command ``u_trim + u_pid + u_exc`` (normalized), ``(n, 4)``;
        the actuators take it as it is unless a rotor speed or vane hits its limit (the
        samples where one did: ``meta["samples_clipped"]``, zero in the default flights).
    y : numpy.ndarray
        Measured ``[u v w p q r φ θ ψ]`` (m/s, rad/s, rad), ``(n, 9)``.
    position : numpy.ndarray
        Measured earth position ``[x y z]`` (m), ``(n, 3)``.
    excitation : numpy.ndarray
        The injected signal ``u_exc`` (all four channels), ``(n, 4)``.
    x_true : numpy.ndarray
        True plant state (18, `tandemarm.model.plant.STATE_NAMES`) at the samples.
    u_trim : numpy.ndarray
        Hover trim input (4,).
    y_trim : numpy.ndarray
        Trim value of the outputs (9,) (zeros at hover, level).
    sample_time : float
        Sample time (s).
    seed : int
        Seed of the sensor noise.
    meta : dict
        Everything else (plant kind, noise levels, gains, excitation settings).
    """

    name: str
    kind: str
    channel: str
    t: np.ndarray
    u_b: np.ndarray
    y: np.ndarray
    position: np.ndarray
    excitation: np.ndarray
    x_true: np.ndarray
    u_trim: np.ndarray
    y_trim: np.ndarray
    sample_time: float
    seed: int
    meta: dict = field(default_factory=dict)

    @property
    def du(self) -> np.ndarray:
        """Input perturbation from trim ``u_b − u_trim``, ``(n, 4)``."""
        return self.u_b - self.u_trim

    @property
    def dy(self) -> np.ndarray:
        """Measured output perturbation from trim, ``(n, 9)``."""
        return self.y - self.y_trim

    @property
    def y_true(self) -> np.ndarray:
        """Noise-free ``[u v w p q r φ θ ψ]`` of the true state, ``(n, 9)``."""
        return self.x_true[:, _XB]


_ARRAYS = ("t", "u_b", "y", "position", "excitation", "x_true", "u_trim", "y_trim")


def save_record(record: FlightRecord, directory: str | Path) -> tuple[Path, Path]:
    """Write ``NAME.npz`` (arrays) and ``NAME.json`` (metadata) under ``directory``.

    Parameters
    ----------
    record : FlightRecord
        The flight log (``NAME`` is ``record.name``).
    directory : str or Path
        Folder, created if missing.

    Returns
    -------
    (Path, Path)
        The ``.npz`` and ``.json`` files written.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    npz = d / f"{record.name}.npz"
    np.savez_compressed(npz, **{k: getattr(record, k) for k in _ARRAYS})
    meta = {"name": record.name, "kind": record.kind, "channel": record.channel,
            "sample_time_s": record.sample_time, "seed": record.seed,
            "n_samples": int(record.t.size), "input_names": list(INPUT_NAMES),
            "output_names": list(OUTPUT_NAMES), "position_names": ["x", "y", "z"],
            "state_names": list(PLANT_STATE_NAMES),
            "units": {"t": "s", "u_b": "normalized (eq. 16)", "y": "m/s, rad/s, rad",
                      "position": "m", "excitation": "normalized"},
            "arrays": {k: list(np.shape(getattr(record, k))) for k in _ARRAYS},
            **record.meta}
    js = write_json(d / f"{record.name}.json", meta)
    return npz, js


def load_record(path: str | Path) -> FlightRecord:
    """Read a record written by `save_record`.

    Parameters
    ----------
    path : str or Path
        ``DIR/NAME``, ``DIR/NAME.npz`` or ``DIR/NAME.json``.

    Returns
    -------
    FlightRecord
    """
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    meta = json.loads(stem.with_suffix(".json").read_text())
    with np.load(stem.with_suffix(".npz")) as z:
        arrays = {k: np.asarray(z[k]) for k in _ARRAYS}
    core = {"name", "kind", "channel", "sample_time_s", "seed"}
    rest = {k: v for k, v in meta.items() if k not in core | {
        "n_samples", "input_names", "output_names", "position_names", "state_names", "units",
        "arrays"}}
    return FlightRecord(name=meta["name"], kind=meta["kind"], channel=meta["channel"],
                        sample_time=float(meta["sample_time_s"]), seed=int(meta["seed"]),
                        meta=rest, **arrays)


# ------------------------------------------------------------------------- the closed loop
def pid_block() -> Block:
    """``y, excitation → u_b``: the identification PID of `design_pid` plus the injected
    signal, ``u_b = u_trim − K s + u_exc`` with ``s = [u v w p q r φ θ ψ, x_h y_h z, ∫x_h
    ∫y_h ∫z]`` from the measurement (the position error rotated into the heading frame; the
    integral by the rectangle rule over ``params.sensor.sample_time``).

    bp: ``K`` (4, 15), ``u_trim`` (4,).
    """

    def init(params, bp):
        return jnp.zeros(3)

    def step(params, bp, xi, s):
        m = s["y"]  # measured [x y z φ θ ψ u v w p q r ...]
        c, sn = jnp.cos(m[5]), jnp.sin(m[5])
        pos = jnp.stack([c * m[0] + sn * m[1], -sn * m[0] + c * m[1], m[2]])
        sv = jnp.concatenate([m[6:12], m[3:6], pos, xi])
        ub = bp["u_trim"] - bp["K"] @ sv + s["excitation"]
        return xi + params.sensor.sample_time * pos, {"u_b": ub}

    return Block("pid", ("y", "excitation"), ("u_b",), init, step)


def _linear_rhs(params, pp, x, held):
    """18-state right-hand side whose x_b obeys ẋ_b = A x_b + B (u_b − u_trim) (pp: ``A``,
    ``B``, ``u_trim``); the position follows the body velocity."""
    xb = x[_XB]
    dxb = pp["A"] @ xb + pp["B"] @ (held[0] - pp["u_trim"])
    R = euler_to_rotation(x[3], x[4], x[5])
    out = jnp.zeros(18)
    out = out.at[0:3].set(R @ x[6:9])
    return out.at[_XB].set(dxb)


#: The known linear plant of ``plant_kind="linear"``: it takes the command ``u_b`` as it is.
LINEAR_PLANT = Plant(inputs=("u_b",), rhs=_linear_rhs)
#: Exogenous signals of the flight-test loops, per sample: ``noise`` (18, added to the state
#: by the sensor), ``excitation`` (4, added to ``u_b``); the vehicle's loop also has
#: ``tau_cmd`` (3, zero: the servos hold the arm still, joint accelerations prescribed),
#: ``wind`` (3, calm) and ``payload`` (none).
FLIGHT_EXOGENOUS = {"nonlinear": ("noise", "excitation", "tau_cmd", "wind", "payload"),
                    "linear": ("noise", "excitation")}


@functools.lru_cache(maxsize=8)
def flight_loop(plant_kind: str, ts: float, n_sub: int | None = None) -> Loop:
    """The flight-test loop (cached per structure): sensor → PID (+ excitation) → actuators
    → the vehicle (eqs 1–15, the arm held still), or sensor → PID → the linear plant."""
    if plant_kind == "linear":
        return Loop([sensor_block(), pid_block()], FLIGHT_EXOGENOUS["linear"], ts=ts,
                    n_sub=n_sub, plant=LINEAR_PLANT)
    return Loop([sensor_block(), pid_block(), actuator_block()],
                FLIGHT_EXOGENOUS["nonlinear"], ts=ts, n_sub=n_sub, joint_mode="prescribed")


def fly(
    params: Params,
    excitations: Sequence[np.ndarray],
    *,
    gains: PIDGains | None = None,
    seed: int = 0,
    noise: bool = True,
    plant_kind: str = "nonlinear",
    linear_model: tuple | None = None,
    trim: Trim | None = None,
    names: Sequence[str] | None = None,
    kinds: Sequence[str] | None = None,
    channels: Sequence[str] | None = None,
    metas: Sequence[dict] | None = None,
) -> list[FlightRecord]:
    """Fly a batch of closed-loop flight tests from the hover trim (one compiled scan).

    Parameters
    ----------
    params : Params
        Vehicle parameters (sample time and sensor noise from ``params.sensor``).
    excitations : sequence of numpy.ndarray
        One ``(n_k, 4)`` array per flight: the signal added to ``u_b`` each sample
        (normalized, eq. 16). Shorter flights are padded with zeros to the longest for the
        batch and cut back afterwards.
    gains : PIDGains, optional
        PID gains (default `design_pid` on the hover linearization of ``params``).
    seed : int
        Seed of the sensor noise; flight ``k`` uses ``fold_in(PRNGKey(seed), k)`` (so its
        noise depends on the seed, ``k`` and the batch's record length, nothing else).
    noise : bool
        Add the sensor noise (default True).
    plant_kind : {"nonlinear", "linear"}
        The nonlinear plant (eqs. 1–15), or the linear ``linear_model`` in the same loop.
    linear_model : (A, B), optional
        9×9 and 9×4 matrices of the linear plant (default: the hover Jacobian of ``params``).
    trim : Trim, optional
        Hover trim to start from (default `tandemarm.trim.hover_trim(params)`).
    names, kinds, channels : sequence of str, optional
        Labels of the records (default ``flight_k``, ``"flight"``, ``"all"``).
    metas : sequence of dict, optional
        Extra metadata per record (e.g. the excitation settings).

    Returns
    -------
    list of FlightRecord

    Raises
    ------
    SimulationDiverged
        If a flight's state turns non-finite.
    FlightDeparted
        If a flight leaves the hover envelope (`MAX_TILT`, `MAX_DISTANCE`).
    ValueError
        On bad arguments (named, with the allowed values).
    """
    if plant_kind not in PLANTS:
        raise ValueError(f"plant_kind must be one of {PLANTS}, got {plant_kind!r}")
    exc = [np.asarray(e, dtype=float) for e in excitations]
    if not exc:
        raise ValueError("excitations must hold at least one (n, 4) array")
    for k, e in enumerate(exc):
        if e.ndim != 2 or e.shape[1] != 4 or e.shape[0] < 2:
            raise ValueError(f"excitations[{k}] must have shape (n ≥ 2, 4), got {e.shape}")
        if not np.all(np.isfinite(e)):
            raise ValueError(f"excitations[{k}] must be finite")
    b = len(exc)

    def labels(x, default, what):
        if x is None:
            return [default(k) for k in range(b)]
        x = list(x)
        if len(x) != b:
            raise ValueError(f"{what} has {len(x)} entries for {b} flights")
        return x

    names = labels(names, lambda k: f"flight_{k}", "names")
    kinds = labels(kinds, lambda k: "flight", "kinds")
    channels = labels(channels, lambda k: "all", "channels")
    metas = labels(metas, lambda k: {}, "metas")
    Ts = float(params.sensor.sample_time)
    n_sub = N_SUB
    if not 0 < Ts <= 0.1:
        raise ValueError(f"params.sensor.sample_time = {Ts} s: allowed (0, 0.1] s")
    tr = trim if trim is not None else hover_trim(params)
    if linear_model is not None:
        lin = linear_model
    elif plant_kind == "linear" or gains is None:
        hm = linearize_hover(params, trim=tr)
        lin = (hm.A, hm.B)
    else:  # not used by the nonlinear plant
        lin = (np.zeros((9, 9)), np.zeros((9, 4)))
    lin_A, lin_B = (np.asarray(x, dtype=float) for x in lin)
    if lin_A.shape != (9, 9) or lin_B.shape != (9, 4):
        raise ValueError(f"linear_model must be (A 9×9, B 9×4), got {lin_A.shape}, "
                         f"{lin_B.shape}")
    if gains is None:
        gains = design_pid((lin_A, lin_B))
    sigma = noise_sigmas(params) if noise else np.zeros(12)
    n = max(e.shape[0] for e in exc)
    batch = np.zeros((b, n, 4))
    for k, e in enumerate(exc):
        batch[k, :e.shape[0]] = e
    base = jax.random.PRNGKey(int(seed))
    noise18 = np.zeros((b, n, 18))
    for k in range(b if noise else 0):
        noise18[k, :, :12] = np.asarray(jax.random.normal(jax.random.fold_in(base, k), (n, 12))
                                        ) * sigma
    exo = {"noise": noise18, "excitation": batch}
    bparams = {"pid": {"K": np.broadcast_to(np.asarray(gains.K, float), (b, 4, 15)),
                       "u_trim": np.broadcast_to(np.asarray(tr.ub, float), (b, 4))}}
    if plant_kind == "linear":
        bparams["plant"] = {"A": np.broadcast_to(lin_A, (b, 9, 9)),
                            "B": np.broadcast_to(lin_B, (b, 9, 4)),
                            "u_trim": bparams["pid"]["u_trim"]}
    else:
        exo |= {"tau_cmd": np.zeros((b, n, 3)), "wind": np.zeros((b, n, 3)),
                "payload": np.zeros((b, n))}
    loop = flight_loop(plant_kind, Ts, n_sub)
    res = loop.run(params, bparams, np.broadcast_to(np.asarray(tr.x, float), (b, 18)), exo,
                   batched=True, check=False)
    xs, ms, ubs, oks = res.x[:, :-1], res.signals["y"][..., :12], res.signals["u_b"], res.ok
    clipped = (np.zeros((b, n), bool) if plant_kind == "linear" else
               np.any(res.signals["sat_omega"] > 0, axis=-1)
               | np.any(res.signals["sat_delta"] > 0, axis=-1))
    out = []
    y_trim = np.asarray(tr.x)[_XB]
    for k, e in enumerate(exc):
        nk = e.shape[0]
        x_k, m_k = xs[k, :nk], ms[k, :nk]
        ok_k = oks[k, :nk]
        # the first sample outside the hover envelope: non-finite (the state is frozen at the
        # last finite one) raises SimulationDiverged, tilt or distance FlightDeparted
        ex = HOVER_DEPARTURE.first_exit(x_k, ok_k, origin=np.asarray(tr.x)[0:3])
        if ex is not None and ex.quantity == "non-finite":
            raise SimulationDiverged(ex.index * Ts, x_k[ex.index], PLANT_STATE_NAMES)
        if ex is not None:  # departed (first, if it also diverged later)
            raise FlightDeparted(ex.index * Ts, x_k[ex.index], f"{names[k]}: {ex.reason}",
                                 PLANT_STATE_NAMES)
        meta = {"plant": plant_kind, "noise": bool(noise),
                "noise_sigma": dict(zip(MEASURED_NAMES, sigma.tolist(), strict=True)),
                "plant_dt_s": Ts / n_sub, "pid": gains.as_dict(), "flight_index": k,
                "samples_clipped": int(np.sum(clipped[k, :nk])),
                **metas[k]}
        out.append(FlightRecord(
            name=str(names[k]), kind=str(kinds[k]), channel=str(channels[k]),
            t=np.arange(nk) * Ts, u_b=ubs[k, :nk], y=m_k[:, [6, 7, 8, 9, 10, 11, 3, 4, 5]],
            position=m_k[:, 0:3], excitation=e.copy(), x_true=x_k,
            u_trim=np.asarray(tr.ub, dtype=float).copy(), y_trim=y_trim.copy(),
            sample_time=Ts, seed=int(seed), meta=meta))
    return out


def simulate_linear_flight(A, B, gains: PIDGains, excitation, sample_time: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """The flight test of `fly` with a linear plant, noise-free, exactly in discrete time.

    The linear model ``ẋ_b = A x_b + B Δu_b`` (eq. 17) with the hover kinematics of
    `closed_loop_matrices` is discretized with the zero-order hold of the flight computer
    (``expm`` of the augmented matrix over ``sample_time``); each sample the PID acts on the
    state as `fly` does on the measurements: ``Δu_k = −K s_k + u_exc,k``, then
    ``x_{k+1} = A_d x_k + B_d Δu_k`` and ``∫pos_{k+1} = ∫pos_k + T_s pos_k``. Starts at trim.

    Parameters
    ----------
    A, B : array_like
        9×9 and 9×4 model (states ``[u v w p q r φ θ ψ]``, inputs `INPUT_NAMES`).
    gains : PIDGains
        The loop's gains.
    excitation : array_like
        ``(n, 4)`` signal added to ``u_b``.
    sample_time : float
        Sample time ``T_s`` (s), > 0.

    Returns
    -------
    y, du : numpy.ndarray
        Outputs ``[u v w p q r φ θ ψ]`` perturbed from trim ``(n, 9)`` and inputs ``Δu_b``
        ``(n, 4)``. An unstable loop returns growing (possibly non-finite) values.
    """
    exc = np.asarray(excitation, dtype=float)
    if exc.ndim != 2 or exc.shape[1] != 4:
        raise ValueError(f"excitation must have shape (n, 4), got {exc.shape}")
    Ts = float(sample_time)
    if not np.isfinite(Ts) or Ts <= 0:
        raise ValueError(f"sample_time must be a positive number of seconds, got {sample_time!r}")
    As, Bs = closed_loop_matrices(A, B)
    M = np.zeros((16, 16))
    M[:12, :12] = As[:12, :12]
    M[:12, 12:] = Bs[:12]
    E = scipy.linalg.expm(M * Ts)
    Ad, Bd = E[:12, :12], E[:12, 12:]
    # one-step map of z = [x_b, pos, ∫pos] under u = −K z + d
    F = np.zeros((15, 15))
    F[:12, :12] = Ad
    F[12:, 12:] = np.eye(3)
    F[12:, 9:12] = Ts * np.eye(3)
    G = np.zeros((15, 4))
    G[:12] = Bd
    Fcl = F - G @ gains.K
    n = exc.shape[0]
    z = np.zeros(15)
    ys = np.empty((n, 9))
    us = np.empty((n, 4))
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n):
            ys[k] = z[:9]
            us[k] = exc[k] - gains.K @ z
            z = Fcl @ z + G @ exc[k]
    return ys, us
