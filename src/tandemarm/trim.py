"""Hover trim: the inputs and attitude at which all vehicle accelerations vanish.

Unknowns z = [u_alt u_rol u_pit u_yaw φ θ]; residual = [u̇ v̇ ẇ ṗ q̇ ṙ] of the plant at rest
(zero velocities, joints held: q̇ = q̈ = 0, so the joint servos deliver the holding torques).
Solved by Newton's method on the exact (forward-mode AD) Jacobian.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from tandemarm.files import jsonable, write_text
from tandemarm.model.ducted_fan import ducted_fan
from tandemarm.model.plant import Env, hover_state, plant_details
from tandemarm.params import Params, to_dict

__all__ = ["Trim", "TrimError", "hover_trim", "point_jacobians", "require_flyable",
           "trim_cache_path"]


class TrimError(RuntimeError):
    """No hover trim found: Newton's method did not converge (no balance exists for this
    posture and payload within the model, e.g. an arm held far out sideways with a heavy
    payload), or the payload is out of range."""


@dataclass(frozen=True)
class Trim:
    """A hover trim point (SI units, radians)."""

    x: np.ndarray  # (18,) state
    u: np.ndarray  # (7,) input: u_b and the joint holding torques [N m]
    ub: np.ndarray  # (4,)
    omega: np.ndarray  # (4,) rotor speeds [rad/s]
    delta: np.ndarray  # (2,) vane angles [rad]
    thrust: np.ndarray  # (2,) duct thrusts [N]
    power: float  # shaft power [W]
    joint_torque: np.ndarray  # (3,) [N m]
    residual: float  # max |accel| [m/s², rad/s²]
    iterations: int
    payload: float
    limits: tuple[str, ...]  # actuator limits the trim exceeds (empty when within all)


def point_jacobians(params: Params, x, u, payload, wind=None, f_ee=None):
    """(ẋ, aerodynamic breakdown, joint torques [N m], ∂ẋ/∂x (18, 18), ∂ẋ/∂u (18, 7)) of the
    plant at state ``x`` and input ``u`` (joints held by their servos, "prescribed" mode, a
    steady ``wind`` (3,) [m/s, earth frame], default none, a steady force ``f_ee`` (3,) [N,
    earth frame] on the gripper, default none, grasped ``payload`` [kg]); exact
    forward-mode Jacobians.

    One compiled function serves the Newton steps of :func:`hover_trim` (whose residual
    Jacobian is a sub-block) and the hover linearisation of eqs 16–17
    (:func:`tandemarm.linearize.linearize_hover`).
    """
    def vec(v):
        return jnp.zeros(3) if v is None else jnp.asarray(v, dtype=float)

    return _point_jacobians(params, x, u, payload, vec(wind), vec(f_ee))


@jax.jit
def _point_jacobians(params: Params, x, u, payload, wind, f_ee):
    env = Env(wind, payload, f_ee)

    def f(xx, uu):
        out = plant_details(params, xx, uu, env, "prescribed")
        return out[0], out

    (jx, ju), (xdot, aero, tau) = jax.jacfwd(f, argnums=(0, 1), has_aux=True)(x, u)
    return xdot, aero, tau, jx, ju


@jax.jit
def _hover_thrust(params: Params, omega):
    return ducted_fan(params, omega, omega, jnp.zeros(3)).T


SEED_BISECTIONS = 60
"""Bisection steps of the hover rotor-speed seed (:func:`_seed_speed`): from [1, 2 Ω_max] to the
last bit of Ω (the bracket reaches one ulp after ≈ 44 steps)."""


@jax.jit
def _seed_speed_jit(params: Params, weight):
    def step(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        low = 2 * ducted_fan(params, mid, mid, jnp.zeros(3)).T < weight
        return jnp.where(low, mid, lo), jnp.where(low, hi, mid)

    top = 2.0 * jnp.asarray(params.mixer.omega_max, dtype=float)
    lo, hi = jax.lax.fori_loop(0, SEED_BISECTIONS, step, (jnp.ones_like(top), top))
    return 0.5 * (lo + hi)


def _seed_speed(params: Params, weight: float) -> float:
    """Rotor speed [rad/s] at which two ducts in hover carry ``weight`` [N]: bisection on
    [1, 2 Ω_max] rad/s, :data:`SEED_BISECTIONS` steps in one compiled call (a campaign trims
    every sampled vehicle: 60 calls from Python cost 1.5–1.8 ms a trim, the loop 0.06 ms)."""
    return float(_seed_speed_jit(params, jnp.asarray(weight, dtype=float)))


def _limits(params: Params, omega: np.ndarray, delta: np.ndarray, tau: np.ndarray
            ) -> tuple[str, ...]:
    mx, out = params.mixer, []
    for name, w in zip(("front upper", "front lower", "rear upper", "rear lower"), omega,
                       strict=True):
        if not mx.omega_min <= w <= mx.omega_max:
            rpm = 30 / np.pi
            out.append(f"{name} rotor {w * rpm:.0f} rpm outside [{mx.omega_min * rpm:.0f}, "
                       f"{mx.omega_max * rpm:.0f}] rpm")
    for name, d in zip(("front", "rear"), delta, strict=True):
        if abs(d) > mx.delta_max:
            out.append(f"{name} vanes {np.degrees(d):.1f} deg beyond "
                       f"±{np.degrees(mx.delta_max):.1f} deg")
    for i, t in enumerate(tau):
        if abs(t) > params.joint.torque_max:
            out.append(f"joint {i + 1} torque {t:.2f} N m beyond "
                       f"±{params.joint.torque_max:.2f} N m")
    return tuple(out)


def hover_trim(params: Params, q: np.ndarray | None = None, payload: float = 0.0, *,
               tol: float = 1e-12, max_iter: int = 50, wind=None, f_ee=None) -> Trim:
    """Hover trim for arm posture ``q`` [rad] (default: initial posture) and ``payload`` [kg].

    With a steady ``wind`` (3,) [m/s, earth frame] it is the trim that holds position in that
    wind (heading 0): the tilt and the vanes that balance the wind's force and moments. With
    a steady force ``f_ee`` (3,) [N, earth frame] on the gripper (a contact, scenario 4) it
    is the trim that holds position against it, the joints held by their servos.

    A trim that needs more than an actuator can give (rotor speed, vane angle, joint torque)
    is still returned, with the exceeded limits named in ``Trim.limits``.

    Raises
    ------
    TrimError
        If Newton's method does not reach ``tol`` (residual in m/s² and rad/s²), or the
        payload is outside [0, payload_max].
    """
    qq = jnp.asarray(params.arm.q0 if q is None else q, dtype=float)
    pl = jnp.asarray(payload, dtype=float)
    if not 0.0 <= float(payload) <= float(params.arm.payload_max) + 1e-12:
        raise TrimError(f"payload = {payload:g} kg outside [0, {params.arm.payload_max:g}] kg")
    qn = np.asarray(qq, float)
    if qn.shape != (3,) or not np.all(np.isfinite(qn)):
        raise TrimError(f"posture {qn.tolist()}: expected three finite joint angles [rad]")
    lo, hi = np.asarray(params.arm.q_min, float), np.asarray(params.arm.q_max, float)
    for i in range(3):
        if not lo[i] - 1e-9 <= qn[i] <= hi[i] + 1e-9:
            raise TrimError(f"posture: joint {i + 1} at {np.degrees(qn[i]):g} deg outside its "
                            f"limits [{np.degrees(lo[i]):g}, {np.degrees(hi[i]):g}] deg "
                            "(arm.q_min_deg, arm.q_max_deg)")
    W = float((params.vehicle.mass + np.sum(params.arm.link_mass) + payload) * params.env.g)
    z = np.zeros(6)
    w_seed = _seed_speed(params, W)
    if 2 * float(_hover_thrust(params, w_seed)) < 0.99 * W:
        top = 2 * float(_hover_thrust(params, 2 * float(params.mixer.omega_max)))
        raise TrimError(
            f"the rotors cannot carry the weight: {W:.1f} N (vehicle.mass, arm.link_mass, "
            f"payload) against {top:.1f} N from both ducts at twice mixer.omega_max "
            f"({2 * float(params.mixer.omega_max) * 30 / np.pi:.0f} rpm); check the mass, "
            "the rotor pitch (rotor.theta0_deg, rotor.theta_rw_deg), rotor.lift_slope and "
            "duct.k_t")
    z[0] = w_seed / float(params.mixer.omega_alt)
    x = np.asarray(hover_state(params, qq), dtype=float).copy()
    u = np.zeros(7)
    res = np.inf
    for it in range(1, max_iter + 1):
        x[3], x[4] = z[4], z[5]
        u[0:4] = z[0:4]
        xdot, aero, tau, jx, ju = point_jacobians(params, x.copy(), u.copy(), pl, wind,
                                                   f_ee)
        # residual: body accelerations; unknowns z = [u_b, φ, θ]
        r = np.asarray(xdot)[6:12]
        J = np.hstack([np.asarray(ju)[6:12, 0:4], np.asarray(jx)[6:12, 3:5]])
        res = float(np.max(np.abs(r)))
        if res < tol:
            break
        try:
            step = np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            names = ["collective", "roll", "pitch", "yaw", "roll angle", "pitch angle"]
            dead = [names[j] for j in range(6) if not np.any(np.abs(J[:, j]) > 1e-12)]
            raise TrimError(
                f"hover trim: singular Jacobian at iteration {it} (weight {W:.1f} N, posture "
                f"{np.degrees(qn).round(1).tolist()} deg): "
                + (f"no effect of {', '.join(dead)}" if dead else "two inputs act alike")
                + "; the vehicle is not trimmable with these parameters (check env.g, the "
                "rotor pitch rotor.theta0_deg / rotor.theta_rw_deg, the mixer scales and the "
                "vane lever vane.z)") from None
        # damp steps that would tilt by more than 0.3 rad or change u by more than 0.5
        s = max(1.0, float(np.max(np.abs(step) / np.array([0.5, 0.5, 0.5, 0.5, 0.3, 0.3]))))
        z = z - step / s
    else:
        raise TrimError(f"hover trim did not converge: residual {res:.3g} after {max_iter} "
                        f"iterations (weight {W:.1f} N, posture {np.degrees(qq)} deg)")
    tau = np.asarray(tau)
    u = np.concatenate([z[0:4], tau])
    return Trim(limits=_limits(params, np.asarray(aero.omega), np.asarray(aero.delta),
                               np.asarray(tau)),
                x=x, u=u, ub=z[0:4].copy(), omega=np.asarray(aero.omega),
                delta=np.asarray(aero.delta), thrust=np.asarray(aero.thrust),
                power=float(aero.power), joint_torque=np.asarray(tau), residual=res,
                iterations=it, payload=float(payload))


def require_flyable(params: Params) -> Trim:
    """The hover trim at the initial posture, refused (:class:`TrimError`) when it exceeds an
    actuator limit: a vehicle that cannot hover within its rotor speeds, vane travel and
    joint torques cannot be designed for or flown, so the commands that do either stop here,
    before minutes of work (issue 14). ``tandemarm trim`` reports such a trim instead.

    The trim is kept on disk beside the compilation cache (:func:`trim_cache_path`): a
    second ``tandemarm`` process with the same parameters and the same model code reads it
    instead of tracing and loading the trim's Jacobian program again (3–8 s of every
    command's start, issue 16)."""
    path = trim_cache_path(params)
    tr = _read_trim(path)
    if tr is None:
        tr = hover_trim(params)
        try:
            write_text(path, json.dumps(jsonable(dataclasses.asdict(tr))))
        except OSError:  # a read-only cache: the trim is returned all the same
            pass
    if tr.limits:
        raise TrimError("the hover trim at the initial posture exceeds the actuator limits: "
                        + "; ".join(tr.limits) + " (check vehicle.mass, arm.link_mass, the "
                        "mixer's limits mixer.omega_min/omega_max/delta_max_deg and "
                        "joint.torque_max)")
    return tr


