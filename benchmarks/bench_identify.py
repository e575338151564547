"""Wall time of the whole closed-loop identification (section 2.4, `tandemarm.ident.identify`).

Runs `identify` twice in one process on the nonlinear plant with the default settings (four
186 s sweeps and a 56 s validation flight at 100 Hz, RK4 at 5 ms, sensor noise): the first
run compiles (hover trim, AD Jacobian, secant Jacobian, the batched flight scan), the second
finds everything compiled. Per stage (setup = trim, Jacobians, PID and excitation design;
flights; FRF; fit with stage-2 pruning and the eq. (19) structure; verification) it reports
both wall times, and the compile time as their difference. JAX's persistent compilation
cache is left off, so the first run really compiles. Figures are reported, never asserted.

Prints a summary and writes ``benchmarks/results/identify.json``.

    python benchmarks/bench_identify.py [--seed 0] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

from _common import limit_threads

limit_threads(sys.argv)

import jax  # noqa: E402
import numpy as np  # noqa: E402

import tandemarm  # noqa: E402
from tandemarm.ident.pipeline import identify  # noqa: E402

STAGES = ("setup_s", "flights_s", "frf_s", "fit_s", "validation_s")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", default="1", help="BLAS threads (0: library default)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "identify.json"))
    args = ap.parse_args(argv)

    params = tandemarm.load_params()
    runs = []
    for label in ("cold", "warm"):
        t0 = time.perf_counter()
        res = identify(params, seed=args.seed)
        wall = time.perf_counter() - t0
        runs.append((label, wall, dict(res.timings)))
        print(f"{label}: {wall:.1f} s  " + "  ".join(f"{k[:-2]} {res.timings[k]:.2f}"
                                                   for k in STAGES), flush=True)
    (_, cold, tc), (_, warm, tw) = runs
    compile_s = {k: tc[k] - tw[k] for k in ("setup_s", "flights_s")}
    n_sim = sum(r.t.size for r in res.records) * res.sample_time
    out = {
        "benchmark": "identify",
        "machine": {"python": platform.python_version(), "jax": jax.__version__,
                    "numpy": np.__version__, "cpu_count": os.cpu_count(),
                    "load_average_1min": os.getloadavg()[0],
                    "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS")},
        "setup": {"seed": args.seed, "flights": len(res.records),
                  "simulated_flight_time_s": n_sim, "sample_time_s": res.sample_time,
                  "config": res.config.as_dict()},
        "wall_s": {"cold_total": cold, "warm_total": warm,
                   "cold": {k: tc[k] for k in STAGES}, "warm": {k: tw[k] for k in STAGES},
                   "compile_estimate": {**compile_s, "total": sum(compile_s.values())},
                   "warm_flights_per_simulated_second": tw["flights_s"] / n_sim},
        "result": {"J_ave": res.fit.J_ave, "J_pairs": {f"{o}/{i}": v for (o, i), v in
                                                       res.fit.J_pairs.items()},
                   "tic": res.tic, "n_params": int(res.fit.theta.size)},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; {n_sim:.0f} s of flight "
          f"simulated")
    print(f"whole identification, compiled: {warm:.1f} s (flights {tw['flights_s']:.1f}, FRF "
          f"{tw['frf_s']:.1f}, fit {tw['fit_s']:.1f}, verification {tw['validation_s']:.1f}, "
          f"setup {tw['setup_s']:.1f})")
    print(f"compilation: ≈ {sum(compile_s.values()):.1f} s (setup "
          f"{compile_s['setup_s']:.1f}, flight scan {compile_s['flights_s']:.1f}); first run "
          f"{cold:.1f} s")
    print(f"J_ave {res.fit.J_ave:.2f}, TIC {res.tic:.4f}")
    print(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
