"""Fixed-step RK4 over ``lax.scan`` with a divergence check.

The plant step is fixed (docs/model.md has the step-size convergence study); inputs are
held constant over a step (zero-order hold), one input row per step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from tandemarm import xla
from tandemarm.model.multibody import ONE_FUNCTION_SOLVER
from tandemarm.model.plant import STATE_NAMES, plant
from tandemarm.sim.envelope import first_nonfinite

__all__ = ["BAD_STATE", "LANE_RUNS", "PLANT_DT", "RK4_A", "RK4_B", "SimulationDiverged",
           "check_finite",
           "integrate", "rk4_step", "simulate", "simulate_batch"]


PLANT_DT = 0.005
"""Default plant step [s]. With inputs held over a 10 ms controller period, RK4 at 5 ms stays
within 2e-8 (any state, SI units) of a 0.16 ms reference over 2 s of open-loop hover
(benchmarks/step_convergence.py, docs/model.md "Plant step size")."""


BAD_STATE = 1e6
"""Bound on every state component (SI units: m, rad, m/s, rad/s): beyond it a state is not
physical for this vehicle (MuJoCo's bad-state check does the same), and :func:`simulate`
stops there as it does at a non-finite one."""


class SimulationDiverged(RuntimeError):
    """The state became non-finite or left ±:data:`BAD_STATE`; ``time`` [s] and ``state`` are
    the last good ones."""

    def __init__(self, time: float, state: np.ndarray, names: tuple[str, ...] | None = None):
        self.time = time
        self.state = state
        names = names or tuple(f"x{i}" for i in range(len(state)))
        listing = ", ".join(f"{n}={v:.4g}" for n, v in zip(names, state, strict=True))
        super().__init__(f"simulation diverged after t = {time:.6g} s (state non-finite or "
                         f"beyond ±{BAD_STATE:g} in the next step); last good state: {listing}")


#: The classical Runge–Kutta tableau: stage i is evaluated at x + RK4_A[i]·dt·k_{i-1}, and the
#: step is x + dt/6·Σ RK4_B[i]·k_i, summed in the order k1 + 2k2 + 2k3 + k4.
RK4_A = (0.0, 0.5, 0.5, 1.0)
RK4_B = (1.0, 2.0, 2.0, 1.0)


def rk4_step(f: Callable[[Array, Array], Array], x: Array, u: Array, dt: float) -> Array:
    """One classical Runge–Kutta step of ẋ = f(x, u) with u held over the step.

    The four stages are one loop over a single traced evaluation of ``f`` (``lax.fori_loop``
    with static bounds, so ``jvp``/``grad``/``vmap`` go through it), not four inlined copies:
    the closed loop's program is 3× smaller and compiles 2–3.6× faster; a single run (one
    function) runs 1.2–1.4× faster, a batch of 16 as fast, larger batches (kernel by kernel)
    15–45 % slower (docs/simulation.md, "Speed"). The loop carries the last stage
    and the weighted sum, which it adds in the order of the written formula (0 + k1 + 2k2 +
    2k3 + k4); stage 1 is evaluated at x + 0·0 = x exactly.
    """
    dtype = jnp.result_type(x, float)
    a = jnp.asarray(RK4_A, dtype=dtype) * dt
    b = jnp.asarray(RK4_B, dtype=dtype)

    def stage(i, carry):
        k_prev, acc = carry
        k = f(x + a[i] * k_prev, u)
        return k, acc + b[i] * k

    zero = jnp.zeros(jnp.shape(x), dtype)
    _, acc = jax.lax.fori_loop(0, 4, stage, (zero, zero))
    return x + (dt / 6.0) * acc


def _scan(f: Callable[[Array, Array], Array], x0: Array, us: Array, dt: float):
    def body(carry, u):
        x, ok = carry
        xn = rk4_step(f, x, u, dt)
        fin = jnp.all(jnp.isfinite(xn)) & jnp.all(jnp.abs(xn) < BAD_STATE)
        ok_n = ok & fin
        x_keep = jnp.where(ok_n, xn, x)
        return (x_keep, ok_n), (x_keep, ok_n)

    (_, _), (xs, oks) = jax.lax.scan(body, (x0, jnp.array(True)), us)
    return xs, oks


def integrate(f: Callable[[Array, Array], Array], x0: Array, us: Array, dt: float
              ) -> tuple[Array, Array]:
    """Pure RK4 scan (jit/vmap-able): returns (trajectory (n+1, n_x), finite flags (n,)).

    The scan freezes at the last finite state once a step turns non-finite.
    """
    xs, oks = _scan(f, x0, us, dt)
    return jnp.concatenate([x0[None], xs], axis=0), oks


def check_finite(traj: Array, oks: Array, dt: float, names: tuple[str, ...] | None = None
                 ) -> None:
    """Raise :class:`SimulationDiverged` if any step of a run was non-finite
    (:func:`tandemarm.sim.envelope.first_nonfinite` of the flags ``oks``)."""
    k = first_nonfinite(oks)  # first failing step
    if k is not None:
        raise SimulationDiverged(k * dt, np.asarray(traj[k]), names)


@partial(jax.jit, static_argnames=("dt", "joint_mode", "solver"))
def _plant_run(params: Any, x0: Array, us: Array, env: Any, dt: float, joint_mode: str,
               solver: str):
    return integrate(lambda x, u: plant(params, x, u, env, joint_mode, solver), x0, us, dt)


#: Runs per call of :func:`simulate_batch`'s lanes: :data:`LANE_RUNS` runs one after the other
#: in one program (``lax.map`` of :func:`simulate`'s scan, the same bits), so a lane's Python
#: per call (≈ 0.6 ms with the transfers) is paid once for them; a batch's remainder, and a
#: batch with fewer such groups than lanes, runs one by one. 16 against 8: 2.54 against 3.05 µs
#: per trajectory-step for 256 trajectories of 200 steps on 2 cores (32: 2.59; medians of 4).
LANE_RUNS = 16


@partial(jax.jit, static_argnames=("dt", "joint_mode", "solver"))
def _plant_runs(params: Any, x0s: Array, uss: Array, env: Any, dt: float, joint_mode: str,
                solver: str):
    return jax.lax.map(lambda a: integrate(
        lambda x, u: plant(params, x, u, env, joint_mode, solver), a[0], a[1], dt), (x0s, uss))


def _checked(x0: Any, us: Any, dt: float) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`simulate`'s arguments checked: ``(x0, us, dt)`` as float arrays and a float."""
    try:
        dt_f = float(dt)
    except (TypeError, ValueError):
        raise ValueError(f"dt = {dt!r}: the plant step must be a number of seconds in "
                         "(0, 1]") from None
    if not (math.isfinite(dt_f) and 0.0 < dt_f <= 1.0):
        raise ValueError(f"dt = {dt!r} s: the plant step must be in (0, 1] s "
                         f"(default {PLANT_DT} s)")
    x0n = np.asarray(x0, dtype=float)
    if x0n.shape != (len(STATE_NAMES),):
        raise ValueError(f"x0 has shape {x0n.shape}; the state has {len(STATE_NAMES)} "
                         f"components ({', '.join(STATE_NAMES)})")
    bad = [n for n, v in zip(STATE_NAMES, x0n, strict=True) if not math.isfinite(v)]
    if bad:
        raise ValueError(f"the initial state is not finite in {', '.join(bad)}: a run cannot "
                         "start from NaN or inf")
    big = [n for n, v in zip(STATE_NAMES, x0n, strict=True) if abs(v) >= BAD_STATE]
    if big:
        raise ValueError(f"the initial state is beyond ±{BAD_STATE:g} in {', '.join(big)}")
    usn = np.asarray(us, dtype=float)
    if usn.ndim != 2 or usn.shape[0] < 1:
        raise ValueError(f"us has shape {usn.shape}: expected (n_steps ≥ 1, n_inputs)")
    # (a non-finite input is not refused here: the run stops there and reports its time and
    # the last good state, SimulationDiverged)
    return x0n, usn, dt_f


