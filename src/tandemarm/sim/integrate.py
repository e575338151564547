"""Fixed-step RK4 over ``lax.scan`` with a divergence check.

The plant step is fixed (docs/model.md has the step-size convergence study); inputs are
held constant over a step (zero-order hold), one input row per step.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

__all__ = ["PLANT_DT", "SimulationDiverged", "check_finite", "integrate", "rk4_step", "simulate"]


PLANT_DT = 0.005
"""Default plant step [s]. With inputs held over a 10 ms controller period, RK4 at 5 ms stays
within 2e-8 (any state, SI units) of a 0.16 ms reference over 2 s of open-loop hover
(benchmarks/step_convergence.py, docs/model.md "Plant step size")."""


class SimulationDiverged(RuntimeError):
    """The state became non-finite; ``time`` [s] and ``state`` are the last finite ones."""

    def __init__(self, time: float, state: np.ndarray, names: tuple[str, ...] | None = None):
        self.time = time
        self.state = state
        names = names or tuple(f"x{i}" for i in range(len(state)))
        listing = ", ".join(f"{n}={v:.4g}" for n, v in zip(names, state, strict=True))
        super().__init__(f"simulation diverged after t = {time:.6g} s (state non-finite in the "
                         f"next step); last finite state: {listing}")


def rk4_step(f: Callable[[Array, Array], Array], x: Array, u: Array, dt: float) -> Array:
    """One classical Runge–Kutta step of ẋ = f(x, u) with u held over the step."""
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _scan(f: Callable[[Array, Array], Array], x0: Array, us: Array, dt: float):
    def body(carry, u):
        x, ok = carry
        xn = rk4_step(f, x, u, dt)
        fin = jnp.all(jnp.isfinite(xn))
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
    """Raise :class:`SimulationDiverged` if any step of a run was non-finite."""
    oks_np = np.asarray(oks)
    if not oks_np.all():
        k = int(np.argmin(oks_np))  # first failing step
        raise SimulationDiverged(k * dt, np.asarray(traj[k]), names)


@partial(jax.jit, static_argnames=("dt", "joint_mode"))
def _plant_run(params: Any, x0: Array, us: Array, env: Any, dt: float, joint_mode: str):
    from tandemarm.model.plant import plant

    return integrate(lambda x, u: plant(params, x, u, env, joint_mode), x0, us, dt)


def simulate(params: Any, x0: Any, us: Any, env: Any, dt: float, *,
             joint_mode: str = "torque", check: bool = True) -> Array:
    """Open-loop run of the plant from ``x0`` with one input row of ``us`` per step ``dt`` [s].

    Returns the trajectory (n_steps + 1, 18) including ``x0``. Compiled once per shape,
    ``dt`` and ``joint_mode``; ``params`` and ``env`` are traced. With ``check`` a
    non-finite state raises :class:`SimulationDiverged` with the time and last finite state.
    """
    from tandemarm.model.plant import STATE_NAMES

    x0 = jnp.asarray(x0, dtype=float)
    us = jnp.asarray(us, dtype=float)
    traj, oks = _plant_run(params, x0, us, env, float(dt), joint_mode)
    if check:
        check_finite(traj, oks, dt, STATE_NAMES)
    return traj
