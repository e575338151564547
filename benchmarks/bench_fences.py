"""What XLA:CPU's fusion copies, and what the fences (``tandemarm.xla.fence``) save.

    python benchmarks/bench_fences.py [--repeat 5]

XLA fuses cheap producers into each of their consumers, so a shared expression is evaluated
once per consumer; ``optimization_barrier`` is removed before fusion and does not stop it,
an array op on two operands (a + 0·a, :func:`tandemarm.xla.fence`) does. This benchmark
compiles, in this process, scenario 2's BC closed loop (60 s, seed 0, a single run: one
function) and the plant's RK4 step (2,000 steps of 10 ms from the hover trim) with each
of the plant's solvers of M ν̇ = Q − h (``"gauss-jordan"``: no fences; ``"gauss-jordan-fenced"``:
Q and the stages of M and h fenced; ``"blocks"``; ``"blocks-fenced"``, the same fences
and the block solve's stages, what a single run uses), each with the
ducts' inflow fenced (as ``ducted_fan.inflow`` is) and not (patched out here), and the
loop's batch of 16 (``"gauss-jordan"``) with the inflow fenced and not. Each is a fresh
trace and compilation (persistent cache off); runs alternate, best of ``--repeat``.

For every program it prints the µs per sample (loop) or per step (plant) and, from the
optimized HLO (``compiled.as_text()``) against the program XLA was given
(``lowered.as_text(dialect="hlo")``), the operation count and the sines and cosines, with
the source lines that hold most of the optimized ones (the stack frames XLA keeps).
Writes ``benchmarks/results/bench_fences.json``; nothing is asserted.
"""

from __future__ import annotations

import argparse
import collections
import functools
import os
import re
import sys
import time
import types

from _common import limit_threads, scenario2_loop, write_results

limit_threads(sys.argv)

_OP = re.compile(r"= \S+ ([a-z][\w-]*)\(")


def _ops(text: str) -> collections.Counter:
    return collections.Counter(m.group(1) for m in _OP.finditer(text))


def _trig_lines(text: str, top: int = 3) -> list[tuple[str, int]]:
    """(file:line, count) of the optimized program's sines and cosines, most first."""
    lines = text.splitlines()
    files, locs, frames, sec = {}, {}, {}, None
    for ln in lines:
        if ln in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            sec = ln
            continue
        m = re.match(r"(\d+) (.*)", ln)
        if not m or sec is None:
            if sec == "StackFrames" and not ln.strip():
                break
            continue
        k, v = int(m.group(1)), m.group(2)
        d = dict(re.findall(r"(\w+)=(\d+)", v))
        if sec == "FileNames":
            files[k] = v.strip('"').split("/")[-1]
        elif sec == "FileLocations":
            locs[k] = f"{files[int(d['file_name_id'])]}:{d['line']}"
        elif sec == "StackFrames":
            frames[k] = int(d["file_location_id"])
    c: collections.Counter = collections.Counter()
    for ln in lines:
        if re.search(r"= \S+ (sine|cosine)\(", ln):
            s = re.search(r"stack_frame_id=(\d+)", ln)
            c[locs.get(frames.get(int(s.group(1)), -1), "?") if s else "?"] += 1
    return c.most_common(top)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", default="1", help="BLAS threads (XLA's are its own)")
    args = ap.parse_args()
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_compilation_cache", False)
    import tandemarm
    from tandemarm import xla
    from tandemarm.model import ducted_fan
    from tandemarm.model.plant import Env, plant
    from tandemarm.sim import composite_loop as cpl
    from tandemarm.sim.integrate import integrate
    from tandemarm.trim import hover_trim

    if not xla.in_effect():
        sys.exit("bench_fences: tandemarm's XLA option is not in effect (TANDEMARM_XLA_SMALL_LOOP"
                 "=0?): the single run would not be one function")
    p = tandemarm.load_params()
    tr = hover_trim(p)
    x0, u = jnp.asarray(tr.x), jnp.asarray(tr.u)
    us = jnp.tile(u, (2000, 1))
    real_xla = ducted_fan.xla
    unfenced = types.SimpleNamespace(fence_tree=lambda t: t)
    progs: dict[tuple[str, str, bool], tuple] = {}
    for inflow in (True, False):
        ducted_fan.xla = real_xla if inflow else unfenced
        try:
            for solver in ("gauss-jordan", "gauss-jordan-fenced", "blocks", "blocks-fenced"):
                jax.clear_caches()
                cpl.composite_loop.cache_clear()
                loop, a, kw, n = scenario2_loop("bc", 1)
                run = jax.jit(functools.partial(loop._run_one, solver=solver))
                progs[("BC loop, single", solver, inflow)] = (run.lower(*a), a, n)

                def rk4(x, v, s=solver):
                    return integrate(lambda z, w: plant(p, z, w, Env.calm(0.0), "torque", s),
                                     x, v, 0.01)[0]
                progs[("plant RK4 step", solver, inflow)] = (jax.jit(rk4).lower(x0, us),
                                                             (x0, us), 2000)
            jax.clear_caches()
            cpl.composite_loop.cache_clear()
            loop, a, kw, n = scenario2_loop("bc", 16)
            progs[("BC loop, batch 16", "gauss-jordan", inflow)] = (
                loop._run.lower(*a, **kw), a, n * 16)
        finally:
            ducted_fan.xla = real_xla
    rows = {}
    compiled = {}
    for key, (lowered, a, n) in progs.items():
        t0 = time.perf_counter()
        c = lowered.compile()
        tc = time.perf_counter() - t0
        pre, post = _ops(lowered.as_text(dialect="hlo")), c.as_text()
        post_ops = _ops(post)
        compiled[key] = (c, a, n)
        rows[key] = {"compile_s": tc, "ops_in": sum(pre.values()),
                     "ops_out": sum(post_ops.values()), "trig_in": pre["sine"] + pre["cosine"],
                     "trig_out": post_ops["sine"] + post_ops["cosine"],
                     "trig_lines": _trig_lines(post)}
        print(f"  compiled {key[0]}, {key[1]}, inflow fenced {key[2]} ({tc:.1f} s)", flush=True)
    best = dict.fromkeys(compiled, float("inf"))
    for _ in range(args.repeat):
        for key, (c, a, n) in compiled.items():
            jax.block_until_ready(c(*a))
            t0 = time.perf_counter()
            jax.block_until_ready(c(*a))
            best[key] = min(best[key], (time.perf_counter() - t0) / n * 1e6)
    print(f"\n{os.cpu_count()} cores, jax {jax.__version__}, best of {args.repeat}; µs per "
          "sample (loop, per run-sample for the batch) or per step (plant)")
    print(f"{'program':20s} {'solver':21s} {'inflow':>7s} {'µs':>7s} {'ops in→out':>15s} "
          f"{'sin+cos in→out':>15s}  most optimized sin/cos at")
    for key, r in rows.items():
        r["us"] = best[key]
        lines = ", ".join(f"{f} ×{k}" for f, k in r["trig_lines"])
        print(f"{key[0]:20s} {key[1]:21s} {'fenced' if key[2] else 'not':>7s} {best[key]:7.2f} "
              f"{r['ops_in']:>6,}→{r['ops_out']:<7,} {r['trig_in']:>6}→{r['trig_out']:<7}  {lines}")
    write_results("bench_fences", {"rows": [{"program": k[0], "solver": k[1],
                                             "inflow_fenced": k[2], **v}
                                            for k, v in rows.items()]})


if __name__ == "__main__":
    main()
