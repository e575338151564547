"""The simulation study of the paper's section 4: scenarios 1, 2, 3.1–3.3, their metrics.

A scenario is data (:class:`Scenario`: one or more :class:`RunSpec` of exogenous signals)
run through the composite closed loop (:func:`tandemarm.sim.composite_loop.composite_loop`)
with the basic controller (BC: H∞ inner loop + PD) and/or the adaptive one (AC: + L1 loop).
All runs of a call are batched (``vmap``) and padded to a common length, so one compilation
serves every scenario (``tandemarm reproduce``).

Scenario definitions (the paper gives the kind of test, not the amplitudes or the timing;
every choice below is ours and stated):

``"1"`` — steps, arm held at (0°, 90°, 0°)
    Four runs, one step each at t = 1 s: x +1 m, y +1 m, z −1 m (climb; z is down), ψ +30°;
    15 s each.
``"2"`` — random joint motions, platform holding the origin
    60 s. Each joint follows ``q_i(t) = q0_i + w(t) (c_i + h_i tanh(s_i(t)) − q0_i)``: the
    seeded band-limited signal ``s_i`` is unit-variance white noise through a third-order
    low-pass ``(1/(τ s + 1))³`` with corner ``f_c`` = :data:`JOINT_CORNER_HZ` (0.2 Hz; one-sided
    PSD ∝ 1/(1 + (f/f_c)²)³, scaled to unit variance), ``c_i ± h_i`` is the joint range of
    Table 2 less a 5° margin, ``tanh`` keeps it inside, and ``w`` is a smooth 0→1 ramp over
    the first 3 s from the initial posture. q̇ and q̈ are exact derivatives of the sampled
    filter (computed in closed form along the recursion). With seed 0 the joint rates reach
    2.9 rad/s (the servo's no-load speed is 4.8 rad/s; at 0.3 Hz they reached 4.6).
``"3.1"``, ``"3.2"``, ``"3.3"`` — end-effector trajectory in the Y–Z plane
    25 s. From the initial posture (gripper 0.39 m below the CG) through :data:`EE_POINTS`
    (Σb, m) and back, with 3 s at each point: joint-space quintic moves of 1.5 s between the
    closed-form inverse-kinematics solutions of the points (:func:`ee_path`). The reference
    of the gripper in the earth frame is the vehicle's ideal hover pose plus the forward
    kinematics of that joint reference. 3.1 nominal; 3.2 a
    100 g object grasped at t = 1 s at the initial posture (the arm controller is told its
    mass at the grasp; the platform controllers are not); 3.3 Dryden gusts
    (:mod:`tandemarm.env.wind`, ``light`` by default, at 2 m altitude, convection speed
    V_REF), seeded.
``"4"`` — a push at the gripper (ours, not the paper's)
    14 s. The gripper moves (1.5 s quintic in joint space from t = 0.5 s) to the first point
    of scenario 3, (y, z) = (0.10, 0.32) m in Σb, and is held there while a 2 N force acts on
    it from t = 4 s to 9 s (a contact with a surface): three runs,
    pushed up (a surface below, −z), back (a surface ahead, −x) and sideways towards the
    vehicle (a surface on the arm's side, −y). The plant takes the force on the gripper
    (:class:`tandemarm.model.plant.Env`, ``f_ee``); no controller is told of it.

Every scenario is the same data for every controller (:mod:`tandemarm.sim.controllers`):
the joint reference ``q_ref`` (flown by the paper's controllers) and, for the gripper tasks
3.x and 4, the gripper target in the earth frame with its velocity and acceleration
(``ee_ref``, the ideal hover pose plus the forward kinematics of ``q_ref``; ``ee_mode`` = 1),
which tandemarm's whole-body controller tracks.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from tandemarm.control.arm import inverse_kinematics
from tandemarm.control.composite import placeholder_design, retune_for_l1
from tandemarm.control.wbc import placeholder_wbc
from tandemarm.model.multibody import end_effector, gripper_jacobian
from tandemarm.params import Params, load_params
from tandemarm.sim import metrics as met
from tandemarm.sim.closed_loop import imu_noise, sensor_noise
from tandemarm.sim.composite_loop import SAT_AWARE
from tandemarm.sim.controllers import controller, designs_for
from tandemarm.sim.controllers import names as registered

__all__ = [
    "CONTROLLERS",
    "EE_POINTS",
    "JOINT_CORNER_HZ",
    "PAPER_SCENARIOS",
    "PUSHES",
    "SCENARIOS",
    "RunSpec",
    "Scenario",
    "ScenarioResult",
    "build_scenario",
    "compile_scenarios",
    "ee_path",
    "gripper_path",
    "random_joint_motion",
    "run_scenarios",
    "scenario_signals",
    "smoothstep",
]

SCENARIOS = ("1", "2", "3.1", "3.2", "3.3", "4")
#: The paper's scenarios (section 4).
PAPER_SCENARIOS = ("1", "2", "3.1", "3.2", "3.3")
#: The controllers flown when none are named: the paper's two.
CONTROLLERS = ("bc", "ac")
JOINT_CORNER_HZ = 0.2  # Hz, corner of the random joint motion (scenario 2; module docstring)
JOINT_MARGIN_DEG = 5.0  # deg, kept from each joint limit (scenario 2)
EE_POINTS = ((0.0, 0.10, 0.32), (0.0, 0.20, 0.28), (0.0, 0.20, 0.18), (0.0, 0.10, 0.20))  # m, Σb
EE_MOVE_S = 1.5  # s, each straight move of scenario 3
EE_DWELL_S = 3.0  # s, at each point ("each point staying for 3 seconds", sec. 4)
GRASP_T = 1.0  # s, scenario 3.2: the object is grasped at the initial posture
GRASP_MASS = 0.1  # kg, "a 100 g object" (sec. 4)
STEP_T = 1.0  # s, scenario 1 step time
STEPS = (("x", 0, 1.0), ("y", 1, 1.0), ("z", 2, -1.0), ("psi", 3, math.radians(30.0)))
DURATION = {"1": 15.0, "2": 60.0, "3.1": 25.0, "3.2": 25.0, "3.3": 25.0, "4": 14.0}
PUSH_FORCE = 2.0  # N, scenario 4
PUSH_MOVE_T = 0.5  # s, scenario 4: the gripper moves to its point (1.5 s) from here
PUSH_ON, PUSH_OFF = 4.0, 9.0  # s, scenario 4: the push is held for 5 s
#: Scenario 4's runs: label and the direction of the force on the gripper (earth frame).
PUSHES = (("push up", (0.0, 0.0, -1.0)), ("push back", (-1.0, 0.0, 0.0)),
          ("push side", (0.0, -1.0, 0.0)))
GUST_ALTITUDE = 2.0  # m, hover height for the Dryden scales (scenario 3.3)


@dataclass(frozen=True)
class RunSpec:
    """One run: exogenous signals per sample (without the sensor noise, drawn per seed)."""

    label: str
    p_ref: np.ndarray  # (N, 4) x, y, z [m], ψ [rad]
    q_ref: np.ndarray  # (N, 9) q, q̇, q̈
    payload: np.ndarray  # (N,) kg in the gripper
    payload_est: np.ndarray  # (N,) kg the arm controller assumes
    wind: np.ndarray  # (N, 3) m/s, earth frame
    ee_ref: np.ndarray | None = None  # (N, 3) gripper path in Σb [m] (the earth-frame
    #: target is the ideal hover pose plus this)
    f_ee: np.ndarray | None = None  # (N, 3) N, external force on the gripper, earth frame
    base_ref: np.ndarray | None = None  # (N, 9) the vehicle's reference position [m] and its
    #: two derivatives, NED, that the gripper target moves with (a user mission,
    #: tandemarm.sim.missions; None: the hover point)

    def gripper_target(self, origin) -> np.ndarray | None:
        """The gripper's target position in the earth frame (N, 3) [m] for a hover point
        ``origin`` (3,) [m]: the path in Σb plus the vehicle's reference; None if the run
        has no gripper task."""
        if self.ee_ref is None:
            return None
        out = self.ee_ref + np.asarray(origin, float)[None, 0:3]
        return out if self.base_ref is None else out + self.base_ref[:, 0:3]


@dataclass(frozen=True)
class Scenario:
    """A named scenario: its runs and duration."""

    name: str
    title: str
    duration: float
    runs: tuple[RunSpec, ...]
    info: dict[str, Any] = field(default_factory=dict)


def _n(duration: float, ts: float) -> int:
    return round(duration / ts)


def _hold_arm(params: Params, n: int) -> np.ndarray:
    q = np.zeros((n, 9))
    q[:, :3] = np.asarray(params.arm.q0)
    return q


def smoothstep(t: np.ndarray, t0: float, T: float) -> tuple[np.ndarray, ...]:
    """Quintic 0→1 over [t0, t0 + T]: value, first and second time derivatives."""
    s = np.clip((t - t0) / T, 0.0, 1.0)
    v = s**3 * (10 - 15 * s + 6 * s * s)
    d = 30 * s**2 * (1 - s) ** 2 / T
    dd = 60 * s * (1 - s) * (1 - 2 * s) / T**2
    inside = (t > t0) & (t < t0 + T)
    return v, np.where(inside, d, 0.0), np.where(inside, dd, 0.0)


def random_joint_motion(params: Params, n: int, ts: float, seed: int,
                        corner_hz: float = JOINT_CORNER_HZ, ramp_s: float = 3.0) -> np.ndarray:
    """Band-limited random joint references (n, 9) [rad, rad/s, rad/s²] (module docstring).

    The filter ``(1/(τ s + 1))³`` (τ = 1/(2π f_c)) is discretized exactly for white noise
    (Φ = e^{AT}, Q_d = P − Φ P Φᵀ with the stationary covariance P, started from P), and the
    output is scaled so the stationary ``s_i`` has unit variance; the chain's states give
    ṡ and s̈ exactly (the noise drives only the first state). Seeded NumPy PCG64.
    """
    if not corner_hz > 0:
        raise ValueError(f"corner_hz = {corner_hz}: must be > 0")
    rng = np.random.default_rng(seed)
    tau = 1.0 / (2 * math.pi * corner_hz)
    # chain: x1' = (-x1 + η)/τ, x2' = (-x2 + x1)/τ, x3' = (-x3 + x2)/τ ; s = x3
    A = (np.diag([-1.0, -1.0, -1.0]) + np.diag([1.0, 1.0], -1)) / tau
    Bw = np.array([1.0 / tau, 0.0, 0.0])
    import scipy.linalg  # lazy (heavy): SciPy (~0.2 s), kept off the CLI's start

    Phi = scipy.linalg.expm(A * ts)
    P = scipy.linalg.solve_continuous_lyapunov(A, -np.outer(Bw, Bw))  # unit-intensity noise
    Qd = P - Phi @ P @ Phi.T
    Lq = np.linalg.cholesky(Qd + 1e-18 * np.eye(3))
    scale = 1.0 / math.sqrt(P[2, 2])
    lo = np.asarray(params.arm.q_min) + math.radians(JOINT_MARGIN_DEG)
    hi = np.asarray(params.arm.q_max) - math.radians(JOINT_MARGIN_DEG)
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    q0 = np.asarray(params.arm.q0)
    t = np.arange(n) * ts
    w, wd, wdd = smoothstep(t, 0.0, ramp_s)
    x = np.linalg.cholesky(P + 1e-18 * np.eye(3)) @ rng.standard_normal((3, 3))  # 3 joints
    eta = rng.standard_normal((n, 3, 3))  # the stream of n draws of (3, 3), in order
    drive = Lq @ eta
    # the chain's states per sample (state, joint): X[k+1] = Φ X[k] + drive[k]. Φ is lower
    # triangular (a cascade), so state i is a first-order recursion driven by the states
    # before it: one IIR filter per state on whole arrays (scipy.signal.lfilter), equal to
    # the product stepped sample by sample to rounding (tests/test_missions.py), 0.5 ms
    # where the Python loop took 8-10 ms per 60 s run (a campaign prepares one per run)
    import scipy.signal  # lazy, as scipy.linalg

    X = np.empty((n, 3, 3))
    X[0] = x
    for i in range(3):
        u = drive[:n - 1, i].copy()
        for j in range(i):
            u += Phi[i, j] * X[:n - 1, j]
        a = Phi[i, i]
        X[1:, i] = scipy.signal.lfilter([1.0], [1.0, -a], u, axis=0, zi=(a * x[i])[None, :])[0]
    s = X[:, 2] * scale
    # ṡ = (x2 − x3)/τ, exact (no noise in the x3 row), and s̈ (the noise enters x1 only): the
    # last rows of A and A², as three products each (the (3, 3) @ (n, 3, 3) stack is slower)
    A2 = A @ A
    sd = (A[2, 0] * X[:, 0] + A[2, 1] * X[:, 1] + A[2, 2] * X[:, 2]) * scale
    sdd = (A2[2, 0] * X[:, 0] + A2[2, 1] * X[:, 1] + A2[2, 2] * X[:, 2]) * scale
    th = np.tanh(s)
    g = c + h * th
    gd = h * (1 - th**2) * sd
    gdd = h * ((1 - th**2) * sdd - 2 * th * (1 - th**2) * sd**2)
    w, wd, wdd = w[:, None], wd[:, None], wdd[:, None]
    out = np.empty((n, 9))
    out[:, 0:3] = q0 + w * (g - q0)
    out[:, 3:6] = wd * (g - q0) + w * gd
    out[:, 6:9] = wdd * (g - q0) + 2 * wd * gd + w * gdd
    return out


def ee_path(params: Params, n: int, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Gripper path (n, 3) in Σb and the joint references (n, 9) of scenario 3.

    Joint-space quintic moves between the inverse-kinematics solutions of the waypoints (the
    initial posture is the stretched-arm singularity, where a straight Cartesian start would
    need an unbounded elbow acceleration); the gripper reference is the forward kinematics of
    the joint reference, so the two are consistent. Derivatives are exact.
    """
    q0 = np.asarray(params.arm.q0, dtype=float)
    qs = [q0]
    for p in EE_POINTS:
        qs.append(inverse_kinematics(params.arm, np.asarray(p, float), qs[-1]))
    qs.append(q0)
    t = np.arange(n) * ts
    q = np.zeros((n, 9))
    q[:, :3] = q0
    t0 = STEP_T
    for a, b in itertools.pairwise(qs):
        v, d, dd = smoothstep(t, t0, EE_MOVE_S)
        seg = t >= t0
        q[seg, 0:3] = a + v[seg, None] * (b - a)
        q[seg, 3:6] = d[seg, None] * (b - a)
        q[seg, 6:9] = dd[seg, None] * (b - a)
        t0 += EE_MOVE_S + EE_DWELL_S
    return np.asarray(gripper_path(params.arm, q[:, :3])), q


