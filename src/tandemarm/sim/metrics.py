"""Quantities derived from closed-loop runs and the figures of merit of section 4.

* :func:`derived`: the gripper position in the earth frame, the arm's true disturbance on
  the vehicle and the lumped disturbance of the L1 loop's nominal model (for Fig. 19);
* :func:`step_response`: rise, response (±5 %) and settling (±2 %) times, overshoot and
  steady-state error of a step;
* :func:`scenario_metrics`: the JSON-ready metrics of one scenario (Table 3 RMSE, step
  figures, end-effector error statistics, actuator limits hit).

The arm's disturbance (eq. 29's ``f`` due to the arm): with the plant's exact accelerations
ν̇ at each sample, the generalized force of the whole system is ``rnea(q, ν, ν̇, g_b)``; its
base part minus the vehicle's own rigid-body terms ``[m_b (v̇ + ω × v − g_b), I_b ω̇ +
ω × I_b ω]`` is the wrench the vehicle exerts on the arm, so the arm's wrench on the vehicle
is its negative. As accelerations (:func:`tandemarm.control.l1.wrench_to_f`: ``F/(m_b + m_arm)``,
``I_b⁻¹ M``) and relative to its value at the trim (the hover trim already carries the arm at
rest), it is ``f_arm``. The L1 loop estimates more than that: everything its nominal model
(eq. 29 on the design's linear model) misses, ``f_lumped = ẋ_b − (A_ad x_b + B_ad u_ref)`` on
the kept states, which is what ``f̂`` converges to.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from tandemarm import xla
from tandemarm.model import multibody as mb
from tandemarm.model.actuators import joint_torque_limits
from tandemarm.model.multibody import end_effector
from tandemarm.model.plant import Env, mixer, plant_actuated
from tandemarm.model.rotations import euler_to_rotation
from tandemarm.params import Params
from tandemarm.published import PAPER_CLAIMS
from tandemarm.sim.closed_loop import XB_INDEX
from tandemarm.sim.envelope import LOST_CONTROL, trajectory_exit

__all__ = [
    "LOST_ATTITUDE_DEG",
    "LOST_DISTANCE_M",
    "derived",
    "describe_lost",
    "gripper_world",
    "gripper_world_batch",
    "lost_control",
    "lost_runs",
    "per_sample_batch",
    "push_response",
    "rmse",
    "scenario_metrics",
    "step_response",
    "warm_per_sample_batch",
]

_L1_STATES = ("u", "v", "w", "p", "q", "r", "phi", "theta")


def _ee_world(params: Params, x):
    R = euler_to_rotation(x[3], x[4], x[5])
    return x[0:3] + R @ end_effector(params.arm, x[12:15])


def _derivatives(params: Params, x, omega, delta, tau, wind, payload):
    lo, hi = joint_torque_limits(params, x[15:18])
    xdot = plant_actuated(params, x, omega, delta, jnp.clip(tau, lo, hi), Env(wind, payload))[0]
    R = euler_to_rotation(x[3], x[4], x[5])
    g_b = R.T @ jnp.array([0.0, 0.0, params.env.g])
    nu = jnp.concatenate([x[6:12], x[15:18]])
    nudot = jnp.concatenate([xdot[6:12], xdot[15:18]])
    Q = mb.rnea(params, x[12:15], nu, nudot, g_b, payload)
    v, w = x[6:9], x[9:12]
    m_b = params.vehicle.mass
    I_b = jnp.asarray(params.vehicle.inertia)
    F_veh = m_b * (xdot[6:9] + jnp.cross(w, v) - g_b)
    M_veh = I_b @ xdot[9:12] + jnp.cross(w, I_b @ w)
    F_arm, M_arm = -(Q[0:3] - F_veh), -(Q[3:6] - M_veh)
    return xdot, F_arm, M_arm


def _trim_inputs(params: Params, xt, ub):
    """Rotor speeds, vane angles and joint holding torques at the hover trim (arm at rest)."""
    om, de = mixer(params, ub)
    R = euler_to_rotation(xt[3], xt[4], xt[5])
    g_b = R.T @ jnp.array([0.0, 0.0, params.env.g])
    tau = mb.rnea(params, xt[12:15], jnp.zeros(9), jnp.zeros(9), g_b, 0.0)[6:9]
    return om, de, tau


@jax.jit
def _per_sample(params: Params, x, omega, delta, tau, wind, payload, x_trim, ub_trim):
    """Gripper position, ẋ and the arm's wrench at every sample, and the arm's wrench
    (F0, M0) at the hover trim ``x_trim, ub_trim`` (arm at rest, holding torques) as one more
    sample of the same vmapped kernel (one compilation)."""
    ee = jax.vmap(lambda s: _ee_world(params, s))(x)
    om0, de0, tau0 = _trim_inputs(params, x_trim, ub_trim)
    cat = lambda a, a0: jnp.concatenate([a, a0[None]])  # noqa: E731
    xdot, F, M = jax.vmap(lambda *a: _derivatives(params, *a))(
        cat(x, x_trim), cat(omega, om0), cat(delta, de0), cat(tau, tau0),
        cat(wind, jnp.zeros(3)), cat(payload, jnp.zeros(())))
    return ee, xdot[:-1], F[:-1], M[:-1], F[-1], M[-1]


@jax.jit
@jax.jit
def gripper_world(params: Params, x):
    """Gripper position in the earth frame [m], (N, 3), of one run's states ``x`` (N, 18)
    (compiled: one program per run length, where op-by-op it cost 14 ms per 60 s run)."""
    return jax.vmap(lambda s: _ee_world(params, s))(x)


@jax.jit
def gripper_world_batch(params: Params, x):
    """Gripper position in the earth frame [m], (B, N, 3), of runs ``x`` (B, N, 18) flown by
    one vehicle each: ``params``' leaves stacked along the runs
    (:func:`tandemarm.sim.closed_loop.stack_params`)."""
    return jax.vmap(lambda p, xs: jax.vmap(lambda s: _ee_world(p, s))(xs))(params, x)


#: Samples per call of the per-sample kernel (:func:`_call_per_sample`). The kernel is the
#: same computation at every sample, so the samples of any batch (runs × length) are cut
#: into pieces of this many, the last one padded by repeating its last sample: one compiled
#: program serves every batch shape and run length, where each shape compiled its own
#: before (8-17 s each on the 2-core machine: each batch of :func:`~tandemarm.sim.scenarios.
#: run_scenarios` -- a scenario call, a controller group -- and a run's :func:`derived`
#: without ``pre``). 2048 keeps the padding of a 60 s scenario-2 batch (2 × 6000 samples) at
#: 2.4 % and a call's dispatch small against its work.
KERNEL_SAMPLES = 2048


def _padded(a: np.ndarray, k: int) -> np.ndarray:
    """``a`` (m ≤ k rows) extended to ``k`` rows by repeating its last row (zeros if empty)."""
    if len(a) == k:
        return a
    last = a[-1:] if len(a) else np.zeros((1, *a.shape[1:]))
    return np.concatenate([a, np.repeat(last, k - len(a), axis=0)])


def _call_per_sample(params: Params, x, omega, delta, tau, wind, payload, x_trim, ub_trim):
    """:func:`_per_sample` over any number of samples, in pieces of :data:`KERNEL_SAMPLES`
    (one compiled shape), by way of the exported-program cache (:func:`tandemarm.xla.
    exported`: a later process skips its tracing, 1-2 s of a CLI start)."""
    per = [np.asarray(a, dtype=float) for a in (x, omega, delta, tau, wind, payload)]
    n = per[0].shape[0]
    k = KERNEL_SAMPLES
    pieces, trim = [], None
    for a in range(0, max(n, 1), k):
        args = (params, *(_padded(v[a:a + k], k) for v in per), x_trim, ub_trim)
        prog = xla.exported("per_sample", _per_sample, args)
        out = _per_sample(*args) if prog is None else prog[0](*prog[1])
        pieces.append([np.asarray(o) for o in out[:4]])
        trim = trim or (out[4], out[5])
    per_out = [np.concatenate(p, axis=0)[:n] for p in zip(*pieces, strict=True)]
    return (*per_out, *trim)


def _to_f(params: Params, F, M):
    m_v = float(params.vehicle.mass) + float(np.sum(params.arm.link_mass))
    alpha = np.linalg.solve(np.asarray(params.vehicle.inertia, float), np.asarray(M).T).T
    return np.concatenate([np.asarray(F) / m_v, alpha, np.zeros((len(F), 2))], axis=1)


def per_sample_batch(params: Params, design, x, signals: dict[str, np.ndarray]):
    """:func:`derived`'s per-sample kernels for a whole batch at once (one compilation):
    ``x`` (B, N(+1), 18) and the signals (B, N, …) → ``(ee, xdot, F_arm, M_arm)``, (B, N, …),
    and ``(F0, M0)``, the arm's wrench at ``design``'s trim.

    Returns
    -------
    per_run : tuple of 4 arrays
    trim : tuple of 2 arrays
    """
    b, n = signals["omega"].shape[:2]

    def flat(a):
        a = np.asarray(a)[:, :n]
        return a.reshape(b * n, *a.shape[2:])

    *out, F0, M0 = _call_per_sample(
        params, flat(x), *(flat(signals[k]) for k in ("omega", "delta", "tau", "wind",
                                                      "payload")),
        np.asarray(design.x_trim, float), np.asarray(design.ub_trim, float))
    return (tuple(np.asarray(o).reshape(b, n, *o.shape[1:]) for o in out),
            (np.asarray(F0), np.asarray(M0)))


def warm_per_sample_batch(params: Params) -> None:
    """Compile :func:`per_sample_batch`'s kernel into this process's in-memory cache by
    calling it once on one piece of zeros (the kernel has one shape whatever the batch's,
    :data:`KERNEL_SAMPLES`): run in a thread beside the loop's own compilation
    (:func:`tandemarm.sim.scenarios.run_scenarios` and ``compile_scenarios``), so the two
    compile at once on two cores; a later :func:`per_sample_batch` in this process compiles
    nothing. An error is left to that call, which raises it again."""
    k = KERNEL_SAMPLES
    try:  # x, omega, delta, tau, wind, payload; x_trim, ub_trim
        _call_per_sample(params, np.zeros((k, 18)), np.zeros((k, 4)), np.zeros((k, 2)),
                         np.zeros((k, 3)), np.zeros((k, 3)), np.zeros(k), np.zeros(18),
                         np.zeros(4))
    except Exception:  # a warm-up: the real call after the run raises it again
        pass


def derived(params: Params, design, tr: dict[str, np.ndarray], pre=None
            ) -> dict[str, np.ndarray]:
    """Derived records of one run (module docstring): ``ee`` (N, 3) gripper in the earth
    frame [m], ``f_arm`` and ``f_lumped`` (N, 8) [m/s², rad/s², rad/s] on
    [u v w p q r φ θ], ``xdot`` (N, 18). ``pre``: ``(this run's slice of the first item,
    the second item)`` of :func:`per_sample_batch` (computed here if None)."""
    n = tr["t"].shape[0]
    if pre is None:
        f = lambda a: np.asarray(a, float)  # noqa: E731  (NumPy: no eager JAX op per shape)
        *per, F0, M0 = _call_per_sample(
            params, f(tr["x"][:n]), f(tr["omega"]), f(tr["delta"]), f(tr["tau"]),
            f(tr["wind"]), f(tr["payload"]), f(design.x_trim), f(design.ub_trim))
        pre = (per, (F0, M0))
    (ee, xdot, F, M), (F0, M0) = ((np.asarray(a)[:n] for a in pre[0]), pre[1])
    f_arm = _to_f(params, np.asarray(F) - np.asarray(F0), np.asarray(M) - np.asarray(M0))
    out = {"ee": np.asarray(ee), "f_arm": f_arm, "xdot": np.asarray(xdot)}
    l1 = getattr(design, "l1", None) or {}
    if "A_ad" in l1 and "u_ref" in tr:
        idx = [XB_INDEX[i] for i in l1["keep"]]
        xb = np.asarray(tr["x"][:n])[:, idx] - np.asarray(design.x_trim)[idx]
        xbd = np.asarray(xdot)[:, idx]
        A, B = np.asarray(l1["A_ad"]), np.asarray(l1["B_ad"])
        out["f_lumped"] = xbd - xb @ A.T - np.asarray(tr["u_ref"]) @ B.T
    return out


#: deg, |φ| or |θ| beyond this: the vehicle has lost control (:data:`tandemarm.sim.envelope.
#: LOST_CONTROL`, where the reason for the number is)
LOST_ATTITUDE_DEG = LOST_CONTROL.tilt_deg
#: m from the origin (Euclidean): likewise
LOST_DISTANCE_M = LOST_CONTROL.distance_m


def lost_control(tr: Mapping[str, np.ndarray]) -> float | None:
    """First time [s] the run left the flight envelope :data:`tandemarm.sim.envelope.
    LOST_CONTROL` (non-finite state, |φ| or |θ| > :data:`LOST_ATTITUDE_DEG`, or farther
    than :data:`LOST_DISTANCE_M` from the origin, judged on the state at each sample), else
    None (:func:`tandemarm.sim.envelope.trajectory_exit`)."""
    ex = trajectory_exit(tr, LOST_CONTROL)
    return None if ex is None else float(tr["t"][ex.index])


def lost_runs(metrics: Mapping[str, Mapping[str, Any]]) -> list[tuple[str, str, str, float]]:
    """Every run that lost control (:func:`lost_control`) in ``metrics`` (by scenario, as
    :func:`scenario_metrics` returns): (scenario, run label, controller, time [s])."""
    out = []
    for name, m in metrics.items():
        for label, per in (m.get("runs") or {}).items():
            for c, r in per.items():
                lim = r.get("limits") if isinstance(r, Mapping) else None
                if lim and lim.get("lost_control"):
                    out.append((name, label, c, float(lim["lost_control_at_s"])))
    return out


def describe_lost(lost: list[tuple[str, str, str, float]]) -> str:
    """:func:`lost_runs`' runs in one line: "scenario run controller at t s; …"."""
    return "; ".join(f"{n} {lab} {c} at {t:.2f} s" for n, lab, c, t in lost)


