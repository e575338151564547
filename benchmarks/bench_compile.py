"""Where a closed loop's compile time goes (issue 16): tracing, lowering, XLA, per loop and shape.

For each closed loop (the paper's composite loop, the whole-body controller's loop) and each
shape (a single 60 s run; a batch of 16; a batch of 16 with one vehicle per run, as a
campaign flies), with the persistent compilation cache off, this times the three stages of
``jax.jit`` separately on ``Loop._run`` (the loop's jitted program; the bench looks inside,
with the inputs ``Loop._inputs`` makes):

* **trace**: Python runs the loop's body once on abstract values (``jit(...).trace``);
* **lower**: the traced program becomes StableHLO (``.lower()``);
* **XLA**: the XLA:CPU passes and code generation (``.compile()``);

and reports the size of the lowered program (StableHLO operations, its text length) to tell a
large program from a slow pass. For the components, it does the same for the plant's
right-hand side alone (the vehicle + arm with both ducts and vanes, one evaluation) and one
RK4 step of it, single and vmapped over 16. Nothing is asserted; prints a table and writes
``benchmarks/results/bench_compile.json``.

    python benchmarks/bench_compile.py [--threads 1] [--loops bc,wbc]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from _common import limit_threads, write_results

limit_threads(sys.argv)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_compilation_cache", False)  # every figure is a real compile


def _stages(jitted, *args, **kw) -> dict[str, float]:
    t0 = time.perf_counter()
    traced = jitted.trace(*args, **kw)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    lowered.compile()
    t3 = time.perf_counter()
    text = lowered.as_text()
    ops = sum(1 for line in text.splitlines() if " = " in line and '"' not in line[:4])
    return {"trace_s": t1 - t0, "lower_s": t2 - t1, "xla_s": t3 - t2, "total_s": t3 - t0,
            "hlo_ops": ops, "hlo_chars": len(text)}


def _loop_inputs(name: str, batch: int, vehicles: bool):
    from tandemarm.params import load_params
    from tandemarm.sim import scenarios as scn
    from tandemarm.sim.closed_loop import stack_params
    from tandemarm.sim.controllers import controller, designs_for

    p = load_params()
    design = designs_for((name,), p, "ours", None)[name]
    ctrl = controller(name)
    loop = ctrl.loop(float(design.ts), 0, None)
    sc = scn.build_scenario("2", p, ts=float(design.ts), seed=0)
    run = sc.runs[0]
    n = run.p_ref.shape[0]
    exo1 = scn.scenario_signals("2", 0, run, p, np.zeros(3), n, 0, True)
    bp1 = ctrl.block_params(design)
    x01 = np.asarray(design.x_trim, float)
    if batch == 1:
        exo, x0 = loop._inputs(x01, exo1, False)[:2]
        return loop, (p, bp1, x0, exo), {"batched": False, "batch_params": False}
    exo = {k: np.repeat(v[None], batch, 0) for k, v in exo1.items()}
    exo_j, x0 = loop._inputs(np.repeat(x01[None], batch, 0), exo, True)[:2]
    params = stack_params([p] * batch) if vehicles else p
    bp = jax.tree.map(lambda a: np.repeat(np.asarray(a)[None], batch, 0), bp1)
    return loop, (params, bp, x0, exo_j), {"batched": True, "batch_params": vehicles}


def _components() -> list[dict]:
    from tandemarm.model.plant import Env, plant
    from tandemarm.params import load_params
    from tandemarm.sim.integrate import rk4_step
    from tandemarm.trim import hover_trim

    p = load_params()
    tr = hover_trim(p)
    x, u = jnp.asarray(tr.x), jnp.asarray(tr.u)
    env = Env.calm(0.0)

    def f(x, u):
        return plant(p, x, u, env)

    def step(x, u):
        return rk4_step(lambda z, uu: f(z, uu), x, u, 0.01)

    rows = []
    for label, fn, args in (("plant rhs, single", f, (x, u)),
                            ("RK4 step, single", step, (x, u)),
                            ("RK4 step, vmap 16", jax.vmap(step),
                             (jnp.tile(x, (16, 1)), jnp.tile(u, (16, 1))))):
        rows.append({"case": label, **_stages(jax.jit(fn), *args)})
        print(f"  {label}: {rows[-1]['total_s']:.1f} s", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", default="1")
    ap.add_argument("--loops", default="bc,wbc")
    args = ap.parse_args()
    rows = []
    print("components:", flush=True)
    rows += _components()
    for name in args.loops.split(","):
        for batch, vehicles, label in ((1, False, "single 60 s"), (16, False, "batch 16"),
                                       (16, True, "batch 16, a vehicle per run")):
            loop, a, kw = _loop_inputs(name, batch, vehicles)
            r = {"case": f"{name} loop, {label}", **_stages(loop._run, *a, **kw)}
            rows.append(r)
            print(f"  {r['case']}: {r['total_s']:.1f} s", flush=True)
    head = f"{'case':44s} {'trace':>7s} {'lower':>7s} {'XLA':>7s} {'total':>7s} {'HLO ops':>8s}"
    print(head)
    for r in rows:
        print(f"{r['case']:44s} {r['trace_s']:7.1f} {r['lower_s']:7.1f} {r['xla_s']:7.1f} "
              f"{r['total_s']:7.1f} {r['hlo_ops']:8d}")
    write_results("bench_compile", {"rows": rows, "load_average": list(os.getloadavg()),
                                    "note": "seconds; persistent compilation cache off"})


if __name__ == "__main__":
    main()
