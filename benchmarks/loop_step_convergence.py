"""Closed-loop step study: the plant's RK4 step inside the composite loop (docs/simulation.md).

Runs scenarios 2, 3.2 and 3.3 (BC and AC, seed 0, our gains) with ``--steps`` RK4 steps per
10 ms controller sample and compares every run with the finest one: the largest difference
over the run of position [m], attitude [deg] and joint angles [rad]. This is the evidence
for :data:`tandemarm.sim.closed_loop.N_SUB` (one 10 ms step).
Wall times include compilation (one per step count). Prints a table and writes
``benchmarks/results/loop_step_convergence.json``; nothing is asserted.

    python benchmarks/loop_step_convergence.py [--steps 1 2 4] [--threads 1]
"""

from __future__ import annotations

import argparse
import sys
import time

from _common import limit_threads, write_results

limit_threads(sys.argv)

import numpy as np  # noqa: E402

import tandemarm  # noqa: E402
from tandemarm.control.composite import design_composite  # noqa: E402
from tandemarm.sim.scenarios import run_scenarios  # noqa: E402

NAMES = ("2", "3.2", "3.3")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--threads", default="1")
    args = ap.parse_args()
    steps = sorted(set(args.steps))
    params = tandemarm.load_params()
    design = design_composite(params, "ours")
    res, wall = {}, {}
    for n in steps:
        t0 = time.perf_counter()
        res[n] = run_scenarios(list(NAMES), params, design=design, n_sub=n)
        wall[n] = time.perf_counter() - t0
        print(f"{n} step(s) of {design.ts / n * 1e3:g} ms: {wall[n]:.1f} s with compilation",
              flush=True)
    ref = steps[-1]
    rows = []
    for name in NAMES:
        for key, tr_ref in res[ref][name].traj.items():
            b = tr_ref["x"]
            for n in steps[:-1]:
                a = res[n][name].traj[key]["x"]
                row = {"scenario": name, "run": key[0], "controller": key[1], "n_sub": n,
                       "plant_dt_s": design.ts / n, "reference_dt_s": design.ts / ref,
                       "max_position_m": float(np.abs(a[:, 0:3] - b[:, 0:3]).max()),
                       "max_attitude_deg": float(np.degrees(np.abs(a[:, 3:6] - b[:, 3:6]).max())),
                       "max_joint_rad": float(np.abs(a[:, 12:15] - b[:, 12:15]).max())}
                rows.append(row)
                print(f"scenario {name:>4} {key[1]}: {n} step(s) vs {ref}: position "
                      f"{row['max_position_m']:.2e} m, attitude {row['max_attitude_deg']:.2e} "
                      f"deg, joints {row['max_joint_rad']:.2e} rad")
    write_results("loop_step_convergence", {"steps": steps, "wall_s": wall, "rows": rows})


if __name__ == "__main__":
    main()