def rmse(e: np.ndarray, axis: int = 0) -> np.ndarray:
    """Root mean square along ``axis``."""
    return np.sqrt(np.mean(np.square(e), axis=axis))


def step_response(t: np.ndarray, y: np.ndarray, t_step: float, y0: float, amp: float
                  ) -> dict[str, float]:
    """Figures of a step of ``amp`` at ``t_step`` from ``y0``: rise 10→90 %, response
    (last entry into ±5 %) and settling (±2 %) times after the step [s], overshoot [%],
    steady-state error (mean of the last 2 s, in y's units)."""
    m = t >= t_step
    tt, yn = t[m] - t_step, (y[m] - y0) / amp
    e = 1.0 - yn

    def last_entry(band):
        out = np.nonzero(np.abs(e) > band)[0]
        if not out.size:
            return 0.0
        return float(tt[out[-1] + 1]) if out[-1] + 1 < tt.size else math.inf

    def first(level):
        k = np.nonzero(yn >= level)[0]
        return float(tt[k[0]]) if k.size else math.inf

    tail = t >= t[-1] - 2.0
    return {"rise_time_s": first(0.9) - first(0.1), "response_time_5pct_s": last_entry(0.05),
            "settling_time_2pct_s": last_entry(0.02),
            "overshoot_pct": max(0.0, float(yn.max() - 1.0) * 100.0),
            "steady_state_error": float(np.mean(amp + y0 - y[tail]))}


