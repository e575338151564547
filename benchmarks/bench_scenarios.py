"""Benchmark of the closed-loop scenarios (section 4): compile time, wall time, real-time factor.

First the closed loop alone (``Loop.run``, no post-processing) on scenario 2 (60 s): BC and
AC single, BC with the previous plant step (2 × 5 ms) side by side, both in one batch, and a
batch of 8 (4 BC, 4 AC: the Monte Carlo case). Then end to end (``run_scenarios``: signals,
simulation, gripper and disturbance post-processing, metrics): each scenario with BC and AC in
one batch of 2 (as ``tandemarm scenario N --controller both``), then every scenario at once (as
``tandemarm reproduce``: 16 runs padded to 60 s). The design comes from the on-disk cache
(``design_composite``); its time is reported separately. Compile time = first call minus the
best later call. The real-time factor is simulated seconds per wall second, per run (batch ×
duration / wall) and per batch. Times after compilation are the best of ``--repeat``. Prints
a table and writes ``benchmarks/results/scenarios.json``; nothing is asserted.

Side by side in the same run, a child process repeats the closed-loop-alone cases with
tandemarm's XLA:CPU option off (``TANDEMARM_XLA_SMALL_LOOP=0``: every loop runs kernel by
kernel, :mod:`tandemarm.xla`); the option is set per process, so it cannot be toggled in one.

    python benchmarks/bench_scenarios.py [--repeat 2] [--threads 1] [--loop-only]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

from _common import limit_threads, write_results

limit_threads(sys.argv)

import jax  # noqa: E402

import tandemarm  # noqa: E402
from tandemarm.control.composite import design_composite  # noqa: E402
from tandemarm.sim.scenarios import DURATION, SCENARIOS, run_scenarios  # noqa: E402


def _time(fn, repeat: int) -> tuple[float, float]:
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return first, best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--threads", default="1")
    ap.add_argument("--loop-only", action="store_true",
                    help="only the closed-loop-alone cases (no end-to-end scenarios)")
    ap.add_argument("--json", help=argparse.SUPPRESS)  # the child's rows go here
    args = ap.parse_args()
    from tandemarm.xla import small_loop_bytes

    off_rows = []
    if small_loop_bytes() is not None and not args.json:
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "rows.json")
            env = dict(os.environ, TANDEMARM_XLA_SMALL_LOOP="0")
            # drop the option this process's import added, keep any other XLA flags
            from tandemarm.xla import SMALL_LOOP_BYTES, SMALL_LOOP_OPTION

            ours = f"--xla_backend_extra_options={SMALL_LOOP_OPTION}={SMALL_LOOP_BYTES}"
            env["XLA_FLAGS"] = env.get("XLA_FLAGS", "").replace(ours, "").strip()
            print("closed loop alone with the XLA option off (child process) ...", flush=True)
            subprocess.run([sys.executable, __file__, "--loop-only", "--json", path,
                            "--repeat", str(args.repeat), "--threads", args.threads],
                           env=env, check=True)
            off_rows = json.load(open(path))
            for r in off_rows:
                r["case"] += ", option off"
    params = tandemarm.load_params()
    t0 = time.perf_counter()
    design = design_composite(params, "ours")
    t_design = time.perf_counter() - t0
    # the closed loop alone (no post-processing): scenario 2, 60 s, single run and BC+AC
    import jax.numpy as jnp
    import numpy as np

    from tandemarm.sim.composite_loop import composite_block_params, composite_loop
    from tandemarm.sim.scenarios import build_scenario

    loop = composite_loop(design.ts)
    run = build_scenario("2", params, ts=design.ts).runs[0]
    n = run.p_ref.shape[0]
    exo = {"p_ref": run.p_ref, "q_ref": run.q_ref, "payload": run.payload,
           "payload_est": run.payload_est, "wind": run.wind, "noise": np.zeros((n, 18))}
    loop_rows = []
    for label, adaptive in (("BC", False), ("AC", True)):
        bp = composite_block_params(design, adaptive=adaptive)
        first, best = _time(lambda bp=bp: loop.run(params, bp, design.x_trim, exo),
                            args.repeat)
        loop_rows.append({"case": f"single {label}", "wall_s": best, "compile_s": first - best,
                          "real_time_factor": DURATION["2"] / best,
                          "us_per_sample": best / n * 1e6})
    # side by side: the previous default, two RK4 steps of 5 ms per sample
    loop2 = composite_loop(design.ts, 0, 2)
    bp = composite_block_params(design, adaptive=False)
    first, best = _time(lambda: loop2.run(params, bp, design.x_trim, exo), args.repeat)
    loop_rows.append({"case": "single BC, 2 x 5 ms", "wall_s": best, "compile_s": first - best,
                      "real_time_factor": DURATION["2"] / best,
                      "us_per_sample": best / n * 1e6})
    for nb in (2, 8):  # BC+AC as `scenario 2 --controller both`; 8 as a Monte Carlo batch
        bps = [composite_block_params(design, adaptive=bool(i % 2)) for i in range(nb)]
        bpb = jax.tree.map(lambda *a: jnp.stack(a), *bps)
        exob = {k: np.stack([v] * nb) for k, v in exo.items()}
        x0b = np.stack([design.x_trim] * nb)
        first, best = _time(lambda bpb=bpb, exob=exob, x0b=x0b: loop.run(
            params, bpb, x0b, exob, batched=True), args.repeat)
        loop_rows.append({"case": "batch BC+AC" if nb == 2 else f"batch {nb} (BC, AC)",
                          "batch": nb, "wall_s": best, "compile_s": first - best,
                          "real_time_factor": nb * DURATION["2"] / best,
                          "us_per_sample": best / n / nb * 1e6})
    for r in loop_rows:
        r["xla_small_loop_bytes"] = small_loop_bytes()
    if args.json:
        json.dump(loop_rows, open(args.json, "w"))
        return
    loop_rows += off_rows
    for r in loop_rows:
        print(f"closed loop alone, scenario 2 (60 s), {r['case']:<32}: wall {r['wall_s']:.3f} s "
              f"(compile {r['compile_s']:.1f} s), {r['us_per_sample']:.1f} us per run-sample, "
              f"real-time x{r['real_time_factor']:.0f} per run", flush=True)
    if args.loop_only:
        write_results("scenarios_loop", {"loop_only": loop_rows})
        return
    rows = []
    for name in SCENARIOS:
        first, best = _time(lambda n=name: run_scenarios([n], params, design=design),
                            args.repeat)
        runs = 4 if name == "1" else 1
        sim_s = DURATION[name] * runs * 2
        rows.append({"scenario": name, "runs": runs * 2, "duration_s": DURATION[name],
                     "first_call_s": first, "wall_s": best, "compile_s": first - best,
                     "real_time_factor_per_run": sim_s / best,
                     "real_time_factor_batch": DURATION[name] / best})
        print(f"scenario {name:>4}: {runs * 2} runs x {DURATION[name]:g} s  wall {best:6.2f} s "
              f"(first call {first:6.2f} s)  real-time x{sim_s / best:6.1f} per run, "
              f"x{DURATION[name] / best:6.1f} per batch", flush=True)
    first, best = _time(lambda: run_scenarios(list(SCENARIOS), params, design=design),
                        args.repeat)
    total_sim = sum(DURATION[n] * (4 if n == "1" else 1) * 2 for n in SCENARIOS)
    print(f"all scenarios, one batch of 16 (padded to 60 s): wall {best:.2f} s (first call "
          f"{first:.2f} s), {total_sim:g} simulated run-seconds -> x{total_sim / best:.1f}")
    out = {"machine": {"cores": os.cpu_count(), "platform": platform.platform(),
                       "jax": jax.__version__, "threads": args.threads},
           "design_s": t_design, "loop_only": loop_rows, "scenarios": rows,
           "all": {"runs": 16, "first_call_s": first, "wall_s": best,
                   "simulated_run_seconds": total_sim,
                   "real_time_factor_per_run": total_sim / best}}
    write_results("scenarios", out)


if __name__ == "__main__":
    main()
