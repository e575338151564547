"""A batch as XLA:CPU kernels, as one function, or in lanes; alone and two processes at once.

    python benchmarks/bench_batch_modes.py [--loops bc16,wbc16] [--rounds 2]

tandemarm compiles a single closed-loop run as one function (``tandemarm.xla``: the
small-loop threshold, 300 kB per iteration). A vmapped batch is past the threshold, so XLA
runs it as kernels, on all cores; with the threshold raised past the batch's bytes and the
fenced solve (``forward_dynamics(solver="gauss-jordan-fenced")``) it is one function, on one
core. Lanes (what ``Loop.run`` flies now) run each run of the batch by the single run's
program, one thread per core. This measures the three in child processes (the threshold is
read when JAX starts), scenario 2's loops (60 s, seed 0), persistent cache off:

* **alone**: one child per mode, one after the other: compile seconds and µs per
  run-sample (best of 4): the vmapped batch as kernels with ``"gauss-jordan"`` (what batches
  were), the vmapped batch as one function with ``"gauss-jordan-fenced"``, and **lanes**
  (``Loop.run``: each run by the single run's one-function program, one thread per core;
  what batches are now);
* **two at once**: two children of the same mode started together (lanes: one thread
  each, ``TANDEMARM_THREADS=1``: a campaign's two Dask workers); the pair's throughput as
  µs per run-sample of the two together, 1 / (1/t₁ + 1/t₂).

Rounds alternate the modes. Prints a table; writes ``benchmarks/results/bench_batch_modes.json``.
Nothing in tandemarm is changed by it.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import subprocess
import sys
import time

from _common import limit_threads, scenario2_loop, write_results

limit_threads(sys.argv)

MODES = {"kernels": ("gauss-jordan", None),
         "one function": ("gauss-jordan-fenced", 1_000_000_000),
         "lanes": ("lanes", None)}


def child(solver: str, keys: list[str]) -> None:
    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    import tandemarm  # noqa: F401  (x64, the XLA option)

    out, progs = {}, {}
    for key in keys:
        name, b = key.rstrip("0123456789"), int(key.lstrip("abcw"))
        loop, a, _, n = scenario2_loop(name, b)
        t0 = time.perf_counter()
        if solver == "lanes":  # Loop.run: the single run's program, TANDEMARM_THREADS at once
            loop.compile(*a, batched=True)
            progs[key] = (functools.partial(loop.run, batched=True, check=False), a, n * b)
        else:
            f = jax.jit(jax.vmap(functools.partial(loop._run_one, solver=solver),
                                 in_axes=(None, 0, 0, 0)))
            progs[key] = (f.lower(*a).compile(), a, n * b)
        out[f"{key}_compile_s"] = time.perf_counter() - t0
    for key, (c, a, n) in progs.items():
        best = float("inf")
        for _ in range(4):
            t0 = time.perf_counter()
            jax.block_until_ready(c(*a))
            best = min(best, time.perf_counter() - t0)
        out[f"{key}_us"] = best / n * 1e6
    print(json.dumps(out))


def _start(mode: str, keys: str, pair: bool = False) -> subprocess.Popen:
    solver, threshold = MODES[mode]
    env = dict(os.environ)
    if solver == "lanes":  # alone: a lane per core; two processes: one lane each
        env["TANDEMARM_THREADS"] = "1" if pair else str(os.cpu_count() or 1)
    if threshold is not None:
        env["XLA_FLAGS"] = (f"--xla_backend_extra_options=xla_cpu_small_while_loop_byte_"
                            f"threshold={threshold}")
    return subprocess.Popen([sys.executable, __file__, "--child", solver, "--loops", keys],
                            env=env, stdout=subprocess.PIPE, text=True)


def _result(proc: subprocess.Popen) -> dict:
    out, _ = proc.communicate()
    if proc.returncode:
        raise RuntimeError(f"a child failed (exit {proc.returncode})")
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loops", default="bc16", help="comma-separated: bc16, bc64, wbc16, ...")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", default="1", help="BLAS threads (XLA's are its own)")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    keys = args.loops.split(",")
    if args.child:
        child(args.child, keys)
        return
    rows: dict[str, list[float]] = {}
    for r in range(args.rounds):
        for mode in MODES:
            res = _result(_start(mode, args.loops))
            for k, v in res.items():
                rows.setdefault(f"{mode}, alone: {k}", []).append(v)
            pair = [_start(mode, args.loops, pair=True) for _ in range(2)]
            res2 = [_result(p) for p in pair]
            for key in keys:
                t1, t2 = res2[0][f"{key}_us"], res2[1][f"{key}_us"]
                rows.setdefault(f"{mode}, two at once: {key}_us (the pair's)", []).append(
                    1.0 / (1.0 / t1 + 1.0 / t2))
            print(f"  round {r + 1}, {mode} done", flush=True)
    print(f"\n{os.cpu_count()} cores; µs per run-sample (compile: s); median of "
          f"{args.rounds} rounds")
    for k, v in rows.items():
        print(f"  {k:55s} {statistics.median(v):8.2f}   ({', '.join(f'{x:.2f}' for x in v)})")
    write_results("bench_batch_modes", {"rows": rows, "loops": keys})


if __name__ == "__main__":
    main()