def _limits(params: Params, tr: dict[str, np.ndarray]) -> dict[str, Any]:
    t = tr["t"]
    out: dict[str, Any] = {}
    for k in ("sat_omega", "sat_delta", "sat_tau", "sat_speed"):
        if k not in tr:
            continue
        hit = np.any(tr[k] > 0, axis=-1)
        out[k.replace("sat_", "") + "_saturated_fraction"] = float(hit.mean())
        out[k.replace("sat_", "") + "_first_saturated_s"] = (float(t[np.argmax(hit)])
                                                              if hit.any() else None)
    qd = np.abs(tr["x"][:-1, 15:18])
    out["joint_speed_max_rad_s"] = float(qd.max())
    out["joint_speed_limit_rad_s"] = float(params.joint.speed_max)
    out["rotor_speed_max_rpm"] = float(tr["omega"].max() * 30 / math.pi)
    out["rotor_speed_min_rpm"] = float(tr["omega"].min() * 30 / math.pi)
    out["vane_max_deg"] = float(np.degrees(np.abs(tr["delta"]).max()))
    out["attitude_max_deg"] = float(np.degrees(np.abs(tr["x"][:, 3:5]).max()))
    if "gov_dev" in tr:  # the whole-body controller's posture governor
        dev = np.asarray(tr["gov_dev"])
        out["governor_reshaped_fraction"] = float(np.mean(dev > 1e-6))
        out["governor_rms_change_deg"] = float(np.degrees(rmse(dev)))
        out["governor_max_change_deg"] = float(np.degrees(dev.max()))
    if "alloc_short" in tr:  # requested moment the allocation could not give
        sh = np.abs(np.asarray(tr["alloc_short"])[:, 1])
        out["roll_moment_short_fraction"] = float(np.mean(sh > 0.01))
        out["roll_moment_short_max_Nm"] = float(sh.max())
    out["finite"] = bool(np.all(tr["ok"]))
    lost = lost_control(tr)
    out["lost_control"] = lost is not None
    out["lost_control_at_s"] = lost
    return out


