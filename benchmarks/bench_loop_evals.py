"""What one evaluation of the plant costs inside the closed loop: the BC single run of
scenario 2 (60 s) compiled with its RK4 step replaced by 1, 2 and 4 evaluations of the same
right-hand side (a ``fori_loop``, as ``rk4_step``), beside the loop as it is. The slope over
the evaluation count is the in-loop cost of one plant evaluation, the intercept what the
controller, sensors and the recorded row cost. The loop's own code is not changed (the
variants patch ``closed_loop.rk4_step`` in this process only); each is a fresh loop and a
fresh compilation; runs alternate, best of ``--repeat``. Prints a table; nothing is written.

    python benchmarks/bench_loop_evals.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
from _common import scenario2_loop

from tandemarm.sim import closed_loop as cl
from tandemarm.sim import composite_loop as cpl


def _evals(k: int):
    def step(f, x, u, dt):
        def stage(i, c):
            kp, acc = c
            kn = f(x + 0.5 * dt * kp, u)
            return kn, acc + kn
        z = jnp.zeros_like(x)
        _, acc = jax.lax.fori_loop(0, k, stage, (z, z))
        return x + dt / 6 * acc
    return step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    jax.config.update("jax_enable_compilation_cache", False)
    orig = cl.rk4_step
    variants = {"rk4 (as is)": orig, "1 evaluation": _evals(1), "2 evaluations": _evals(2),
                "4 evaluations": _evals(4)}
    comp = {}
    try:
        for name, st in variants.items():
            cl.rk4_step = st
            cpl.composite_loop.cache_clear()  # a new Loop: a new trace with this step
            loop, a, kw, n = scenario2_loop("bc", 1)
            t0 = time.perf_counter()
            c = loop._run.lower(*a, **kw).compile()
            comp[name] = (c, a, n, time.perf_counter() - t0)
    finally:
        cl.rk4_step = orig
        cpl.composite_loop.cache_clear()
    best = dict.fromkeys(comp, float("inf"))
    for _ in range(args.repeat):
        for name, (c, a, _n, _) in comp.items():
            t0 = time.perf_counter()
            jax.block_until_ready(c(*a))
            best[name] = min(best[name], time.perf_counter() - t0)
    us = {k: best[k] / comp[k][2] * 1e6 for k in comp}
    for k, (_, _, _, tc) in comp.items():
        print(f"{k:16s} {us[k]:7.2f} µs per sample   compile {tc:5.1f} s")
    slope = (us["4 evaluations"] - us["1 evaluation"]) / 3
    print(f"one plant evaluation in the loop ≈ {slope:.2f} µs; the rest of a sample ≈ "
          f"{us['1 evaluation'] - slope:.2f} µs")


if __name__ == "__main__":
    main()
