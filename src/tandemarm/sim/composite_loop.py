"""The paper's composite controller as blocks of the closed loop (paper Figs 11, 12, 15).

The loop engine, its plant stage and the blocks every loop shares (``sensor``, ``imu``,
``actuators``) are in :mod:`tandemarm.sim.closed_loop`; this module holds the controller's
own blocks and its wiring, as :mod:`tandemarm.sim.wbc_loop` holds tandemarm's whole-body
controller.

The paper's composite controller (:func:`composite_loop`) has the blocks

``sensor`` (x, noise → y)
    measurement = state + noise (seeded, pre-drawn: :func:`sensor_noise`), delayed by
    ``delay`` whole samples (a FIFO);
``outer`` (y, p_ref → r_b)
    PD of eq. (28) on x, y, z, ψ with the derivative on the measurement, filtered with
    ``tau_d`` (exact discretization of 1/(τ s + 1)); the earth-frame velocity command is
    rotated by the measured heading into the body frame (the linear design assumes ψ = 0);
    the heading error is wrapped to ±π;
``l1`` (y, r_b, p_ref → u_ref, f_hat; reads the ``inner`` block's parameters)
    the L1 auxiliary loop (:mod:`tandemarm.control.l1`), on ``x_b − x_trim``; with the
    traced flag ``enabled = 0`` it passes ``r_b`` through (the basic controller, BC); with 1
    its output ``u_ad`` is the inner loop's reference (the adaptive controller, AC). Both
    therefore share one compilation and batch together;
``inner`` (y, u_ref, p_ref → u_b)
    ``u_b = u_trim + K_f (u_ref − C x_b) − K_b x_b`` (eq. 24), x_b = [u v w p q r φ θ ψ] − trim,
    ψ taken relative to the heading reference;
``arm`` (y, q_ref, payload_est → tau_cmd)
    computed-torque PID of :mod:`tandemarm.control.arm` with the measured platform motion;
``actuators`` (u_b, tau_cmd → omega, delta, tau, saturation flags)
    the mixer, then the rotor speeds clipped to ``[mixer.omega_min, mixer.omega_max]``, the
    vanes to ``±mixer.delta_max`` and the joint torques to ``±joint.torque_max``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from tandemarm.control.arm import computed_torque
from tandemarm.params import Params
from tandemarm.sim.closed_loop import (
    SCENARIO_EXOGENOUS,
    SCENARIO_OPTIONAL,
    XB_INDEX,
    Block,
    Loop,
    actuator_block,
    mix_and_clip,
    sensor_block,
)

__all__ = [
    "COMPOSITE_EXOGENOUS",
    "SAT_AWARE",
    "U_REF_MAX",
    "arm_block",
    "composite_block_params",
    "composite_loop",
    "inner_block",
    "l1_block",
    "mixer_deficit",
    "outer_block",
]


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def outer_block() -> Block:
    """``y, p_ref → r_b``: outer PD (eq. 28), derivative on the measurement (module doc).

    bp: ``kp`` (4,) [1/s], ``kd`` (4,) [-], ``a`` = exp(−ts/τ_d), ``tau_d`` [s].
    """

    def init(params, bp):
        return {"z": jnp.zeros(4), "started": jnp.asarray(False)}

    def step(params, bp, state, s):
        y, ref = s["y"], s["p_ref"]
        p = jnp.stack([y[0], y[1], y[2], y[5]])
        z = jnp.where(state["started"], state["z"], p)  # no derivative kick at start
        deriv = (p - z) / bp["tau_d"]
        e = ref - p
        e = e.at[3].set(_wrap(e[3]))
        v = bp["kp"] * e - bp["kd"] * deriv  # earth-frame velocity, yaw-rate command
        c, sn = jnp.cos(y[5]), jnp.sin(y[5])
        r_b = jnp.stack([c * v[0] + sn * v[1], -sn * v[0] + c * v[1], v[2], v[3]])
        zn = bp["a"] * z + (1.0 - bp["a"]) * p
        return {"z": zn, "started": jnp.asarray(True)}, {"r_b": r_b}

    return Block("outer", ("y", "p_ref"), ("r_b",), init, step)


def _xb(y, bp, psi_ref):
    xb = y[jnp.array(XB_INDEX)] - bp["x_trim9"]
    return xb.at[8].set(_wrap(y[5] - psi_ref))


def _inner_command(bp, xb, u_ref):
    """u_b of the static H∞ loop (eq. 24) about the trim, for reference ``u_ref``."""
    return bp["ub_trim"] + bp["Kf"] @ (u_ref - bp["C"] @ xb) - bp["Kb"] @ xb


def mixer_deficit(params: Params, d_omega, d_delta):
    """The u_b change [u_alt u_rol u_pit u_yaw] equivalent to actuator changes ``d_omega``
    (4,) [rad/s], ``d_delta`` (2,) [rad]: the least-squares inverse of the linear mixer
    (:func:`tandemarm.model.plant.mixer`; exact where the change is in its range, e.g. any
    vane clipping or a symmetric rotor clipping). Zero where nothing was clipped."""
    mx = params.mixer
    a, b, c, d = d_omega
    return jnp.stack([(a + b + c + d) / (4 * mx.omega_alt), -0.5 * (d_delta[0] + d_delta[1])
                      / mx.delta_rol, (a + b - c - d) / (4 * mx.omega_pit),
                      (a - b + c - d) / (4 * mx.omega_yaw)])


def l1_block() -> Block:
    """``y, r_b, p_ref → u_ref, f_hat``: L1 loop (eq. 38) or pass-through (``enabled``).

    bp: ``l1`` (:class:`~tandemarm.control.l1.L1Params`), ``enabled`` (0 or 1),
    ``x_trim9`` (9,) trim of x_b, ``u_ref_max`` (4,) bound on the inner loop's reference
    [m/s, m/s, m/s, rad/s] (``inf``: none); the predictor takes the bounded command.
    ``sat_aware`` (0 or 1): with 1 the predictor also takes the command the actuators'
    limits will clip this sample (docs/simulation.md, "Actuator-aware predictor"), which it
    computes with the ``inner`` block's own parameters (the block :attr:`~Block.reads`
    them: ``Kb``, ``Kf``, ``Kf_inv``, ...).
    """
    from tandemarm.control import l1  # lazy (heavy): python-control, SciPy's signal

    def init(params, bp):
        return l1.init(bp["l1"])

    def step(params, bp, state, s):
        xb = _xb(s["y"], bp, s["p_ref"][3])
        st, u_ad = l1.step(bp["l1"], state, xb, s["r_b"])
        # reference limiter with the limited command in the predictor (anti-windup: the
        # state predictor (31) is driven by what the inner loop actually receives)
        lim = bp["u_ref_max"]
        u_cl = jnp.clip(u_ad, -lim, lim)
        # actuator-aware predictor: what the actuators' limits will take off the inner loop's
        # command this sample (the same mixer and clipping as the actuator block, mapped back
        # to u_b), as a known input of the nominal loop: B Δu_b = B_ad K_f⁻¹ Δu_b
        inner = bp["inner"]
        om, de, om_c, de_c = mix_and_clip(params, _inner_command(inner, xb, u_cl))
        du_b = mixer_deficit(params, om_c - om, de_c - de)
        du_ref = bp["sat_aware"] * (inner["Kf_inv"] @ du_b)
        st = st._replace(x_bar=st.x_bar + bp["l1"].PhiB @ (u_cl - u_ad + du_ref), u=u_cl)
        e = bp["enabled"]
        u_ref = e * u_cl + (1.0 - e) * jnp.clip(s["r_b"], -lim, lim)
        return st, {"u_ref": u_ref, "f_hat": st.f_hat * e}

    return Block("l1", ("y", "r_b", "p_ref"), ("u_ref", "f_hat"), init, step, reads=("inner",))


def inner_block() -> Block:
    """``y, u_ref, p_ref → u_b``: static H∞ loop of eq. (24) about the trim.

    bp: ``Kb`` (4, 9), ``Kf`` (4, 4), ``C`` (4, 9), ``ub_trim`` (4,), ``x_trim9`` (9,),
    ``Kf_inv`` (4, 4) (K_f⁻¹, for the ``l1`` block, which reads these parameters).
    """

    def init(params, bp):
        return ()

    def step(params, bp, state, s):
        return state, {"u_b": _inner_command(bp, _xb(s["y"], bp, s["p_ref"][3]), s["u_ref"])}

    return Block("inner", ("y", "u_ref", "p_ref"), ("u_b",), init, step)


def arm_block() -> Block:
    """``y, q_ref, payload_est → tau_cmd``: computed-torque PID (:mod:`tandemarm.control.arm`).

    bp: a :class:`~tandemarm.control.arm.ComputedTorque`; its payload is replaced by the
    ``payload_est`` signal [kg] (what the controller is told is in the gripper).
    """

    def init(params, bp):
        return bp.init(params)

    def step(params, bp, state, s):
        ct = dataclasses.replace(bp, payload=s["payload_est"])
        st, tau = ct.step(params, state, s["y"], s["q_ref"])
        return st, {"tau_cmd": tau}

    return Block("arm", ("y", "q_ref", "payload_est"), ("tau_cmd",), init, step)


#: The composite loop's (the paper's controllers ignore ``ee_ref``, ``ee_mode`` and
#: ``imu_noise``).
COMPOSITE_EXOGENOUS = SCENARIO_EXOGENOUS


@functools.lru_cache(maxsize=16)
def composite_loop(ts: float = 0.01, delay: int = 0, n_sub: int | None = None) -> Loop:
    """The composite closed loop of the paper (module docstring), cached per structure.

    Exogenous signals (one row per sample): :data:`SCENARIO_EXOGENOUS`.
    """
    blocks = [sensor_block(delay), outer_block(), l1_block(), inner_block(), arm_block(),
              actuator_block()]
    return Loop(blocks, COMPOSITE_EXOGENOUS, ts=ts, n_sub=n_sub, optional=SCENARIO_OPTIONAL)


#: Bound on the inner loop's references [u, v, w in m/s, r in rad/s] (``l1`` block). The
#: outer PD never asks for more than ~1 in the scenarios; the bound binds only when the L1
#: loop does: without it the AC loses control in light Dryden gusts (scenario 3.3, at 4.8 s,
#: its lateral reference reaching 4.4 m/s), with it the AC stays in the envelope.
U_REF_MAX = (2.0, 2.0, 2.0, 2.0)
#: Whether the L1 predictor takes the actuators' clipping as a known input (``l1`` block;
#: docs/simulation.md, "Actuator-aware predictor"; not in the paper). Over seeds 0–6 of
#: scenario 2 it leaves the runs without clipping unchanged, cuts the AC's lateral RMSE of
#: seed 3 from 0.51 to 0.37 m and keeps seed 5 in control (lost without it).
SAT_AWARE = True


def composite_block_params(design, *, adaptive: bool, arm=None,
                           u_ref_max=U_REF_MAX, sat_aware: bool = SAT_AWARE
                           ) -> dict[str, Any]:
    """Block parameters of :func:`composite_loop` from a
    :class:`~tandemarm.control.composite.CompositeDesign`.

    Parameters
    ----------
    design : CompositeDesign
    adaptive : bool
        True: the L1 loop is in the loop (AC); False: the basic controller (BC).
    arm : ComputedTorque, optional
        Arm controller; default :func:`tandemarm.control.arm.computed_torque` at the design's
        sample time.
    u_ref_max : float or (4,)
        Bound on the inner loop's reference (``l1`` block), default :data:`U_REF_MAX`;
        ``numpy.inf`` for none.
    sat_aware : bool
        Whether the L1 predictor takes the actuators' clipping as a known input (default
        :data:`SAT_AWARE`); False is the L1 loop of eqs 29–56 as printed.
    """
    f = np.asarray  # NumPy leaves: JAX's asarray compiles a program per shape, eagerly
    xt9 = f(np.asarray(design.x_trim)[list(XB_INDEX)])
    inner = {"Kb": f(design.Kb), "Kf": f(design.Kf), "C": f(design.C),
             "ub_trim": f(design.ub_trim), "x_trim9": xt9,
             "Kf_inv": f(np.linalg.inv(np.asarray(design.Kf, float)))}
    return {
        "outer": {"kp": f(design.kp), "kd": f(design.kd), "tau_d": f(design.tau_d),
                  "a": f(math.exp(-design.ts / design.tau_d))},
        "l1": {"l1": design.l1_params(), "enabled": f(1.0 if adaptive else 0.0),
               "x_trim9": xt9, "u_ref_max": f(np.broadcast_to(np.asarray(u_ref_max, float),
                                                              (4,))),
               "sat_aware": f(1.0 if sat_aware else 0.0)},
        "inner": inner,
        "arm": arm if arm is not None else computed_torque(ts=design.ts),
    }