def scenario_metrics(params: Params, sc, traj: dict, controllers) -> dict[str, Any]:
    """JSON-ready metrics of one scenario (module docstring) with the paper's claims.

    Scenario 1's steps (axis, amplitude) and their time are read from ``sc.info`` (``steps``,
    ``step_time_s``): the scenario is data, and this module does not import its builder."""
    steps = [(str(a), float(amp)) for a, amp in sc.info.get("steps", ())]
    m: dict[str, Any] = {"scenario": sc.name, "title": sc.title, "duration_s": sc.duration,
                         "info": sc.info, "runs": {}}
    for (label, c), tr in traj.items():
        r: dict[str, Any] = {}
        x = tr["x"][:-1]
        t = tr["t"]
        pref = tr["p_ref"]
        e = np.stack([pref[:, 0] - x[:, 0], pref[:, 1] - x[:, 1], pref[:, 2] - x[:, 2],
                      np.angle(np.exp(1j * (pref[:, 3] - x[:, 5])))], axis=1)
        r["rmse"] = dict(zip(("x", "y", "z"), rmse(e[:, :3]).tolist(), strict=True))
        r["rmse"]["psi_deg"] = float(np.degrees(rmse(e[:, 3])))
        r["max_abs_error"] = dict(zip(("x", "y", "z"), np.abs(e[:, :3]).max(0).tolist(),
                                      strict=True))
        r["max_abs_error"]["psi_deg"] = float(np.degrees(np.abs(e[:, 3]).max()))
        if sc.name == "1":
            ax, amp = next(s for s in steps if label.startswith(s[0] + " "))
            y = x[:, 5] if ax == "psi" else x[:, "xyz".index(ax)]
            r["step"] = step_response(t, y, float(sc.info["step_time_s"]), float(y[0]), amp)
            r["step"]["axis"], r["step"]["amplitude"] = ax, amp
            if ax == "psi":
                r["step"]["steady_state_error"] = math.degrees(r["step"]["steady_state_error"])
        if "ee_ref" in tr:
            ee_e = tr["ee"] - tr["ee_ref"]
            r["ee_error"] = {"rms_m": dict(zip("xyz", rmse(ee_e).tolist(), strict=True)),
                             "max_abs_m": dict(zip("xyz", np.abs(ee_e).max(0).tolist(),
                                                   strict=True)),
                             "max_norm_m": float(np.linalg.norm(ee_e, axis=1).max()),
                             "rms_norm_m": float(rmse(np.linalg.norm(ee_e, axis=1)))}
        if "wind" in tr and np.any(tr["wind"][:, 0:2] != 0.0):
            # the gusts the vehicle met: horizontal, and across its heading (the side the
            # vanes must hold, docs/wbc.md)
            wh = tr["wind"][:, 0:2]
            side = -np.sin(x[:, 5]) * wh[:, 0] + np.cos(x[:, 5]) * wh[:, 1]
            r["wind"] = {"max_horizontal_m_s": float(np.linalg.norm(wh, axis=1).max()),
                         "max_side_m_s": float(np.abs(side).max()),
                         "rms_side_m_s": float(rmse(side))}
        if sc.name == "4":
            r["push"] = push_response(t, tr["ee"] - tr["ee_ref"], sc.info["push_on_s"],
                                      sc.info["push_off_s"])
        if c == "ac" and "f_lumped" in tr:
            fe = tr["f_hat"] - tr["f_lumped"]
            skip = t >= 1.0
            r["disturbance"] = {
                "states": list(_L1_STATES),
                "rms_f_hat": rmse(tr["f_hat"][skip]).tolist(),
                "rms_f_lumped": rmse(tr["f_lumped"][skip]).tolist(),
                "rms_f_arm": rmse(tr["f_arm"][skip]).tolist(),
                "rms_estimation_error": rmse(fe[skip]).tolist()}
        r["limits"] = _limits(params, tr)
        m["runs"].setdefault(label, {})[c] = r
    if sc.name == "2":
        lab = sc.runs[0].label
        m["table3"] = {"ours": {c: m["runs"][lab][c]["rmse"] for c in controllers},
                       "paper": PAPER_CLAIMS["table3_rmse"]}
        if set(controllers) >= {"bc", "ac"}:
            o = m["table3"]["ours"]
            m["table3"]["ac_over_bc"] = {k: o["ac"][k] / o["bc"][k] for k in o["bc"]}
    if sc.name == "1":
        m["response_time_5pct_s"] = {
            c: {s[0]: m["runs"][f"{s[0]} step"][c]["step"]["response_time_5pct_s"]
                for s in steps} for c in controllers}
        m["paper_response_s"] = PAPER_CLAIMS["scenario1_response_s"]
    if sc.name.startswith("3") or sc.name == "4":
        m["ee_error_max_norm_m"] = {c: m["runs"][sc.runs[0].label][c]["ee_error"]["max_norm_m"]
                                    for c in controllers}
        m["paper_ee_error_m"] = PAPER_CLAIMS["scenario3_ee_error_m"].get(sc.name)
    if sc.name == "4":
        m["push"] = {lab: {c: m["runs"][lab][c]["push"] for c in controllers}
                     for lab in (r.label for r in sc.runs)}
        m["ee_error_max_norm_m"] = {
            c: max(m["runs"][r.label][c]["ee_error"]["max_norm_m"] for r in sc.runs)
            for c in controllers}
    return m