#: The source files whose code decides a trim: a cached trim is keyed by their content.
_TRIM_SOURCES = ("trim.py", "params.py", "model/plant.py", "model/ducted_fan.py",
                 "model/vanes.py", "model/multibody.py", "model/actuators.py",
                 "model/rotations.py")


def trim_cache_path(params: Params) -> Path:
    """Where :func:`require_flyable` keeps the trim of ``params`` at the initial posture:
    ``<cache>/trims/<key>.json`` beside the compilation cache (:func:`tandemarm.xla.
    cache_dir`), the key a digest of the parameters and of the model's source files."""
    from tandemarm.xla import cache_dir

    h = hashlib.sha256(json.dumps(jsonable(to_dict(params)), sort_keys=True).encode())
    root = Path(__file__).parent
    for name in _TRIM_SOURCES:
        h.update((root / name).read_bytes())
    return cache_dir().parent / "trims" / f"{h.hexdigest()[:24]}.json"


def _read_trim(path: Path) -> Trim | None:
    """The trim stored at ``path``, or None when absent or unreadable (then it is solved)."""
    try:
        d = json.loads(path.read_text())
        arrays = {f.name for f in dataclasses.fields(Trim)} - {
            "power", "residual", "iterations", "payload", "limits"}
        return Trim(**{k: (np.asarray(v, dtype=float) if k in arrays else v)
                       for k, v in d.items() if k != "limits"},
                    limits=tuple(d["limits"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None
