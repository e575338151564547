"""tandemarm's whole-body controller (``wbc``): the gripper held in the earth frame.

The paper's composite controller treats the arm as an unknown disturbance of a linear hover
model and has no integral action; on the nonlinear plant it leaves the gripper 0.16–4 m off
(docs/simulation.md). This controller is built the way aerial manipulators are flown in the
field (docs/wbc.md has the derivations and the measured results):

1. **Estimation** (:mod:`tandemarm.control.estimator`): an IMU-aided error-state Kalman
   filter; the controller runs on estimates, never on the raw 1 cm position fixes.
2. **Reference model**: each axis' command (x, y, z, ψ) passes a critically damped
   third-order model (ω_r per axis), whose position, velocity and acceleration are the
   trajectory the loops track (no overshoot by construction, exact feedforward).
3. **Position and heading PID** in the earth frame, a_des = r̈ + K_d ė + K_p e + K_i ∫e, with
   conditional integration (anti-windup: no integration while the allocation falls short on
   the axis that serves it, or the tilt is at its limit).
4. **Whole-body inverse dynamics**: the wrench the vehicle needs for its desired
   acceleration *with the arm moving as commanded* is one RNEA pass of the multibody model
   (eqs 1–3) with ν̇ = [v̇_des, ω̇_des, q̈_cmd]: the arm's reaction (gravity, inertia,
   Coriolis) is cancelled through the allocation, not left to the feedback.
5. **Disturbance observer**: the wrench the measured accelerations need (RNEA with the
   IMU's v̇ and the gyro's ω̇) minus the wrench the model says the last command produced,
   low-passed (τ_dob). What it estimates — wind, the ducts' momentum drag, model errors — is
   subtracted from the requirement; its lateral force also gives the wind's effect on the
   vanes (the exit flow's angle) to the allocation.
6. **Thrust vector**: the required force minus the vanes' side force of the feedforward
   roll moment (the known part; the attitude feedback's share is left out, since feeding it
   back closes a loop of gain ≈ 1.8 through the non-minimum-phase vane force) gives the
   thrust direction, hence the desired roll and pitch (bounded by ``roll_max``,
   ``pitch_max``).
7. **Attitude**: the angle error → a rate command by a square-root controller that can
   always brake with the roll authority the vanes have left after the feedforward (with the
   desired angles' rate from the references' jerk as feedforward), the rate error → ω̇_des.
   The moments use the acceleration the vehicle will have: in the body's x and y a blend
   of the measured one and v̇_des (``lateral_accel_share_task`` = 0.5 in task mode, where
   the gusts are; ``lateral_accel_share`` = 0, v̇_des alone, in joint mode).
8. **Stall-aware allocation** (:mod:`tandemarm.control.allocation`): rotors by the exact
   hover thrust law, vanes inside the unstalled window of their polar.
9. **Gripper in the earth frame**: in task mode the arm's joint reference is the inverse
   kinematics of the gripper target seen from the estimated vehicle pose
   (p_b = R̂ᵀ (p_ee − p̂)), refined from the planned joint path by damped least squares, with
   the velocity and acceleration of the relative motion; the vehicle's drift and tilt are
   taken off the gripper by the arm. In joint mode (scenarios 1, 2) the joint reference is
   flown as given.
10. **Posture governor** (:mod:`tandemarm.control.governor`) on the joint reference.
11. **Arm**: computed-torque PID (the gains of :func:`tandemarm.control.arm.ct_gains`), the
    torques from the whole-body RNEA with the measured base acceleration.

Everything here uses the controller's own copy of the parameters (the design model,
``WbcParams.model``), never the simulated plant's, so robustness runs are honest.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, replace
from dataclasses import fields as dataclasses_fields
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from tandemarm import blas
from tandemarm.control import allocation as al
from tandemarm.control import composite
from tandemarm.control import estimator as est
from tandemarm.control import governor as gov
from tandemarm.control.arm import ct_gains
from tandemarm.files import dumps, jsonable
from tandemarm.model import multibody as mb
from tandemarm.model.actuators import joint_torque_limits
from tandemarm.model.ducted_fan import ducted_fan
from tandemarm.model.plant import Env, aero_wrench, mixer
from tandemarm.model.rotations import euler_rate_matrix, euler_to_rotation
from tandemarm.model.vanes import vane_force
from tandemarm.params import Params, from_dict, load_params, to_dict
from tandemarm.trim import hover_trim

__all__ = ["WbcDesign", "WbcGains", "WbcParams", "WbcState", "design_wbc", "gains_with",
           "pid_gains", "placeholder_wbc", "wbc_init", "wbc_params", "wbc_step"]

_VERSION = 1  # bump when the design procedure changes (invalidates the cache)


def pid_gains(omega: float, zeta: float, ratio: float) -> tuple[float, float, float]:
    """(K_p, K_d, K_i) of a PID on a double integrator with the closed-loop poles
    (s² + 2ζω s + ω²)(s + ω/ratio): K_d = 2ζω + ω_i, K_p = ω² + 2ζω ω_i, K_i = ω² ω_i."""
    wi = omega / ratio
    return omega * omega + 2 * zeta * omega * wi, 2 * zeta * omega + wi, omega * omega * wi


@dataclass(frozen=True)
class WbcGains:
    """Tuning of the whole-body controller (rad/s unless stated). Defaults: docs/wbc.md."""

    pos_omega: tuple[float, float, float] = (2.5, 2.0, 3.0)  # x, y, z closed-loop ω
    pos_zeta: float = 0.9
    pos_integral_ratio: float = 5.0  # ω_i = ω / ratio
    att_omega: tuple[float, float] = (10.0, 10.0)  # roll, pitch
    att_zeta: float = 0.8
    att_brake: float = 0.6  # the square-root rate limit plans braking with this share
    pitch_accel: float = 20.0  # rad/s², pitch authority the rate limit assumes
    yaw_omega: float = 4.0
    yaw_zeta: float = 0.9
    yaw_integral_ratio: float = 5.0
    ref_omega: tuple[float, float, float, float] = (3.4, 2.8, 4.6, 4.6)  # x, y, z, ψ
    tau_dob: float = 0.05  # s, disturbance observer's low-pass
    tau_tilt: float = 0.15  # s, second low-pass of the observer's estimate for the tilt
    tau_base_accel: float = 0.02  # s, low-pass of the measured base acceleration (arm torques)
    roll_max_deg: float = 15.0  # roll command bound (the vanes' authority, docs/wbc.md)
    pitch_max_deg: float = 25.0  # pitch command bound
    integral_max: float = 2.0  # m/s² (position) and rad/s² (heading): |K_i ∫e| bound
    arm_omega: float = 13.0  # joint mode (15: the shoulder's disk margin 44.6°; docs/wbc.md)
    arm_omega_task: float = 15.0  # task mode (20: scenario 4's push met, 3.3 worse; docs/wbc.md)
    arm_omega_contact: float = 20.0  # task mode under a contact the joint observer sees
    contact_torque: float = 0.3  # N m, the observer's torque at which it is fully raised:
    #   chosen (not tuned) as half of what 2 N (scenario 4's push) makes on a 0.3 m lever
    contact_yield_tau: float = 0.2  # s, low-pass of the roll shortfall that withdraws it
    arm_zeta: float = 1.0
    arm_integral_ratio: float = 5.0
    joint_dob: bool = True  # cancel the joints' disturbance torque (contacts)
    tau_joint_dob: float = 0.1  # s, its low-pass
    ik_damping: float = 0.03  # m, damped least squares near the stretched-arm singularity
    ik_reach: float = 0.6  # rad, largest correction of the planned joint path (norm)
    arm_speed_share: float = 0.7  # joint-rate reference ≤ this × the servos' no-load speed
    arm_accel_max: float = 40.0  # rad/s², joint-acceleration reference bound
    stall_margin_deg: float = 1.0  # vane window below the polar's lift peak
    governor_margin: float = 0.85  # static roll moment ≤ this × the vanes' moment at the window
    governor_catch_up: float = 2.0  # rad/s, the governed reference's return speed
    governor_online: bool = True  # the limit follows the window at the thrust flown
    governor_tau: float = 2.0  # s, low-pass of that thrust (the hover's, not a manoeuvre's)
    wind_aware: bool = True  # the vane window follows the observer's lateral airspeed
    arm_feedforward: bool = True  # the arm's motion in the whole-body RNEA (off: arm at rest)
    lateral_accel_share: float = 0.0  # joint mode: measured (1) or desired (0) lateral
    #   acceleration in the moments (0: joint mode's margins met, docs/wbc.md)
    lateral_accel_share_task: float = 0.5  # the same in task mode (0 loses the vehicle in
    #   light turbulence, 1 costs roll margin; docs/wbc.md)
    lateral_accel_filtered: bool = False  # joint mode: the measured share low-passed
    #   (tau_base_accel; no effect while lateral_accel_share = 0)
    lateral_accel_filtered_task: bool = False  # the same in task mode
    observer: bool = True  # the disturbance observer's estimate is used (off: zero)
    # heading into the wind (task mode): the heading that puts the least of the wind's and
    # the arm's static moment on the weak roll axis (docs/wbc.md, "Heading into the wind");
    # the arm's base joint keeps the gripper
    heading_into_wind: bool = False
    heading_gain: float = 2.0  # 1/s: heading rate = gain × sin(2 × axis error) (τ = 1/2k)
    heading_tau: float = 0.3  # s, low-pass of the doubled-angle vectors
    heading_force_ref: float = 14.6  # N, wind force scale: 4.16 N/(m/s) × the 3.5 m/s side
    #   wind the rest posture holds (tandemarm audit, steady wind)
    heading_gate_force: float = 4.0  # N, wind force below which the turn slows (∝ |F|²)
    heading_arm: bool = False  # the arm's static moment enters the heading's cost (docs/wbc.md)
    heading_rate_max: float = 1.5  # rad/s
    heading_max_deg: float = 80.0  # deg, largest heading offset (joint 1's ±90° less margin)


def gains_with(overrides: list[str] | tuple[str, ...], base: WbcGains | None = None
               ) -> WbcGains:
    """:class:`WbcGains` with ``KEY=VALUE`` overrides (the CLI's ``--wbc-gain``): booleans
    as true/false (1/0, yes/no), numbers as written, tuples comma-separated with the field's
    length. Raises ValueError naming the key and what it allows."""
    g = WbcGains() if base is None else base
    known = {f.name: getattr(g, f.name) for f in dataclasses_fields(g)}
    new: dict[str, Any] = {}
    for item in overrides:
        key, sep, text = (t.strip() for t in item.partition("="))
        if not sep or key not in known:
            raise ValueError(f"whole-body controller gain {item!r}: expected KEY=VALUE with KEY "
                             f"one of {', '.join(known)}")
        cur = known[key]
        try:
            if isinstance(cur, bool):
                low = text.lower()
                if low not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError
                val: Any = low in ("true", "1", "yes")
            elif isinstance(cur, tuple):
                val = tuple(float(v) for v in text.split(","))
                if len(val) != len(cur):
                    raise ValueError
            else:
                val = float(text)
                if not math.isfinite(val):
                    raise ValueError
        except ValueError:
            kind = ("true or false" if isinstance(cur, bool) else
                    f"{len(cur)} comma-separated numbers" if isinstance(cur, tuple)
                    else "a finite number")
            raise ValueError(f"whole-body controller gain {key}={text!r}: expected {kind} "
                             f"(default {cur})") from None
        new[key] = val
    return replace(g, **new)


@dataclass(frozen=True)
class WbcDesign:
    """What the loop needs, as plain data (JSON round trip; docs/wbc.md)."""

    ts: float  # s
    gains: dict[str, Any]  # WbcGains as a dict
    x_trim: np.ndarray  # (18,) hover trim of the design model
    ub_trim: np.ndarray  # (4,)
    wrench: dict[str, Any]  # WrenchModel fields
    estimator: dict[str, float]  # EstimatorParams fields
    ref_phi: np.ndarray  # (4, 3, 3) reference models, exact discretisation
    ref_gamma: np.ndarray  # (4, 3)
    lateral_drag: float  # N/(m/s), the ducts' lateral force per lateral airspeed, vanes
    #: excluded (central difference over ±0.3 m/s)
    governor_limit: float  # N m
    model: dict[str, Any]  # the design's parameter set (tandemarm.params.to_dict)
    info: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        """Serialise (arrays as nested lists; :mod:`tandemarm.files`' conventions)."""
        return dumps(asdict(self), indent=1)

    @classmethod
    def from_json(cls, text: str) -> WbcDesign:
        """Inverse of :meth:`to_json`."""
        d = json.loads(text)
        for k in ("x_trim", "ub_trim", "ref_phi", "ref_gamma"):
            d[k] = np.asarray(d[k], dtype=float)
        return cls(**d)

    def params(self) -> Params:
        """The design's parameter set."""
        return from_dict(self.model)


def _reference_models(omegas, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of ω³/(s + ω)³ per axis: (Φ (n, 3, 3), Γ (n, 3))."""
    import scipy.linalg  # lazy (heavy): SciPy (~0.2 s), kept off the CLI's start

    phis, gams = [], []
    for w in omegas:
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-w ** 3, -3 * w * w, -3 * w]])
        B = np.array([0.0, 0.0, w ** 3])
        M = np.zeros((4, 4))
        M[:3, :3], M[:3, 3] = A * ts, B * ts
        E = scipy.linalg.expm(M)
        phis.append(E[:3, :3])
        gams.append(E[:3, 3])
    return np.array(phis), np.array(gams)


def design_cache_dir() -> Path:
    """Cached designs (the composite designs' folder)."""
    return composite.design_cache_dir()


def design_wbc(params: Params | None = None, *, gains: WbcGains | None = None,
               ts: float | None = None, trim=None, cache: bool = True,
               progress=None) -> WbcDesign:
    """Design the whole-body controller for ``params`` (module docstring; docs/wbc.md).

    Design-time numbers from the plant at the hover trim of the rest posture: the wrench
    model (:func:`tandemarm.control.allocation.wrench_model`), the lateral drag derivative
    by central differences over ±0.3 m/s (the one-sided Jacobian understates it by 1.42×,
    docs/paper-audit.md finding 18), the governor's limit, the estimator's noise model and
    the exact discretisation of the reference models. Cached on disk like
    :func:`tandemarm.control.composite.design_composite`.
    """
    params = load_params() if params is None else params
    gains = WbcGains() if gains is None else gains
    ts = float(params.sensor.sample_time if ts is None else ts)
    if not 0 < ts <= 0.1:
        raise ValueError(f"ts = {ts} s: allowed (0, 0.1]")
    say = progress or (lambda s: None)
    key = hashlib.sha256(json.dumps(jsonable({"p": to_dict(params), "g": asdict(gains),
                                              "ts": ts, "v": _VERSION,
                                              "blas": blas.kernel()}),
                                    sort_keys=True, default=str).encode()).hexdigest()[:20]
    path = design_cache_dir() / f"wbc-{key}.json"
    if cache and path.exists():
        try:
            return WbcDesign.from_json(path.read_text())
        except (ValueError, KeyError, TypeError):
            pass
    say("whole-body controller: hover trim, wrench model, lateral drag, governor limit")
    tr = hover_trim(params) if trim is None else trim
    wm = al.wrench_model(params, tr, stall_margin_deg=gains.stall_margin_deg)
    x = jnp.asarray(tr.x)
    om, de = mixer(params, jnp.asarray(tr.ub))

    def Fy(vy):
        xx = x.at[7].set(vy)
        return aero_wrench(params, xx, om, de, Env(jnp.zeros(3), jnp.asarray(0.0))).wrench[1]

    def Fy_vanes(vy):  # the vanes' share at zero deflection (the exit flow they straighten)
        st = ducted_fan(params, om[0], om[1], jnp.array([0.0, vy, 0.0]))
        return 2.0 * vane_force(params, jnp.asarray(0.0), -st.kappa * vy, st.We)[1]

    h = 0.3
    lat_total = float((Fy(h) - Fy(-h)) / (2 * h))
    lat = lat_total - float((Fy_vanes(h) - Fy_vanes(-h)) / (2 * h))
    # governor: the vanes' roll moment at the window's edge (hover, no wind), × the margin
    m_edge = al.window_edge_moment(params, wm)
    limit = float(gains.governor_margin * m_edge)
    phi, gam = _reference_models(gains.ref_omega, ts)
    ep = est.estimator_params(params, ts)
    des = WbcDesign(
        ts=ts, gains=asdict(gains), x_trim=np.asarray(tr.x, float),
        ub_trim=np.asarray(tr.ub, float),
        wrench={k: np.asarray(v).tolist() for k, v in asdict(wm).items()},
        estimator={k: float(v) for k, v in asdict(ep).items()}, ref_phi=phi, ref_gamma=gam,
        lateral_drag=lat, governor_limit=limit, model=to_dict(params),
        info={"vane_moment_at_window_Nm": float(m_edge),
              "vane_window_deg": math.degrees(float(wm.alpha_lim)),
              "stall_angle_deg": math.degrees(al.stall_angle(params)),
              "lateral_force_per_airspeed": lat_total,
              "lateral_force_per_airspeed_one_sided": float(jax.jacfwd(Fy)(0.0)),
              "estimator_steady": {k: np.asarray(v).tolist()
                                   for k, v in est.steady_gains(ep).items()}})
    if cache:
        composite.store_design(path, des.to_json())
    return des


def placeholder_wbc(params: Params | None = None, *, gains: WbcGains | None = None,
                    ts: float | None = None) -> WbcDesign:
    """A design with the structure of :func:`design_wbc`'s (same shapes, same parameter-set
    structure), built in milliseconds without a trim. Its values fly nothing; it compiles the
    loop ahead of the real design (:func:`tandemarm.sim.scenarios.compile_scenarios`)."""
    params = load_params() if params is None else params
    gains = WbcGains() if gains is None else gains
    ts = float(params.sensor.sample_time if ts is None else ts)
    phi, gam = _reference_models(gains.ref_omega, ts)
    names = [f.name for f in dataclasses_fields(al.WrenchModel)]
    wrench = {k: ([0.9, 0.0, 0.0, 0.0] if k == "ub0" else 1.0) for k in names}
    return WbcDesign(ts=ts, gains=asdict(gains), x_trim=np.zeros(18), ub_trim=np.zeros(4),
                     wrench=wrench,
                     estimator={k: float(v) for k, v in
                                asdict(est.estimator_params(params, ts)).items()},
                     ref_phi=phi, ref_gamma=gam, lateral_drag=-1.0, governor_limit=1.0,
                     model=to_dict(params), info={"placeholder": True})


# ---------------------------------------------------------------------------- in the loop


class WbcParams(NamedTuple):
    """Traced parameters of the controller (built by :func:`wbc_params`)."""

    model: Params  # the design model
    wm: al.WrenchModel
    ep: est.EstimatorParams
    ref_phi: Array
    ref_gamma: Array
    ref_omega: Array  # (4,) [rad/s]
    kp: Array  # (4,) x, y, z, ψ
    kd: Array
    ki: Array
    att_k_angle: Array  # (2,) roll, pitch: rate per angle error [1/s]
    att_k_rate: Array  # (2,) angular acceleration per rate error [1/s]
    att_brake: Array  # -, fraction of the authority the rate command may plan to brake with
    pitch_accel: Array  # rad/s², pitch braking authority assumed (the rotors have plenty)
    arm_kp: Array  # (3,)
    arm_kd: Array
    arm_ki: Array
    arm_kp_task: Array  # (3,) the same in task mode
    arm_kd_task: Array
    arm_ki_task: Array
    arm_kp_contact: Array  # (3,) task mode under a contact
    arm_kd_contact: Array
    arm_ki_contact: Array
    contact_torque: Array  # N m
    a_yield: Array
    a_dob: Array  # filter coefficients Ts/(τ + Ts)
    a_tilt: Array
    a_acc: Array
    a_jdob: Array
    joint_dob: Array  # 1: the joint disturbance observer is on
    roll_max: Array
    pitch_max: Array
    integral_max: Array
    ik_damping: Array
    ik_reach: Array
    qd_max: Array
    qdd_max: Array
    lateral_drag: Array
    gov_limit: Array  # N m, the limit at the design's hover (the start, and offline)
    gov_catch: Array
    gov_margin: Array  # -, the limit's share of the window's edge
    gov_online: Array  # 1: the limit follows the window at the thrust flown
    a_gov: Array
    wind_aware: Array
    arm_ff: Array  # 1: the arm's motion enters the vehicle's inverse dynamics
    lat_share: Array  # weight of the measured lateral acceleration in the moments, joint mode
    lat_share_task: Array  # the same in task mode
    lat_filt: Array  # 1: that measured acceleration low-passed (τ_base_accel), joint mode
    lat_filt_task: Array  # the same in task mode
    dob_on: Array  # 1: the disturbance observer's estimate is used
    hw_on: Array  # 1: heading into the wind (task mode only)
    hw_gain: Array  # 1/s
    a_hw: Array  # filter coefficient of the force axis
    hw_f2: Array  # N², the gate force squared
    hw_fref: Array  # N
    hw_arm: Array  # 1: the arm's static moment in the cost
    hw_rate: Array  # rad/s
    hw_max: Array  # rad
    q0: Array
    ts: float


def wbc_params(design: WbcDesign) -> WbcParams:
    """The traced parameters of :func:`wbc_step` from a design."""
    g = WbcGains(**{k: tuple(v) if isinstance(v, list) else v
                    for k, v in design.gains.items()})
    model = design.params()
    f = np.asarray  # NumPy leaves: JAX's asarray compiles a program per shape, eagerly
    pos = [pid_gains(w, g.pos_zeta, g.pos_integral_ratio) for w in g.pos_omega]
    yaw = pid_gains(g.yaw_omega, g.yaw_zeta, g.yaw_integral_ratio)
    kp = [p[0] for p in pos] + [yaw[0]]
    kd = [p[1] for p in pos] + [yaw[1]]
    ki = [p[2] for p in pos] + [yaw[2]]
    # PD ω² e + 2ζω ė as a cascade: rate = (ω/2ζ) e, ω̇ = 2ζω (rate − ω)
    k_rate = [2 * g.att_zeta * w for w in g.att_omega]
    k_angle = [w / (2 * g.att_zeta) for w in g.att_omega]
    arm_kp, arm_kd, arm_ki = ct_gains(g.arm_omega, g.arm_zeta, g.arm_integral_ratio)
    arm_t = ct_gains(g.arm_omega_task, g.arm_zeta, g.arm_integral_ratio)
    arm_c = ct_gains(g.arm_omega_contact, g.arm_zeta, g.arm_integral_ratio)
    ts = float(design.ts)
    coef = lambda tau: f(ts / (tau + ts))  # noqa: E731
    return WbcParams(
        model=model, wm=al.WrenchModel(**{k: f(v) for k, v in design.wrench.items()}),
        ep=est.EstimatorParams(**design.estimator), ref_phi=f(design.ref_phi),
        ref_gamma=f(design.ref_gamma), ref_omega=f(np.asarray(g.ref_omega, float)), kp=f(kp),
        kd=f(kd), ki=f(ki), att_k_angle=f(k_angle), att_k_rate=f(k_rate),
        att_brake=f(g.att_brake), pitch_accel=f(g.pitch_accel), arm_kp=arm_kp, arm_kd=arm_kd,
        arm_ki=arm_ki, arm_kp_task=arm_t[0], arm_kd_task=arm_t[1], arm_ki_task=arm_t[2],
        arm_kp_contact=arm_c[0], arm_kd_contact=arm_c[1], arm_ki_contact=arm_c[2],
        contact_torque=f(g.contact_torque), a_yield=coef(g.contact_yield_tau),
        a_dob=coef(g.tau_dob), a_tilt=coef(g.tau_tilt),
        a_acc=coef(g.tau_base_accel), a_jdob=coef(g.tau_joint_dob),
        joint_dob=f(1.0 if g.joint_dob else 0.0), roll_max=f(math.radians(g.roll_max_deg)),
        pitch_max=f(math.radians(g.pitch_max_deg)),
        integral_max=f(g.integral_max), ik_damping=f(g.ik_damping), ik_reach=f(g.ik_reach),
        qd_max=f(g.arm_speed_share * float(model.joint.speed_max)),
        qdd_max=f(g.arm_accel_max), lateral_drag=f(design.lateral_drag),
        gov_limit=f(design.governor_limit), gov_catch=f(g.governor_catch_up),
        gov_margin=f(g.governor_margin), gov_online=f(1.0 if g.governor_online else 0.0),
        a_gov=coef(g.governor_tau),
        wind_aware=f(1.0 if g.wind_aware else 0.0),
        arm_ff=f(1.0 if g.arm_feedforward else 0.0), lat_share=f(g.lateral_accel_share),
        lat_share_task=f(g.lateral_accel_share_task),
        lat_filt=f(1.0 if g.lateral_accel_filtered else 0.0),
        lat_filt_task=f(1.0 if g.lateral_accel_filtered_task else 0.0),
        dob_on=f(1.0 if g.observer else 0.0),
        hw_on=f(1.0 if g.heading_into_wind else 0.0), hw_gain=f(g.heading_gain),
        a_hw=coef(g.heading_tau), hw_f2=f(g.heading_gate_force ** 2),
        hw_fref=f(g.heading_force_ref), hw_arm=f(1.0 if g.heading_arm else 0.0),
        hw_rate=f(g.heading_rate_max), hw_max=f(math.radians(g.heading_max_deg)),
        q0=f(np.asarray(model.arm.q0, float)), ts=ts)


class WbcState(NamedTuple):
    """State of :func:`wbc_step`."""

    ref: Array  # (4, 3) reference models [r, ṙ, r̈]
    integ: Array  # (4,) ∫e [m s, rad s]
    arm_integ: Array  # (3,)
    d_hat: Array  # (6,) disturbance wrench estimate [N, N m], body
    d_slow: Array  # (6,) the same through the thrust vector's slower low-pass
    v_air: Array  # m/s, lateral airspeed of the vehicle (body y, relative to the air)
    u_prev: Array  # (4,) last command
    qdd_prev: Array  # (3,) last commanded joint acceleration
    acc_f: Array  # (6,) filtered measured base acceleration
    qd_prev: Array  # (3,) last measured joint rates
    tau_ext: Array  # (3,) joint disturbance torque estimate [N m]
    gov: gov.GovState
    wind_axis: Array  # (2,) [N²] low-passed doubled-angle vector of the horizontal force
    cost_axis: Array  # (2,) [-] low-passed doubled-angle vector of the heading's cost
    psi_off: Array  # rad, heading offset into the wind
    fz_slow: Array  # N, the thrust request low-passed (τ_governor): the hover's thrust
    roll_short: Array  # -, low-passed share of samples the vanes fell short in roll
    started: Array


def wbc_init(wp: WbcParams) -> WbcState:
    """Zero integrals and observer; the first sample initialises the reference models."""
    z3, z4, z6 = jnp.zeros(3), jnp.zeros(4), jnp.zeros(6)
    return WbcState(jnp.zeros((4, 3)), z4, z3, z6, z6, jnp.asarray(0.0), wp.wm.ub0, z3, z6,
                    z3, z3, gov.governor_init(), jnp.zeros(2), jnp.zeros(2),
                    jnp.asarray(0.0), wp.wm.Fz0, jnp.asarray(0.0), jnp.asarray(False))


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def _jerk(wp: WbcParams, ref, cmd):
    """Jerk (4,) of the third-order reference models ω³/(s + ω)³ at their state ``ref``
    (4, 3) and command ``cmd`` (4,): ω³ (c − r) − 3ω² ṙ − 3ω r̈."""
    w = wp.ref_omega
    return w ** 3 * (cmd - ref[:, 0]) - 3 * w * w * ref[:, 1] - 3 * w * ref[:, 2]


def _sqrt_controller(e, k, a):
    """Rate command for an angle error ``e``: k e near zero, √(2 a (|e| − a/(2k²))) beyond
    |e| = a/k² (continuous, with its slope): the rate from which the acceleration ``a`` can
    still stop at the target (ArduPilot's square-root controller)."""
    lin = a / (k * k)
    big = jnp.sqrt(2.0 * a * jnp.maximum(jnp.abs(e) - 0.5 * lin, 0.0))
    return jnp.where(jnp.abs(e) <= lin, k * e, jnp.sign(e) * big)


def _gripper_reference(wp: WbcParams, xh, acc, ee_ref, qref):
    """Joint reference (9,) that puts the gripper on ``ee_ref`` = [p, ṗ, p̈] (earth) as seen
    from the estimated vehicle pose, refined from the planned joint path ``qref`` by two
    damped-least-squares Newton steps (module docstring, item 9)."""
    arm = wp.model.arm
    R = euler_to_rotation(xh[3], xh[4], xh[5])
    w = xh[9:12]
    v_e = R @ xh[6:9]
    a_e = R @ (acc[0:3] + jnp.cross(w, xh[6:9]))  # earth acceleration of the vehicle
    d = ee_ref[0:3] - xh[0:3]
    dd = ee_ref[3:6] - v_e
    ddd = ee_ref[6:9] - a_e
    pb = R.T @ d
    pbd = R.T @ dd - jnp.cross(w, pb)
    pbdd = (R.T @ ddd - 2.0 * jnp.cross(w, R.T @ dd) - jnp.cross(acc[3:6], pb)
            + jnp.cross(w, jnp.cross(w, pb)))
    lam2 = wp.ik_damping ** 2
    lo, hi = jnp.asarray(arm.q_min), jnp.asarray(arm.q_max)

    def pinv(J):  # damped: J J^T + λ² E is positive definite (no LAPACK call, tandemarm.xla)
        return J.T @ mb.inv3(J @ J.T + lam2 * jnp.eye(3))

    def newton(_, q):
        J = mb.gripper_jacobian(arm, q)
        return jnp.clip(q + pinv(J) @ (pb - mb.end_effector(arm, q)), lo, hi)

    q = jax.lax.fori_loop(0, 2, newton, qref[0:3])  # (one traced copy, issue 16)
    # the correction stays within ``ik_reach`` of the planned joint path, and the joint
    # velocity and acceleration within the servos' means
    dq = q - qref[0:3]
    nq = jnp.linalg.norm(dq)
    q = qref[0:3] + dq * jnp.minimum(1.0, wp.ik_reach / jnp.maximum(nq, 1e-12))
    Jp = pinv(mb.gripper_jacobian(arm, q))
    qd = jnp.clip(Jp @ pbd, -wp.qd_max, wp.qd_max)
    # J̇ q̇ as the second directional derivative of the forward kinematics along q̇
    _, jdqd = jax.jvp(lambda qq: jax.jvp(lambda z: mb.end_effector(arm, z), (qq,), (qd,))[1],
                      (q,), (qd,))
    qdd = jnp.clip(Jp @ (pbdd - jdqd), -wp.qdd_max, wp.qdd_max)
    return jnp.concatenate([q, qd, qdd])


def wbc_step(wp: WbcParams, state: WbcState, xh: Array, acc: Array, p_ref: Array,
             q_ref: Array, ee_ref: Array, ee_mode: Array, payload: Array
             ) -> tuple[WbcState, dict[str, Array]]:
    """One sample of the whole-body controller (module docstring).

    Parameters
    ----------
    xh : (18,) estimated state; acc : (6,) measured [v̇_b, ω̇_b] over the last sample.
    p_ref : (4,) x, y, z [m], ψ [rad] command; q_ref : (9,) joint reference [q, q̇, q̈];
    ee_ref : (9,) gripper target [p, ṗ, p̈] in the earth frame; ee_mode : 1 task mode
    (track ``ee_ref``), 0 joint mode; payload : mass in the gripper the controller assumes
    [kg].

    Returns
    -------
    state, outputs : ``u_b`` (4,), ``tau_cmd`` (3,) [N m], ``gov_dev`` () [rad], ``alloc_short``
    (4,) [N, N m], ``d_hat`` (6,), ``att_des`` (3,) [rad], ``q_des`` (3,) [rad], ``v_air`` ()
    [m/s] (the lateral airspeed estimate), ``roll_budget`` (4,) [N m]: the roll moment asked
    of the vanes, the least and the most they can give (the stall-aware window) and the
    feedforward share of the request.
    """
    m = wp.model
    ts = wp.ts
    g = m.env.g
    p, att, v_b, w, q, qd = xh[0:3], xh[3:6], xh[6:9], xh[9:12], xh[12:15], xh[15:18]
    R = euler_to_rotation(att[0], att[1], att[2])
    g_b = R.T @ jnp.array([0.0, 0.0, g])
    nu = jnp.concatenate([v_b, w, qd])
    v_e = R @ v_b
    started = state.started
    # ---- disturbance observer: measured wrench minus the model's of the last command
    acc_f = jnp.where(started, state.acc_f + wp.a_acc * (acc - state.acc_f), 0.0)
    W_meas = mb.rnea(m, q, nu, jnp.concatenate([acc, state.qdd_prev]), g_b, payload)[0:6]
    # lateral airspeed from the lateral force balance: the measured lateral force is the
    # ducts' momentum drag c v plus the vanes' force at the last deflection in the exit flow
    # that airspeed makes (2 Newton steps from the last estimate)
    r_prev = state.u_prev[0] / wp.wm.ub0[0]
    d_prev = -wp.wm.delta_rol * state.u_prev[1]

    def lat_residual(v):
        return (wp.lateral_drag * v + al.vanes(m, wp.wm, d_prev, r_prev, -wp.wm.kappa * v,
                                                al._dp(wp.wm, state.u_prev[2]))[0][1]
                - W_meas[1])

    def newton(_, v_air):
        res_v, dres = jax.jvp(lat_residual, (v_air,), (jnp.ones_like(v_air),))
        return jnp.clip(v_air - res_v / jnp.minimum(dres, 0.3 * wp.lateral_drag), -6.0, 6.0)

    v_air = jax.lax.fori_loop(0, 2, newton, state.v_air)
    v_air = jnp.where(started, state.v_air + wp.a_dob * (v_air - state.v_air), 0.0)
    v_exit = -wp.wm.kappa * wp.wind_aware * v_air
    W_cmd = al.model_wrench(m, wp.wm, state.u_prev, v_exit)
    d_raw = W_meas - W_cmd
    d_hat = jnp.where(started, state.d_hat + wp.a_dob * (d_raw - state.d_hat), 0.0) * wp.dob_on
    # ---- heading into the wind (task mode). The roll axis is the weak one: a heading ψ puts
    # the share sin²(θ − ψ) of a horizontal load of axis θ on it. The wind's load has the
    # axis of the observer's horizontal force F (earth frame); the arm's static moment that of
    # its horizontal first moment r = Σ m_i r_i (a gripper held out fore or aft loads pitch).
    # Σ a_i² sin²(θ_i − ψ), each load a_i in its authority's units (F / F_ref, |r| g / the
    # governor's limit), is least at ψ = ½ arg Σ a_i² e^{2iθ_i}: the doubled-angle vectors
    # [x² − y², 2xy] add. Low-passed; the heading offset turns onto that axis at
    # k sin(2 × error), slowed by (|F| / F_gate)² below the gate force, within the base
    # joint's range around the planned path.
    c0, s0 = jnp.cos(p_ref[3]), jnp.sin(p_ref[3])
    f_h = (R @ d_hat[0:3])[0:2]
    m_arm = gov.static_moment(m, q_ref[0:3], payload)  # at the planned posture, heading p_ref
    r_b = jnp.stack([-m_arm[1], m_arm[0]]) / g  # [kg m] horizontal first moment, body
    r_h = jnp.stack([c0 * r_b[0] - s0 * r_b[1], s0 * r_b[0] + c0 * r_b[1]])  # earth
    f2 = jnp.stack([f_h[0] ** 2 - f_h[1] ** 2, 2.0 * f_h[0] * f_h[1]])
    r2 = jnp.stack([r_h[0] ** 2 - r_h[1] ** 2, 2.0 * r_h[0] * r_h[1]])
    cost = f2 / wp.hw_fref ** 2 + wp.hw_arm * r2 * (g / wp.gov_limit) ** 2
    wind_axis = jnp.where(started, state.wind_axis + wp.a_hw * (f2 - state.wind_axis), 0.0)
    cost_axis = jnp.where(started, state.cost_axis + wp.a_hw * (cost - state.cost_axis), 0.0)
    hw = wp.hw_on * (ee_mode > 0.5)
    phi2 = 2.0 * (p_ref[3] + state.psi_off)
    gate = jnp.minimum(1.0, jnp.linalg.norm(wind_axis) / wp.hw_f2)
    pull = gate * ((cost_axis[1] * jnp.cos(phi2) - cost_axis[0] * jnp.sin(phi2))
                   / jnp.maximum(jnp.linalg.norm(cost_axis), 1e-9))
    hw_rate = jnp.where(hw > 0.5, wp.hw_gain * pull, -wp.hw_gain * 2.0 * state.psi_off)
    lo_q, hi_q = jnp.asarray(m.arm.q_min)[0], jnp.asarray(m.arm.q_max)[0]
    margin = 0.5 * (hi_q - lo_q) - wp.hw_max
    off_lo = jnp.maximum(-wp.hw_max, q_ref[0] - hi_q + margin)
    off_hi = jnp.minimum(wp.hw_max, q_ref[0] - lo_q - margin)
    psi_off = jnp.clip(state.psi_off + ts * jnp.clip(hw_rate, -wp.hw_rate, wp.hw_rate),
                       off_lo, off_hi)
    psi_off = jnp.where(started, psi_off, 0.0)
    p_ref = p_ref.at[3].add(psi_off)
    # ---- reference models (x, y, z, ψ): start at the first command
    cmd = p_ref.at[3].set(state.ref[3, 0] + _wrap(p_ref[3] - state.ref[3, 0]))
    ref0 = jnp.where(started, state.ref,
                     jnp.stack([p_ref, jnp.zeros(4), jnp.zeros(4)], axis=1))
    cmd = jnp.where(started, cmd, p_ref)
    ref = jnp.einsum("aij,aj->ai", wp.ref_phi, ref0) + wp.ref_gamma * cmd[:, None]
    r, rd, rdd = ref0[:, 0], ref0[:, 1], ref0[:, 2]  # the model's value at this sample
    # ---- position and heading PID (earth frame), conditional integration
    Wm = euler_rate_matrix(att[0], att[1])
    psi_dot = (Wm @ w)[2]
    e = jnp.concatenate([r[0:3] - p, _wrap(r[3:4] - att[2:3])])
    ed = jnp.concatenate([rd[0:3] - v_e, rd[3:4] - psi_dot[None]])
    u_i = wp.ki * state.integ
    a_cmd = rdd + wp.kd * ed + wp.kp * e + u_i
    # ---- arm: joint reference (joint or task mode), governor, computed-torque PID
    # (the planned joint path turned back by the heading reference's offset: joint 1 turns
    # about z_b, so the arm keeps its earth-frame posture while the body yaws)
    off_r = _wrap(r[3] - (p_ref[3] - psi_off))
    q_plan = q_ref.at[0].add(-off_r).at[3].add(-rd[3]).at[6].add(-rdd[3])
    q_plan = jnp.where(hw > 0.5, q_plan, q_ref)
    q_task = _gripper_reference(wp, xh, acc_f, ee_ref, q_plan)
    qr = jnp.where(ee_mode > 0.5, q_task, q_ref)
    # the governor's limit online: the margin × the window's edge (the smaller side, no
    # wind, no pitch differential) at the hover's thrust (the request low-passed, last
    # sample), never above the design's. Less exit flow (a lighter vehicle needs less
    # thrust) narrows the window and the limit with it (docs/wbc.md)
    win0 = al.vane_window(m, wp.wm, state.fz_slow, 0.0)
    gov_lim = jnp.where(wp.gov_online > 0.5, jnp.minimum(
        wp.gov_limit, wp.gov_margin * jnp.minimum(-win0.m_lo, win0.m_hi)), wp.gov_limit)
    gst, qr, gov_dev = gov.governor_step(m, state.gov, wp.q0, qr, payload, gov_lim,
                                         wp.gov_catch, ts)
    hh = 0.5 * ts  # ZOH compensation: evaluate at the middle of the held sample
    q_m = q + hh * qd
    q_r = qr[0:3] + hh * qr[3:6] + 0.5 * hh * hh * qr[6:9]
    qd_r = qr[3:6] + hh * qr[6:9]
    ea = q_r - q_m
    # the arm's gains and the lateral filter per mode; in task mode the bandwidth rises
    # towards the contact one with the joint observer's torque (a push: docs/wbc.md)
    task = ee_mode > 0.5
    # (withdrawn while the vanes fall short in roll: a push the vehicle cannot hold is
    # better given way to at the gripper than passed to the vehicle)
    c = (jnp.clip(jnp.linalg.norm(state.tau_ext) / wp.contact_torque, 0.0, 1.0)
         * (1.0 - state.roll_short))
    kp_a = jnp.where(task, wp.arm_kp_task + c * (wp.arm_kp_contact - wp.arm_kp_task),
                     wp.arm_kp)
    kd_a = jnp.where(task, wp.arm_kd_task + c * (wp.arm_kd_contact - wp.arm_kd_task),
                     wp.arm_kd)
    ki_a = jnp.where(task, wp.arm_ki_task + c * (wp.arm_ki_contact - wp.arm_ki_task),
                     wp.arm_ki)
    qdd_cmd = qr[6:9] + kd_a * (qd_r - qd) + kp_a * ea + ki_a * state.arm_integ
    # ---- required force for the desired acceleration, with the arm as commanded
    a_des = a_cmd[0:3]
    vdot_des = R.T @ a_des - jnp.cross(w, v_b)
    # (with ``arm_feedforward`` off the vehicle's model sees the arm at rest in its posture)
    nu_ff = jnp.concatenate([v_b, w, wp.arm_ff * qd])
    qdd_ff = wp.arm_ff * qdd_cmd
    # the moments are those of the acceleration the vehicle will have: in the body's x and
    # y it follows v̇_des only through its tilt, so there the measured acceleration of the
    # last sample stands in (docs/wbc.md: with v̇_des the arm hanging below is "accelerated"
    # sideways in a gust by a roll moment the vehicle never needs, which spends the vanes
    # and lost the vehicle in light turbulence)
    lf = jnp.where(task, wp.lat_filt_task, wp.lat_filt)
    a_lat = lf * acc_f[0:2] + (1.0 - lf) * acc[0:2]
    ls = jnp.where(task, wp.lat_share_task, wp.lat_share)
    vdot_exp = jnp.concatenate([ls * a_lat + (1.0 - ls) * jnp.clip(
        vdot_des[0:2], -g * jnp.tan(wp.pitch_max), g * jnp.tan(wp.pitch_max)), vdot_des[2:3]])
    # three whole-body RNEAs in one (vmapped: one traced copy, issue 16): the wrench of the
    # desired acceleration, the same with the expected one, and the joint torques with the
    # measured base acceleration (below)
    W1, W1e, W_tau = jax.vmap(mb.rnea, in_axes=(None, 0, 0, 0, None, None))(
        m, jnp.stack([q, q, q_m]), jnp.stack([nu_ff, nu_ff, nu]),
        jnp.stack([jnp.concatenate([vdot_des, jnp.zeros(3), qdd_ff]),
                   jnp.concatenate([vdot_exp, jnp.zeros(3), qdd_ff]),
                   jnp.concatenate([acc_f, qdd_cmd])]), g_b, payload)
    # the thrust vector takes the observer's estimate through a second, slower low-pass
    # (τ_tilt): the tilt cannot follow faster, and the estimate's noise would reach the
    # attitude command unfiltered
    d_slow = jnp.where(started, state.d_slow + wp.a_tilt * (d_hat - state.d_slow), 0.0)
    F_req_b = W1[0:3] - d_slow[0:3]
    M_ff = W1e[3:6] - d_slow[3:6]
    # the vanes' side force of the feedforward roll moment (known), not of the feedback
    F_vane_ff = jnp.array([0.0, -M_ff[0] / m.vane.z, 0.0])
    F_th_e = R @ (F_req_b - F_vane_ff)  # what the thrust must give, earth frame
    # ---- thrust direction → desired roll, pitch (tilt limited), heading from the model
    zb = -F_th_e / jnp.maximum(jnp.linalg.norm(F_th_e), 1e-6)  # desired z_b (down), earth
    psi_d = r[3]
    c, s_ = jnp.cos(psi_d), jnp.sin(psi_d)
    zh = jnp.stack([c * zb[0] + s_ * zb[1], -s_ * zb[0] + c * zb[1], zb[2]])  # heading frame
    phi_d = jnp.arcsin(jnp.clip(-zh[1], -1.0, 1.0))
    theta_d = jnp.arctan2(zh[0], zh[2])
    # roll and pitch limited separately: roll is the weak axis (in gusts a larger roll
    # command than the vanes can follow drives a roll limit cycle, docs/wbc.md)
    roll_sat = jnp.abs(phi_d) > wp.roll_max
    pitch_sat = jnp.abs(theta_d) > wp.pitch_max
    phi_d = jnp.clip(phi_d, -wp.roll_max, wp.roll_max)
    theta_d = jnp.clip(theta_d, -wp.pitch_max, wp.pitch_max)
    att_des = jnp.stack([phi_d, theta_d, psi_d])
    # feedforward of the desired attitude's rate from the reference models' jerk (noise-free;
    # differencing att_des would differentiate the estimates' noise): a_y = g tan φ,
    # a_x = −g tan θ in the heading frame, at small tilt φ̇ ≈ j_y/g, θ̇ ≈ −j_x/g
    jerk = _jerk(wp, ref0, cmd)
    jh = jnp.stack([c * jerk[0] + s_ * jerk[1], -s_ * jerk[0] + c * jerk[1]])
    att_rate_ff = jnp.stack([jh[1] / g, -jh[0] / g, rd[3]])
    # ---- attitude (roll, pitch): angle → rate by a square-root controller that can always
    # brake with the authority the vanes have left after the feedforward, rate → ω̇; heading
    # PID → ψ̈
    Mm = mb.mass_matrix(m, q, payload)
    M_base = W1e[3:6] - d_hat[3:6]  # what the moments must be for ω̇ = 0
    win = al.vane_window(m, wp.wm, W1[2] - d_hat[2], v_exit, M_base)
    i_xx = Mm[3, 3]
    a_lo = jnp.minimum((win.m_lo - M_base[0]) / i_xx, -0.2)  # roll accel range left [rad/s²]
    a_hi = jnp.maximum((win.m_hi - M_base[0]) / i_xx, 0.2)
    e_att = _wrap(att_des - att)
    att_dot = Wm @ w
    brake = jnp.stack([jnp.where(e_att[0] > 0, -a_lo, a_hi), wp.pitch_accel])
    rate_cmd = _sqrt_controller(e_att[0:2], wp.att_k_angle, wp.att_brake * brake)
    rate_cmd = rate_cmd + att_rate_ff[0:2]
    phidd_rp = wp.att_k_rate * (rate_cmd - att_dot[0:2])
    phidd = jnp.concatenate([phidd_rp, a_cmd[3:4]])
    wdot_des = mb.inv3(Wm) @ phidd
    wdot_des = wdot_des.at[0].set(jnp.clip(wdot_des[0], a_lo, a_hi))
    # ---- whole-body inverse dynamics with ω̇_des: the moments and the thrust
    # (RNEA is linear in the accelerations: add ω̇_des's columns of the mass matrix)
    M_req = M_base + Mm[3:6, 3:6] @ wdot_des
    Fz_req = W1[2] + Mm[2, 3:6] @ wdot_des - d_hat[2]  # along the current body z
    alloc = al.allocate(m, wp.wm, Fz_req, M_req, v_exit)
    fz_slow = jnp.where(started, state.fz_slow + wp.a_gov * (Fz_req - state.fz_slow),
                        wp.wm.Fz0)
    roll_short = jnp.where(started, state.roll_short + wp.a_yield * (
        (jnp.abs(alloc.short[1]) > 0.01).astype(float) - state.roll_short), 0.0)
    # ---- joint torques: whole-body RNEA with the measured base acceleration
    # joint disturbance observer: the torque the measured joint acceleration (difference of
    # the encoder rates) needs beyond the last command's — contact forces, the servos' own
    # errors — low-passed and cancelled (docs/wbc.md)
    Mm_qq = Mm[6:9, 6:9]
    qdd_meas = (qd - state.qd_prev) / ts
    tj_raw = Mm_qq @ (qdd_meas - state.qdd_prev)
    tau_ext = jnp.where(started, state.tau_ext + wp.a_jdob * (tj_raw - state.tau_ext), 0.0)
    tau_u = W_tau[6:9] - wp.joint_dob * tau_ext
    tmax = m.joint.torque_max
    tau = jnp.clip(tau_u, -tmax, tmax)
    # what the servos will deliver (their torque–speed line) and the joint acceleration that
    # gives, for the observer next sample: q̈ = q̈_cmd + M_qq⁻¹ (τ_line − τ_u)
    lo_l, hi_l = joint_torque_limits(m, qd)
    qdd_ach = qdd_cmd + mb.solve_spd(Mm_qq, jnp.clip(tau, lo_l, hi_l) - tau_u)
    # ---- integrators with conditional integration (anti-windup)
    tol = jnp.array([0.05, 0.01, 0.01, 0.01])
    short = jnp.abs(alloc.short) > tol  # Fz, Mx, My, Mz
    frozen = jnp.stack([short[0] | short[2] | pitch_sat, short[0] | short[1] | roll_sat,
                        short[0], short[3]])
    grow = jnp.sign(e) == jnp.sign(state.integ)
    integ = state.integ + jnp.where(frozen & grow, 0.0, ts * e)
    integ = jnp.clip(integ, -wp.integral_max / wp.ki, wp.integral_max / wp.ki)
    arm_wind = (jnp.abs(tau_u) > tmax) & (ea * tau_u > 0)
    arm_integ = state.arm_integ + jnp.where(arm_wind, 0.0, ts * ea)
    new = WbcState(ref, integ, arm_integ, d_hat, d_slow, v_air, alloc.ub, qdd_ach, acc_f,
                   qd, tau_ext, gst, wind_axis, cost_axis, psi_off, fz_slow,
                   roll_short, jnp.asarray(True))
    return new, {"u_b": alloc.ub, "tau_cmd": tau, "gov_dev": gov_dev,
                 "alloc_short": alloc.short, "d_hat": d_hat, "att_des": att_des,
                 "q_des": qr[0:3], "v_air": v_air, "psi_off": psi_off, "gov_lim": gov_lim,
                 "roll_budget": jnp.stack([M_req[0], win.m_lo, win.m_hi, M_base[0]])}