PUSH_BAND_M = 0.005  # m, scenario 4: "back within 5 mm"


def push_response(t: np.ndarray, e: np.ndarray, t_on: float, t_off: float,
                  band: float = PUSH_BAND_M) -> dict[str, float]:
    """Figures of the gripper's response to a push held from ``t_on`` to ``t_off`` [s]:
    the largest displacement |e| [m] while pushed and after the release, and the recovery
    times [s] after the onset and after the release (last exit from the ``band``; ∞ if it
    never returns, 0 if it never leaves)."""
    n = np.linalg.norm(e, axis=1)

    def part(lo, hi):
        m = (t >= lo) & (t < hi)
        tt, nn = t[m], n[m]
        out = np.nonzero(nn > band)[0]
        if not out.size:
            rec = 0.0
        elif out[-1] + 1 < tt.size:
            rec = float(tt[out[-1] + 1] - lo)
        else:
            rec = math.inf
        return float(nn.max()) if nn.size else math.nan, rec

    d_on, r_on = part(t_on, t_off)
    d_off, r_off = part(t_off, t[-1] + 1e-9)
    before = n[t < t_on]
    return {"max_displacement_m": d_on, "recovery_s": r_on,
            "max_displacement_release_m": d_off, "recovery_release_s": r_off,
            "error_before_m": float(before.max()) if before.size else math.nan,
            "band_m": band}


def get_nested(d: Any, *keys: Any) -> Any:
    """``d[k1][k2]…`` through nested mappings (a metrics dict), or None where a key is
    missing."""
    for k in keys:
        if not isinstance(d, Mapping) or k not in d:
            return None
        d = d[k]
    return d
