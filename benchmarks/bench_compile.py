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

from _common import compile_stages, limit_threads, scenario2_loop, write_results

limit_threads(sys.argv)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_compilation_cache", False)  # every figure is a real compile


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
        rows.append({"case": label, **compile_stages(jax.jit(fn), *args)[0]})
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
            loop, a, kw, _ = scenario2_loop(name, batch, vehicles)
            r = {"case": f"{name} loop, {label}", **compile_stages(loop._run, *a, **kw)[0]}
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
