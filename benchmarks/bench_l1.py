"""Benchmark of the sampled L1 adaptive loop (section 3.2): cost of one step, single and batched.

Times one `tandemarm.control.l1.step` (controller alone, measurements precomputed) and one
adaptive-loop step (controller + the linear inner closed loop (29) sampled exactly, with a
constant disturbance) in a ``lax.scan``, for one trajectory and for a ``vmap`` batch. Also
records the design figures (relative degrees, L1 norms of conditions (39), stability limits of
the sampled laws). Prints a summary and writes ``benchmarks/results/l1.json``. Times are after
compilation (best of ``--repeat``); nothing is asserted.

    python benchmarks/bench_l1.py [--steps 10000] [--batch 1024] [--batch-steps 1000]
                                  [--law gradient] [--integrator implicit] [--hinf]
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
from tandemarm.control import l1


def _compile(fn, *args):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def _figures(d: l1.L1Design) -> dict:
    c = l1.l1_conditions(d)
    lim = {k: l1.stability_limit(d, integrator=k) for k in ("explicit", "semi_implicit",
                                                            "implicit")}
    lim["piecewise_constant"] = l1.stability_limit(d, law="piecewise_constant")
    lam = np.linalg.eigvalsh(d.P)
    rho = {k: float(l1.spectral_radius(d, 0.01, integrator=k)) for k in ("semi_implicit",
                                                                       "implicit")}
    return {
        "eig_A_ad": [[float(z.real), float(z.imag)] for z in np.linalg.eigvals(d.A)],
        "lambda_P": [float(lam[0]), float(lam[-1])],
        "relative_degrees": list(d.rel_degree),
        "transmission_zeros": [[float(z.real), float(z.imag)] for z in d.zeros],
        "cf1_states": int(d.cf1.nstates),
        "cf1_realization_rel_error": l1.cf1_realization_error(d),
        "cf1_hsv_ratio": d.cf1_hsv_ratio,
        "c_h1inv_improper_degree": int(d.c_h1inv_excess),
        "l1_norms": {k: (None if not np.isfinite(v) else float(v)) for k, v in c.items()
                     if not k.endswith("_err") and "degree" not in k},
        "stability_limit_Ts_s": {k: (None if not np.isfinite(v) else float(v))
                                 for k, v in lim.items()},
        "semi_implicit_limit_formula_s": float(2.0 / np.sqrt(d.gamma * lam[-1])),
        "spectral_radius_at_Ts_0.01": rho,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10000, help="steps of the single trajectory")
    ap.add_argument("--batch", type=int, default=1024, help="trajectories in the batch")
    ap.add_argument("--batch-steps", type=int, default=1000, help="steps of each batched run")
    ap.add_argument("--ts", type=float, default=0.01, help="controller sample time [s]")
    ap.add_argument("--law", default="gradient", choices=["gradient", "piecewise_constant"])
    ap.add_argument("--integrator", default="implicit", choices=["implicit", "semi_implicit"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--hinf", action="store_true",
                    help="also record the figures for composite.design_inner (slow)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "l1.json"))
    args = ap.parse_args()

    t0 = time.perf_counter()
    loop = l1.paper_inner_loop()
    d = l1.design(loop)
    design_s = time.perf_counter() - t0
    bound = l1.arm_disturbance_bound()
    p = l1.discretize(d, args.ts, law=args.law, integrator=args.integrator,
                      theta_max=bound.theta_max)
    n, m = d.B.shape
    rng = np.random.default_rng(0)
    f_arm = l1.wrench_to_f(tandemarm.load_params(), [0.0, 0.0, 4.9], [1.9, 0.0, 0.0],
                           loop.state_names)

    # the parameters enter as traced arguments (no constant folding, one compile per shape)
    def ctrl_run(prm, meas, ref):
        def body(st, mr):
            st, u = l1.step(prm, st, mr[0], mr[1])
            return st, u
        st, us = jax.lax.scan(body, l1.init(prm), (meas, ref))
        return st.f_hat, us[-1]

    def loop_run(prm, fdist, ref):
        def body(carry, r):
            x, st = carry
            st, u = l1.step(prm, st, x, r)
            x = prm.E @ x + prm.PhiB @ u + fdist  # exact ZOH of (29), constant f (Φ f folded)
            return (x, st), None
        (x, st), _ = jax.lax.scan(body, (jnp.zeros(n), l1.init(prm)), ref)
        return x, st.f_hat

    Phij = p.Phi
    results: dict[str, object] = {
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "processor": platform.processor(), "jax": jax.__version__,
                    "backend": jax.default_backend()},
        "config": {"Ts_s": args.ts, "gamma": d.gamma, "law": args.law,
                   "integrator": args.integrator, "theta_max": bound.theta_max,
                   "filter": "25/(s^2+6s+25) I (eq. 56)", "states": n,
                   "filter_states": int(p.Az.shape[0])},
        "design_time_s": design_s,
    }

    # single trajectory
    meas = jnp.asarray(rng.normal(size=(args.steps, n)) * 0.1)
    ref = jnp.asarray(rng.normal(size=(args.steps, m)) * 0.1)
    fc, tc = _compile(ctrl_run, p, meas, ref)
    t_ctrl = best_time(fc, p, meas, ref, repeat=args.repeat)
    fd = Phij @ jnp.asarray(f_arm)
    fl, tl = _compile(loop_run, p, fd, ref)
    t_loop = best_time(fl, p, fd, ref, repeat=args.repeat)
    _, fh_end = fl(p, fd, ref)
    results["single"] = {
        "steps": args.steps,
        "controller_step_us": 1e6 * t_ctrl / args.steps,
        "loop_step_us": 1e6 * t_loop / args.steps,
        "compile_s": {"controller": tc, "loop": tl},
        "loop_f_hat_error_rel": float(np.linalg.norm(np.asarray(fh_end) - f_arm)
                                      / np.linalg.norm(f_arm)),
    }

    # batch
    B = args.batch
    measb = jnp.asarray(rng.normal(size=(B, args.batch_steps, n)) * 0.1)
    refb = jnp.asarray(rng.normal(size=(B, args.batch_steps, m)) * 0.1)
    fdb = jnp.asarray(rng.normal(size=(B, n)) * 0.01)
    vm = dict(in_axes=(None, 0, 0))
    fcb, tcb = _compile(jax.vmap(ctrl_run, **vm), p, measb, refb)
    t_ctrl_b = best_time(fcb, p, measb, refb, repeat=args.repeat)
    flb, tlb = _compile(jax.vmap(loop_run, **vm), p, fdb, refb)
    t_loop_b = best_time(flb, p, fdb, refb, repeat=args.repeat)
    ts_ = B * args.batch_steps
    results["batched"] = {
        "batch": B, "steps": args.batch_steps,
        "controller_us_per_trajectory_step": 1e6 * t_ctrl_b / ts_,
        "loop_us_per_trajectory_step": 1e6 * t_loop_b / ts_,
        "controller_batch_step_us": 1e6 * t_ctrl_b / args.batch_steps,
        "compile_s": {"controller": tcb, "loop": tlb},
    }

    results["figures_printed_gains"] = _figures(d)
    if args.hinf:
        from tandemarm import published as pub
        from tandemarm.control.composite import design_inner

        t0 = time.perf_counter()
        res = design_inner(n_starts=3)
        dh = l1.design(l1.inner_loop(pub.A, pub.B, pub.C, res.Kb, res.Kf,
                                     drop_states=("psi",)))
        results["figures_hinf_design"] = _figures(dh)
        results["figures_hinf_design"]["design_s"] = time.perf_counter() - t0

    s, b = results["single"], results["batched"]
    fig = results["figures_printed_gains"]
    print(f"L1 loop, Ts = {args.ts} s, Γ = {d.gamma:g}, law {args.law}/{args.integrator}, "
          f"{n} states + {p.Az.shape[0]} filter states (design {design_s * 1e3:.1f} ms)")
    print(f"  single ({args.steps} steps): controller {s['controller_step_us']:.3f} µs/step, "
          f"loop {s['loop_step_us']:.3f} µs/step (compile {tc:.2f} s, {tl:.2f} s)")
    print(f"  batched ({B} × {args.batch_steps}): controller "
          f"{b['controller_us_per_trajectory_step']:.4f} µs/trajectory-step, loop "
          f"{b['loop_us_per_trajectory_step']:.4f} µs/trajectory-step")
    print(f"  relative degrees {fig['relative_degrees']}, C(s)F1(s): {fig['cf1_states']} "
          f"states, realization error {fig['cf1_realization_rel_error']:.1e}")
    print("  L1 norms: " + ", ".join(f"{k} = {'∞ (improper)' if v is None else round(v, 4)}"
                                    for k, v in fig["l1_norms"].items()))
    print("  stability limits Ts [s]: " + ", ".join(
        f"{k} {'∞' if v is None else f'{v:.4g}'}" for k, v in fig["stability_limit_Ts_s"].items()))
    if "figures_hinf_design" in results:
        fh = results["figures_hinf_design"]
        print("  H∞ design: L1 norms " + ", ".join(
            f"{k} = {'∞' if v is None else round(v, 4)}" for k, v in fh["l1_norms"].items())
            + "; limits " + ", ".join(f"{k} {'∞' if v is None else f'{v:.4g}'}"
                                      for k, v in fh["stability_limit_Ts_s"].items()))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2, allow_nan=False) + "\n")
    print(f"  wrote {out}")


if __name__ == "__main__":
    main()
