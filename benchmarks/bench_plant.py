"""Benchmark of the nonlinear plant: evaluations and RK4 steps per second, single and batched.

Prints a table and writes ``benchmarks/results/plant.json``. Times are after compilation
(best of ``--repeat`` runs); compile times are measured separately. Nothing is asserted.

    python benchmarks/bench_plant.py [--steps 4000] [--batch 1024] [--batch-steps 100]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _common import best_time

import tandemarm
from tandemarm.model.plant import Env, plant
from tandemarm.sim.integrate import PLANT_DT, integrate
from tandemarm.trim import hover_trim


def _compile(fn, *args) -> tuple[object, float]:
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4000, help="steps of the single trajectory")
    ap.add_argument("--batch", type=int, default=1024, help="trajectories in the batch")
    ap.add_argument("--batch-steps", type=int, default=100, help="steps of each batched run")
    ap.add_argument("--dt", type=float, default=PLANT_DT, help="RK4 step [s]")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "plant.json"))
    args = ap.parse_args()

    p = tandemarm.load_params()
    tr = hover_trim(p)
    rng = np.random.default_rng(0)
    env = Env.calm()
    results: dict[str, object] = {
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "processor": platform.processor(), "jax": jax.__version__,
                    "backend": jax.default_backend()},
        "dt_s": args.dt,
    }
    rows = []
    for mode in ("torque", "prescribed"):
        x0 = jnp.asarray(tr.x)
        u0 = jnp.asarray(tr.u if mode == "torque" else np.r_[tr.ub, 0.0, 0.0, 0.0])
        # small perturbations so that nothing is trivially constant
        us = u0 + 0.01 * jnp.asarray(rng.standard_normal((args.steps, 7))) * jnp.array(
            [1, 1, 1, 1, 0, 0, 0])

        def f(x, u, mode=mode):
            return plant(p, x, u, env, mode)

        # plant evaluations: a scan of evaluations (no dispatch overhead per call); the state
        # depends on the carry so that nothing can be hoisted out of the loop
        def evals(x, us, f=f):
            def body(c, u):
                return c + 1e-9 * f(x + 1e-12 * c, u), None
            return jax.lax.scan(body, jnp.zeros_like(x), us)[0]

        ev, t_c_eval = _compile(evals, x0, us)
        t_eval = best_time(ev, x0, us, repeat=args.repeat) / args.steps

        def run(x, us, f=f):
            return integrate(f, x, us, args.dt)

        single, t_c_single = _compile(run, x0, us)
        t_single = best_time(single, x0, us, repeat=args.repeat) / args.steps

        xb = x0 + jnp.asarray(rng.standard_normal((args.batch, 18))) * 0.01 * jnp.r_[
            jnp.zeros(12), jnp.ones(3), jnp.zeros(3)]
        usb = jnp.broadcast_to(us[: args.batch_steps], (args.batch, args.batch_steps, 7))
        batched, t_c_batch = _compile(jax.vmap(run), xb, usb)
        t_batch = best_time(batched, xb, usb, repeat=args.repeat) / (args.batch * args.batch_steps)
        rec = {
            "plant_eval_us": t_eval * 1e6,
            "plant_evals_per_s": 1 / t_eval,
            "rk4_step_single_us": t_single * 1e6,
            "rk4_steps_per_s_single": 1 / t_single,
            "rk4_step_batched_us_per_traj": t_batch * 1e6,
            "rk4_traj_steps_per_s_batched": 1 / t_batch,
            "batch": args.batch,
            "real_time_factor_single": args.dt / t_single,
            "compile_s": {"evals": t_c_eval, "single": t_c_single, "batched": t_c_batch},
        }
        results[mode] = rec
        rows.append((mode, rec))

    results["targets"] = {"rk4_step_single_us": 10.0, "rk4_step_batched_us_per_traj": 2.0}
    print(f"tandemarm plant benchmark ({os.cpu_count()} cores, jax {jax.__version__}, "
          f"dt = {args.dt} s)")
    print(f"{'joint mode':<11} {'eval µs':>9} {'RK4 µs':>9} {'batched µs':>11} "
          f"{'x real time':>12} {'compile s (single/batch)':>26}")
    for mode, r in rows:
        print(f"{mode:<11} {r['plant_eval_us']:9.2f} {r['rk4_step_single_us']:9.2f} "
              f"{r['rk4_step_batched_us_per_traj']:11.3f} {r['real_time_factor_single']:12.1f} "
              f"{r['compile_s']['single']:12.1f} / {r['compile_s']['batched']:.1f}")
    print("targets: RK4 step single <= 10 µs, batched <= 2 µs per trajectory-step; for scale "
          "(literature.md): MuJoCo RK4 14.5 µs single, 7.2 µs batched (no aerodynamics)")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
