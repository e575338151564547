"""Step-size convergence study of the RK4 plant integration (for docs/model.md).

From the hover trim, the plant is driven open loop for ``--horizon`` seconds by an input
perturbation (rotor and vane commands, prescribed joint accelerations of a sinusoidal joint
motion) held piecewise constant over the controller period (10 ms, zero-order hold, as in
the closed loop), at several plant steps dt that divide it; the error of each run at the
final time against a run at 1/8 of the finest step is reported, with the observed order.
Prints a table and writes
``benchmarks/results/step_convergence.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import tandemarm
from tandemarm.model.plant import Env, plant
from tandemarm.sim.integrate import integrate
from tandemarm.trim import hover_trim


def _inputs(tr, t: np.ndarray) -> np.ndarray:
    u = np.tile(np.r_[tr.ub, 0.0, 0.0, 0.0], (len(t), 1))
    u[:, 0] += 0.01 * np.sin(2 * np.pi * 0.7 * t)
    u[:, 1] += 0.05 * np.sin(2 * np.pi * 1.1 * t)
    u[:, 2] += 0.05 * np.sin(2 * np.pi * 0.9 * t)
    u[:, 3] += 0.02 * np.sin(2 * np.pi * 1.3 * t)
    # prescribed joint accelerations of q_i = q0_i + A sin(2π f t): −A (2πf)² sin(2π f t)
    for i, (A, f) in enumerate(((0.5, 0.4), (0.4, 0.5), (0.5, 0.6))):
        u[:, 4 + i] = -A * (2 * np.pi * f) ** 2 * np.sin(2 * np.pi * f * t)
    return u


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=2.0, help="simulated time [s]")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" /
                                         "step_convergence.json"))
    args = ap.parse_args()
    p = tandemarm.load_params()
    tr = hover_trim(p)
    env = Env.calm()
    x0 = jnp.asarray(tr.x)
    # joint rates consistent with q = q0 + A sin(2π f t): q̇(0) = A 2π f
    x0 = x0.at[15:18].set(jnp.array([0.5 * 2 * np.pi * 0.4, 0.4 * 2 * np.pi * 0.5,
                                     0.5 * 2 * np.pi * 0.6]))
    run = jax.jit(lambda x, us, dt: integrate(lambda xx, uu: plant(p, xx, uu, env,
                                                                   "prescribed"), x, us, dt)[0],
                  static_argnums=2)
    steps = [0.01, 0.005, 0.0025, 0.00125]
    ref_dt = steps[-1] / 8
    finals = {}
    for dt in [*steps, ref_dt]:
        n = round(args.horizon / dt)
        hold = 0.01  # controller period [s]: inputs change only at its multiples
        t = np.floor(np.arange(n) * dt / hold + 1e-9) * hold
        finals[dt] = np.asarray(run(x0, jnp.asarray(_inputs(tr, t)), dt)[-1])
    ref = finals[ref_dt]
    rows = []
    prev = None
    for dt in steps:
        err_pos = float(np.linalg.norm(finals[dt][0:3] - ref[0:3]))
        err_att = float(np.linalg.norm(finals[dt][3:6] - ref[3:6]))
        err = float(np.max(np.abs(finals[dt] - ref)))
        order = None if prev is None else float(np.log2(prev / err))
        rows.append({"dt_s": dt, "max_abs_error": err, "position_error_m": err_pos,
                     "attitude_error_rad": err_att, "observed_order": order})
        prev = err
    print(f"RK4 step convergence over {args.horizon} s open loop (reference dt = {ref_dt:g} s)")
    print(f"{'dt [s]':>9} {'max |err|':>12} {'pos err [m]':>12} {'att err [rad]':>14} "
          f"{'order':>6}")
    for r in rows:
        o = "" if r["observed_order"] is None else f"{r['observed_order']:.2f}"
        print(f"{r['dt_s']:9.5f} {r['max_abs_error']:12.3e} {r['position_error_m']:12.3e} "
              f"{r['attitude_error_rad']:14.3e} {o:>6}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"horizon_s": args.horizon, "reference_dt_s": ref_dt,
                               "rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
