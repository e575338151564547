"""Stability margins of the whole-body controller on a linear model of the sampled loop.

The controller (:mod:`tandemarm.control.wbc`) is nonlinear and runs at the sample time T_s
with its estimator; its margins are those of the loop it closes around the vehicle, broken
at the plant's inputs. :func:`linear_loop` builds that loop exactly as the simulation runs
it — the same block functions (:mod:`tandemarm.sim.wbc_loop`) — linearised at a steady
hover by forward-mode differentiation (JAX), with the plant replaced by a discrete linear
model:

    x_{k+1} = Φ x_k + Γ d_k            (the plant, zero-order hold over T_s)
    s_{k+1} = S(s_k, x_k),  u_k = K(s_k, x_k)   (IMU, estimator and controller states s)

broken at d = [u_b (4), τ (3)]: L(z) = −K(z) P(z) is the transfer from d to the command u
with the loop open. The plant's model (``model``) is

``"central"`` (the design model)
    central differences of the nonlinear plant over amplitudes of flight
    (:data:`AMPLITUDES`: 0.3 m/s, 0.1 rad/s, 0.02 rad, 0.02 in u_b, 0.05 N m): the ducts'
    inflow model has no derivative at zero airspeed (docs/paper-audit.md finding 18), and the
    one-sided Jacobian at hover understates the edgewise momentum drag by 1.42× (lateral)
    and the gust force and moment alike; the central difference is the slope the vehicle
    sees in small-amplitude flight (it moves by under 1 % from 0.1 to 1 m/s);
``"jacobian"``
    the forward-mode Jacobian at hover (the one-sided limit of the design of eqs 16–17).

:func:`margins` maps the discrete loop to continuous time by the inverse bilinear (Tustin)
transform, which maps the unit circle onto the imaginary axis one to one (frequencies warped,
gains and phases kept), so :func:`tandemarm.control.analysis.loop_margins` gives the exact
discrete-time margins: loop-at-a-time gain, phase and disk margins for every input, and the
simultaneous disk margin of the four vehicle inputs.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from tandemarm import xla
from tandemarm.model import multibody as mb
from tandemarm.model.multibody import end_effector
from tandemarm.model.plant import Env, plant
from tandemarm.model.rotations import euler_to_rotation
from tandemarm.sim.closed_loop import imu_block
from tandemarm.sim.wbc_loop import estimator_block, wbc_block, wbc_block_params

__all__ = ["AMPLITUDES", "INPUTS", "linear_loop", "margins", "plant_model", "tustin_to_ct"]

INPUTS = ("u_alt", "u_rol", "u_pit", "u_yaw", "tau_1", "tau_2", "tau_3")
#: Central-difference amplitudes per state group and input (module docstring).
AMPLITUDES = {"position": 0.05, "attitude": 0.02, "velocity": 0.3, "rate": 0.1,
              "joint": 0.02, "joint_rate": 0.1, "u_b": 0.02, "tau": 0.05}


#: The controller's blocks, in the closed loop's order (:mod:`tandemarm.sim.wbc_loop`).
_BLOCKS = (imu_block(0), estimator_block(), wbc_block())


def _calm_plant(params, x, u):
    """The plant's ẋ (18,) with torque-driven joints, no wind and no payload."""
    return plant(params, x, u, Env.calm(), "torque")


def _calm_plant_program(params, args: tuple) -> Callable:
    """:func:`_calm_plant` with ``params`` fixed, compiled once per process and vehicle
    (:func:`tandemarm.xla.program`): ``f(x, u)``."""
    return xla.program("calm-plant", functools.partial(_calm_plant, params), args)