def build_scenario(name: str, params: Params, *, ts: float = 0.01, seed: int = 0,
                   gust: str = "light") -> Scenario:
    """The exogenous signals of scenario ``name`` (module docstring); wind and random
    motions seeded by ``seed``."""
    # lazy (heavy): SciPy's signal and stats, kept off the CLI's start
    from tandemarm.env.wind import V_REF, dryden_series, wind_ned

    if name not in SCENARIOS:
        raise ValueError(f"scenario {name!r}: allowed {SCENARIOS}")
    dur = DURATION[name]
    n = _n(dur, ts)
    zeros = np.zeros(n)
    calm = np.zeros((n, 3))
    if name == "1":
        runs = []
        t = np.arange(n) * ts
        for label, i, amp in STEPS:
            pref = np.zeros((n, 4))
            pref[t >= STEP_T, i] = amp
            runs.append(RunSpec(f"{label} step", pref, _hold_arm(params, n), zeros, zeros,
                                calm))
        return Scenario(name, "steps in x, y, z and psi, arm at (0, 90, 0) deg", dur,
                        tuple(runs), {"steps": [(a, amp) for a, _, amp in STEPS],
                                      "step_time_s": STEP_T})
    if name == "2":
        q = random_joint_motion(params, n, ts, seed)
        return Scenario(name, "random joint motions, platform holding position", dur,
                        (RunSpec("random joints", np.zeros((n, 4)), q, zeros, zeros, calm),),
                        {"corner_hz": JOINT_CORNER_HZ, "seed": seed,
                         "joint_margin_deg": JOINT_MARGIN_DEG})
    if name == "4":
        q0 = np.asarray(params.arm.q0, dtype=float)
        qh = inverse_kinematics(params.arm, np.asarray(EE_POINTS[0], float), q0)
        t = np.arange(n) * ts
        v, vd, vdd = smoothstep(t, PUSH_MOVE_T, EE_MOVE_S)  # from the rest posture
        q = np.concatenate([q0 + v[:, None] * (qh - q0), vd[:, None] * (qh - q0),
                            vdd[:, None] * (qh - q0)], axis=1)
        path = np.asarray(gripper_path(params.arm, q[:, :3]))
        on = ((t >= PUSH_ON) & (t < PUSH_OFF)).astype(float)
        runs = tuple(RunSpec(label, np.zeros((n, 4)), q, zeros, zeros, calm,
                             ee_ref=np.array(path),
                             f_ee=on[:, None] * PUSH_FORCE * np.asarray(d, float)[None, :])
                     for label, d in PUSHES)
        return Scenario(name, "gripper pushed by a 2 N contact force for 5 s", dur, runs,
                        {"force_N": PUSH_FORCE, "push_on_s": PUSH_ON, "push_off_s": PUSH_OFF,
                         "gripper_b_m": list(EE_POINTS[0]),
                         "directions": {lb: list(d) for lb, d in PUSHES}})
    path, q = ee_path(params, n, ts)
    payload = zeros.copy()
    wind = calm
    info: dict[str, Any] = {"points_b_m": [list(p) for p in EE_POINTS], "move_s": EE_MOVE_S,
                            "dwell_s": EE_DWELL_S}
    if name == "3.2":
        payload = np.where(np.arange(n) * ts >= GRASP_T, GRASP_MASS, 0.0)
        info.update(grasp_mass_kg=GRASP_MASS, grasp_time_s=GRASP_T)
    if name == "3.3":
        g = dryden_series(n, ts, seed, gust, GUST_ALTITUDE, V_REF)
        wind = np.asarray(wind_ned(np.zeros(3), g))
        info.update(gust=gust, gust_altitude_m=GUST_ALTITUDE, convection_speed_ms=V_REF,
                    seed=seed, gust_rms_ms=np.sqrt(np.mean(g**2, axis=0)).tolist())
    # gripper reference in the earth frame: the ideal hover pose (origin, trim attitude ≈ 0)
    titles = {"3.1": "end-effector trajectory, nominal",
              "3.2": "end-effector trajectory, 100 g object grasped",
              "3.3": f"end-effector trajectory, Dryden gusts ({gust})"}
    return Scenario(name, titles[name], dur,
                    (RunSpec("end effector", np.zeros((n, 4)), q, payload, payload, wind,
                             ee_ref=path),), info)