def _one_solver() -> str:
    # one trajectory's scan is one function where tandemarm's XLA option is in effect: there
    # the fenced block solve is the fastest (multibody.forward_dynamics)
    return ONE_FUNCTION_SOLVER if xla.in_effect() else "gauss-jordan"


def simulate(params: Any, x0: Any, us: Any, env: Any, dt: float, *,
             joint_mode: str = "torque", check: bool = True) -> Array:
    """Open-loop run of the plant from ``x0`` with one input row of ``us`` per step ``dt`` [s].

    Returns the trajectory (n_steps + 1, 18) including ``x0``. Compiled once per shape,
    ``dt`` and ``joint_mode``; ``params`` and ``env`` are traced. With ``check`` a
    non-finite state raises :class:`SimulationDiverged` with the time and last finite state.
    """
    x0n, usn, dt_f = _checked(x0, us, dt)
    traj, oks = _plant_run(params, jnp.asarray(x0n), jnp.asarray(usn), env, dt_f, joint_mode,
                           _one_solver())
    if check:
        check_finite(traj, oks, dt_f, STATE_NAMES)
    return traj


def simulate_batch(params: Any, x0: Any, us: Any, env: Any, dt: float, *,
                   joint_mode: str = "torque", check: bool = True,
                   threads: int | None = None) -> np.ndarray:
    """Open-loop runs of the plant, one per row of ``x0`` (B, 18) with its inputs ``us``
    (B, n_steps, n_inputs), one step ``dt`` [s] per input row; ``params`` and ``env`` shared.

    Returns the trajectories (B, n_steps + 1, 18). Each run is :func:`simulate`'s (the same
    scan, bit for bit), ``threads`` lanes at once (default :func:`tandemarm.xla.threads`), a
    lane flying :data:`LANE_RUNS` runs per call (where that leaves every lane a call; else one
    run per call): a trajectory compiled as one function uses
    one core, so the lanes share the cores (:func:`tandemarm.xla.map_lanes`). Where
    tandemarm's XLA option is not in effect the runs are one vmapped program instead. With
    ``check`` the first run whose state became non-finite raises :class:`SimulationDiverged`,
    its index as ``.run`` and in the message.
    """
    x0n = np.asarray(x0, dtype=float)
    usn = np.asarray(us, dtype=float)
    if x0n.ndim != 2 or usn.ndim != 3 or usn.shape[0] != x0n.shape[0] or x0n.shape[0] < 1:
        raise ValueError(f"x0 has shape {x0n.shape} and us {usn.shape}: expected (B, 18) and "
                         "(B, n_steps, n_inputs) with the same B ≥ 1")
    dt_f = _checked(x0n[0], usn[0], dt)[2]
    for i in range(x0n.shape[0]):  # every run's initial state, as simulate checks it
        _checked(x0n[i], usn[i], dt_f)
    if xla.in_effect():
        b, k = len(x0n), LANE_RUNS
        full = b // k if b // k >= (xla.threads() if threads is None else threads) else 0
        groups = [slice(i, i + k) for i in range(0, full * k, k)]
        groups += [slice(i, i + 1) for i in range(full * k, b)]

        def one(g: slice):
            if g.stop - g.start == 1:
                t, o = _plant_run(params, jnp.asarray(x0n[g.start]), jnp.asarray(usn[g.start]),
                                  env, dt_f, joint_mode, _one_solver())
                return jax.device_get((t[None], o[None]))
            return jax.device_get(_plant_runs(params, jnp.asarray(x0n[g]), jnp.asarray(usn[g]),
                                              env, dt_f, joint_mode, _one_solver()))

        parts = xla.map_lanes(one, groups, threads)
        trajs = np.concatenate([t for t, _ in parts])
        oks = np.concatenate([o for _, o in parts])
    else:
        run = jax.vmap(lambda a, b: _plant_run(params, a, b, env, dt_f, joint_mode,
                                               "gauss-jordan"))
        trajs, oks = (np.asarray(v) for v in run(jnp.asarray(x0n), jnp.asarray(usn)))
    if check:
        for i in range(trajs.shape[0]):
            try:
                check_finite(trajs[i], oks[i], dt_f, STATE_NAMES)
            except SimulationDiverged as err:
                err.run = i
                err.args = (f"run {i}: {err.args[0]}",)
                raise
    return trajs