def plant_model(params, design, model: str = "central") -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time (A (18, 18), B (18, 7)) of the plant at the design's hover trim,
    inputs [u_b, τ] (torque-driven joints, no wind); ``model`` as the module docstring."""
    if model not in ("central", "jacobian"):
        raise ValueError(f"model = {model!r}: allowed 'central', 'jacobian'")
    x0 = jnp.asarray(design.x_trim, dtype=float)
    # the joints' holding torques at the trim (the arm at rest)
    R = euler_to_rotation(x0[3], x0[4], x0[5])
    g_b = R.T @ jnp.array([0.0, 0.0, params.env.g])
    tau0 = mb.rnea(params, x0[12:15], jnp.zeros(9), jnp.zeros(9), g_b, 0.0)[6:9]
    u0 = jnp.concatenate([jnp.asarray(design.ub_trim, dtype=float), tau0])
    if model == "jacobian":
        f = jax.jit(functools.partial(_calm_plant, params))
        A, B = jax.jacfwd(f, argnums=(0, 1))(x0, u0)
        return np.asarray(A), np.asarray(B)
    f = _calm_plant_program(params, (np.asarray(x0), np.asarray(u0)))
    a = AMPLITUDES
    hx = np.array([a["position"]] * 3 + [a["attitude"]] * 3 + [a["velocity"]] * 3
                  + [a["rate"]] * 3 + [a["joint"]] * 3 + [a["joint_rate"]] * 3)
    hu = np.array([a["u_b"]] * 4 + [a["tau"]] * 3)
    E = np.eye(18)
    A = np.stack([(np.asarray(f(x0 + hx[i] * E[i], u0)) - np.asarray(f(x0 - hx[i] * E[i], u0)))
                  / (2 * hx[i]) for i in range(18)], axis=1)
    Eu = np.eye(7)
    B = np.stack([(np.asarray(f(x0, u0 + hu[i] * Eu[i])) - np.asarray(f(x0, u0 - hu[i] * Eu[i])))
                  / (2 * hu[i]) for i in range(7)], axis=1)
    return A, B


def _zoh(A: np.ndarray, B: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    import scipy.linalg  # lazy (heavy): SciPy (~0.2 s), kept off the CLI's start

    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * ts, B * ts
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


def _control(params, bp: dict, exo: dict, states: dict, x):
    """One sample of the loop's controller blocks (IMU, estimator, WBC) at the plant state
    ``x`` (18,) with the plant output y = x: ``(new states, u = [u_b, τ_cmd] (7,))``."""
    sig = dict(exo)
    sig["x"] = x
    sig["y"] = x
    new = {}
    for b in _BLOCKS:
        st, outs = b.step(params, bp.get(b.name), states[b.name],
                          {k: sig[k] for k in b.inputs})
        new[b.name] = st
        sig.update(outs)
    return new, jnp.concatenate([sig["u_b"], sig["tau_cmd"]])


def _control_leaves(params, bp: dict, exo: dict, states: dict, x):
    """:func:`_control` with the new states as their leaves (a list: an exported program's
    outputs must be plain containers)."""
    new, u = _control(params, bp, exo, states, x)
    return jax.tree.leaves(new), u


def _control_program(params, bp: dict, args: tuple) -> Callable:
    """:func:`_control` with ``params`` and ``bp`` fixed, compiled once for both arm modes
    (the mode is an exogenous signal, an argument) by way of the exported-program cache
    (:func:`tandemarm.xla.program`): ``call(exo, states, x)`` for arguments shaped like
    ``args``."""
    treedef = jax.tree.structure(args[1])
    run = xla.program("wbc-control", functools.partial(_control_leaves, params, bp), args)

    def call(exo, states, x):
        leaves, u = run(exo, states, x)
        return jax.tree.unflatten(treedef, leaves), u

    return call


def linear_loop(params, design, *, mode: str = "joint", model: str = "central",
                settle_s: float = 20.0) -> dict[str, Any]:
    """The discrete loop (A, B, C) broken at the plant's inputs (module docstring).

    ``mode``: ``"joint"`` (the arm holds its joint reference) or ``"task"`` (the arm holds the
    gripper in the earth frame: scenario 3's mode). The blocks' states are taken at a steady
    hover: the loop is flown ``settle_s`` seconds at the trim first (filters converged).

    Returns
    -------
    dict
        ``A, B, C`` (discrete, D = 0), ``ts``, ``n_plant``, ``inputs``.
    """
    if mode not in ("joint", "task"):
        raise ValueError(f"mode = {mode!r}: allowed 'joint', 'task'")
    ts = float(design.ts)
    Ac, Bc = plant_model(params, design, model)
    Phi, Gam = _zoh(Ac, Bc, ts)
    bp = wbc_block_params(design)
    x0 = jnp.asarray(design.x_trim, dtype=float)
    ee = jnp.zeros(9)
    if mode == "task":
        ee = ee.at[0:3].set(x0[0:3] + end_effector(params.arm, x0[12:15]))
    q_ref = jnp.concatenate([x0[12:15], jnp.zeros(6)])
    exo = {"p_ref": x0[jnp.array([0, 1, 2, 5])], "q_ref": q_ref, "ee_ref": ee,
           "ee_mode": jnp.asarray(1.0 if mode == "task" else 0.0),
           "payload_est": jnp.asarray(0.0), "imu_noise": jnp.zeros(3)}
    names = [b.name for b in _BLOCKS]
    exo = jax.tree.map(lambda v: np.asarray(v, dtype=float), exo)
    x0 = np.asarray(x0)
    states = jax.tree.map(np.asarray, {b.name: b.init(params, bp.get(b.name)) for b in _BLOCKS})
    control = _control_program(params, bp, (exo, states, x0))
    # the blocks' states at a steady hover (filters converged): the same compiled step,
    # sample by sample
    for _ in range(round(settle_s / ts)):
        states = control(exo, states, x0)[0]
    leaves, treedef = jax.tree.flatten(jax.tree.map(np.asarray, states))
    is_f = [np.issubdtype(v.dtype, np.floating) for v in leaves]
    flat_s = np.concatenate([v.ravel() for v, k in zip(leaves, is_f, strict=True) if k])
    ns, nx = flat_s.size, 18

    def step(z: np.ndarray) -> np.ndarray:
        """[x, the float states] → [the float states after one sample, u]."""
        out, off = [], nx
        for v, k in zip(leaves, is_f, strict=True):
            if k:
                out.append(z[off:off + v.size].reshape(v.shape))
                off += v.size
            else:  # counters and flags: as settled
                out.append(v)
        new, u = control(exo, jax.tree.unflatten(treedef, out), z[:nx])
        new_l = jax.tree.leaves(new)
        return np.concatenate([np.ravel(v) for v, k in zip(new_l, is_f, strict=True) if k]
                              + [np.asarray(u)])

    # the Jacobian by central differences of the compiled step (one compilation; forward-mode
    # differentiation of the whole controller compiles for many minutes): the step is smooth
    # at hover (no limit active), and a relative step of 1e-6 leaves errors near 1e-9
    z0 = np.concatenate([x0, flat_s])
    hz = 1e-6 * np.maximum(np.abs(z0), 1e-2)
    cols = []
    for i in range(z0.size):
        e = np.zeros_like(z0)
        e[i] = hz[i]
        cols.append((step(z0 + e) - step(z0 - e)) / (2 * hz[i]))
    J = np.stack(cols, axis=1)
    Js, Ju = J[:ns], J[ns:]
    n = nx + ns
    A = np.zeros((n, n))
    A[:nx, :nx] = Phi
    A[nx:, :] = Js
    B = np.zeros((n, 7))
    B[:nx] = Gam
    C = Ju
    # drop the block states no output depends on (counters, exact constants): keep the loop
    # minimal enough for the margin computations
    return {"A": A, "B": B, "C": C, "ts": ts, "n_plant": nx, "inputs": INPUTS,
            "blocks": names, "model": model, "mode": mode}


def tustin_to_ct(A, B, C, D, ts: float) -> tuple[np.ndarray, ...]:
    """Continuous-time system with the same frequency response on the imaginary axis as the
    discrete (A, B, C, D) on the unit circle, under z = (1 + s T/2)/(1 − s T/2) (the inverse
    bilinear transform): Ac = (2/T) (I + A)⁻¹ (A − I), Bc = (2/T) (I + A)⁻¹ B,
    Cc = −C (Ã − I) with Ã = (I + A)⁻¹ (A − I), Dc = D − C (I + A)⁻¹ B. Needs −1 ∉ eig(A)."""
    A, B, C, D = (np.asarray(M, float) for M in (A, B, C, D))
    n = A.shape[0]
    M = np.eye(n) + A
    At = np.linalg.solve(M, A - np.eye(n))
    Bt = np.linalg.solve(M, B)
    return (2.0 / ts) * At, (2.0 / ts) * Bt, -C @ (At - np.eye(n)), D - C @ Bt


def margins(lin: dict[str, Any], *, vehicle_only_multiloop: bool = True) -> dict[str, Any]:
    """Loop-at-a-time and multiloop margins of :func:`linear_loop`'s loop (module docstring),
    L = −K P (negative feedback); JSON-ready."""
    # lazy (heavy): python-control, SciPy's signal, kept off the CLI's start
    import control

    from tandemarm.control.analysis import loop_margins

    A, B, C = lin["A"], lin["B"], lin["C"]
    D = np.zeros((C.shape[0], B.shape[1]))
    # the loop is L = −(d → u): negative-feedback convention
    Ac, Bc, Cc, Dc = tustin_to_ct(A, B, -C, -D, lin["ts"])
    # remove the modes that are neither controllable nor observable (exact zeros from block
    # states that no signal reads) by a minimal realisation in continuous time
    sys = control.minreal(control.ss(Ac, Bc, Cc, Dc), verbose=False)
    # the discrete frequencies up to 0.999 of Nyquist, warped to the continuous equivalent
    T = lin["ts"]
    om = 2.0 / T * np.tan(np.logspace(-3, np.log10(0.999 * np.pi / T), 3000) * T / 2.0)
    mg = loop_margins(sys, names=list(lin["inputs"]), omega=om, multiloop=False)
    out = {"model": lin["model"], "mode": lin["mode"], "states": int(sys.nstates),
           "closed_loop_stable": bool(mg.closed_loop_stable), "channels": {}}
    w_warp = lambda w: 2.0 / lin["ts"] * np.arctan(w * lin["ts"] / 2.0)  # noqa: E731
    for ch in mg.channels:
        out["channels"][ch.name] = {
            "disk_gm_db": float(ch.disk_gm_db), "disk_pm_deg": float(ch.disk_pm_deg),
            "disk_alpha": float(ch.disk_alpha), "pm_deg": float(ch.pm_deg),
            "gm_upper_db": float(ch.gm_upper_db), "gm_lower_db": float(ch.gm_lower_db),
            "disk_omega_rad_s": float(w_warp(ch.disk_omega)) if np.isfinite(ch.disk_omega)
            else None,
            "crossovers_rad_s": [float(w_warp(w)) for w in ch.gain_crossover_freqs]}
    if vehicle_only_multiloop:
        # the arm's three loops closed (d_τ = u_τ), the four vehicle inputs varied together
        Acl = A + B[:, 4:7] @ C[4:7]
        Av, Bv, Cv, Dv = tustin_to_ct(Acl, B[:, :4], -C[:4], np.zeros((4, 4)), lin["ts"])
        sub = control.minreal(control.ss(Av, Bv, Cv, Dv), verbose=False)
        mv = loop_margins(sub, names=list(lin["inputs"][:4]), omega=om)
        out["multiloop_vehicle"] = {"disk_alpha": float(mv.multiloop_disk_alpha),
                                    "disk_gm_db": float(mv.multiloop_disk_gm_db),
                                    "disk_pm_deg": float(mv.multiloop_disk_pm_deg),
                                    "note": "the four vehicle inputs varied together, the "
                                            "arm's loops closed"}
    return out