# ------------------------------------------------------------------------------- running


@dataclass
class ScenarioResult:
    """Trajectories and metrics of one scenario, per run and controller.

    ``traj[(run_label, controller)]`` is a dict of NumPy arrays: ``t`` (N,), ``x`` (N+1, 18),
    the signals of the loop (N, …) and derived ones (``ee``, ``ee_ref`` (N, 3) earth frame,
    ``f_arm``, ``f_lumped`` (N, 8) for AC). ``metrics`` is JSON-ready.
    """

    scenario: Scenario
    controllers: tuple[str, ...]
    gains: str
    traj: dict[tuple[str, str], dict[str, np.ndarray]]
    metrics: dict[str, Any]


@dataclass
class _Batch:
    """The inputs of one batched run: the runs of one loop structure (controller group)."""

    jobs: list[tuple[str, str, str, int]]  # (scenario, run label, controller, samples)
    loop: Any
    bp: Any
    x0: np.ndarray
    exo: dict[str, np.ndarray]
    n_max: int


def _check_args(names, controllers, seed) -> tuple[list[str], tuple[str, ...]]:
    names = list(dict.fromkeys(names))
    bad = [n for n in names if n not in SCENARIOS]
    if bad or not names:
        raise ValueError(f"scenario(s) {bad or names}: allowed {SCENARIOS}")
    controllers = tuple(dict.fromkeys(controllers))
    if not controllers or any(c not in registered() for c in controllers):
        raise ValueError(f"controllers {controllers}: allowed {registered()}")
    if not (isinstance(seed, int) and seed >= 0):
        raise ValueError(f"seed = {seed!r}: must be a non-negative integer")
    return names, controllers


@jax.jit
def gripper_path(arm, q: Array) -> Array:
    """Forward kinematics of a joint path: the gripper position (N, 3) [m] in Σb for the
    joint angles ``q`` (N, 3) [rad] (one compiled program per path length; evaluated op by
    op, a 6,000-sample path took ≈ 0.3 s)."""
    return jax.vmap(end_effector, in_axes=(None, 0))(arm, q)


def _gripper_target_row(arm, row: Array) -> Array:
    fk = functools.partial(end_effector, arm)
    qq, qd, qdd = row[0:3], row[3:6], row[6:9]
    pos, vel = jax.jvp(fk, (qq,), (qd,))
    _, jdqd = jax.jvp(lambda z: jax.jvp(fk, (z,), (qd,))[1], (qq,), (qd,))
    return jnp.concatenate([pos, vel, gripper_jacobian(arm, qq) @ qdd + jdqd])


_gripper_target_rows = jax.jit(jax.vmap(_gripper_target_row, in_axes=(None, 0)))


def _gripper_targets(params: Params, q: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Gripper target (N, 9) [p, ṗ, p̈] in the earth frame for the joint path ``q`` (N, 9)
    flown from the ideal hover pose at ``origin`` (level, heading 0): the forward kinematics
    and its exact time derivatives (J q̇, J q̈ + J̇ q̇); compiled (op by op, ≈ 1 s per
    run)."""
    out = np.array(_gripper_target_rows(params.arm, np.asarray(q, float)))
    out[:, 0:3] += np.asarray(origin, float)[None, :]
    return out


def scenario_signals(name: str, r_i: int, run: RunSpec, params: Params, origin, n_max: int,
                     seed: int, noise: bool, noise_params: Params | None = None
                     ) -> dict[str, np.ndarray]:
    """Every exogenous signal of run ``r_i`` of scenario ``name``
    (:data:`~tandemarm.sim.closed_loop.SCENARIO_EXOGENOUS`), padded to ``n_max`` samples (the
    last reference held at rest). The gripper target is the forward kinematics of ``params``'
    arm from ``origin`` [m]; the sensor noise (if ``noise``) is drawn for seed ``seed`` with the
    sigmas of ``noise_params`` (default ``params``: a vehicle whose sensors differ from the
    nominal one's, in a campaign)."""
    n = run.p_ref.shape[0]
    pad = n_max - n
    base = {"p_ref": run.p_ref, "q_ref": run.q_ref, "payload": run.payload,
            "payload_est": run.payload_est, "wind": run.wind,
            "f_ee": np.zeros((n, 3)) if run.f_ee is None else run.f_ee}
    if run.ee_ref is not None:
        base["ee_ref"] = _gripper_targets(params, run.q_ref, origin)
        if run.base_ref is not None:  # the vehicle's reference moves the target with it
            base["ee_ref"] = base["ee_ref"] + run.base_ref
        base["ee_mode"] = np.ones(n)
    else:
        base["ee_ref"] = np.zeros((n, 9))
        base["ee_mode"] = np.zeros(n)
    base = {k: np.concatenate([v, np.repeat(v[-1:], pad, axis=0)]) if pad else v
            for k, v in base.items()}
    if pad:
        base["q_ref"][n:, 3:] = 0.0  # hold the last joint reference at rest
        base["ee_ref"][n:, 3:] = 0.0
    # one noise stream per (seed, scenario, run): distinct for every run of a call, the same
    # for every controller
    # (a user mission, not in SCENARIOS, takes the index after them)
    k = SCENARIOS.index(name) if name in SCENARIOS else len(SCENARIOS)
    stream = (seed * len(SCENARIOS) + k) * 10 + r_i
    pn = params if noise_params is None else noise_params
    base["noise"] = sensor_noise(pn, n_max, stream) if noise else np.zeros((n_max, 18))
    base["imu_noise"] = imu_noise(pn, n_max, stream) if noise else np.zeros((n_max, 3))
    return base


def _batches(names, params, designs: dict[str, Any], controllers, seed, noise, delay, gust,
             n_sub, say, sat_aware=None, ts: float | None = None, x0=None
             ) -> tuple[dict[str, Scenario], list[_Batch], int]:
    """The scenarios' signals and one batch per loop structure (controller group)."""
    ts = float(next(iter(designs.values())).ts if ts is None else ts)
    delay_n = round(float(params.sensor.delay) / ts) if delay else 0
    say(f"building scenario signals {', '.join(names)} (seed {seed})")
    scen = {n: build_scenario(n, params, ts=ts, seed=seed, gust=gust) for n in names}
    n_max = max(_n(s.duration, ts) for s in scen.values())
    groups: dict[str, list[str]] = {}
    for c in controllers:
        groups.setdefault(controller(c).group, []).append(c)
    signals = {}
    for name, sc in scen.items():
        for r_i, run in enumerate(sc.runs):
            origin = np.asarray(designs[controllers[0]].x_trim)[0:3]
            signals[(name, r_i)] = scenario_signals(name, r_i, run, params, origin, n_max, seed,
                                                    noise)
    out = []
    for cs in groups.values():
        ctrl = {c: controller(c) for c in cs}
        loop = ctrl[cs[0]].loop(ts, delay_n, n_sub)
        bp_c = {}
        for c in cs:
            bp = ctrl[c].block_params(designs[c])
            if sat_aware is not None and "l1" in bp:
                bp["l1"] = {**bp["l1"], "sat_aware": np.asarray(1.0 if sat_aware else 0.0)}
            bp_c[c] = bp
        jobs, bps, x0s, exos = [], [], [], []
        for name, sc in scen.items():
            for r_i, run in enumerate(sc.runs):
                for c in cs:
                    jobs.append((name, run.label, c, run.p_ref.shape[0]))
                    bps.append(bp_c[c])
                    x0s.append(np.asarray(designs[c].x_trim if x0 is None else x0))
                    exos.append(signals[(name, r_i)])
        bp = jax.tree.map(lambda *a: np.stack(a), *bps)
        exo = {k: np.stack([e[k] for e in exos]) for k in exos[0]}
        out.append(_Batch(jobs, loop, bp, np.stack(x0s), exo, n_max))
    return scen, out, delay_n


def _placeholders(params: Params, controllers, like) -> dict[str, Any]:
    """A design of the right structure for each controller (compiling ahead of the design)."""
    out = {}
    for c in controllers:
        if like is not None and c in like:
            out[c] = like[c]
        elif controller(c).group == "wbc":
            out[c] = placeholder_wbc(params)
        else:
            out[c] = placeholder_design(params)
    return out


def compile_scenarios(names: Sequence[str], params: Params | None = None, *,
                      controllers: Sequence[str] = CONTROLLERS, seed: int = 0,
                      noise: bool = False, delay: bool = False, gust: str = "light",
                      like: dict[str, Any] | None = None, n_sub: int | None = None,
                      progress: Callable[[str], None] | None = None) -> float:
    """Compile what :func:`run_scenarios` with the same arguments runs, before its designs
    exist: the batched closed loop of every controller group and the per-sample kernel of
    the metrics.

    A compiled program depends on the shapes of its inputs, not on their values, so designs of
    the same structure (``like``, by controller name; default
    :func:`~tandemarm.control.composite.placeholder_design` and
    :func:`~tandemarm.control.wbc.placeholder_wbc`) stand in for the real ones; nothing is
    simulated. A later :func:`run_scenarios` in this process then starts simulating at once
    (``tandemarm reproduce`` compiles while the controllers are designed in another process).

    Returns
    -------
    float
        Seconds spent.
    """
    t0 = time.perf_counter()
    say = progress or (lambda s: None)
    params = load_params() if params is None else params
    names, controllers = _check_args(names, controllers, seed)
    designs = _placeholders(params, controllers, like)
    _, batches, _ = _batches(names, params, designs, controllers, seed, noise, delay, gust,
                             n_sub, say)
    for b in batches:
        say(f"compiling the loop for {len(b.jobs)} runs x {b.n_max * b.loop.ts:g} s ahead of "
            "the design")
        with _beside(met.warm_per_sample_batch, params):
            b.loop.compile(params, b.bp, b.x0, b.exo, batched=True)
    return time.perf_counter() - t0


@contextlib.contextmanager
def _beside(fn: Callable, *args) -> Iterator[None]:
    """Run ``fn(*args)`` in a thread while the block runs (XLA compiles without holding the
    interpreter, so two compilations proceed at once on two cores); joined when the block
    ends, whether it returns or raises (no compilation is left running in a thread of an
    exiting process), and ``fn``'s exception raised then."""
    err: list[BaseException] = []

    def target() -> None:
        try:
            fn(*args)
        except BaseException as e:  # handed to the caller's thread
            err.append(e)

    th = threading.Thread(target=target, name=f"tandemarm-{fn.__name__}", daemon=True)
    th.start()
    try:
        yield
    finally:
        th.join()
    if err:
        raise err[0]


def run_scenarios(names: Sequence[str], params: Params | None = None, *,
                  controllers: Sequence[str] = CONTROLLERS, gains: str = "ours", seed: int = 0,
                  noise: bool = False, delay: bool = False, gust: str = "light",
                  design=None, designs: dict[str, Any] | None = None,
                  n_sub: int | None = None, sat_aware: bool | None = None,
                  x0=None, progress: Callable[[str], None] | None = None
                  ) -> dict[str, ScenarioResult]:
    """Run scenarios with the given controllers, one batch per loop structure (module
    docstring).

    Parameters
    ----------
    names : sequence of str
        Scenario names from :data:`SCENARIOS`.
    params : Params, optional
        Default ``load_params()``.
    controllers : sequence of str
        Registered controller names (:mod:`tandemarm.sim.controllers`), default BC and AC.
    gains : {"ours", "paper"}
        Reading of the paper's gains (:mod:`tandemarm.control.composite`).
    seed : int
        Seeds the random joint motion, the gusts and the sensor noise.
    noise, delay : bool
        Add sensor noise (``params.sensor``) / a latency of ``params.sensor.delay``.
    gust : {"light", "moderate", "severe"}
        Dryden severity of scenario 3.3.
    design : CompositeDesign, optional
        The paper's controllers' design (for ``bc`` and ``ac``), instead of
        :func:`~tandemarm.control.composite.design_composite`.
    designs : dict name → design, optional
        Any controller's design by name (overrides ``design``); the others are designed or
        loaded from the cache.
    n_sub : int, optional
        Plant RK4 steps per controller sample (default: the loop's).
    sat_aware : bool, optional
        Whether the AC's L1 predictor takes the actuators' clipping as a known input
        (default :data:`~tandemarm.sim.composite_loop.SAT_AWARE`); False is eqs 29–56 as
        printed.
    x0 : array (18,), optional
        Initial state of every run (default each design's hover trim): a vehicle whose
        parameters differ from the design's starts from its own trim.
    progress : callable(str), optional

    Returns
    -------
    dict name → ScenarioResult
    """
    say = progress or (lambda s: None)
    params = load_params() if params is None else params
    names, controllers = _check_args(names, controllers, seed)
    given = dict(designs or {})
    if design is not None:
        for c in ("bc", "ac"):
            given.setdefault(c, design)
        if "ac-rt" in controllers and "ac-rt" not in given:
            given["ac-rt"] = retune_for_l1(design, progress=say)
    designs = designs_for(controllers, params, gains, given, progress=say)
    scen, batches, delay_n = _batches(names, params, designs, controllers, seed, noise, delay,
                                      gust, n_sub, say, sat_aware, x0=x0)
    runs: dict[tuple[str, str, str], dict[str, np.ndarray]] = {}
    ts = float(designs[controllers[0]].ts)
    for b in batches:
        say(f"simulating {len(b.jobs)} runs x {b.n_max * ts:g} s in one batch (compiling the "
            "loop first, ~10-30 s, unless compile_scenarios did)")
        t0 = time.perf_counter()
        # the metrics' kernel compiles in a thread while the loop compiles
        with _beside(met.warm_per_sample_batch, params):
            res = b.loop.run(params, b.bp, b.x0, b.exo, batched=True, check=False)
        say(f"simulated in {time.perf_counter() - t0:.1f} s; post-processing: end effector, "
            "disturbances, metrics")
        ref_design = designs[b.jobs[0][2]]
        pre, at_trim = met.per_sample_batch(params, ref_design, res.x, res.signals)
        for j, (nm, label, c, n) in enumerate(b.jobs):
            tr = {"t": res.t[:n], "x": res.x[j, :n + 1], "ok": res.ok[j, :n]}
            # the gripper target enters as (p, ṗ, p̈); the records keep its position
            tr.update({k: v[j, :n] for k, v in res.signals.items()
                       if k not in ("noise", "imu_noise", "ee_ref", "ee_mode")})
            run = next(r for r in scen[nm].runs if r.label == label)
            if run.ee_ref is not None:
                tr["ee_ref"] = run.gripper_target(designs[c].x_trim)
            tr.update(met.derived(params, designs[c], tr,
                                  pre=(tuple(a[j] for a in pre), at_trim)))
            runs[(nm, label, c)] = tr
    out: dict[str, ScenarioResult] = {}
    for name, sc in scen.items():
        traj = {(label, c): runs[(name, label, c)] for label in (r.label for r in sc.runs)
                for c in controllers}
        metrics = met.scenario_metrics(params, sc, traj, controllers)
        metrics.update(gains=gains, seed=seed, noise=noise, delay_samples=delay_n, ts_s=ts,
                       plant_dt_s=ts / batches[0].loop.n_sub,
                       l1_sat_aware=bool(SAT_AWARE if sat_aware is None else sat_aware))
        out[name] = ScenarioResult(sc, controllers, gains, traj, metrics)
    return out
